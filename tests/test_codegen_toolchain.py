"""The code generation toolchain: generated C against the CasADi and OSQP Python references,
isolation of solvers and robots, determinism, stale and failed generations, the C example.

The QpProblems are small stand-ins (tests/codegen_problems.py) so the builds stay quick; the
toolchain only sees the QpProblem contract.
"""
import json
import re
import shutil
import subprocess

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from click.testing import CliRunner

import linmpc.codegen.mpc
from linmpc.codegen.build import BuildError, built_files
from linmpc.codegen.generate import GenerationError, generate, write_sources
from linmpc.codegen.paths import MANIFEST
from linmpc.codegen.qp_problem import reference_point
from linmpc.codegen.render import METHOD_API
from linmpc.runtime.compiled import (CompiledLibrary, CompiledMpc, GeneratedCodeError, Status,
                                     check_manifest, default_folder, regenerate_command)
from linmpc.runtime.cli import cli
from linmpc.runtime.plant import Plant
from linmpc.codegen.robot import load_robot

from codegen_problems import coupled_problem, per_joint_problem
from conftest import random_states, robot

BAXTER_METHODS = ("coupled", "perjoint", "fixed")


def baxter_problems():
    rob = robot("baxter")
    return [coupled_problem(rob), per_joint_problem(rob),
            coupled_problem(rob, "fixed", matrices_change=False)]


def nightcrawler_problems():
    rob = robot("nightcrawler")
    # Two iterations cannot reach 1e-8: every step is a solver failure.
    capped = coupled_problem(rob, "capped", matrices_change=False, settings={"max_iter": 2})
    return [coupled_problem(rob), capped]


@pytest.fixture(scope="module")
def baxter_folder(library):
    return library(robot("baxter"), baxter_problems())


@pytest.fixture(scope="module")
def nightcrawler_folder(library):
    return library(robot("nightcrawler"), nightcrawler_problems())


def problem_by_method(problems, method):
    return next(p for p in problems if p.method == method)


def python_solution(problem, x, goal, u_prev, **settings):
    """The first-step inputs from OSQP's Python interface, solved as the generated solver does:
    each block's solver set up with block 0's data at the equilibrium, then updated with the
    block's data at (x, goal, u_prev). OSQP's 'vectors' embedded mode never refactors, so it has
    no adaptive rho: the Python solver has none either for such a problem."""
    if not problem.matrices_change:
        settings = {"adaptive_rho": False, **settings}
    settings = {"verbose": False, **problem.osqp_settings, **settings}
    nP, nA = problem.P_sparsity.nnz(), problem.A_sparsity.nnz()
    nv, nc = problem.n_variables, problem.n_constraints

    def blocks(point):
        P, q, A, l, u = (np.array(v).ravel() for v in problem.data(*point))
        return [(P[b * nP:(b + 1) * nP], q[b * nv:(b + 1) * nv], A[b * nA:(b + 1) * nA],
                 l[b * nc:(b + 1) * nc], u[b * nc:(b + 1) * nc]) for b in range(problem.n_blocks)]

    def csc(sparsity, values):
        return sp.csc_matrix((values, sparsity.row(), sparsity.colind()), shape=sparsity.shape)

    P0, q0, A0, l0, u0 = blocks(reference_point(robot(problem.robot)))[0]
    result = np.empty(np.asarray(problem.input_map).size)
    iterations = 0
    for inputs, (P, q, A, l, u) in zip(problem.input_map, blocks((x, goal, u_prev))):
        solver = osqp.OSQP()
        solver.setup(csc(problem.P_sparsity, P0), q0, csc(problem.A_sparsity, A0), l0, u0,
                     **settings)
        solver.update(q=q, l=l, u=u, **({"Px": P, "Ax": A} if problem.matrices_change else {}))
        solution = solver.solve(raise_error=False)
        assert solution.info.status == "solved"
        result[inputs] = solution.x[:len(inputs)]
        iterations += solution.info.iter
    return result, iterations


