"""CT, the coupling-torque method (paper Sec. IV-C, Eq. 21-37).

Each joint gets its own small model: the rows and columns of its states (qd_i, q_i and, for
Nightcrawler, p+_i, p-_i: indices i, i+n, i+2n, i+3n) and its inputs in the discretized
fixed-state model (Eq. 22-23, 29-30). Everything the other joints contribute, and the affine
term (Nightcrawler's gravity, Eq. 34), is folded into a disturbance d_i taken from the full
one-step prediction at the current state and input (Eq. 27-28, 34-37):

    d_i = x1[S_i] - Ad[S_i, S_i] x0[S_i] - Bd[S_i, U_i] u0[U_i],   x1 = Ad x0 + Bd u0 + cd,

held constant over the horizon. So joint i's one-step prediction from (x0, u0) equals the full
one; over longer horizons the coupling is frozen. The cost of a step grows linearly in n.
"""
from __future__ import annotations

import numpy as np

from .base import LinearBlock, Linearization


class CouplingTorque(Linearization):
    name = "ct"
    coupled = False
    description = "coupling torque: per-joint models, other links' torque a constant disturbance"
    label = "CT"

    def joint_indices(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """The state and input indices of joint i (Eq. 24-25, 31-32)."""
        r = self.robot
        n = r.n_joints
        states = np.arange(i, r.n_states, n)
        inputs = np.arange(i, r.n_inputs, n)
        return states, inputs

    def build_blocks(self, model, x0, u0):
        a, b, w = model.state_space(x0)
        ad, bd, cd = self.discretize(a, b, w)
        x1 = ad @ x0 + bd @ u0 + cd
        blocks = []
        for i in range(self.robot.n_joints):
            s, u = self.joint_indices(i)
            a_i = ad[list(s), list(s)]
            b_i = bd[list(s), list(u)]
            d_i = x1[list(s)] - a_i @ x0[list(s)] - b_i @ u0[list(u)]
            blocks.append(LinearBlock(a_i, b_i, d_i, s, u))
        return blocks
