"""The real MPC methods through the generated C: the emitted QP data against CasADi, the
generated solver against OSQP's Python interface and a high-accuracy solution, and closed loops
through the generated path against the Python path.

baxter's library runs every solver backend (conftest's baxter_every_backend: TS, FS and CT on
DAQP, the condensed default, and FS on OSQP as "fs_osqp", TS on the Riccati solver, FS on
HPIPM), nightcrawler's is the one its file configures (the Riccati solver on the sparse form):
several solvers from one library and one process.
"""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from linmpc.codegen.generate import generate
from linmpc.codegen.mpc import build_problem, build_problems
from linmpc.runtime.compiled import CompiledLibrary, CompiledMpc
from linmpc.runtime.controller import Controller, PythonQpSolver
from linmpc.codegen.linearization import make_linearization
from linmpc.runtime.peers import first_inputs, high_accuracy_inputs, high_accuracy_solutions
from linmpc.runtime.plant import Plant

from conftest import random_states, robot

ROBOTS = ("baxter", "nightcrawler")
METHODS = ("ts", "fs", "ct")


@pytest.fixture(scope="module")
def generated(library, baxter_every_backend):
    """Per robot: (folder, problems by method)."""
    nightcrawler = robot("nightcrawler")
    return {"baxter": baxter_every_backend,
            "nightcrawler": (library(nightcrawler), {p.method: p for p in build_problems(nightcrawler)})}


def near_goal_states(rob, count, seed):
    """Moving states near the start pose, with goals a little away from it."""
    rng = np.random.default_rng(seed)
    xs, us = random_states(rob, count, seed)
    n = rob.n_joints
    x_rest, u_rest = rob.equilibrium()
    xs = x_rest + 0.05 * (xs - x_rest)
    goals = np.clip(rob.q_start + rng.uniform(-0.3, 0.3, (count, n)), rob.q_lower, rob.q_upper)
    return xs, goals, u_rest + 0.05 * (us - u_rest)


