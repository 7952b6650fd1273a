"""Reliability: the generated C under AddressSanitizer + UBSan and valgrind, bad input wherever a
user gives it, injected solver faults and a short long run.

The memory and long-run tests use baxter's real problems on every solver backend (conftest's
baxter_every_backend, shared with test_generated.py); the fault and injection tests use the small
stand-ins of tests/codegen_problems.py.
"""
import dataclasses
import os
import re
import shutil
import subprocess
from pathlib import Path
from xml.sax.saxutils import quoteattr

import casadi as ca
import numpy as np
import pytest
from click.testing import CliRunner

import linmpc
from linmpc.codegen.generate import generate
from linmpc.codegen.render import EXAMPLE_DURATION_S
from linmpc.codegen.solvers.daqp import DAQP
from linmpc.runtime.cli import cli
from linmpc.runtime.compiled import CompiledMpc, GeneratedCodeError, Status
from linmpc.runtime.controller import Controller, checked_step_arguments
from linmpc.runtime.longrun import run_longrun
from linmpc.codegen.robot_file import REPO_ROOT, RobotFileError

from codegen_problems import coupled_problem, per_joint_problem
from conftest import robot

SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}
FUZZ_STEPS_ASAN = 600       # per method: each status code occurs many times whatever the draws (see the test; 0.4 s per 150 under ASan)
FUZZ_STEPS_VALGRIND = 25    # valgrind runs the steps some 30x slower than ASan
OSQP_MAX_ITER_REACHED = 7
OSQP_DATA_VALIDATION_ERROR = 1


@pytest.fixture(scope="module")
def baxter_real(baxter_every_backend):
    """baxter's library with every solver backend, so the fuzz and the sanitizers cover each."""
    return baxter_every_backend[0]


def make(folder, target):
    result = subprocess.run(["make", "-C", str(folder), "-j2", target], capture_output=True,
                            text=True)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]


def run(command, timeout=300, **env):
    return subprocess.run([str(c) for c in command], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **env})


def fuzz_counts(stdout):
    """Per method, the number of steps of each status the fuzz driver printed."""
    counts = {}
    for method, ok, invalid, data, solver, time_limit in re.findall(
            r"^(\w+): \d+ steps, \d+ resets: (\d+) ok, (\d+) invalid argument, (\d+) qp data "
            r"failed, (\d+) solver failed, (\d+) time limit$", stdout, re.M):
        counts[method] = [int(ok), int(invalid), int(data), int(solver), int(time_limit)]
    return counts


# --- the generated C: memory safety -----------------------------------------------------------

@pytest.fixture(scope="module")
def sanitized(baxter_real):
    make(baxter_real, "sanitize")
    return baxter_real / "build" / "sanitize"


@pytest.mark.slow
def test_fuzz_driver_is_clean_under_asan_and_ubsan(sanitized):
    result = run([sanitized / "fuzz_main", FUZZ_STEPS_ASAN, 3], **SANITIZER_ENV)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert "0 violations" in result.stdout and "runtime error" not in result.stderr
    counts = fuzz_counts(result.stdout)
    assert sorted(counts) == ["ct", "ct_riccati", "fs", "fs_hpipm", "fs_osqp", "ts", "ts_riccati"]
    # Every status code, both failure paths included, was exercised: each method's ok, invalid,
    # QP data failures and time limits (budgets spent before the solve); solver failures, which
    # DAQP's exact solves make rare on random states, by some method (the fault tests below fail
    # each backend's solver on purpose).
    assert all(min(c[:3] + c[4:]) > 0 for c in counts.values()), counts
    assert sum(c[3] for c in counts.values()) > 0, counts


