"""Robot files, the plant, and the errors bad input gets."""
import shutil
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import linmpc
from linmpc.runtime.controller import Controller
from linmpc.runtime.plant import Plant
from linmpc.codegen.robot_file import ROBOTS_DIR, RobotFileError

from conftest import random_states, robot


def test_public_attributes():
    rob = robot("nightcrawler")
    assert (rob.name, rob.n_joints, rob.n_states, rob.n_inputs) == ("nightcrawler", 3, 12, 6)
    assert rob.dt == pytest.approx(0.005)
    assert rob.joint_names == ["joint1", "joint2", "joint3"]
    assert rob.pinocchio_model.nv == 3
    b = robot("baxter")
    assert (b.n_states, b.n_inputs) == (6, 3)
    assert b.dt == pytest.approx(1 / 300)


def test_equilibrium_is_at_rest(any_robot):
    x, u = any_robot.equilibrium()
    assert np.max(np.abs(any_robot.dynamics(x, u))) < 1e-9


def test_undamped_unforced_plant_keeps_energy():
    """Baxter with Kd = 0 and qdes held is conservative: E = qd'M qd/2 + (q-qdes)'Kp(q-qdes)/2."""
    rob = robot("baxter").with_changes(kd=0.0)
    plant = Plant(rob)
    x0, u = rob.equilibrium()
    x0[:3] = [1.0, -0.5, 0.8]        # start moving
    n = rob.n_joints

    def energy(x):
        qd, q = x[:n], x[n:]
        return 0.5 * qd @ rob.mass_matrix(q) @ qd + 0.5 * (q - u) @ (rob.actuation.kp * (q - u))

    states = plant.simulate(x0, np.tile(u, (round(1.0 / rob.dt), 1)))
    energies = np.array([energy(x) for x in states])
    assert np.max(np.abs(energies - energies[0])) / energies[0] < 1e-6


def test_unforced_pneumatic_arm_keeps_energy_with_gravity():
    """Nightcrawler with no stiffness, damping or pressure swings under gravity alone."""
    rob = robot("nightcrawler").with_changes(ks=0.0, kd=0.0)
    plant = Plant(rob, substeps=8)
    n = rob.n_joints
    x0 = np.zeros(rob.n_states)
    x0[n:2 * n] = [0.2, -0.3, 0.4]
    u = np.zeros(rob.n_inputs)

    data = rob.pinocchio_model.createData()

    def kinetic(x):
        return 0.5 * x[:n] @ rob.mass_matrix(x[n:2 * n]) @ x[:n]

    def energy(x):
        return kinetic(x) + pin.computePotentialEnergy(rob.pinocchio_model, data, x[n:2 * n])

    states = plant.simulate(x0, np.tile(u, (round(1.0 / rob.dt), 1)))
    energies = np.array([energy(x) for x in states])
    # the swing converts about 50 J between potential and kinetic energy; RK4 loses < 1e-9 of it
    assert max(kinetic(x) for x in states) > 10.0
    assert np.ptp(energies) < 1e-8 * max(kinetic(x) for x in states)


def test_with_changes_scales_inertia():
    base = robot("baxter")
    heavy = base.with_changes(mass_scale=2.0, inertia_scale=2.0)   # the whole spatial inertia
    q = base.q_start
    assert np.allclose(heavy.mass_matrix(q), 2 * base.mass_matrix(q))
    assert np.allclose(np.array(heavy.symbolic.mass_matrix(q)), 2 * base.mass_matrix(q))
    assert np.allclose(robot("baxter").mass_matrix(q), base.mass_matrix(q))   # original untouched
    with pytest.raises(ValueError, match="inertia_scale"):
        base.with_changes(inertia_scale=-1)
    with pytest.raises(ValueError, match="payload_mass"):
        base.with_changes(payload_mass=-1)
    with pytest.raises(ValueError, match="'ks' is not a parameter"):
        base.with_changes(ks=1.0)