@st.composite
def qp_arguments(draw, rob):
    """(x, goal, u_prev) anywhere a user may give them: velocities up to 3 rad/s, angles and goals
    within the limits, pressures over 0-400 kPa, the previous input anywhere in a wide band around
    the equilibrium (2 rad or 2 kPa)."""
    n, z_size = rob.n_joints, rob.n_states - 2 * rob.n_joints

    def within(lo, hi):
        return np.array([draw(st.floats(lo[j], hi[j])) for j in range(len(lo))])

    qd = within(np.full(n, -3.0), np.full(n, 3.0))
    q = within(rob.q_lower, rob.q_upper)
    z = within(np.zeros(z_size), np.full(z_size, 400.0))
    goal = within(rob.q_lower, rob.q_upper)
    u_prev = rob.equilibrium()[1] + within(np.full(rob.n_inputs, -2.0), np.full(rob.n_inputs, 2.0))
    return np.concatenate([qd, q, z]), goal, u_prev


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("method", METHODS)
def test_generated_qp_data_equal_casadi(generated, name, method):
    """The emitted QP data equal the CasADi Function to 1e-12 relative (the nonzeros of it the
    method's solver reads, the manifest says which): near the goal with every run-time parameter
    moved within its range (structural zeros stay 0), and at the defaults over hypothesis-drawn
    arguments anywhere in the state space."""
    folder, problems = generated[name]
    rob = robot(name)
    library = CompiledLibrary(rob, folder)
    emitted = library.function(f"{method}_qp_data")
    reference = problems[method].restricted(library.manifest["methods"][method]["qp_data_nonzeros"])
    layout = problems[method].parameters

    def check(x, goal, u, p):
        for c_out, ref_out in zip(emitted(x, goal, u, p), reference(x, goal, u, p)):
            ref_out = np.array(ref_out, dtype=float).ravel()
            c_out = np.asarray(c_out, dtype=float).ravel()
            assert np.max(np.abs(c_out - ref_out)) <= 1e-12 * max(1.0, np.max(np.abs(ref_out)))

    xs, goals, us = near_goal_states(rob, 20, seed=3)
    rng = np.random.default_rng(5)
    for k, (x, goal, u) in enumerate(zip(xs, goals, us)):
        check(x, goal, u, layout.defaults if k == 0 else np.clip(
            layout.defaults * rng.uniform(0.5, 2.0, layout.size) + (layout.upper > 0) * rng.uniform(0, 0.1, layout.size),
            layout.lower, layout.upper))

    @settings(max_examples=40, deadline=None, derandomize=True)
    @given(qp_arguments(rob))
    def anywhere(arguments):
        check(*arguments, layout.defaults)

    anywhere()


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("method", METHODS)
def test_closed_loop_through_generated_code_matches_python_path(generated, name, method):
    """Same step test through both paths: the trajectories agree to the solver's tolerance,
    each first input agrees with a high-accuracy solution of the same MPC, and the goal is reached."""
    folder, problems = generated[name]
    rob = robot(name)
    compiled = Controller(rob, method, backend="compiled", folder=folder)
    python = Controller(rob, method, backend="python")
    assert compiled.backend.name == "compiled" and python.backend.name == "python"
    plant = Plant(rob)
    n = rob.n_joints
    goal = np.clip(rob.q_start + np.deg2rad(10.0), rob.q_lower, rob.q_upper)
    duration = 1.0 if rob.actuation.gravity_compensated else 3.0
    # away from the pose the library was generated at: both paths start from the input that
    # holds the arm where it is (set_last_input in C)
    start = np.clip(rob.q_start - np.deg2rad(5.0), rob.q_lower, rob.q_upper)
    x_c, u_prev = rob.equilibrium(start)
    x_p = x_c.copy()
    worst_gap, worst_ref = 0.0, 0.0
    scale = 1.0 if rob.actuation.gravity_compensated else 400.0    # rad, or kPa over the range
    for k in range(int(round(duration / rob.dt))):
        step_c = compiled.step(x_c, goal)
        step_p = python.step(x_p, goal)
        assert step_c.ok and step_p.ok, (step_c.status, step_p.status)
        if k % 10 == 0:     # in the form OSQP is given in Python (the file's python_formulation)
            oracle = python.backend.problem
            reference = high_accuracy_inputs(oracle, oracle.data(x_c, goal, u_prev))
            worst_ref = max(worst_ref, np.max(np.abs(step_c.u - reference)) / scale)
        u_prev = step_c.u
        x_c, x_p = plant.step(x_c, step_c.u), plant.step(x_p, step_p.u)
        worst_gap = max(worst_gap, np.max(np.abs(x_c[n:2 * n] - x_p[n:2 * n])))
    assert worst_gap < np.deg2rad(0.01)
    # OSQP stops at eps 1e-6 on a cost that is flat in u, so u0 is known to ~1e-3 (rad, or of the
    # pressure range); the benchmark reports this error (u0_err_p99) for the chosen settings
    assert worst_ref < 1e-2
    assert np.max(np.abs(np.rad2deg(x_c[n:2 * n] - goal))) < 1.0


def test_each_library_holds_every_method_on_its_solver(generated):
    """The library has exactly the methods asked for, each step on the solver its problem chose
    (baxter: DAQP for the condensed methods, OSQP, the Riccati solver and HPIPM for fs_osqp,
    ts_riccati and ct_riccati, and fs_hpipm)."""
    for name, (folder, problems) in generated.items():
        assert set(CompiledLibrary(robot(name), folder).manifest["methods"]) == set(problems)
        for method, problem in problems.items():
            assert CompiledMpc(robot(name), method, folder).solver == problem.solver, (name, method)
    assert {p.solver for p in generated["baxter"][1].values()} == {"daqp", "osqp", "riccati", "hpipm"}


def test_another_code_shape_is_refused_and_run_time_parameters_are_set(generated):
    """A copy with other MPC settings (as a study's override) has another code shape: the folder
    is refused with the field named. A copy with other masses, payload and Kd runs the same
    library with those parameters, and equals the Python oracle built from that copy."""
    from linmpc.runtime.compiled import CompiledMpc, GeneratedCodeError
    folder, _ = generated["baxter"]
    base = robot("baxter")
    with pytest.raises(GeneratedCodeError, match=r"methods\.ct\.horizon"):
        CompiledMpc(base.with_mpc(horizon=15), "ct", folder)
    with pytest.raises(GeneratedCodeError, match=r"kd\[0\] = .* outside its range"):
        CompiledMpc(base.with_changes(kd=100 * base.actuation.kd), "ct", folder)
    changed = base.with_changes(mass_scale=0.25, inertia_scale=0.25, payload_mass=2.0,
                                payload_com=[0.0, 0.0, 0.1], kd=3 * base.actuation.kd)
    for method in ("ts", "ct"):
        compiled = Controller(changed, method, folder=folder, generate=False)
        oracle = build_problem(changed, method)
        x, u_prev = changed.equilibrium()
        goal = np.clip(changed.q_start + np.deg2rad(15.0), changed.q_lower, changed.q_upper)
        plant = Plant(base)
        for k in range(60):
            step = compiled.step(x, goal)
            assert step.ok, step.status
            reference = high_accuracy_inputs(oracle, oracle.data(x, goal, u_prev))
            assert np.max(np.abs(step.u - reference)) < 1e-6
            u_prev = step.u
            x = plant.step(x, step.u)


