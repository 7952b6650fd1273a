"""The stage-wise solvers on the sparse form, the Riccati backend (codegen/solvers/riccati.py) and
HPIPM's interior point (codegen/solvers/hpipm.py): their steps equal an exact active-set solution
of the same MPC (DAQP through CasADi's conic interface, on the condensed form: the same
minimizer, another formulation and another solver), and HPIPM's interior-point solution of it,
along closed loops on 7-DoF Baxter, whose effort bounds become active (as box bounds, or as the
stage torque bounds' rows in inputs and states), and on Nightcrawler or Baxter with its last
inputs held (one variable), whose bounds become active too; the QP shapes they cannot solve are
refused by name; a step past its time budget holds the last input."""
import dataclasses
import subprocess

import casadi as ca
import numpy as np
import pytest

from linmpc.codegen.mpc import build_problem
from linmpc.codegen.qp_problem import reference_point
from linmpc.codegen.solvers import solver_override
from linmpc.codegen.solvers.riccati import StageLayout, stage_context, stage_reads, stage_wise_unsupported
from linmpc.runtime.compiled import CompiledLibrary, CompiledMpc, GeneratedCodeError, Status
from linmpc.runtime.peers import CasadiConic
from linmpc.runtime.plant import Plant

from conftest import cpu_runs_avx2_fma, robot

# case: (robot, its [mpc] changes, method, steps, goal offset from the start pose, u0 tolerance
# in the input's unit). baxter7-torque: the stage torque bounds, rows in each stage's input and
# state, so a fixed input follows the state (u = (l - D x) / E).
CASES = {"baxter7": ("baxter7", {}, "ts", 120, np.deg2rad(40.0), 1e-8),
         "baxter7-torque": ("baxter7", {"input_bounds": "torque"}, "fs", 120, np.deg2rad(40.0), 1e-8),
         "nightcrawler": ("nightcrawler", {}, "fs", 200, np.deg2rad(30.0), 1e-6),
         "baxter7-held": ("baxter7", {"hold_last": 5}, "ts", 120, np.deg2rad(40.0), 1e-8),
         "baxter7-ct": ("baxter7", {}, "ct", 120, np.deg2rad(40.0), 1e-8),
         "baxter7-ct-torque": ("baxter7", {"input_bounds": "torque"}, "ct", 120, np.deg2rad(40.0), 1e-8)}
# The cases per solver: HPIPM's on 7-DoF Baxter only (its steps take milliseconds here), with the
# last inputs held for the move blocking; CT's seven blocks, one a joint, on both (the Riccati
# solver runs them in vector lanes), and with the torque bounds on the Riccati solver.
SOLVER_CASES = ([("riccati", case) for case in ("baxter7", "baxter7-torque", "nightcrawler", "baxter7-ct",
                                                "baxter7-ct-torque")]
                + [("hpipm", case) for case in ("baxter7", "baxter7-torque", "baxter7-held", "baxter7-ct")])
# Every variant the tests step: (solver, case, settings), the recursion run again at every
# active-set change (max_updates 0) beside the updates, and OSQP on the same sparse QP for the
# time budget's hand-on.
VARIANTS = [(solver, case, {}) for solver, case in SOLVER_CASES] + [
    ("riccati", case, {"max_updates": 0}) for case in ("baxter7-torque", "nightcrawler")] + [
    ("riccati", "baxter7-torque", {"max_updates": 40}), ("osqp", "baxter7", {})]


def variant_method(case, solver, settings):
    """The name of a variant's method in its robot's library: ts_riccati, fs_torque_riccati_recompute
    (max_updates 0), fs_torque_riccati_updates40."""
    method, changes = CASES[case][2], CASES[case][1]
    tags = {"input_bounds": "torque", "hold_last": "held"}
    updates = settings.get("max_updates")
    return "_".join([method, *(tags[key] for key in changes), solver,
                     *([] if updates is None else [f"updates{updates}" if updates else "recompute"])])