def test_generated_functions_equal_casadi(baxter_folder, nightcrawler_folder):
    for name, folder, problems in (("baxter", baxter_folder, baxter_problems()),
                                   ("nightcrawler", nightcrawler_folder, nightcrawler_problems())):
        rob = robot(name)
        library = CompiledLibrary(rob, folder)
        states, inputs = random_states(rob, 5, seed=1)
        goals = states[:, rob.n_joints:2 * rob.n_joints] + 0.3
        references = {f"{p.method}_qp_data": p.qp_data for p in problems}
        references["dynamics"] = rob.symbolic.dynamics
        parameters = {f"{p.method}_qp_data": p.parameters for p in problems}
        for fname, reference in references.items():
            compiled = library.function(fname)
            for k, (x, goal, u) in enumerate(zip(states, goals, inputs)):
                # the parameters at their defaults, then moved within their ranges
                p = parameters[fname].defaults * (1 + 0.3 * k) if fname in parameters else None
                args = (x, u) if fname == "dynamics" else (x, goal, u, p)
                for c_out, ref in zip(compiled(*args), reference.call(list(args))):
                    ref = np.array(ref)
                    np.testing.assert_allclose(c_out, ref, rtol=1e-12,
                                               atol=1e-12 * max(1.0, np.abs(ref).max()))


@pytest.mark.parametrize("method", BAXTER_METHODS)
def test_generated_solver_equals_osqp_python(baxter_folder, method):
    rob = robot("baxter")
    problem = problem_by_method(baxter_problems(), method)
    controller = CompiledMpc(rob, method, baxter_folder)
    x0, u0 = rob.equilibrium()
    states, _ = random_states(rob, 4, seed=2)
    for x in states:
        # Near the start, so the input bounds are active for some states and not for others.
        x = x0 + 0.1 * (x - x0)
        goal = x[rob.n_joints:2 * rob.n_joints] + 0.2
        controller.reset()   # a cold start, like a fresh Python solver; u_prev = u0
        u, status, iterations = controller.step(x, goal)
        reference, reference_iterations = python_solution(problem, x, goal, u0)
        accurate, _ = python_solution(problem, x, goal, u0, eps_abs=1e-12, eps_rel=1e-12,
                                      polishing=True)
        assert status == Status.OK
        # The same algorithm on the same data: equal up to rounding, in as many iterations.
        np.testing.assert_allclose(u, reference, rtol=0, atol=1e-12)
        assert iterations == reference_iterations
        # eps 1e-8 on a problem whose inputs are of order 1: well within 1e-6
        np.testing.assert_allclose(u, accurate, rtol=0, atol=1e-6)


def test_warm_started_steps_follow_the_python_path(baxter_folder):
    """Over a closed loop, each step's input equals a fresh Python solve within the tolerance."""
    rob = robot("baxter")
    plant = Plant(rob)
    x, u_prev = rob.equilibrium()
    goal = x[rob.n_joints:2 * rob.n_joints] + 0.3
    for method in ("perjoint", "coupled"):
        controller = CompiledMpc(rob, method, baxter_folder)
        problem = problem_by_method(baxter_problems(), method)
        x, u_prev = rob.equilibrium()
        for _ in range(30):
            u, status, _ = controller.step(x, goal)
            reference, _ = python_solution(problem, x, goal, u_prev)
            assert status == Status.OK
            np.testing.assert_allclose(u, reference, rtol=0, atol=1e-6)
            u_prev, x = u, plant.step(x, u)