def test_parameters_set_at_run_time_equal_a_library_generated_with_them(generated, library):
    """The nominal library with set_params, and a library generated from the changed robot (its
    values as the defaults; the hold with the nominal one's squarings, which the generator would
    otherwise choose for the new values), give the same QP data and inputs to 1e-12."""
    folder, problems = generated["baxter"]
    base = robot("baxter")
    changes = dict(mass_scale=[0.5, 1.5, 2.0], inertia_scale=0.7, payload_mass=1.0,
                   payload_com=[0.05, 0.0, 0.1], kd=[2.0, 1.5, 1.0], kp=[40.0, 25.0, 20.0])
    changed = base.with_changes(**changes)
    squarings = make_linearization(base, "ts").squarings
    other = library(changed, [build_problem(changed, "ts", linearization=make_linearization(
        changed, "ts", squarings=squarings))])
    set_at_run_time = CompiledMpc(base, "ts", folder)
    set_at_run_time.set_params(**changes)
    generated_with = CompiledMpc(changed, "ts", other)
    p = set_at_run_time.params()
    np.testing.assert_array_equal(p, generated_with.params())
    qp_data = [CompiledLibrary(r, f).function("ts_qp_data") for r, f in ((base, folder), (changed, other))]
    xs, goals, us = near_goal_states(base, 5, seed=8)
    for x, goal, u in zip(xs, goals, us):
        for a, b in zip(*(f(x, goal, u, p) for f in qp_data)):
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b)))
        for mpc in (set_at_run_time, generated_with):
            mpc.reset()
            mpc.set_last_input(u)
        a, status_a, _ = set_at_run_time.step(x, goal)
        b, status_b, _ = generated_with.step(x, goal)
        assert status_a == status_b == 0
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


@pytest.mark.builds_c
def test_effort_bounded_variant_runs_its_own_library_and_equals_the_oracle():
    """A copy of another code shape (Robot.with_mpc) generates into a folder of its own beside the
    file's (the session's generated folder), and its closed loop solves the oracle's QPs."""
    from linmpc.codegen.paths import generated_dir
    bounded = robot("baxter").with_mpc(input_bounds="effort")
    controller = Controller(bounded, "ct")
    folder = controller.backend.mpc.library.folder
    assert folder.parent == generated_dir() and folder.name.startswith("baxter.")
    oracle = build_problem(bounded, "ct")
    x, u_prev = bounded.equilibrium()
    goal = np.clip(bounded.q_start + np.deg2rad(20.0), bounded.q_lower, bounded.q_upper)
    plant, on_bound = Plant(bounded), 0
    for _ in range(90):
        step = controller.step(x, goal)
        assert step.ok, step.status
        data = oracle.data(x, goal, u_prev)
        reference = high_accuracy_inputs(oracle, data)
        assert np.max(np.abs(step.u - reference)) < 1e-6
        upper = data[4][::oracle.n_constraints]          # each block's first input's upper bound
        on_bound += bool(np.any(np.isclose(step.u, upper, atol=1e-9)))
        u_prev = step.u
        x = plant.step(x, step.u)
    assert on_bound > 0                                   # the effort bound did bind


def test_an_osqp_method_has_a_pool_of_controllers(generated):
    """OSQP's generated workspaces are static: [mpc] instances (2) controllers at once; init of a
    third says so, and a released one is taken again."""
    from linmpc.runtime.compiled import CompiledMpc, GeneratedCodeError
    folder, _ = generated["baxter"]
    rob = robot("baxter")
    first, second = CompiledMpc(rob, "fs_osqp", folder), CompiledMpc(rob, "fs_osqp", folder)
    assert first.spec["pool"] == 2
    with pytest.raises(GeneratedCodeError, match="init failed: NO_INSTANCE .*pool holds 2"):
        CompiledMpc(rob, "fs_osqp", folder)
    del first
    third = CompiledMpc(rob, "fs_osqp", folder)
    x, _ = rob.equilibrium()
    assert third.step(x, rob.q_start)[1] == second.step(x, rob.q_start)[1] == 0


