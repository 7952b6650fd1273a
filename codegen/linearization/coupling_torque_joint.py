"""CT-J, the coupling-torque method with each joint's own hold: O(n) holds where CT's is O(n^3).

CT (coupling_torque.py, the paper's Eq. 22-23) takes joint i's rows and columns of the whole
arm's discretized model, so every step discretizes the 2n-state (4n, Nightcrawler) arm: the
matrix exponential is O(n^3), and at 20 joints it is most of the step. CT-J discretizes joint
i's own rows and columns of the continuous state-space form instead,

    [Ad_i, Bd_i] = top rows of expm([[A[S_i, S_i], B[S_i, U_i]], [0, 0]] dt),

a 2-state (4-state) hold per joint, and keeps CT's disturbance (Eq. 27-28, 34-37): d_i makes
joint i's one-step prediction from (x0, u0) the arm's,

    d_i = x1[S_i] - Ad_i x0[S_i] - Bd_i u0[U_i],

with x1 the arm's zero-order-hold prediction computed without its Ad (``zoh_response``: products
of A with vectors, O(n^2) each). So CT-J and CT agree on the first step and differ beyond it by
how each joint's own model propagates (Ad_i against the arm's Ad[S_i, S_i]: the paths through the
other joints within a step, O(dt^2)); the coupling is frozen over the horizon in both. A robot
generates CT-J when its file has a ``[mpc.ctj]`` table (the benchmark's synthetic chain does); its
settings are [mpc] with [mpc.ctj] over it, as any method's.
"""
from __future__ import annotations

import casadi as ca

from ..build import library_name
from ..compiled_kernel import compiled_kernel
from ..discretization import SCALED_NORM_LIMIT, response_steps, zoh_function, zoh_response_function
from .base import LinearBlock
from .coupling_torque import CouplingTorque


class CouplingTorqueJointHold(CouplingTorque):
    name = "ctj"
    description = "coupling torque, each joint's own continuous model discretized alone"
    label = "CT-J"
    opt_in = True
    hold_name = "joint_zoh"

    def build_blocks(self, model, x0, u0):
        a, b, w = model.state_space(x0)
        return self.joint_blocks(a, b, w, x0, u0)

    def joint_blocks(self, a, b, w, x0, u0) -> list[LinearBlock]:
        r = self.robot
        prefix = library_name(r.name)
        # the bound the hold's squarings keep alpha(A dt / 2^s) under, margin included
        substeps, degree = response_steps(SCALED_NORM_LIMIT * 2.0 ** self.squarings)
        response = compiled_kernel(prefix, zoh_response_function(r.n_states, r.dt, substeps, degree))
        x1 = response(ca.densify(a), ca.densify(b @ u0 + w), x0)
        blocks = []
        for i in range(r.n_joints):
            states, inputs = self.joint_indices(i)
            s, u = list(states), list(inputs)
            hold = compiled_kernel(prefix, zoh_function(len(s), len(u), r.dt, self.squarings))
            ad, bd = hold(ca.densify(a[s, s]), ca.densify(b[s, u]))
            blocks.append(LinearBlock(ad, bd, x1[s] - ad @ x0[s] - bd @ u0[u], states, inputs))
        return blocks

    def timed_hold(self, a, b, w):
        """The joints' holds and the arm's one-step response at (A, B, w), from rest (the work is
        the same at any state): the joints' Ad, Bd side by side, and x1."""
        zero_x, zero_u = ca.SX.zeros(self.robot.n_states), ca.SX.zeros(self.robot.n_inputs)
        blocks = self.joint_blocks(a, b, w, zero_x, zero_u)
        x1 = ca.vertcat(*[blk.c for blk in blocks])   # from rest, d_i is x1[S_i] itself
        return ca.horzcat(*[blk.A for blk in blocks]), ca.horzcat(*[blk.B for blk in blocks]), x1