@pytest.fixture(scope="module")
def stage_libraries(library):
    """(case, solver, settings) -> (robot variant, problem, method, folder): the variants of a robot
    as methods of one library of the file's robot (whose run-time parameters they share)."""
    entries, by_robot = {}, {}
    for solver, case, settings in VARIANTS:
        name, changes, method = CASES[case][:3]
        variant = robot(name).with_mpc(**solver_override(solver), **changes,
                                       **({solver: settings} if settings else {}))
        problem = build_problem(variant, method)
        renamed = dataclasses.replace(problem, method=variant_method(case, solver, settings))
        entries[(case, solver, tuple(settings.items()))] = (variant, problem, renamed.method, name)
        by_robot.setdefault(name, []).append(renamed)
    folders = {name: library(robot(name), problems) for name, problems in by_robot.items()}
    return {key: (variant, problem, method, folders[name])
            for key, (variant, problem, method, name) in entries.items()}


def stage_library(stage_libraries, case, solver="riccati", **settings):
    """(robot variant, problem, controller, folder) of a case on a stage-wise solver."""
    variant, problem, method, folder = stage_libraries[(case, solver, tuple(settings.items()))]
    return variant, problem, CompiledMpc(robot(CASES[case][0]), method, folder), folder


@pytest.mark.parametrize("solver, case", SOLVER_CASES)
def test_steps_equal_an_exact_active_set_solution(solver, case, stage_libraries):
    variant, problem, controller, _ = stage_library(stage_libraries, case, solver)
    name, changes, method, steps, offset, tolerance = CASES[case]
    assert problem.solver == solver and problem.stages[1][0] == problem.horizon
    assert controller.solver == solver
    condensed = build_problem(robot(name).with_mpc(**changes), method, "condensed")
    reference = CasadiConic(condensed, "daqp")
    # a second engine, an interior point: HPIPM's dense IPM (CasADi gives it the condensed QP as
    # one stage), cold each time, in its "robust" mode, 60 iterations at tolerances below what it
    # reaches in double precision, so it runs to its cap: its iterate is then the QP's minimizer
    # well within the tolerance (1e-13 on the box)
    interior = CasadiConic(condensed, "hpipm", hpipm_tolerance=1e-12, hpipm_iterations=60,
                           hpipm_mode="robust")
    worst_interior = 0.0
    plant = Plant(variant)
    x, u_prev = variant.equilibrium()
    goal = np.clip(variant.q_start + offset, variant.q_lower, variant.q_upper)
    worst, bounded, iterations = 0.0, 0, []
    # the first inputs' rows: E u_0 within bounds that hold the measured state (E = 1 for a box,
    # Kp for the torque): their one nonzero each
    rows = np.array(problem.A_sparsity.get_triplet()[0])
    first_rows = [int(np.flatnonzero(rows == i)[0]) for i in range(problem.n_inputs)]
    for k in range(steps):
        u, status, its = controller.step(x, goal)
        assert status == Status.OK, (k, controller.solver_status_text())
        data = problem.data(x, goal, u_prev)
        expected, _, ok = reference.solve(condensed.data(x, goal, u_prev))
        assert ok, k
        worst = max(worst, float(np.max(np.abs(u - expected))))
        if k % 5 == 0:
            interior.warm = [None] * condensed.n_blocks
            worst_interior = max(worst_interior, float(np.max(np.abs(
                u - interior.solve(condensed.data(x, goal, u_prev))[0]))))
        coefficient = data[2][first_rows]
        lower, upper = data[3][:problem.n_inputs] / coefficient, data[4][:problem.n_inputs] / coefficient
        bounded += bool(np.any(np.isclose(u, lower, atol=1e-9) | np.isclose(u, upper, atol=1e-9)))
        iterations.append(its)
        u_prev = u
        x = plant.step(x, u)
    assert worst < tolerance, worst
    assert worst_interior < tolerance, worst_interior
    # the bounds' path ran: first inputs on a bound, and steps of more than one iteration
    assert bounded > 0 and max(iterations) > 1, (bounded, max(iterations))