@pytest.mark.slow
def test_fuzz_driver_is_clean_in_the_portable_instruction_set(sanitized):
    """The test above runs the loops built for the fastest instruction set this CPU runs; the
    portable build's, forced, are clean on the same fuzz."""
    result = run([sanitized / "fuzz_main", FUZZ_STEPS_ASAN // 4, 3], LINMPC_ISA="portable",
                 **SANITIZER_ENV)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert "0 violations" in result.stdout and "runtime error" not in result.stderr
    assert sorted(fuzz_counts(result.stdout)) == ["ct", "ct_riccati", "fs", "fs_hpipm", "fs_osqp", "ts", "ts_riccati"]


@pytest.mark.slow
def test_c_example_is_clean_under_asan_and_ubsan(sanitized, baxter_every_backend):
    # no time budget: the sanitizers slow OSQP's steps past 0.8 dt
    result = run([sanitized / "example_main", EXAMPLE_DURATION_S, "inf"], **SANITIZER_ENV)
    assert result.returncode == 0, result.stdout + result.stderr[-4000:]
    assert result.stdout.count("reached the goal") == len(baxter_every_backend[1])   # every method


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_fuzz_driver_is_clean_under_valgrind(baxter_real):
    folder = baxter_real
    make(folder, "fuzz")
    result = run(["valgrind", "--error-exitcode=1", "--leak-check=full",
                  folder / "build" / "fuzz_main", FUZZ_STEPS_VALGRIND, 5])
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert "ERROR SUMMARY: 0 errors" in result.stderr and "0 violations" in result.stdout


# --- solver faults --------------------------------------------------------------------------

CROSS_ABOVE, POISON_BELOW = 100.0, -100.0   # joint 0's velocity that switches a fault on


def with_faults(problem, method, block=0):
    """The problem with two faults switched on by the state's first entry (qd of joint 0):
    above CROSS_ABOVE, block ``block``'s first lower bound exceeds its upper bound; below
    POISON_BELOW, the linear cost holds a NaN."""
    f = problem.qp_data
    args = [ca.SX.sym(f.name_in(i), f.size1_in(i)) for i in range(f.n_in())]
    P, q, A, l, u = f(*args)
    qd0 = args[0][0]
    row = block * problem.n_constraints
    l[row] = ca.if_else(qd0 > CROSS_ABOVE, u[row] + 1, l[row])
    q = q + ca.if_else(qd0 < POISON_BELOW, float("nan"), 0)
    qp_data = ca.Function(f"{method}_qp_data", args, [P, q, A, l, u], f.name_in(), f.name_out())
    return type(problem)(**{**problem.__dict__, "method": method, "qp_data": qp_data})


def on_daqp(problem):
    return dataclasses.replace(problem, solver="daqp", solver_settings=DAQP.settings({}, "test"))


@pytest.fixture(scope="module")
def faults_folder(library):
    rob = robot("baxter")
    coupled, fixed = coupled_problem(rob), coupled_problem(rob, matrices_change=False)
    problems = [with_faults(coupled, "faulty"), coupled_problem(rob, "twin"),
                with_faults(fixed, "faulty_fixed"),
                coupled_problem(rob, "twin_fixed", matrices_change=False),
                with_faults(per_joint_problem(rob), "faulty_perjoint", block=1),
                with_faults(on_daqp(per_joint_problem(rob)), "faulty_daqp", block=1),
                on_daqp(per_joint_problem(rob, "twin_daqp")),
                coupled_problem(rob, "capped", settings={"max_iter": 1})]
    return library(rob, problems)


def good_states(rob, count):
    x0, _ = rob.equilibrium()
    rng = np.random.default_rng(4)
    states = np.tile(x0, (count, 1))
    states[:, :rob.n_joints] = rng.uniform(-0.5, 0.5, (count, rob.n_joints))
    return states


@pytest.mark.parametrize("faulty,twin", [("faulty", "twin"), ("faulty_fixed", "twin_fixed")])
def test_faults_hold_the_last_input_and_the_next_good_step_recovers(faults_folder, faulty, twin):
    """The faulty method steps good, crossed-bounds, good, NaN-data, good states; its twin (the
    same QPs without fault switches) only the good ones. Each fault holds the last good input
    with its status; each good step after one gives the twin's input."""
    rob = robot("baxter")
    controller, reference = CompiledMpc(rob, faulty, faults_folder), CompiledMpc(rob, twin, faults_folder)
    goal = rob.q_start + 0.2
    states = good_states(rob, 3)
    crossed, poisoned = states[0].copy(), states[0].copy()
    crossed[0], poisoned[0] = 2 * CROSS_ABOVE, 2 * POISON_BELOW
    u_last = None
    for k, x in enumerate(states):
        u, status, _ = controller.step(x, goal)
        u_twin, twin_status, _ = reference.step(x, goal)
        assert status == twin_status == Status.OK
        # eps 1e-8 on both; the warm starts differ after a fault
        np.testing.assert_allclose(u, u_twin, rtol=0, atol=1e-6)
        u_last = u
        if k == 0:
            u, status, iterations = controller.step(crossed, goal)
            assert status == Status.SOLVER_FAILED and iterations == 0
            assert controller.info.solver_error == OSQP_DATA_VALIDATION_ERROR
            assert controller.info.failed_block == 0
        elif k == 1:
            u, status, iterations = controller.step(poisoned, goal)
            assert status == Status.QP_DATA_FAILED and iterations == 0
            assert controller.info.failed_block == -1
        else:
            continue
        np.testing.assert_array_equal(u, u_last)


def test_daqp_faults_hold_the_last_input_and_the_next_good_step_recovers(faults_folder):
    """DAQP's failure paths: crossed bounds in block 1 (after block 0 solved) fail the step at that
    block with DAQP's infeasibility code and hold every input; NaN data is a QP data failure; the
    good steps after each equal a twin that never failed."""
    rob = robot("baxter")
    controller = CompiledMpc(rob, "faulty_daqp", faults_folder)
    twin = CompiledMpc(rob, "twin_daqp", faults_folder)
    assert controller.solver == twin.solver == "daqp"
    goal = rob.q_start + 0.2
    states = good_states(rob, 3)
    for k, x in enumerate(states):
        u, status, _ = controller.step(x, goal)
        u_twin, twin_status, _ = twin.step(x, goal)
        assert status == twin_status == Status.OK
        np.testing.assert_allclose(u, u_twin, rtol=0, atol=1e-12)
        bad = x.copy()
        bad[0] = 2 * (CROSS_ABOVE if k == 0 else POISON_BELOW)
        if k == 2:
            break
        u_held, status, _ = controller.step(bad, goal)
        if k == 0:
            assert status == Status.SOLVER_FAILED and controller.info.failed_block == 1
            assert controller.info.solver_error < 0 or controller.info.solver_status < 0
            assert "daqp status" in controller.solver_status_text()
        else:
            assert status == Status.QP_DATA_FAILED and controller.info.failed_block == -1
        np.testing.assert_array_equal(u_held, u)


def test_a_failed_block_holds_every_input(faults_folder):
    """Block 1 of the per-joint problem fails after block 0 solved: none of block 0's new inputs
    leak out; the next good step solves every block."""
    rob = robot("baxter")
    controller = CompiledMpc(rob, "faulty_perjoint", faults_folder)
    goal = rob.q_start + 0.2
    x = good_states(rob, 1)[0]
    u_good, status, _ = controller.step(x, goal)
    assert status == Status.OK
    crossed = x.copy()
    crossed[0] = 2 * CROSS_ABOVE
    u, status, iterations = controller.step(crossed, rob.q_start - 0.2)
    assert status == Status.SOLVER_FAILED and controller.info.failed_block == 1
    assert iterations > 0   # block 0 was solved
    np.testing.assert_array_equal(u, u_good)
    u, status, _ = controller.step(x, rob.q_start - 0.2)
    assert status == Status.OK and np.all(np.abs(u - u_good) > 1e-3)


def test_iteration_limit_is_a_held_step(faults_folder):
    """max_iter = 1 never solves: every step is a solver failure at OSQP's iteration limit that
    repeats the equilibrium input (the method never had a solution), and the other methods of
    the library, stepped in between, are not disturbed."""
    rob = robot("baxter")
    capped, twin = CompiledMpc(rob, "capped", faults_folder), CompiledMpc(rob, "twin", faults_folder)
    _, u0 = rob.equilibrium()
    goal = rob.q_start + 0.2
    for x in good_states(rob, 3):
        u, status, iterations = capped.step(x, goal)
        assert status == Status.SOLVER_FAILED and iterations == 1
        assert capped.info.solver_status == OSQP_MAX_ITER_REACHED and capped.info.failed_block == 0
        np.testing.assert_array_equal(u, u0)
        assert twin.step(x, goal)[1] == Status.OK


# --- bad input: robot files -----------------------------------------------------------------

INJECTION = 'a*/ x"; system("rm -rf /"); /*'


def write_robot(folder: Path, joints, description="two joints", free=None, locked=""):
    """A robot folder with its own URDF: a chain of (name, type) joints about z and y."""
    folder.mkdir(parents=True)
    links = "".join(f"""
  <link name="link{i}">
    <inertial><origin xyz="0 0 0.1"/><mass value="1.0"/>
      <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>""" for i in range(len(joints) + 1))
    chain = "".join(f"""
  <joint name={quoteattr(name)} type="{kind}">
    <parent link="link{i}"/><child link="link{i + 1}"/><origin xyz="0 0 0.2"/>
    <axis xyz="{'0 0 1' if i % 2 == 0 else '0 1 0'}"/>
    <limit lower="-2" upper="2" effort="50" velocity="5"/>
  </joint>""" for i, (name, kind) in enumerate(joints))
    (folder / "arm.urdf").write_text(f'<robot name="arm">{links}{chain}\n</robot>\n')
    free = [name for name, _ in joints] if free is None else free
    names = ", ".join("'" + name + "'" for name in free)   # TOML literal strings
    n = len(free)
    (folder / "robot.toml").write_text(f"""name = "{folder.name}"
description = '{description}'
model = "impedance"
[urdf]
path = "arm.urdf"
[joints]
free = [{names}]
[joints.locked]
{locked}
[parameters]
dt = {{ value = 0.005, unit = "s", source = "test" }}
kp = {{ value = 20.0, unit = "N*m/rad", source = "test" }}
kd = {{ value = 1.0, unit = "N*m*s/rad", source = "test" }}
[start]
q = {{ value = {[0.1] * n}, unit = "rad", source = "test" }}
""")
    return folder


@pytest.mark.parametrize("joints,free,locked,message", [
    ([("j1", "revolute"), ("j2", "prismatic")], None, "",
     "joint 'j2' \\(JointModelP.\\) is not a revolute joint"),
    ([("j1", "revolute"), ("j2", "continuous")], None, "",
     "names 'j2', a continuous joint of arm.urdf: give its range in \\[joints.continuous\\]"),
    ([("j1", "revolute"), ("j2", "continuous")], ["j1"],
     'j2 = { value = 4.0, unit = "rad", source = "test" }',
     "is 4 rad, outside the URDF joint limits \\[-3.14159, 3.14159\\]"),
    ([("j1", "revolute"), ("j2", "fixed")], None, "", "names 'j2', which is not a joint"),
    ([("j1", "revolute"), ("j2", "revolute")], ["j1"],
     'j2 = { value = 2.5, unit = "rad", source = "test" }', "outside the URDF joint limits \\[-2, 2\\]"),
])
def test_unsupported_joints_are_named(tmp_path, joints, free, locked, message):
    folder = write_robot(tmp_path / "arm", joints, free=free, locked=locked)
    with pytest.raises(RobotFileError, match=message):
        linmpc.load_robot(folder)


def code_outside_comments_and_strings(text: str) -> str:
    """C text with comments, string and character literals removed (what the compiler parses)."""
    token = re.compile(r'/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'', re.S)
    return token.sub(" ", text)


@pytest.mark.builds_c
def test_names_from_user_files_cannot_inject_c(tmp_path):
    """URDF joint names and the robot's description with comment ends, quotes and C code in
    them: the library builds, and no byte of them reaches the compiler outside a comment."""
    folder = write_robot(tmp_path / "robots" / "evil", [(INJECTION, "revolute"), ("j2 */", "revolute")],
                         description=INJECTION)
    rob = linmpc.load_robot(folder)
    assert rob.joint_names[0] == INJECTION
    generated = generate(rob, [coupled_problem(rob, horizon=3)], out_dir=tmp_path / "out")
    make(generated, "fuzz")
    sources = [p for p in generated.rglob("*") if p.suffix in (".c", ".h")
               and p.relative_to(generated).parts[0] not in ("osqp", "build")]
    assert len(sources) > 5
    for path in sources:
        code = code_outside_comments_and_strings(path.read_text())
        assert "system" not in code and "rm -rf" not in code, path
    header = (generated / "include" / "linmpc" / "linmpc_evil.h").read_text()
    assert "(a* / x\"; system(\"rm -rf /\"); / *)" in header


def test_no_shell_commands():
    """linmpc runs programs with argument lists only: nothing a user names can reach a shell."""
    pattern = re.compile(r"shell\s*=\s*True|os\.system\(|os\.popen\(|subprocess\.getoutput")
    sources = [p for folder in ("codegen", "runtime", "linmpc") for p in (REPO_ROOT / folder).rglob("*.py")]
    assert sources
    assert [str(p) for p in sources if pattern.search(p.read_text())] == []


# --- bad input: the command line ------------------------------------------------------------

@pytest.mark.parametrize("arguments,message", [
    (["generate", "nosuch"], "unknown robot 'nosuch'"),
    (["longrun", "nosuch"], "unknown robot 'nosuch'"),
    (["steps", "baxter", "--methods", "ts,xx"], "unknown method(s) xx; choose from ts, fs, ct"),
    (["steps", "baxter", "--methods", ","], "unknown method(s) (none)"),
    (["generate", "baxter", "--methods", "ct,xx"], "unknown method(s) xx; choose from ts, fs, ct"),
    (["longrun", "baxter", "--steps", "0"], "0 is not in the range x>=1"),
    (["longrun", "baxter", "--steps", "many"], "'many' is not a valid integer"),
    (["longrun", "baxter", "--seed", "-1"], "-1 is not in the range x>=0"),
    (["simulate", "baxter", "--duration", "0"], "'0' must be positive"),
    (["simulate", "baxter", "--duration", "nan"], "'nan' is not finite"),
    (["steps", "baxter", "--duration", "inf"], "'inf' is not finite"),
    (["simulate", "baxter", "--step-deg", "nan"], "'nan' is not finite"),
    (["accuracy", "baxter", "--dt", "-0.1"], "'-0.1' must be positive"),
])
def test_bad_command_line_arguments_are_usage_errors(arguments, message):
    result = CliRunner().invoke(cli, arguments)
    assert result.exit_code == 2, result.output
    assert message in result.output


def test_longrun_command_names_missing_code_and_methods(baxter_real, tmp_path):
    folder = baxter_real
    result = CliRunner().invoke(cli, ["longrun", "baxter", "--generated-dir", str(tmp_path)])
    assert result.exit_code == 1
    assert "no generated controller for baxter" in result.output and "linmpc generate" in result.output
    result = CliRunner().invoke(cli, ["longrun", "baxter", "--generated-dir", str(folder.parent),
                                      "--methods", "ts,nope"])
    assert result.exit_code == 2
    assert "unknown method(s) nope; the generated library has ct, ct_riccati, fs, fs_hpipm, fs_osqp, ts, ts_riccati" in result.output.replace("\n", " ")


def test_longrun_command_writes_json(baxter_real, tmp_path):
    folder = baxter_real
    result = CliRunner().invoke(cli, ["longrun", "baxter", "--generated-dir", str(folder.parent), "--steps",
                                      "20", "--methods", "ct", "--json", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    assert "baxter ct: 20 steps, 0 held" in result.output
    assert (tmp_path / "r.json").read_text().count('"steps": 20') == 2


def test_longrun_command_fails_when_the_solver_fails(faults_folder):
    """The iteration-capped method holds its input on every step: status 1, the reason on one line."""
    result = CliRunner().invoke(cli, ["longrun", "baxter", "--generated-dir", str(faults_folder.parent),
                                      "--steps", "20", "--methods", "capped"])
    assert result.exit_code == 1, result.output
    assert result.stdout.startswith("baxter capped: 20 steps, 20 held")
    assert result.stderr.strip().splitlines()[-1] == \
        "Error: baxter: capped held its last input (failed solve) on 20 of 20 steps (more than 1 %)"


# --- bad input: the Python step APIs ----------------------------------------------------------

def test_step_arguments_are_checked_by_name():
    """checked_step_arguments, what every Controller.step calls first (both backends): each bad
    argument is named, with the joint and the limit; a goal a hair past a limit is clamped onto it."""
    rob = robot("baxter")
    x, _ = rob.equilibrium()
    goal = rob.q_start
    for bad_x, bad_goal, message in (
            (x[:-1], goal, r"state x must have shape \(6,\), got \(5,\)"),
            (np.zeros(4), goal, r"state x must have shape \(6,\), got \(4,\)"),
            (x[None, :], goal, r"state x must have shape \(6,\), got \(1, 6\)"),
            (x, goal[:2], r"q_goal must have shape \(3,\)"),
            (np.where(np.arange(6) == 4, np.nan, x), goal, r"state x\[4\] \(q of right_s1\) is nan"),
            (np.where(np.arange(6) == 2, np.nan, x), goal, r"state x\[2\] \(qd of right_e0\) is nan"),
            (np.where(np.arange(6) == 0, -np.inf, x), goal, r"state x\[0\] \(qd of right_s0\) is -inf"),
            (x, np.array([np.nan, 0, 0]), r"q_goal\[0\] \(right_s0\) is nan"),
            (x, goal + [3.0, 0, 0], r"q_goal\[0\] \(right_s0\) = 3 rad is above its upper limit"),
            (x, goal + [0, 0, 10], r"q_goal\[2\] \(right_e0\) = 10.8727 rad is above its upper limit "
                                   r"3.05\d* rad \(goals within 1e-05 rad of a limit are taken as on it\)")):
        with pytest.raises(ValueError, match=message):
            checked_step_arguments(rob, bad_x, bad_goal)
    # a goal a few micro-radians past a limit (a limit rounded elsewhere) is on the limit
    near = rob.q_start.copy()
    near[2] = rob.q_upper[2] + 5e-6
    checked_x, checked_goal = checked_step_arguments(rob, list(x), near)
    assert checked_goal[2] == rob.q_upper[2] and np.array_equal(checked_x, x)
    # the Controller calls it before its backend sees the arguments
    with pytest.raises(ValueError, match=r"q_goal must have shape \(3,\)"):
        Controller(rob, "ct", backend="python").step(x, goal[:2])


def test_compiled_step_names_bad_input(faults_folder):
    rob = robot("baxter")
    controller = CompiledMpc(rob, "twin", faults_folder)
    x, u0 = rob.equilibrium()
    goal = rob.q_start
    for bad_x, bad_goal, message in (
            (x[:-1], goal, r"x of shape \(6,\) and goal of shape \(3,\), got \(5,\) and \(3,\)"),
            (x[:, None], goal, r"got \(6, 1\) and \(3,\)"),
            (x, goal + [-10, 0, 10], r"q_goal\[0\] \(right_s0\) = -10 rad is below its lower limit .*; "
                                     r"q_goal\[2\] \(right_e0\) = 10.8727 rad is above"),
            (["a"] * 6, goal, "could not convert string to float")):
        with pytest.raises(ValueError, match=message):
            controller.step(bad_x, bad_goal)
    # Non-finite values are the C step's to report: the last input is held.
    u, status, _ = controller.step(x, np.array([np.inf, 0, 0]))
    assert status == Status.INVALID_ARGUMENT
    np.testing.assert_array_equal(u, u0)
    with pytest.raises(GeneratedCodeError, match="has no method 'ts'; it has capped, faulty, faulty_daqp"):
        CompiledMpc(rob, "ts", faults_folder)
    # a goal a few micro-radians past a limit, clamped by the Controller, is a goal the C solves
    near = rob.q_start.copy()
    near[2] = rob.q_upper[2] + 5e-6
    assert Controller(rob, "twin", folder=faults_folder, generate=False).step(x, near).ok


# --- long runs --------------------------------------------------------------------------------

SHORT_RUN_STEPS = 2000
# The C workspaces are static and the loop preallocates: a leak of 512 bytes a step would show.
RSS_GROWTH_BOUND_KIB = 1024


@pytest.mark.slow
def test_short_long_run(baxter_real):
    folder = baxter_real
    result = run_longrun(robot("baxter"), ["ts", "fs", "ct"], SHORT_RUN_STEPS, seed=1, folder=folder)
    for method, r in result["methods"].items():
        assert r["nonfinite_inputs"] == r["nonfinite_states"] == 0, method
        assert r["held"] == 0 and r["statuses"]["OK"] == SHORT_RUN_STEPS, (method, r["statuses"])
        # every goal but the last (cut short: 0.32 s) held within 0.05 rad over the last 0.2 s
        # of its 1-2 s; CT also misses the third, a 58 deg step it is still 11 deg off after
        # 1.5 s (it was never reached: the last goal, still moving but passing near it at the
        # cut, had counted as reached while only the final error was judged)
        assert r["goals"] == 5
        assert r["goals_reached"] == (3 if method == "ct" else 4), (method, r)
        assert r["rss_growth_kib"] < RSS_GROWTH_BOUND_KIB, (method, r["rss_kib"])
