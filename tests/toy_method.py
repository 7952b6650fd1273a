"""A fourth linearization method, outside linmpc: the fixed-state model discretized by explicit
Euler (Ad = I + A dt, Bd = B dt, c = w dt) instead of the zero-order hold. Worse than FS; it only
has to show that a method is one module."""
from __future__ import annotations

import casadi as ca

from linmpc.codegen.linearization import FixedState


class EulerFixedState(FixedState):
    name = "euler"
    description = "fixed state, discretized by explicit Euler"
    label, color, linestyle = "Euler", "tab:purple", ":"

    def discretize(self, a, b, w):
        dt = self.robot.dt
        return ca.DM.eye(a.shape[0]) + dt * a, dt * b, dt * w