@pytest.mark.skipif(not cpu_runs_avx2_fma(), reason="this CPU has no AVX2 and FMA to compare with")
@pytest.mark.parametrize("case", ["baxter7", "baxter7-torque", "nightcrawler", "baxter7-ct"])
def test_instruction_sets_give_the_same_steps(case, stage_libraries, monkeypatch):
    """The library carries the Riccati solver's block solve and the hold's kernel built for each
    instruction set (c_api.INSTRUCTION_SETS). Forced by LINMPC_ISA, each runs (info.isa), and
    along the same closed loop their inputs agree to rounding: FMA rounds a multiply-add once, so
    the sums differ in their last bits. With nothing asked, init takes the fastest this CPU runs.
    (The kernels' tiled product, from TILED_MIN_ROWS rows, is checked in test_linearization.py.)"""
    name, _, _, steps, offset, _ = CASES[case]
    variant, problem, method, folder = stage_libraries[(case, "riccati", ())]
    controllers = []
    for isa in ("portable", "avx2-fma"):
        monkeypatch.setenv("LINMPC_ISA", isa)
        controllers.append(CompiledMpc(robot(name), method, folder))
    monkeypatch.delenv("LINMPC_ISA")
    default = CompiledMpc(robot(name), method, folder)
    plant = Plant(variant)
    x, _ = variant.equilibrium()
    goal = np.clip(variant.q_start + offset, variant.q_lower, variant.q_upper)
    worst, iterations = 0.0, []
    for _ in range(steps):
        (u, status, its), (u_vector, status_vector, its_vector) = (c.step(x, goal) for c in controllers)
        assert status == status_vector == Status.OK
        worst = max(worst, float(np.max(np.abs(u - u_vector)) / max(1.0, np.max(np.abs(u)))))
        iterations.append((its, its_vector))
        x = plant.step(x, u)
    default.step(x, goal)
    assert [c.isa for c in controllers] == ["portable", "avx2-fma"] and default.isa == "avx2-fma"
    # other code ran: FMA's rounding changes the last bits (identical code would give 0)
    assert 0 < worst < 1e-12, worst
    assert np.min(np.max(iterations, axis=0)) > 1       # the active-set iterations ran on both


def test_instruction_set_requests_are_checked(stage_libraries, monkeypatch):
    """LINMPC_ISA names an instruction set the library carries (its manifest says which, and
    where) or init refuses it by name; a controller reports the one it ran from its first step."""
    _, _, method, folder = stage_libraries[("baxter7", "riccati", ())]
    monkeypatch.setenv("LINMPC_ISA", "avx512")
    with pytest.raises(GeneratedCodeError, match="refused LINMPC_ISA='avx512'"):
        CompiledMpc(robot("baxter7"), method, folder)
    monkeypatch.setenv("LINMPC_ISA", "portable")
    controller = CompiledMpc(robot("baxter7"), method, folder)
    assert sorted(controller.library.manifest["instruction_sets"]) == ["avx2-fma", "portable"]
    assert controller.isa is None
    x, _ = robot("baxter7").equilibrium()
    controller.step(x, robot("baxter7").q_start)
    assert controller.isa == "portable"


@pytest.mark.parametrize("case, settings", [("baxter7-torque", {}), ("nightcrawler", {}),
                                            ("baxter7-torque", {"max_updates": 40})])
