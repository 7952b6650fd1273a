"""MuJoCo as the plant (runtime/mujoco_plant.py): its reading of each impedance arm's URDF gives
linmpc's model's accelerations (options off, and with the real limits as linmpc's plant takes
them), and a closed loop on either plant is the same run."""
import numpy as np
import pytest

from linmpc.runtime.mujoco_plant import MujocoPlant, MujocoPlantError
from linmpc.runtime.plant import Plant
from linmpc.runtime.plants import PlantChoice, PlantOptionError

from conftest import random_states, robot

IMPEDANCE_ARMS = ("baxter", "baxter7", "ur5", "panda", "xarm7", "so101")


def worst_relative_difference(ours_of, plant, states, inputs):
    """The largest difference of MuJoCo's xdot from ``ours_of(x, u)`` (linmpc's), relative."""
    worst = 0.0
    for x, u in zip(states, inputs):
        ours, theirs = ours_of(x, u), plant.dynamics(x, u)
        worst = max(worst, np.max(np.abs(ours - theirs)) / max(1.0, np.max(np.abs(ours))))
    return worst


@pytest.mark.parametrize("name", IMPEDANCE_ARMS)
def test_mujocos_accelerations_are_the_models(name):
    rob = robot(name)
    states, inputs = random_states(rob, 25, seed=3)
    assert worst_relative_difference(rob.dynamics, MujocoPlant(rob), states, inputs) < 1e-9
    # the body parameters a study changes: masses, inertias, a payload on the last link
    heavier = rob.with_changes(mass_scale=1.3, inertia_scale=0.6, payload_mass=1.2,
                               payload_com=[0.02, -0.01, 0.05])
    assert worst_relative_difference(heavier.dynamics, MujocoPlant(heavier), states, inputs) < 1e-9


@pytest.mark.parametrize("name", ["baxter7", "panda"])
def test_the_real_limits_are_linmpcs_plants(name):
    """The effort clamp (inputs far from q, so it binds) and the URDF damping, as Plant adds them."""
    rob = robot(name)
    states, inputs = random_states(rob, 25, seed=5)
    inputs = states[:, rob.n_joints:2 * rob.n_joints] + np.where(np.arange(rob.n_joints) % 2, 2.0, -2.0)
    plant = MujocoPlant(rob, real_limits=True)
    limited = Plant(rob, real_limits=True)
    tau = [rob.actuation.joint_torque(x[rob.n_joints:], x[:rob.n_joints], None, u) for x, u in zip(states, inputs)]
    assert np.any(np.abs(tau) > rob.effort_limit)        # the clamp binds
    assert worst_relative_difference(limited.dynamics, plant, states, inputs) < 1e-9
    assert worst_relative_difference(rob.dynamics, plant, states, inputs) > 1e-3   # and changes the motion


@pytest.mark.builds_c
def test_a_closed_loop_on_either_plant_is_the_same_run():
    from linmpc.runtime.studies.steps import run_steps, step_tests
    rob = robot("baxter")
    tests = step_tests(rob)[:1]
    runs = {kind: run_steps(rob, ["ts", "ct"], tests, 0.5, plant=PlantChoice(kind)) for kind in ("linmpc", "mujoco")}
    for method in ("ts", "ct"):
        ours, theirs = runs["linmpc"][method][0], runs["mujoco"][method][0]
        assert np.max(np.abs(np.rad2deg(ours.q - theirs.q))) < 1e-4
        assert np.max(np.abs(np.rad2deg(ours.q[-1] - ours.q_goal))) < 5.0     # it moved toward the goal


def test_the_pneumatic_arm_stays_on_linmpcs_plant():
    with pytest.raises(MujocoPlantError, match="nightcrawler: the pneumatic model's actuator states"):
        PlantChoice("mujoco").make(robot("nightcrawler"))
    with pytest.raises(PlantOptionError, match="no plant 'bullet'; the plants are linmpc, mujoco"):
        PlantChoice("bullet")


def test_the_commands_take_the_plant_and_refuse_it_by_name():
    from click.testing import CliRunner
    from linmpc.runtime.cli import cli
    for command in ("steps", "payload"):
        result = CliRunner().invoke(cli, [command, "nightcrawler", "--plant", "mujoco"])
        assert result.exit_code == 2, result.output
        assert "nightcrawler: the pneumatic model's actuator states" in result.output.splitlines()[-1]
    assert "--plant [linmpc|mujoco]" in CliRunner().invoke(cli, ["poses", "--help"]).output


def _mass_matrix(plant):
    import mujoco
    n = plant.robot.n_joints
    matrix = np.zeros((n, n))
    mujoco.mj_fullM(plant.model, plant.data, matrix)
    return matrix