def test_methods_and_robots_do_not_collide(baxter_folder, nightcrawler_folder):
    """Interleaved steps of three solvers of one library and one of another agree with Python."""
    controllers = [(robot("baxter"), m, baxter_problems(), baxter_folder) for m in BAXTER_METHODS]
    controllers.append((robot("nightcrawler"), "coupled", nightcrawler_problems(),
                        nightcrawler_folder))
    loaded = [CompiledMpc(rob, m, folder) for rob, m, _, folder in controllers]
    for step in range(3):
        for controller, (rob, method, problems, _) in zip(loaded, controllers):
            x, u0 = rob.equilibrium()
            x[:rob.n_joints] = 0.2 * (step + 1)
            goal = x[rob.n_joints:2 * rob.n_joints] + 0.1 * (step + 1)
            controller.reset()
            u, status, _ = controller.step(x, goal)
            reference, _ = python_solution(problem_by_method(problems, method), x, goal, u0)
            assert status == Status.OK
            np.testing.assert_allclose(u, reference, rtol=0, atol=1e-9)
    # Only the documented API leaves each shared library (the solvers' and CasADi's names are
    # local): the functions the header declares, among them every method's and each solver's.
    for name, folder in (("baxter", baxter_folder), ("nightcrawler", nightcrawler_folder)):
        shared, _, _ = built_files(folder, name)
        symbols = subprocess.run(["nm", "-D", "--defined-only", str(shared)], capture_output=True,
                                 text=True, check=True).stdout.split("\n")
        names = {line.split()[-1] for line in symbols if line.strip()}
        methods = check_manifest(robot(name), folder)["methods"]
        header = (folder / "include" / "linmpc" / f"linmpc_{name}.h").read_text()
        declared = set(re.findall(r"^[A-Za-z][\w ]*\**\s*\b(linmpc_\w+)\(", header, re.M))
        assert names == declared
        assert {"linmpc_status_string", f"linmpc_{name}_generation_id", f"linmpc_{name}_model_xdot",
                f"linmpc_{name}_info_size"} | {f"linmpc_{name}_{spec['solver']}_status_string"
                                               for spec in methods.values()} \
            | {f"linmpc_{name}_{m}_{f}" for m in methods for f in METHOD_API} <= declared


def test_invalid_state_and_solver_failure_hold_the_last_input(baxter_folder, nightcrawler_folder):
    rob = robot("baxter")
    controller = CompiledMpc(rob, "coupled", baxter_folder)
    x, u0 = rob.equilibrium()
    goal = x[rob.n_joints:2 * rob.n_joints] + 0.2
    u_good, status, _ = controller.step(x, goal)
    assert status == Status.OK and not np.allclose(u_good, u0)
    for bad_x, bad_goal in ((np.where(np.arange(x.size) == 2, np.nan, x), goal),
                            (x, np.where(np.arange(goal.size) == 0, np.inf, goal))):
        u, status, iterations = controller.step(bad_x, bad_goal)
        assert status == Status.INVALID_ARGUMENT and iterations == 0
        np.testing.assert_array_equal(u, u_good)
    with pytest.raises(ValueError, match="shape"):
        controller.step(x[:-1], goal)

    night = robot("nightcrawler")
    capped = CompiledMpc(night, "capped", nightcrawler_folder)
    x, u0 = night.equilibrium()
    u, status, iterations = capped.step(x, x[night.n_joints:2 * night.n_joints] + 0.2)
    assert status == Status.SOLVER_FAILED and iterations == 2
    assert capped.info.solver_status == 7 and capped.info.failed_block == 0   # OSQP_MAX_ITER_REACHED
    np.testing.assert_array_equal(u, u0)


def test_generating_twice_gives_identical_files(baxter_folder, tmp_path):
    """The sources and the manifest written again from new problems equal the generated folder's,
    byte for byte (what is built from them is then the same too); generating left no staging."""
    again = tmp_path / "baxter"
    manifest = write_sources(robot("baxter"), baxter_problems(), again)
    (again / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")

    def sources(folder):
        return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
                if p.is_file() and p.relative_to(folder).parts[0] != "build"}
    first, second = sources(baxter_folder), sources(again)
    assert first.keys() == second.keys()
    assert [name for name in first if first[name] != second[name]] == []
    assert not [p for p in baxter_folder.parent.iterdir() if p.name.endswith(".partial")]


def test_manifest_reuses_a_compatible_folder_and_names_what_differs(baxter_folder, tmp_path):
    rob = robot("baxter")
    original = rob.path.read_text()
    copy = tmp_path / "baxter" / "robot.toml"
    copy.parent.mkdir()

    def changed(old, new, comment=""):
        assert old in original
        copy.write_text(comment + original.replace(old, new))
        return load_robot(copy)

    # a comment, or a parameter the controller takes at run time: the folder is reused, and the
    # controller runs with the file's new value
    assert check_manifest(changed("", "", "# a comment\n"), baxter_folder)["robot"] == "baxter"
    check_manifest(changed("kp = { value = [30.0, 30.0, 15.0]", "kp = { value = [31.0, 30.0, 15.0]"),
                   baxter_folder)
    check_manifest(rob.with_changes(mass_scale=1.1, payload_mass=0.5), baxter_folder)
    # what shapes the code: each field that differs is named
    longer = changed("horizon = 20", "horizon = 22")
    with pytest.raises(GeneratedCodeError, match=r"another code shape: methods\.coupled\.horizon, "
                                                 r"methods\.fixed\.horizon, .*regenerate it with `linmpc generate"):
        CompiledMpc(longer, "coupled", baxter_folder)
    with pytest.raises(GeneratedCodeError, match=r"no generated controller for baxter in .*missing"):
        check_manifest(rob, tmp_path / "nothing")
    assert regenerate_command(rob, default_folder(rob)) == \
        "`make generate ROBOT=baxter` or `linmpc generate baxter`"