@pytest.mark.parametrize("name", ["baxter7", "nightcrawler"])
def test_symbolic_parameters_equal_pinocchio_of_the_changed_model(name):
    """The run-time parameters (per-link mass and inertia scales, a payload off the last joint's
    axis, actuation parameters) through the CasADi model equal Pinocchio's dynamics of a model
    changed the same way (Pinocchio's Inertia arithmetic)."""
    base = robot(name)
    n = base.n_joints
    rng = np.random.default_rng(3)
    changes = {"mass_scale": rng.uniform(0.3, 3, n), "inertia_scale": rng.uniform(0.3, 3, n),
               "payload_mass": 1.7, "payload_com": [0.04, -0.02, 0.11],
               "kd": 2.5 * base.actuation.values["kd"]}
    changed = base.with_changes(**changes)
    p = base.symbolic.parameters.vector(**changes)
    dynamics = base.symbolic.parametric["dynamics"]
    states, inputs = random_states(base, 5, seed=4)
    for x, u in zip(states, inputs):
        expected = changed.dynamics(x, u)
        assert np.max(np.abs(np.array(dynamics(x, u, p)).ravel() - expected)) < 1e-9 * max(1, np.abs(expected).max())
        nominal = np.array(base.symbolic.dynamics(x, u)).ravel()
        assert np.max(np.abs(nominal - expected)) > 1e-3 * np.abs(expected).max()   # it changed


# --- bad input ------------------------------------------------------------------------------

def _copy_robot(tmp_path: Path, name="baxter") -> Path:
    folder = tmp_path / name
    shutil.copytree(ROBOTS_DIR / name, folder)
    return folder / "robot.toml"


def _edit(path: Path, old: str, new: str):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def test_unknown_robot():
    with pytest.raises(RobotFileError, match="unknown robot 'nosuch'.*available: baxter"):
        linmpc.load_robot("nosuch")


def test_urdf_that_does_not_parse(tmp_path):
    path = _copy_robot(tmp_path, "nightcrawler")
    (path.parent / "nightcrawler.urdf").write_text("<robot name='x'><link name=")
    with pytest.raises(RobotFileError, match="does not parse"):
        linmpc.load_robot(path.parent)


def test_joint_not_in_urdf(tmp_path):
    path = _copy_robot(tmp_path)
    _edit(path, '"right_e0"]', '"right_elbow"]')
    with pytest.raises(RobotFileError, match="'right_elbow', which is not a joint"):
        linmpc.load_robot(path)


