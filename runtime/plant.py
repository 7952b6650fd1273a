"""The nonlinear plant: the robot's true continuous dynamics, integrated between control steps.

Fixed-step RK4 on Pinocchio's compiled ABA, with the input held over the control period (what a
zero-order-hold controller applies). The plant takes its own Robot, so a study can control a
plant whose parameters differ from the controller's model.
"""
from __future__ import annotations

import math

import numpy as np

from .robot import Robot

# RK4 is stable for h*|lambda| < 2.78; staying at 0.5 keeps its error far below any MPC effect.
STABILITY_MARGIN = 0.5


def stiffest_rate(robot: Robot, x=None, u=None) -> float:
    """Largest |eigenvalue| of the dynamics' Jacobian (central differences) at a state."""
    if x is None:
        x, u = robot.equilibrium()
    step = 1e-6 * np.maximum(1.0, np.abs(x))
    jac = np.empty((robot.n_states, robot.n_states))
    for k in range(robot.n_states):
        dx = np.zeros(robot.n_states)
        dx[k] = step[k]
        jac[:, k] = (robot.dynamics(x + dx, u) - robot.dynamics(x - dx, u)) / (2 * step[k])
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


class Plant:
    """Simulates ``robot`` one control period (``robot.dt``) at a time."""

    def __init__(self, robot: Robot, substeps: int | None = None):
        self.robot = robot
        if substeps is None:
            substeps = max(4, math.ceil(robot.dt * stiffest_rate(robot) / STABILITY_MARGIN))
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        self.substeps = int(substeps)
        self.h = robot.dt / self.substeps

    def step(self, x, u) -> np.ndarray:
        """State after one control period with input u held."""
        f = self.robot.dynamics
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        h = self.h
        for _ in range(self.substeps):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def simulate(self, x0, inputs) -> np.ndarray:
        """States x_0 .. x_N under the inputs u_0 .. u_{N-1} (one row each)."""
        inputs = np.atleast_2d(np.asarray(inputs, dtype=float))
        states = np.empty((inputs.shape[0] + 1, self.robot.n_states))
        states[0] = x0
        for k, u in enumerate(inputs):
            states[k + 1] = self.step(states[k], u)
        return states