def test_updates_equal_the_recursion_run_again(case, settings, stage_libraries):
    """An iteration whose inputs changed status updates the last factorization's solution by the
    changed inputs' responses (max_updates of them, computed together: up to twelve in one pass,
    four to a vector); with max_updates = 0 it runs the recursion again. Both are the same
    minimizer: along the same closed loop they give the same inputs and take the same active-set
    iterations. baxter7-torque: bounds that move with the state; nightcrawler: the last inputs
    one variable (move blocking). These loops' iterations change 1 to 12 inputs at once (passes
    of one, two and three vectors), and at max_updates 40 one changes 13 (two passes)."""
    name, _, method, steps, offset, tolerance = CASES[case]
    variant, problem, updating, _ = stage_library(stage_libraries, case, **settings)
    assert problem.solver_settings["max_updates"] > 0
    _, recomputing_problem, recomputing, _ = stage_library(stage_libraries, case, max_updates=0)
    assert recomputing_problem.solver_settings["max_updates"] == 0
    controllers = [updating, recomputing]
    plant = Plant(variant)
    x, _ = variant.equilibrium()
    goal = np.clip(variant.q_start + offset, variant.q_lower, variant.q_upper)
    worst, iterations, rounded_apart = 0.0, [], 0
    for _ in range(steps):
        (u, status, its), (u_again, status_again, its_again) = (c.step(x, goal) for c in controllers)
        assert status == status_again == Status.OK
        worst = max(worst, float(np.max(np.abs(u - u_again))))
        rounded_apart += bool(np.any(u != u_again))
        iterations.append((its, its_again))
        x = plant.step(x, u)
    assert worst < 1e-3 * tolerance, worst
    # the updates ran: the two libraries' operations are the same where no step updated, so
    # their inputs would be equal to the bit
    assert rounded_apart > 0
    iterations = np.array(iterations)
    assert np.mean(iterations[:, 0] == iterations[:, 1]) > 0.98 and iterations[:, 0].max() > 2


def test_settings_below_their_least_value_are_refused():
    with pytest.raises(ValueError, match="riccati setting 'max_updates' must be at least 0, got -1"):
        build_problem(robot("baxter7").with_mpc(**solver_override("riccati"), riccati={"max_updates": -1}), "ts")


def test_shapes_it_cannot_solve_are_refused_by_name():
    rob = robot("baxter7")
    with pytest.raises(ValueError, match="riccati.*formulation = \"sparse\""):
        build_problem(rob.with_mpc(solver="riccati", formulation="condensed"), "ts")
    with pytest.raises(ValueError, match="riccati.*extra constraint rows"):   # the held stages' torque rows
        build_problem(rob.with_mpc(**solver_override("riccati"), input_bounds="torque", hold_last=3), "ts")


@pytest.mark.parametrize("solver", ["riccati", "hpipm"])
def test_a_step_past_its_time_budget_holds_the_last_input(solver, stage_libraries):
    variant, problem, controller, _ = stage_library(stage_libraries, "baxter7", solver)
    x, _ = variant.equilibrium()
    goal = variant.q_start + 0.3
    u_first, status, _ = controller.step(x, goal)
    assert status == Status.OK
    controller.set_max_step_s(1e-12)
    u_held, status, _ = controller.step(x, goal)
    assert status == Status.TIME_LIMIT and controller.info.failed_block == 0
    np.testing.assert_array_equal(u_held, u_first)


@pytest.mark.parametrize("solver, tolerance", [("riccati", 1e-10), ("osqp", 1e-6)])
def test_a_step_stopped_by_its_budget_hands_its_progress_to_the_next(solver, tolerance, stage_libraries):
    """A cold solve that needs more than the budget (Riccati: 10 active-set iterations; OSQP:
    800): each time-limited step leaves what it reached (the active set, OSQP's iterate) as the
    next one's warm start, unshifted as the arm did not follow it, so the steps of an arm held at
    rest finish the solve within the budget and find the cold solve's input. From the last solved
    step's warm start instead, they would be held for good (the chain's TS at 14 joints was: 139 of
    150 steps held; none, at 798 us median, once they hand on)."""
    variant, _, controller, _ = stage_library(stage_libraries, "baxter7", solver)
    x, _ = variant.equilibrium()
    goal = np.clip(variant.q_start + 1.0, variant.q_lower, variant.q_upper)
    cold = []
    for _ in range(5):
        controller.reset()
        u_cold, status, iterations = controller.step(x, goal)
        assert status == Status.OK
        cold.append(controller.info.step_s)
    assert iterations >= 6                       # many iterations from cold
    controller.reset()
    controller.set_max_step_s(0.3 * min(cold))
    steps = [controller.step(x, goal) for _ in range(30)]
    statuses = [status for _, status, _ in steps]
    assert statuses[0] == Status.TIME_LIMIT and Status.OK in statuses, statuses
    u_handed_on = steps[statuses.index(Status.OK)][0]
    assert np.max(np.abs(u_handed_on - u_cold)) < tolerance