@pytest.mark.parametrize("old,new,message", [
    ('kp = { value = [30.0, 30.0, 15.0]', 'kp = { value = [30.0, -30.0, 15.0]', "parameters.kp' must be positive"),
    ('kp = { value = [30.0, 30.0, 15.0]', 'kp = { value = [30.0, 0.0, 15.0]', "parameters.kp' must be positive"),
    ('kp = { value = [30.0, 30.0, 15.0]', 'kp = { value = [30.0, nan, 15.0]', "parameters.kp' must be finite"),
    ('kp = { value = [30.0, 30.0, 15.0]', 'kp = { value = [30.0, 15.0]', "needs 3 values"),
    ('kp = { value = [30.0, 30.0, 15.0]', 'kp = { value = "stiff"', "must be a number"),
    ('unit = "N*m/rad", source = "Rethink', 'unit = "N*m/deg", source = "Rethink', "in 'N\\*m/deg', expected 'N\\*m/rad'"),
    ('kp = {', 'kp_typo = {', "parameters.kp' is missing"),
    ('name = "baxter"', 'name = "bad name;"', "must match"),
    ('model = "impedance"', 'model = "hydraulic"', "not a known actuation model"),
    ('dt = { value = 0.0033333333333333335', 'dt = { value = -0.1', "parameters.dt' must be positive"),
    ('"right_s0", "right_s1"', '"right_s1", "right_s0"', "kinematic order"),
    ('[start]', '[start]\nbroken = = 1', "not valid TOML"),
    ('name = "baxter"', "name = 5", "'name' must be str, not int"),
    ('free = ["right_s0", "right_s1", "right_e0"]', 'free = "right_s0"', "'joints.free' must be list"),
    ('free = ["right_s0", "right_s1", "right_e0"]', "free = []", "must be a non-empty list"),
    ('path = "baxter_description', 'paths = "baxter_description',
     r"\[urdf\] has no key 'paths' \(did you mean 'path'\?\)"),
    ('package = "example-robot-data"', 'package = "ros"', "'urdf.package' 'ros' is not supported"),
    ("dt = { value = 0.0033333333333333335", "dt = { value = inf", "'parameters.dt' must be finite"),
    ("dt = { value = 0.0033333333333333335", "dt = { value = [0.1, 0.2]",
     "'parameters.dt' must be a single number"),
    ("kd = { value = [1.0, 1.0, 0.5]", "kd = { value = [1.0, -1.0, 0.5]", "'parameters.kd' must be non-negative"),
    ("[parameters]", '[parameters]\nKd = { value = 1.0, unit = "N*m*s/rad", source = "typo" }',
     "'parameters.Kd' is not a parameter of the impedance model; known: dt, kp, kd"),
    ("q = { value = [0.0, -0.8726646259971648, 0.8726646259971648]", "q = { value = [true, false, true]",
     "'start.q' value must be a number"),
    ('right_e1 = { value = 1.0, unit = "rad", source = "chosen: elbow bent mid-range (paper gives none)" }',
     "right_e1 = 1.0", "'joints.locked.right_e1' must be dict, not float"),
    ('right_e1 = { value = 1.0, unit = "rad"', 'right_e1 = { value = [1.0, 2.0], unit = "rad"',
     "'joints.locked.right_e1' must be a single number"),
    ('right_e1 = { value = 1.0, unit = "rad"', 'right_e1 = { value = 9.0, unit = "rad"',
     "'joints.locked.right_e1' is 9 rad, outside the URDF joint limits \\[-0.05, 2.618\\]"),
    ('right_e1 = { value = 1.0, unit = "rad"', 'right_s0 = { value = 1.0, unit = "rad"',
     "'joints.locked.right_s0' is also listed as free"),
    ('description = "Baxter', "description = 5 #", "'description' must be str, not int"),
    ('kp = { value = [30.0, 30.0, 15.0]', 'kp = { value = [30.0, 30.0, 1e309]', "'parameters.kp' must be finite"),
    # a misspelt key anywhere: one line naming the file, the section, the key and the close match
    ('description = "Baxter', 'descripton = "Baxter', r"robot.toml: the top level has no key 'descripton' \(did you mean 'description'\?\)"),
    ("horizon = 20", "horizn = 20", r"robot.toml: \[mpc\] has no key 'horizn' \(did you mean 'horizon'\?\)"),
    ("input_rate = 1.0", "input_rate = 1.0\nterminal_velocty = 3.0",
     r"\[mpc.weights\] has no key 'terminal_velocty' \(did you mean 'terminal_velocity'\?\)"),
    ("[mpc.weights]", "[mpc.ct_.weights]\ntracking = 1.0\n[mpc.weights]",
     r"\[mpc\] has no key 'ct_' \(did you mean 'ct'\?\)"),
    ("[mpc.weights]", "[mpc.ct]\nhorizon = 10\nsolvr = 'daqp'\n[mpc.weights]",
     r"\[mpc.ct\] has no key 'solvr' \(did you mean 'solver'\?\)"),
    ("[mpc.weights]", "[mpc.osqp]\nrho_typo = 1.0\n[mpc.weights]",
     r"robot.toml: \[mpc\] \(method ts\) osqp: unknown osqp setting 'rho_typo'"),
    ("[start]", "[start]\nqq = 1", r"\[start\] has no key 'qq' \(did you mean 'q'\?\)"),
    ("horizon = 20", "horizon = 20\npython_formulation = 'dense'",
     r"\[mpc\] python_formulation must be one of condensed, sparse, got 'dense'"),
])
def test_bad_parameter_file(tmp_path, old, new, message):
    path = _copy_robot(tmp_path)
    _edit(path, old, new)
    with pytest.raises(ValueError, match=message):    # RobotFileError; a solver table's SolverError
        Controller(linmpc.load_robot(path), "ts", backend="python")