@pytest.mark.parametrize("method", ["ts", "fs_osqp"])
def test_a_step_that_spends_its_time_budget_holds_the_last_input(generated, method):
    """The step's time budget on DAQP and on OSQP: the library's default is the robot file's
    ([mpc] max_step_s, 0.8 dt), Python's none (a simulation waits for its controller); a budget
    spent before the solve gives TIME_LIMIT and the last input, every time."""
    from linmpc.runtime.compiled import Status
    folder, _ = generated["baxter"]
    rob = robot("baxter")
    mpc = CompiledMpc(rob, method, folder)
    assert mpc.spec["max_step_s"] == pytest.approx(0.8 * rob.dt) and mpc.max_step_s == np.inf
    x, _ = rob.equilibrium()
    goal = np.clip(rob.q_start + 0.3, rob.q_lower, rob.q_upper)
    u_last = mpc.step(x, goal)[0]
    mpc.set_max_step_s(1e-12)
    for _ in range(3):
        u, status, _ = mpc.step(x, goal)
        assert status == Status.TIME_LIMIT and mpc.info.failed_block == 0
        assert np.array_equal(u, u_last)
    for refused in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="max_step_s must be > 0"):
            mpc.set_max_step_s(refused)
    mpc.set_max_step_s(mpc.spec["max_step_s"])
    assert mpc.step(x, goal)[1] == Status.OK


@pytest.mark.builds_c
def test_a_folder_of_another_shape_is_rebuilt_with_a_message(tmp_path, monkeypatch, capsys):
    """The controller regenerates a folder whose code shape differs (here: the horizon), saying
    which field on stderr; a folder whose sources were altered is refused. (A one-joint chain:
    the check is the robot's file against its folder, whatever the robot.)"""
    from linmpc.codegen.robot import load_robot
    from linmpc.runtime.compiled import GeneratedCodeError, check_manifest
    from linmpc.runtime.synthetic_chain import write_chain
    monkeypatch.setenv("LINMPC_GENERATED_DIR", str(tmp_path / "generated"))
    path = write_chain(tmp_path, 1) / "robot.toml"
    first = load_robot(path.parent)
    generate(first, [build_problem(first, "ct")], out_dir=tmp_path / "generated")
    path.write_text(path.read_text().replace("horizon = 20", "horizon = 12"))
    shorter = load_robot(path.parent)
    controller = Controller(shorter, "ct")
    assert "another code shape: methods.ct.horizon" in capsys.readouterr().err
    folder = controller.backend.mpc.library.folder
    assert folder == tmp_path / "generated" / shorter.name
    assert check_manifest(shorter, folder)["methods"]["ct"]["horizon"] == 12
    header = folder / "include" / "linmpc" / f"linmpc_{shorter.name}.h"
    header.write_text(header.read_text() + "/* edited */\n")
    with pytest.raises(GeneratedCodeError, match="sources were altered since they were generated"):
        check_manifest(shorter, folder)


def test_controllers_share_no_state_even_from_two_threads(generated):
    """Two controllers of one method, stepped from two threads on different tasks, give each the
    inputs a controller alone gives."""
    import threading
    folder, _ = generated["baxter"]
    rob = robot("baxter")
    goals = [np.clip(rob.q_start + np.deg2rad(d), rob.q_lower, rob.q_upper) for d in (15.0, -20.0)]

    def run(controller, goal, out):
        plant, (x, _) = Plant(rob), rob.equilibrium()
        for _ in range(150):
            step = controller.step(x, goal)
            out.append(step.u)
            x = plant.step(x, step.u)

    for method in ("ts", "ct", "fs_osqp"):
        alone = [[], []]
        for goal, out in zip(goals, alone):
            run(Controller(rob, method, folder=folder, generate=False), goal, out)
        together = [[], []]
        controllers = [Controller(rob, method, folder=folder, generate=False) for _ in goals]
        threads = [threading.Thread(target=run, args=(c, g, o)) for c, g, o in zip(controllers, goals, together)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for a, b in zip(alone, together):
            # equal up to rounding: vectorized loops may sum in another order at another alignment
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-9, atol=1e-9)
        assert not np.allclose(together[0][-1], together[1][-1])


