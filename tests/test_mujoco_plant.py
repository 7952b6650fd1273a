"""MuJoCo as the plant (runtime/mujoco_plant.py): its reading of each impedance arm's URDF gives
linmpc's model's accelerations (options off, and with the real limits as linmpc's plant takes
them), and a closed loop on either plant is the same run."""
import numpy as np
import pytest

from linmpc.runtime.mujoco_plant import MujocoPlant, MujocoPlantError
from linmpc.runtime.plant import Plant
from linmpc.runtime.plants import make_plant

from conftest import random_states, robot

IMPEDANCE_ARMS = ("baxter", "baxter7", "ur5", "panda", "xarm7", "so101")


def worst_relative_difference(rob, plant, states, inputs, **limits):
    worst = 0.0
    for x, u in zip(states, inputs):
        ours, theirs = rob.dynamics(x, u, **limits), plant.dynamics(x, u)
        worst = max(worst, np.max(np.abs(ours - theirs)) / max(1.0, np.max(np.abs(ours))))
    return worst


@pytest.mark.parametrize("name", IMPEDANCE_ARMS)
def test_mujocos_accelerations_are_the_models(name):
    rob = robot(name)
    states, inputs = random_states(rob, 25, seed=3)
    assert worst_relative_difference(rob, MujocoPlant(rob), states, inputs) < 1e-9
    # the body parameters a study changes: masses, inertias, a payload on the last link
    heavier = rob.with_changes(mass_scale=1.3, inertia_scale=0.6, payload_mass=1.2,
                               payload_com=[0.02, -0.01, 0.05])
    assert worst_relative_difference(heavier, MujocoPlant(heavier), states, inputs) < 1e-9


@pytest.mark.parametrize("name", ["baxter7", "panda"])
def test_the_real_limits_are_linmpcs_plants(name):
    """The effort clamp (inputs far from q, so it binds) and the URDF damping, as Plant adds them."""
    rob = robot(name)
    states, inputs = random_states(rob, 25, seed=5)
    inputs = states[:, rob.n_joints:2 * rob.n_joints] + np.where(np.arange(rob.n_joints) % 2, 2.0, -2.0)
    plant = MujocoPlant(rob, real_limits=True)
    limits = Plant(rob, real_limits=True)._limits
    tau = [rob.actuation.joint_torque(x[rob.n_joints:], x[:rob.n_joints], None, u) for x, u in zip(states, inputs)]
    assert np.any(np.abs(tau) > rob.effort_limit)        # the clamp binds
    assert worst_relative_difference(rob, plant, states, inputs, **limits) < 1e-9
    assert worst_relative_difference(rob, plant, states, inputs) > 1e-3   # and changes the motion


@pytest.mark.builds_c
def test_a_closed_loop_on_either_plant_is_the_same_run():
    from linmpc.runtime.studies.steps import run_steps, step_tests
    rob = robot("baxter")
    tests = step_tests(rob)[:1]
    runs = {kind: run_steps(rob, ["ts", "ct"], tests, 0.5, plant=kind) for kind in ("linmpc", "mujoco")}
    for method in ("ts", "ct"):
        ours, theirs = runs["linmpc"][method][0], runs["mujoco"][method][0]
        assert np.max(np.abs(np.rad2deg(ours.q - theirs.q))) < 1e-4
        assert np.max(np.abs(np.rad2deg(ours.q[-1] - ours.q_goal))) < 5.0     # it moved toward the goal


def test_the_pneumatic_arm_stays_on_linmpcs_plant():
    with pytest.raises(MujocoPlantError, match="nightcrawler: the pneumatic model's actuator states"):
        make_plant("mujoco", robot("nightcrawler"))
    with pytest.raises(ValueError, match="no plant 'bullet'; the plants are linmpc, mujoco"):
        make_plant("bullet", robot("baxter"))


def test_the_commands_take_the_plant_and_refuse_it_by_name():
    from click.testing import CliRunner
    from linmpc.runtime.cli import cli
    for command in ("steps", "payload"):
        result = CliRunner().invoke(cli, [command, "nightcrawler", "--plant", "mujoco"])
        assert result.exit_code == 2, result.output
        assert "nightcrawler: the pneumatic model's actuator states" in result.output.splitlines()[-1]
    assert "--plant [linmpc|mujoco]" in CliRunner().invoke(cli, ["poses", "--help"]).output
