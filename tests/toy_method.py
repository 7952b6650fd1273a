"""A fourth linearization method, outside linmpc: the fixed-state model discretized by explicit
Euler (Ad = I + A dt, Bd = B dt, c = w dt) instead of the zero-order hold. Worse than FS; it only
has to show that a method is one module."""
from __future__ import annotations

import casadi as ca
import numpy as np

from linmpc.codegen.linearization import LinearBlock, Linearization


class EulerFixedState(Linearization):
    name = "euler"
    coupled = True
    description = "fixed state, discretized by explicit Euler"
    label, color, linestyle = "Euler", "tab:purple", ":"

    def build_blocks(self, model, x0, u0):
        a, b, w = model.state_space(x0)
        dt = self.robot.dt
        r = self.robot
        return [LinearBlock(ca.DM.eye(r.n_states) + dt * a, dt * b, dt * w,
                            np.arange(r.n_states), np.arange(r.n_inputs))]
