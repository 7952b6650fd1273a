"""Robots beyond the paper (UR5: joint axes about z and y; Panda: 7 joints) under every method."""
import numpy as np
import pytest

from linmpc.runtime.controller import Controller
from linmpc.runtime.plant import Plant

from conftest import robot


@pytest.mark.parametrize("name", ["ur5", "panda"])
@pytest.mark.parametrize("method", ["ts", "fs", "ct"])
def test_step_goal_reached(name, method):
    rob = robot(name)
    controller = Controller(rob, method, backend="python")
    plant = Plant(rob)
    n = rob.n_joints
    goal = np.clip(rob.q_start + np.deg2rad(20.0), rob.q_lower, rob.q_upper)
    x, _ = rob.equilibrium()
    for _ in range(int(round(1.5 / rob.dt))):
        step = controller.step(x, goal)
        assert step.ok, step.status
        x = plant.step(x, step.u)
    assert np.max(np.abs(np.rad2deg(x[n:2 * n] - goal))) < 1.0