def test_hpipm_settings_and_shapes_are_checked_by_name():
    rob = robot("baxter7")
    with pytest.raises(ValueError, match="hpipm setting 'mode' must be one of speed, balance, robust"):
        build_problem(rob.with_mpc(**solver_override("hpipm"), hpipm={"mode": "fast"}), "ts")
    with pytest.raises(ValueError, match="hpipm setting 'iter_max' must be at least 1"):
        build_problem(rob.with_mpc(**solver_override("hpipm"), hpipm={"iter_max": 0}), "ts")
    with pytest.raises(ValueError, match="hpipm.*formulation = \"sparse\""):
        build_problem(rob.with_mpc(solver="hpipm", formulation="condensed"), "ts")


def test_hpipm_folder_carries_its_libraries_and_their_license(stage_libraries):
    """The generated folder holds HPIPM and BLASFEO with their license; the library finds its
    copies in build/ by its run path."""
    _, _, _, folder = stage_library(stage_libraries, "baxter7", "hpipm")
    license_text = (folder / "hpipm" / "LICENSE").read_text()
    assert license_text.count("The 2-Clause BSD License") == 2
    assert "HPIPM" in license_text and "BLASFEO" in license_text
    for name in ("libhpipm.so", "libblasfeo.so.0"):
        assert (folder / "hpipm" / "lib" / name).is_file()
        assert (folder / "build" / "linmpc_baxter7" / name).is_file()
    dynamic = subprocess.run(["readelf", "-d", str(folder / "build" / "liblinmpc_baxter7.so")],
                             capture_output=True, text=True, check=True).stdout
    assert "[libhpipm.so]" in dynamic and "[$ORIGIN/linmpc_baxter7]" in dynamic