def left_in(out_dir):
    """What a generation left in its output folder, but the lock it takes turns on (kept, empty)."""
    return sorted(p.name for p in out_dir.iterdir() if not p.name.endswith(".lock"))


def test_failed_build_leaves_no_loadable_folder(baxter_folder, tmp_path, monkeypatch):
    rob = robot("baxter")
    problems = baxter_problems()[:1]
    monkeypatch.setenv("CFLAGS", "-Werror=this-is-no-gcc-option")
    with pytest.raises(BuildError, match="this-is-no-gcc-option"):
        generate(rob, problems, out_dir=tmp_path / "fresh")
    assert left_in(tmp_path / "fresh") == []
    with pytest.raises(GeneratedCodeError, match="no generated controller"):
        CompiledMpc(rob, "coupled", tmp_path / "fresh" / "baxter")
    # A failed regeneration keeps the previous complete folder as it was.
    kept = tmp_path / "kept"
    shutil.copytree(baxter_folder, kept / "baxter", symlinks=True)
    with pytest.raises(BuildError):
        generate(rob, problems, out_dir=kept)
    assert left_in(kept) == ["baxter"]
    assert check_manifest(rob, kept / "baxter")["methods"].keys() == set(BAXTER_METHODS)


def test_problem_contract_is_checked(tmp_path):
    rob = robot("baxter")
    problem = coupled_problem(rob)
    for change, message in (({"matrices_change": False}, "P depends on qp_data input x"),
                            ({"input_map": np.array([[0, 1, 1]])}, "every one of the 3 inputs"),
                            ({"n_blocks": 2}, "must be a dense")):
        broken = type(problem)(**{**problem.__dict__, **change})
        with pytest.raises(GenerationError, match=message):
            generate(rob, [broken], out_dir=tmp_path)
    assert left_in(tmp_path) == []