def test_abandoned_staging_folders_are_removed(tmp_path):
    """A generation killed mid-way leaves its hidden staging folder; the next one removes it,
    but not a staging folder whose generating process is still running."""
    import os
    import subprocess

    from linmpc.codegen.generate import remove_abandoned_stagings
    finished = subprocess.Popen(["true"])
    finished.wait()              # its pid now names no process
    abandoned = tmp_path / f".baxter.{finished.pid}.x1.partial"
    running = tmp_path / f".baxter.{os.getpid()}.x2.partial"
    other_robot = tmp_path / f".ur5.{finished.pid}.x3.partial"
    for folder in (abandoned, running, other_robot):
        folder.mkdir()
    assert remove_abandoned_stagings(tmp_path, "baxter") == [abandoned]
    assert not abandoned.exists() and running.exists() and other_robot.exists()


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("method", METHODS)
def test_active_set_steps_equal_a_high_accuracy_solution(generated, name, method):
    """Where DAQP solves (the condensed problems), every step's u0 is the QP's exact minimizer:
    within 1e-7 of OSQP at 1e-10 (high_accuracy_inputs), on a step test whose bounds are active on some
    steps (Nightcrawler's pressures). 1e-7, not tighter: the reference itself is known to ~1e-8
    on a cost this flat in u."""
    folder, problems = generated[name]
    problem = problems[method]
    if problem.solver != "daqp":
        pytest.skip(f"{name} {method} is solved by {problem.solver}")
    rob = robot(name)
    mpc = CompiledMpc(rob, method, folder)
    assert mpc.solver == "daqp"
    qp_data = CompiledLibrary(rob, folder).function(f"{method}_qp_data")
    plant = Plant(rob)
    x, u_prev = rob.equilibrium()
    mpc.set_last_input(u_prev)
    goal = np.clip(rob.q_start + np.deg2rad(30.0), rob.q_lower, rob.q_upper)
    scale = 1.0 if rob.actuation.gravity_compensated else 400.0    # rad, or kPa over the range
    errors, on_bound = [], 0
    for k in range(150):
        data = qp_data(x, goal, u_prev, problems[method].parameters.defaults)
        u, status, _ = mpc.step(x, goal)
        assert status == 0, mpc.solver_status_text()
        if k % 3 == 0:
            errors.append(np.max(np.abs(u - high_accuracy_inputs(problem, data))) / scale)
        lower, upper = (np.ravel(v) for v in data[3:5])
        z_first = np.concatenate([u[inputs] for inputs in problem.input_map])
        rows = np.concatenate([np.arange(len(inputs)) + b * problem.n_constraints
                               for b, inputs in enumerate(problem.input_map)])
        on_bound += bool(np.any(np.isclose(z_first, lower[rows], atol=1e-9)
                                | np.isclose(z_first, upper[rows], atol=1e-9)))
        u_prev, x = u, plant.step(x, u)
    assert max(errors) < 1e-7, max(errors)
    if name == "nightcrawler":
        assert on_bound > 0     # the check covered constrained steps


def test_generated_and_python_solvers_take_the_same_iterations(generated):
    """The C step and PythonQpSolver run one algorithm (settings, shifted warm starts): on the
    same closed loop their OSQP iteration counts agree step by step, past the first steps (the
    generated solver starts from the data and scaling of its generation point)."""
    folder, problems = generated["baxter"]
    rob = robot("baxter")
    method = "fs_osqp"
    mpc = CompiledMpc(rob, method, folder)
    assert mpc.solver == "osqp" and CompiledMpc(rob, "fs", folder).solver == "daqp"
    python = PythonQpSolver(problems[method])
    plant = Plant(rob)
    x, u_prev = rob.equilibrium()
    goal = np.clip(rob.q_start + np.deg2rad(10.0), rob.q_lower, rob.q_upper)
    compiled_iterations, python_iterations = [], []
    for _ in range(150):
        u, _, iterations = mpc.step(x, goal)
        results = python.solve(problems[method].data(x, goal, u_prev))
        compiled_iterations.append(iterations)
        python_iterations.append(sum(i for *_, i in results))
        u_prev, x = u, plant.step(x, u)
    same = np.array(compiled_iterations[5:]) == np.array(python_iterations[5:])
    assert same.mean() >= 0.95, (compiled_iterations, python_iterations)


