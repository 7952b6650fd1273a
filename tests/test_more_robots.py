"""Robots beyond the paper under every method: UR5 (joint axes about z and y) and Panda (7
joints), written by hand, both of Baxter's arms as one robot (a tree), and the arms `linmpc new`
wrote from example-robot-data (robots/ whose file says so), each on its file's first step test."""
import numpy as np
import pytest

from linmpc.codegen.robot_file import available_robots, resolve_robot_file
from linmpc.runtime.controller import Controller
from linmpc.runtime.plant import Plant
from linmpc.runtime.studies.steps import duration_for, step_tests

from conftest import robot

SCAFFOLDED = tuple(name for name in available_robots()
                   if "written by `linmpc new`" in resolve_robot_file(name).read_text().splitlines()[0])


def final_error_deg(rob, method, start, goal, duration):
    """The largest joint error (deg) after ``duration`` s of the method's Python path from rest
    at ``start`` toward ``goal``; every step solved."""
    controller = Controller(rob, method, backend="python")
    plant = Plant(rob)
    n = rob.n_joints
    x = np.concatenate([np.zeros(n), start, np.zeros(rob.n_states - 2 * n)])
    for _ in range(int(round(duration / rob.dt))):
        step = controller.step(x, goal)
        assert step.ok, step.status
        x = plant.step(x, step.u)
    return np.max(np.abs(np.rad2deg(x[n:2 * n] - goal)))


@pytest.mark.parametrize("name", ["ur5", "panda"])
@pytest.mark.parametrize("method", ["ts", "fs", "ct"])
def test_step_goal_reached(name, method):
    rob = robot(name)
    goal = np.clip(rob.q_start + np.deg2rad(20.0), rob.q_lower, rob.q_upper)
    assert final_error_deg(rob, method, rob.q_start, goal, 1.5) < 1.0


def test_both_arms_of_a_tree_reach_their_goals():
    """baxter14: fourteen joints on the two branches of Baxter's tree (right_s0's parent is the
    torso, not left_w2); CT steps both arms 20 deg at once."""
    rob = robot("baxter14")
    parents = list(rob.pinocchio_model.parents)
    assert parents[8] == 0 and parents[9:] == list(range(8, 14))
    goal = np.clip(rob.q_start + np.deg2rad(20.0), rob.q_lower, rob.q_upper)
    assert final_error_deg(rob, "ct", rob.q_start, goal, 1.5) < 1.0


def test_the_scaffolded_arms_are_committed():
    assert len(SCAFFOLDED) >= 4, SCAFFOLDED


@pytest.mark.parametrize("name", SCAFFOLDED)
@pytest.mark.parametrize("method", ["ts", "fs", "ct"])
def test_scaffolded_arm_reaches_its_first_step_goal(name, method):
    rob = robot(name)
    test = step_tests(rob)[0]
    assert final_error_deg(rob, method, test.start, test.goal, duration_for(rob)) < 1.0