def test_c_example_reaches_the_goal(baxter_folder):
    _, _, example = built_files(baxter_folder, "baxter")
    result = subprocess.run([str(example)], capture_output=True, text=True, timeout=120)
    lines = result.stdout.strip().splitlines()
    assert result.returncode == 0, result.stdout + result.stderr
    assert [line.split(":")[0] for line in lines] == list(BAXTER_METHODS)
    assert all(line.endswith("reached the goal") and "0 steps not solved" in line for line in lines)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_c_example_is_clean_under_valgrind(baxter_folder):
    _, _, example = built_files(baxter_folder, "baxter")
    result = subprocess.run(["valgrind", "--error-exitcode=1", "--leak-check=full", str(example)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "ERROR SUMMARY: 0 errors" in result.stderr


@pytest.mark.builds_c
def test_generate_command_with_some_methods_builds_once_from_two_processes(tmp_path):
    """Two `linmpc generate` at once of the same folder: one builds it while the other waits on
    the folder's lock, then finds it up to date; --force builds again."""
    import sys
    command = [sys.executable, "-m", "linmpc.runtime.cli", "generate", "baxter", "--generated-dir",
               str(tmp_path), "--methods", "ct"]
    processes = [subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for _ in range(2)]
    outputs = [p.communicate(timeout=600)[0] for p in processes]
    assert [p.returncode for p in processes] == [0, 0], outputs
    assert sorted("compiled in" in out for out in outputs) == [False, True], outputs
    assert sum("is up to date, not rebuilt" in out for out in outputs) == 1, outputs
    result = CliRunner().invoke(cli, ["generate", "baxter", "--generated-dir", str(tmp_path),
                                      "--methods", "ct", "--force"])
    assert result.exit_code == 0, result.output
    manifest = check_manifest(robot("baxter"), tmp_path / "baxter")
    assert manifest["methods"].keys() == {"ct"} and manifest["cpu_flags"] == ""
    assert "CPU_FLAGS       ?= \n" in (tmp_path / "baxter" / "Makefile").read_text()


@pytest.mark.builds_c
def test_native_generation_is_an_opt_in_recorded_everywhere(tmp_path):
    """--native compiles for this CPU: the Makefile's and CMake's defaults, the manifest and the
    header say so, and the library runs here."""
    result = CliRunner().invoke(cli, ["generate", "baxter", "--generated-dir", str(tmp_path), "--methods",
                                      "ct", "--native"])
    assert result.exit_code == 0, result.output
    folder = tmp_path / "baxter"
    assert check_manifest(robot("baxter"), folder)["cpu_flags"] == "-march=native"
    assert "CPU_FLAGS       ?= -march=native" in (folder / "Makefile").read_text()
    assert 'set(LINMPC_CPU_FLAGS "-march=native"' in (folder / "CMakeLists.txt").read_text()
    assert "Built for one CPU (-march=native)" in (folder / "include" / "linmpc" / "linmpc_baxter.h").read_text()
    x, _ = robot("baxter").equilibrium()
    _, status, _ = CompiledMpc(robot("baxter"), "ct", folder).step(x, robot("baxter").q_start + 0.1)
    assert status == Status.OK


@pytest.mark.builds_c
def test_generate_command(tmp_path, monkeypatch):
    monkeypatch.setattr(linmpc.codegen.mpc, "build_problems", lambda rob, methods: baxter_problems()[:1])
    result = CliRunner().invoke(cli, ["generate", "baxter", "--generated-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert f"baxter: coupled in {tmp_path / 'baxter'}" in result.stdout
    assert check_manifest(robot("baxter"), tmp_path / "baxter")["methods"].keys() == {"coupled"}
    # --out, the option's former name, names the same folder: found up to date, not rebuilt
    library_file = built_files(tmp_path / "baxter", "baxter")[0]
    built = library_file.stat().st_mtime_ns
    again = CliRunner().invoke(cli, ["generate", "baxter", "--out", str(tmp_path)])
    assert again.exit_code == 0, again.output
    assert f"baxter: coupled in {tmp_path / 'baxter'}" in again.stdout
    assert library_file.stat().st_mtime_ns == built



def test_an_up_to_date_folder_is_reused_and_one_whose_shape_changed_is_rebuilt(tmp_path, caplog,
                                                                                 library):
    """generate(reuse=True) keeps a folder whose code shape, problems, build environment, sources
    and build all fit, and generates it again when one does not, saying which; the test cache's
    library fixture keys a folder on the same digests."""
    import logging
    caplog.set_level(logging.INFO, logger="linmpc.codegen.generate")
    rob = robot("baxter")
    problems = [coupled_problem(rob, horizon=3)]
    folder = generate(rob, problems, out_dir=tmp_path, reuse=True)
    shared = built_files(folder, "baxter")[0]
    built = shared.stat().st_mtime_ns

    def again(new_problems, expected):
        caplog.clear()
        assert generate(rob, new_problems, out_dir=tmp_path, reuse=True) == folder
        assert expected in caplog.text, caplog.text

    again(problems, "is up to date, not rebuilt")
    again([coupled_problem(rob, horizon=3)], "is up to date, not rebuilt")   # built anew, the same
    assert shared.stat().st_mtime_ns == built
    again([coupled_problem(rob, horizon=4)], "(its problems_digest differs)")
    assert check_manifest(rob, folder)["methods"]["coupled"]["horizon"] == 4
    source = folder / "src" / "linmpc_baxter.c"
    source.write_text(source.read_text() + "/* edited */\n")
    again([coupled_problem(rob, horizon=4)], "(its sources were altered)")
    assert "edited" not in source.read_text()
    shared.unlink()
    again([coupled_problem(rob, horizon=4)], "(liblinmpc_baxter.so not built)")
    assert shared.is_file()
    # the fixture: the same problems give the same folder, other problems another
    first = library(rob, problems)
    assert library(rob, [coupled_problem(rob, horizon=3)]) == first
    assert library(rob, [coupled_problem(rob, horizon=4)]) != first