# [tune] (linmpc tune's weight ranges) is the tuning study's: the robot loads, the study refuses it.
@pytest.mark.parametrize("old,new,message", [
    ("[start]", "[tune.weights]\ntrackng = [1.0, 2.0]\n[start]",
     r"\[tune.weights\] has no key 'trackng' \(did you mean 'tracking'\?\)"),
    ("[start]", "[tune.ct_.weights]\ntracking = [1.0, 2.0]\n[start]",
     r"\[tune\] has no key 'ct_' \(did you mean 'ct'\?\)"),
    ("[start]", "[tune.ct]\nweigths = {}\n[start]", r"\[tune.ct\] has no key 'weigths' \(did you mean 'weights'\?\)"),
    ("[start]", "[tune.weights]\ntracking = [2.0, 1.0]\n[start]",
     r"\[tune.weights\] tracking must be a range \[low, high\] with 0 < low <= high, got \[2.0, 1.0\]"),
    ("[start]", "[tune.fs.weights]\nvelocity = 5.0\n[start]",
     r"\[tune.fs.weights\] velocity must be a range \[low, high\] with 0 < low <= high, got 5.0"),
    ("[start]", "[tune.weights]\nvelocity = [0.0, 5.0]\n[start]", r"velocity must be a range"),
    ("[start]", "[tune]\nweights = 3\n[start]", r"\[tune\] 'weights' must be a table \(\[tune.weights\]\)"),
])
def test_bad_tune_table_is_refused_by_the_tuning_study(tmp_path, old, new, message):
    from linmpc.runtime.studies.tune import tune_ranges
    path = _copy_robot(tmp_path)
    _edit(path, old, new)
    rob = linmpc.load_robot(path)
    with pytest.raises(RobotFileError, match=message):
        tune_ranges(rob, "ts")


def test_start_outside_limits(tmp_path):
    path = _copy_robot(tmp_path)
    _edit(path, 'q = { value = [0.0, -0.8726646259971648', 'q = { value = [2.5, -0.8726646259971648')
    with pytest.raises(RobotFileError, match="outside the URDF joint limits for right_s0"):
        linmpc.load_robot(path)


def test_arrays_of_wrong_shape():
    rob = robot("baxter")
    with pytest.raises(ValueError, match=r"state x must have shape \(6,\)"):
        rob.dynamics(np.zeros(5), np.zeros(3))
    with pytest.raises(ValueError, match=r"input u must have shape \(3,\)"):
        rob.dynamics(np.zeros(6), np.zeros(4))
    with pytest.raises(ValueError, match=r"q must have shape \(3,\)"):
        rob.mass_matrix(np.zeros(7))


def test_plant_rejects_bad_substeps():
    with pytest.raises(ValueError, match="substeps"):
        Plant(robot("baxter"), substeps=0)


def test_accessors_a_driver_needs():
    rob = linmpc.load_robot("baxter7")
    assert rob.joint_names[0] == "right_s0" and rob.kp.shape == rob.kd.shape == (7,)
    assert np.all(rob.q_lower < rob.q_upper) and rob.effort_limit.shape == (7,)
    base = linmpc.load_robot("baxter")
    assert base.locked_joints == {"right_e1": 1.0, "right_w0": 0.0, "right_w1": 0.5, "right_w2": 0.0}
    with pytest.raises(AttributeError, match="the pneumatic model of nightcrawler has no kp"):
        linmpc.load_robot("nightcrawler").kp
    assert linmpc.Controller is Controller


