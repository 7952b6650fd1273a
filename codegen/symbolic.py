"""The symbolic model of a robot: its dynamics and state-space form as CasADi Functions.

Everything downstream (linearizations, discretization, QP data, generated C) is built from the
Functions here, so the Python reference path and the emitted code share one definition.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .rigid_body import RigidBodyTree, aba, coriolis_matrix, crba, gravity_torque


class SymbolicModel:
    """CasADi Functions of one robot (constant; built once per robot).

    ``dynamics(x, u) -> xdot``: the continuous nonlinear model (Eq. 4 or Eq. 13).
    ``state_space(x) -> (A, B, w)``: its fixed-state form xdot = A(x) x + B(x) u + w(x)
    (Eq. 5, 8-9 and 13, 16-17; w carries Nightcrawler's gravity term, zero for Baxter).
    ``mass_matrix(q)``, ``coriolis_matrix(q, qd)``, ``gravity(q)``: the rigid-body terms.
    """

    def __init__(self, robot):
        self.robot = robot
        tree = RigidBodyTree.from_pinocchio(robot.pinocchio_model)
        n, act = tree.n, robot.actuation
        qd = ca.SX.sym("qd", n)
        q = ca.SX.sym("q", n)
        z = ca.SX.sym("z", n * act.extra_states_per_joint)
        u = ca.SX.sym("u", robot.n_inputs)
        x = ca.vertcat(qd, q, z)
        self.x, self.u = x, u

        gravity_in_plant = not act.gravity_compensated
        tau = act.joint_torque(q, qd, z, u)
        zdot = act.actuator_rate(z, u)
        xdot = ca.vertcat(aba(tree, q, qd, tau, gravity=gravity_in_plant), qd, zdot)

        mass = crba(tree, q)
        coriolis = coriolis_matrix(tree, q, qd)
        self.mass_matrix = ca.Function("mass_matrix", [q], [mass], ["q"], ["M"])
        self.coriolis_matrix = ca.Function("coriolis_matrix", [q, qd], [coriolis], ["q", "qd"], ["C"])
        self.gravity = ca.Function("gravity", [q], [gravity_torque(tree, q)], ["q"], ["G"])
        self.dynamics = ca.Function("dynamics", [x, u], [xdot], ["x", "u"], ["xdot"])

        # Fixed-state form. The actuation laws are affine in (x, u) with constant coefficients,
        # so their Jacobians are exact. M^-1 is applied by one symbolic solve with all right-hand
        # sides at once (a fifth of the operations of one ABA per column at 7 DoF).
        torque_x, torque_u = ca.jacobian(tau, x), ca.jacobian(tau, u)
        rate_x, rate_u = ca.jacobian(zdot, x), ca.jacobian(zdot, u)
        for name, coeff in [("joint torque", torque_x), ("joint torque", torque_u),
                            ("actuator rate", rate_x), ("actuator rate", rate_u)]:
            if ca.depends_on(coeff, ca.vertcat(x, u)):
                raise ValueError(f"actuation model '{act.name}': its {name} is not affine in (x, u)")
        zero = ca.DM.zeros(n)
        torque_offset = ca.substitute(tau, ca.vertcat(x, u), ca.DM.zeros(x.numel() + u.numel()))
        if gravity_in_plant:
            torque_offset = torque_offset - gravity_torque(tree, q)
        rate_offset = ca.substitute(zdot, ca.vertcat(x, u), ca.DM.zeros(x.numel() + u.numel()))

        velocity_coupling = ca.horzcat(coriolis, ca.DM.zeros(n, x.numel() - n))
        solved = ca.solve(mass, ca.horzcat(torque_x - velocity_coupling, torque_u, torque_offset))
        nx, nu = x.numel(), u.numel()
        identity_row = ca.horzcat(ca.DM.eye(n), ca.DM.zeros(n, n + z.numel()))  # dq/dt = qd
        a_mat = ca.vertcat(solved[:, :nx], identity_row, rate_x)
        b_mat = ca.vertcat(solved[:, nx:nx + nu], ca.DM.zeros(n, nu), rate_u)
        w_vec = ca.vertcat(solved[:, nx + nu], zero, rate_offset)
        self.state_space = ca.Function("state_space", [x], [a_mat, b_mat, w_vec], ["x"], ["A", "B", "w"])