def test_the_friction_option_is_the_urdfs_friction_bounded_at_its_value():
    """xarm7's URDF gives 1 N m on every joint: moving, MuJoCo's friction force M (a - a_free) is
    within it on each joint and reaches it on some; at rest a torque below it barely moves the arm."""
    rob = robot("xarm7")
    n = rob.n_joints
    free, rubbing = MujocoPlant(rob), MujocoPlant(rob, options=("friction",))
    friction = np.asarray(rob.pinocchio_model.friction)
    assert np.all(friction == 1.0)
    q = np.random.default_rng(1).uniform(rob.q_lower, rob.q_upper)
    x, u = np.concatenate([np.where(np.arange(n) % 2, 1.0, -1.0), q]), q + 0.1
    change = rubbing.dynamics(x, u)[:n] - free.dynamics(x, u)[:n]
    force = _mass_matrix(rubbing) @ change                  # M at x, after the forward pass
    assert np.all(np.abs(force) <= friction + 1e-9) and np.sum(np.abs(force) > friction - 1e-6) >= 3
    at_rest, small = np.concatenate([np.zeros(n), q]), q + 0.5 / rob.actuation.values["kp"]   # 0.5 N m
    assert np.max(np.abs(rubbing.dynamics(at_rest, small)[:n])) < 0.2 * np.max(np.abs(free.dynamics(at_rest, small)[:n]))


def test_the_joint_limits_option_holds_the_urdfs_range():
    rob = robot("xarm7")
    n = rob.n_joints
    free, limited = MujocoPlant(rob), MujocoPlant(rob, options=("joint-limits",))
    assert np.allclose(limited.model.jnt_range, np.column_stack([rob.q_lower, rob.q_upper]))
    q = np.random.default_rng(1).uniform(rob.q_lower, rob.q_upper)
    for offset, same in ((-0.05, True), (0.05, False)):     # inside the range, then past it
        q[1] = rob.q_upper[1] + offset
        x, u = np.concatenate([np.zeros(n), q]), q + 0.2    # pushed further up
        ours, theirs = free.dynamics(x, u)[1], limited.dynamics(x, u)[1]
        assert (ours == theirs) if same else (theirs < 0 < ours), (offset, ours, theirs)


def test_the_contacts_option_touches_only_where_links_meet():
    """baxter7's collision geometry (primitives): no contact at the start pose (the links that
    touch there excluded) and the model's accelerations there; folded states touch and differ."""
    rob = robot("baxter7")
    touching = MujocoPlant(rob, options=("contacts",))
    assert touching.geometry_left_out == 2 and touching.excluded_contacts   # two Collada meshes
    x0, u0 = rob.equilibrium()
    assert np.max(np.abs(touching.dynamics(x0, u0) - rob.dynamics(x0, u0))) < 1e-9
    assert touching.data.ncon == 0
    states, inputs = random_states(rob, 60, seed=2)
    differ = []
    for x, u in zip(states, inputs):
        difference = np.max(np.abs(touching.dynamics(x, u) - rob.dynamics(x, u)))
        differ.append((touching.data.ncon > 0, difference > 1e-6))
    assert any(contact for contact, _ in differ)
    assert all(contact == changed for contact, changed in differ)


def test_a_plant_takes_only_its_own_options_and_the_json_names_them(tmp_path):
    with pytest.raises(PlantOptionError, match="the linmpc plant has no option 'contacts'; its options: friction"):
        PlantChoice("linmpc", options=("contacts",))
    with pytest.raises(PlantOptionError, match="the mujoco plant's option 'contacts' takes no magnitude"):
        PlantChoice("mujoco", options=("contacts=2",))
    assert PlantChoice("mujoco", True, ("contacts", "friction", "contacts")).label == \
        "mujoco plant with the real limits, contacts, friction"
    from click.testing import CliRunner
    from linmpc.runtime.cli import cli
    result = CliRunner().invoke(cli, ["steps", "baxter", "--plant-option", "joint-limits"])
    assert result.exit_code == 2 and "the linmpc plant has no option 'joint-limits'" in result.output


def test_an_unstable_mujoco_step_is_nan_not_a_silent_reset(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)              # MuJoCo's default: a MUJOCO_LOG.TXT here
    rob = robot("baxter")
    plant = MujocoPlant(rob)
    x, u = rob.equilibrium()
    wild = x.copy()
    wild[:rob.n_joints] = 1e12               # rad/s: MuJoCo's "huge value" check resets it
    with pytest.warns(RuntimeWarning, match="MuJoCo: Nan, Inf or huge value"):
        state = plant.step(wild, u)
    assert np.all(np.isnan(state))
    assert np.all(np.isfinite(plant.step(x, u)))   # a sane state steps as before
    assert not list(tmp_path.iterdir())