@pytest.fixture(scope="module")
def torque_bounded(library):
    """baxter with input_bounds = "torque": (robot, folder, problems)."""
    rob = robot("baxter").with_mpc(input_bounds="torque")
    return rob, library(rob), {p.method: p for p in build_problems(rob)}


@pytest.mark.parametrize("method", METHODS)
def test_torque_bound_holds_on_the_prediction_and_the_plant(torque_bounded, method):
    """|Kp (qdes - q) - Kd qd| <= effort: on the plant at every step of a 20 deg step test (the
    unbounded MPC asks 20-30x the limit), and at every stage of the exact QP solution's own
    prediction (each block's linear model run forward from x); the C step is that solution and
    the goal is reached."""
    rob, folder, problems = torque_bounded
    problem = problems[method]
    mpc = CompiledMpc(rob, method, folder)
    lin = make_linearization(rob, method)
    plant = Plant(rob)
    n = rob.n_joints
    kp, kd, effort = rob.actuation.kp, rob.actuation.kd, rob.effort_limit
    x, u_prev = rob.equilibrium()
    mpc.set_last_input(u_prev)
    goal = np.clip(rob.q_start + np.deg2rad(20.0), rob.q_lower, rob.q_upper)
    saturated = 0
    for k in range(int(1.0 / rob.dt)):
        data = problem.data(x, goal, u_prev)
        u, status, _ = mpc.step(x, goal)
        assert status == 0, mpc.solver_status_text()
        torque = kp * (u - x[n:2 * n]) - kd * x[:n]
        assert np.all(np.abs(torque) <= effort * (1 + 1e-9)), (k, torque)
        saturated += bool(np.any(np.abs(torque) > 0.99 * effort))
        if k % 25 == 0:
            solutions = high_accuracy_solutions(problem, data)
            np.testing.assert_allclose(u, first_inputs(problem, solutions), rtol=0, atol=1e-6)
            for (ad, bd, c), block, z in zip(lin.evaluate(x, u_prev), lin.blocks, solutions):
                joints = np.asarray(block.inputs) % n
                states = list(block.states)
                xk, m = x[states], len(block.inputs)
                for stage in range(problem.horizon):
                    uk = z[m * min(stage, problem.stages[0][0] - 1):][:m]
                    q, qd = xk[[states.index(n + j) for j in joints]], xk[[states.index(j) for j in joints]]
                    assert np.all(np.abs(kp[joints] * (uk - q) - kd[joints] * qd)
                                  <= effort[joints] * (1 + 1e-6)), (k, stage)
                    xk = ad @ xk + bd @ uk + c
        u_prev, x = u, plant.step(x, u)
    assert saturated > 5                      # the bound was what shaped the response
    assert np.max(np.abs(np.rad2deg(x[n:2 * n] - goal))) < 1.0



# The studies through the generated DAQP step against the Python path on OSQP: the same QPs, so
# the same Table I (baxter) and Fig. 8 (nightcrawler) metrics within 0.5 %, with floors for the
# values near zero (a hundredth of a percent of overshoot, a thousandth of a degree).
SOLVER_AGREEMENT_ATOL = {"rise_s": 1e-4, "settle_s": 1e-4, "overshoot_pct": 0.01, "sse_deg": 1e-3}


@pytest.mark.parametrize("name", ROBOTS)
def test_the_studies_through_each_solver_agree_within_half_a_percent(generated, name):
    from linmpc.runtime.studies.steps import run_method, step_tests, steps_result

    folder, problems = generated[name]
    rob = robot(name)
    tests = step_tests(rob)[:1 if name == "nightcrawler" else None]
    duration = 1.0 if name == "baxter" else 2.5
    results = {}
    for backend in ("compiled", "python"):
        controllers = {m: Controller(rob, m, backend=backend, folder=folder) for m in METHODS}
        runs = {m: run_method(c, Plant(rob), tests, duration) for m, c in controllers.items()}
        results[backend] = steps_result(rob, runs, tests)["methods"]
    for method in METHODS:
        compiled, python = results["compiled"][method], results["python"][method]
        assert (compiled["solver"], python["solver"]) == (problems[method].solver, "osqp")
        for key, atol in SOLVER_AGREEMENT_ATOL.items():
            np.testing.assert_allclose(compiled[key], python[key], rtol=5e-3, atol=atol,
                                       err_msg=f"{name} {method} {key}")