def test_dynamics_read_once_give_the_steps_of_each_stages_own(library):
    """The sparse form holds one [A B] over the horizon (same_stage_dynamics): the stage-wise
    solvers read it once. Read per stage instead (as a problem made by hand is), they take the
    same steps."""
    rob = robot("nightcrawler")
    x, _ = rob.equilibrium()
    goal = np.clip(rob.q_start + np.deg2rad(30.0), rob.q_lower, rob.q_upper)
    problems = []
    for solver in ("riccati", "hpipm"):
        once = build_problem(rob.with_mpc(**solver_override(solver)), "fs")
        assert once.same_stage_dynamics
        problems += [dataclasses.replace(once, method=f"fs_{solver}_once"),
                     dataclasses.replace(once, method=f"fs_{solver}_each", same_stage_dynamics=False)]
    folder = library(rob, problems)
    # the step's QP data hold the A nonzeros read: one stage's [A B] or every stage's, and the
    # input rows' (not the other copies, nor the identity on x_{k+1})
    each = problems[1]
    maps, _ = StageLayout(each, each.data(*reference_point(rob))).maps()
    stage_size = rob.n_states * (rob.n_states + each.stages[0][1])
    bound_rows = len(maps["e_src"]) + len(maps["d_src"])
    held = {"once": sum(dst // stage_size == 1 for dst in maps["ab_dst"]) + bound_rows,
            "each": len(maps["ab_src"]) + bound_rows}
    manifest = CompiledLibrary(rob, folder).manifest["methods"]
    for p in problems:       # the stages of [A B] each holds: one, or every stage's own
        source = (folder / "src" / f"linmpc_{rob.name}_{p.method}.c").read_text()
        stages = 1 if p.same_stage_dynamics else p.horizon
        assert f"#define DYNAMICS_STAGES {stages} " in source, p.method
        kept = manifest[p.method]["qp_data_nonzeros"]["A"]
        assert len(kept) == held[p.method.rsplit("_", 1)[1]] < p.A_sparsity.nnz(), p.method
        assert f"#define A_NNZ {len(kept)}\n" in source, p.method
    controllers = [CompiledMpc(rob, p.method, folder) for p in problems]
    plant = Plant(rob)
    worst = {"riccati": 0.0, "hpipm": 0.0}
    for _ in range(60):
        steps = [c.step(x, goal) for c in controllers]
        assert all(status == Status.OK for _, status, _ in steps)
        for solver, (once, each) in zip(worst, (steps[:2], steps[2:])):
            worst[solver] = max(worst[solver], float(np.max(np.abs(once[0] - each[0]))))
        x = plant.step(x, steps[0][0])
    # to the bit: stage 0's A, read once from stage 1's, multiplies only s_0 = 0
    assert worst == {"riccati": 0.0, "hpipm": 0.0}, worst


def test_stages_said_alike_are_checked():
    """A problem that has its stages' dynamics the same, but whose stage 2 differs, is refused
    by name (the maps of one stage would read stage 1's for it)."""
    rob = robot("baxter7")
    problem = build_problem(rob.with_mpc(**solver_override("riccati")), "ct")
    data = problem.data(*reference_point(rob))
    layout = StageLayout(dataclasses.replace(problem, same_stage_dynamics=False), data)
    maps, _ = layout.maps()
    size = layout.n * (layout.n + layout.m)
    entry = next(src for src, dst in zip(maps["ab_src"], maps["ab_dst"]) if dst // size == 2)
    args = problem.qp_data.mx_in()
    outputs = problem.qp_data.call(args)
    nudge = np.zeros(problem.A_sparsity.nnz() * problem.n_blocks)
    nudge[entry] = 0.5
    outputs[2] = outputs[2] + nudge
    nudged = dataclasses.replace(problem, qp_data=ca.Function("nudged", args, outputs))
    assert stage_wise_unsupported(problem, data) is None
    assert "stage 2's dynamics differ from stage 1's" in stage_wise_unsupported(
        nudged, nudged.data(*reference_point(rob)))


def test_qp_data_restricted_keep_the_nonzeros_read_of_every_block():
    """QpProblem.restricted keeps the given nonzeros of every block's P and A (CT: one block a
    joint), in order, and q, l and u whole, for SX and MX QP data alike; nonzeros out of order or
    range are refused by name."""
    rob = robot("nightcrawler")
    problem = build_problem(rob.with_mpc(**solver_override("riccati")), "ct")
    x, goal, u_prev = reference_point(rob)
    data = problem.data(x, goal, u_prev)
    reads = stage_reads(problem, data)
    x = x + np.linspace(-0.2, 0.3, x.size)            # away from rest, the data all distinct
    full = problem.data(x, goal, u_prev)
    args = problem.qp_data.mx_in()
    as_mx = dataclasses.replace(problem, qp_data=ca.Function("mx", args, problem.qp_data.call(args)))
    for source in (problem, as_mx):
        cut = [np.asarray(v, dtype=float).ravel() for v in
               source.restricted(reads)(x, goal, u_prev, problem.parameters.defaults)]
        for output, name, nnz in ((0, "P", problem.P_sparsity.nnz()), (2, "A", problem.A_sparsity.nnz())):
            expected = np.concatenate([full[output][b * nnz + np.asarray(reads[name])]
                                       for b in range(problem.n_blocks)])
            np.testing.assert_array_equal(cut[output], expected)
        for output in (1, 3, 4):
            np.testing.assert_array_equal(cut[output], full[output])
    # the cost is read whole (Q, R and the rate's C), A's stage copies not
    assert len(reads["P"]) == problem.P_sparsity.nnz() and len(reads["A"]) < problem.A_sparsity.nnz()
    with pytest.raises(ValueError, match="A nonzeros to keep must be increasing"):
        problem.restricted({**reads, "A": reads["A"][::-1]})
    with pytest.raises(ValueError, match="P nonzeros to keep must be increasing indices below"):
        problem.restricted({**reads, "P": [problem.P_sparsity.nnz()]})


@pytest.mark.parametrize("case", ["baxter7-torque", "nightcrawler"])
def test_stage_maps_read_the_held_qp_data_as_the_whole(case):
    """The maps the generated solver gets (stage_context: into the QP data as the step holds
    them, stage_reads' nonzeros) fill the same stage matrices from the held data as StageLayout's
    maps (into the whole QP's nonzeros) from the whole data, away from rest: with bounds that
    move with the state (baxter7-torque) and boxes (nightcrawler), [A B] read once and per stage."""
    name, changes, method = CASES[case][:3]
    rob = robot(name)
    problem = build_problem(rob.with_mpc(**solver_override("riccati"), **changes), method)
    x, goal, u_prev = reference_point(rob)
    x = x + np.linspace(-0.1, 0.2, x.size)
    for p in (problem, dataclasses.replace(problem, same_stage_dynamics=False)):
        data = p.data(*reference_point(rob))
        whole, _ = StageLayout(p, data).maps()
        reads = stage_reads(p, data)
        held = stage_context(p, data, reads)
        full = p.data(x, goal, u_prev)
        cut = [np.asarray(v, dtype=float).ravel() for v in p.restricted(reads)(x, goal, u_prev, p.parameters.defaults)]
        for names, output in ((("ab", "e", "d"), 2), (("q", "r", "c"), 0)):
            for map_name in names:
                src, dst = f"{map_name}_src", f"{map_name}_dst"
                assert held[dst] == whole[dst]
                np.testing.assert_array_equal(cut[output][held[src]], full[output][whole[src]])
        assert held["state_bounds"] == bool(changes)


def test_a_method_under_another_name_keeps_its_own_weights(stage_libraries):
    """A problem generated under a name the robot file cannot name (ct_riccati: CT on the Riccati
    solver) runs at its own weights, CT's [mpc.ct.weights], not the file's default [mpc.weights]
    (which the runtime would take for a name it did not know)."""
    _, problem, controller, _ = stage_library(stage_libraries, "baxter7-ct")
    assert controller.method == "ct_riccati"
    np.testing.assert_array_equal(controller.params(), problem.parameters.defaults)
    tracking = problem.parameters.offsets["weight_tracking"]
    assert controller.params()[tracking] == 300.0           # robots/baxter7/robot.toml [mpc.ct.weights]


def test_a_block_failing_in_its_lane_fails_the_step_and_the_next_recovers(library):
    """CT's blocks are solved several at once, one a vector lane (the manifest's block_lanes):
    baxter7's seven in two groups. Block 5's Hessian made indefinite (its P negated while joint 0
    moves faster than 100 rad/s) fails the step at block 5, in the second group, as not positive
    definite, and every input is held; the other blocks' iterations count (those of the first
    group and of the lanes beside it), the failed one's not. The good steps after equal a
    twin's that never failed."""
    rob = robot("baxter7")
    ct = build_problem(rob.with_mpc(**solver_override("riccati")), "ct")
    f, failing = ct.qp_data, 5
    args = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    P, q, A, lower, upper = f(*args)
    nnz = ct.P_sparsity.nnz()
    sign = ca.if_else(args[0][rob.n_joints] > 100.0, -1.0, 1.0)
    P = ca.vertcat(P[:failing * nnz], sign * P[failing * nnz:(failing + 1) * nnz], P[(failing + 1) * nnz:])
    faulty = dataclasses.replace(ct, method="ct_indefinite", qp_data=ca.Function(
        "ct_indefinite_qp_data", args, [P, q, A, lower, upper], f.name_in(), f.name_out()))
    folder = library(rob, [faulty, dataclasses.replace(ct, method="ct_twin")])
    controller, twin = CompiledMpc(rob, "ct_indefinite", folder), CompiledMpc(rob, "ct_twin", folder)
    lanes = controller.library.manifest["methods"]["ct_indefinite"]["block_lanes"]
    assert ct.n_blocks == 7 and 1 < lanes <= failing    # the failing block is in a later group
    x, _ = rob.equilibrium()
    goal = rob.q_start + 0.2
    u_good, status, _ = controller.step(x, goal)
    assert status == twin.step(x, goal)[1] == Status.OK
    fast = x.copy()
    fast[rob.n_joints] = 200.0
    u, status, iterations = controller.step(fast, goal)
    assert status == Status.SOLVER_FAILED, controller.solver_status_text()
    assert controller.info.failed_block == failing and "not positive definite" in controller.solver_status_text()
    assert iterations >= ct.n_blocks - 1
    np.testing.assert_array_equal(u, u_good)
    for goal in (rob.q_start - 0.2, rob.q_start + 0.3):
        (u, status, _), (u_twin, twin_status, _) = controller.step(x, goal), twin.step(x, goal)
        assert status == twin_status == Status.OK
        np.testing.assert_allclose(u, u_twin, rtol=0, atol=1e-9)


def test_blocks_in_lanes_start_cold_or_stop_at_the_iteration_limit_as_set(library):
    """CT's blocks, solved in vector lanes, take the Riccati settings as one block does:
    warm_start = false starts every step's active sets cold, for the same inputs as the warm
    start's along a closed loop in more iterations; max_iterations stops a step whose blocks have
    not settled, which fails with "iteration limit" at one of them and holds the last input, and
    the next step at rest solves again, one iteration a block."""
    rob = robot("baxter7")

    def ct(name, **settings):
        problem = build_problem(rob.with_mpc(**solver_override("riccati"), riccati=settings), "ct")
        return dataclasses.replace(problem, method=name)

    problems = [ct("ct_warm"), ct("ct_cold", warm_start=False),
                ct("ct_capped", warm_start=False, max_iterations=1)]
    folder = library(rob, problems)
    warm, cold, capped = (CompiledMpc(rob, problem.method, folder) for problem in problems)
    n_blocks = problems[0].n_blocks
    assert capped.library.manifest["methods"]["ct_capped"]["block_lanes"] > 1 and n_blocks == 7
    far = np.clip(rob.q_start + np.deg2rad(40.0), rob.q_lower, rob.q_upper)
    plant = Plant(rob)
    x, _ = rob.equilibrium()
    worst, iterations, capped_failed, u_capped = 0.0, [], False, None
    for _ in range(60):
        (u, status, its), (u_cold, cold_status, cold_its) = warm.step(x, far), cold.step(x, far)
        assert status == cold_status == Status.OK
        worst = max(worst, float(np.max(np.abs(u - u_cold))))
        iterations.append((its, cold_its))
        if not capped_failed:
            # the capped controller solves as the cold one while one iteration a block is enough
            u_held, (u_capped, capped_status, _) = u_capped, capped.step(x, far)
            if cold_its == n_blocks:
                assert capped_status == Status.OK
                np.testing.assert_allclose(u_capped, u_cold, rtol=0, atol=1e-12)
            else:
                capped_failed = True
                assert capped_status == Status.SOLVER_FAILED, capped_status
                assert "iteration limit" in capped.solver_status_text()
                assert 0 <= capped.info.failed_block < n_blocks
                np.testing.assert_array_equal(u_capped, u_held)
        x = plant.step(x, u)
    iterations = np.array(iterations)
    assert worst < 1e-9, worst
    assert iterations[:, 1].sum() > iterations[:, 0].sum(), iterations.sum(axis=0)
    assert capped_failed and iterations[0, 1] == n_blocks
    rest, _ = rob.equilibrium()
    _, status, its = capped.step(rest, rob.q_start)
    assert status == Status.OK and its == n_blocks