def test_a_plant_with_the_real_limits_clamps_the_torque_and_adds_the_urdf_damping():
    rob = robot("baxter")
    x, u = rob.equilibrium()
    x = x.copy()
    x[:3] = [0.5, -0.3, 0.2]                      # moving
    far = u + np.array([10.0, 0.0, -10.0])        # Kp (qdes - q) = 300 and -150 N*m: beyond 50
    limited = Plant(rob, real_limits=True)
    tau = np.clip(rob.kp * (far - x[3:6]) - rob.kd * x[:3], -50.0, 50.0) - 0.7 * x[:3]
    qdd = np.linalg.solve(rob.mass_matrix(x[3:6]), tau - rob.coriolis_matrix(x[3:6], x[:3]) @ x[:3])
    np.testing.assert_allclose(limited.dynamics(x, far)[:3], qdd, rtol=1e-9)
    assert not np.allclose(Plant(rob).dynamics(x, far)[:3], qdd)


def test_the_code_shape_covers_what_shapes_the_c_and_nothing_else(tmp_path, monkeypatch):
    """A [tune] range, a [studies] setting, a weight's value or a plot style leave the shape
    digest as it is (the folder stays valid); a weight's zero pattern (a structurally zero QP
    entry) or a template changes it (the folder is refused)."""
    from linmpc.codegen import shape
    from linmpc.codegen.methods import methods_for
    from linmpc.runtime.studies import style

    def digest(path):
        rob = linmpc.load_robot(path)
        return shape.shape_digest(shape.code_shape(rob, methods_for(rob)))

    path = _copy_robot(tmp_path)
    original = digest(path)
    _edit(path, "[start]", "[tune.weights]\nvelocity = [0.1, 30.0]\n[start]")
    _edit(path, "duration_s = 1.0", "duration_s = 2.0")       # a study's setting
    _edit(path, "velocity = 1.5", "velocity = 2.5")
    monkeypatch.setitem(style.PLOT_STYLES, "ts", ("tab:pink", ":"))
    assert digest(path) == original
    _edit(path, "velocity = 2.5", "velocity = 0.0")
    assert digest(path) != original

    templates = tmp_path / "templates"
    shutil.copytree(shape.TEMPLATES_DIR, templates)
    monkeypatch.setattr(shape, "TEMPLATES_DIR", templates)
    before = shape.generator_digest()
    (templates / "linmpc.h.j2").write_text((templates / "linmpc.h.j2").read_text() + "\n")
    assert shape.generator_digest() != before


def test_a_robot_is_constant_and_its_variants_are_new_robots():
    rob = robot("baxter")
    with pytest.raises(AttributeError, match="a Robot is constant .*with_changes, with_mpc or with_file_table"):
        rob.dt = 0.01
    with pytest.raises(ValueError, match="read-only"):
        rob.q_start[0] = 1.0
    heavier = rob.with_changes(mass_scale=2.0, inertia_scale=2.0)   # every spatial inertia x2
    bounded = rob.with_mpc(input_bounds="effort")
    assert rob.body_parameters["mass_scale"].tolist() == [1.0, 1.0, 1.0]
    assert heavier.body_parameters["mass_scale"].tolist() == [2.0, 2.0, 2.0]
    assert "input_bounds" not in rob.table["mpc"] or rob.table["mpc"]["input_bounds"] == "none"
    assert bounded.table["mpc"]["input_bounds"] == "effort" and bounded.table is not rob.table
    # the model apart from the workspace: a caller's RobotData gives what a fresh one gives, and
    # the heavier copy's dynamics are its own
    x, u = rob.equilibrium()
    x = x + 0.1
    data = rob.create_data()
    np.testing.assert_array_equal(rob.dynamics(x, u, data=data), rob.dynamics(x, u))
    np.testing.assert_allclose(heavier.mass_matrix(x[3:6]), 2.0 * rob.mass_matrix(x[3:6]), rtol=1e-12)
