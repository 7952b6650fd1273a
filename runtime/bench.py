"""``linmpc bench``: the control step's time, per method and robot, against the tools people would
otherwise use, on the same recorded closed-loop data; and its growth with the number of joints.

Per robot: generate its library with the timing functions (``generate_robot(timing=True)``) into
build/bench/, record closed-loop data (the library's TS controller, or the first timed method's,
against the nonlinear plant on the robot's step tests), then, on that data:

- linmpc-c: the generated C step, replayed by a C driver on one core (bench_main.c.j2): full step
  and its phases (QP data, solver update, solve; linearization and discretization timed alone);
- linmpc-python: the same step called from Python through CompiledMpc (the extra is ctypes);
- linmpc-python-casadi: the pure-Python path (CasADi's qp_data + OSQP's Python interface), what
  the Controller does without a generated library;
- the peers of runtime/peers.py, each timed on its solve call alone, on the QPs the C step solved.

u0 accuracy: max |u0 - u0_ref| per step against ``high_accuracy_inputs`` of the same QP, p99 over
the first run's first ``peer_steps`` steps (the transient, the hardest part); every peer, and the
C step's timing used for the ratios against the peers, come from those same steps.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import click
import numpy as np

from linmpc.codegen.build import built_files, compiler, library_name
from linmpc.codegen.linearization import make_linearization
from linmpc.codegen.methods import method_class, method_names
from linmpc.codegen.mpc import build_problem
from linmpc.codegen.paths import work_dir

from .compiled import CompiledLibrary, CompiledMpc, GeneratedCodeError, Status
from .controller import PythonQpSolver, StepResult
from .plant import Plant
from .cli_types import POSITIVE, progress as stderr_progress
from .studies.style import METHOD_COLORS
from linmpc.codegen.robot import load_robot

BENCH_DIR = work_dir("bench")
IMPLS = ("linmpc-c", "linmpc-python", "linmpc-python-casadi", "osqp-python", "casadi-osqp",
         "casadi-daqp", "casadi-hpipm", "cvxpy")
ROW_KEYS = ("robot", "method", "impl", "solver", "median_us", "p99_us", "u0_err_p99", "iters_median")
DEFAULT_ROBOTS = ("baxter", "baxter7", "nightcrawler")
DEFAULT_CHAIN = (2, 3, 4, 6, 8, 10, 12, 14, 17, 20)
# TS's and FS's scalar C (AD through the dynamics, 20 stages of dense 2n x 2n blocks) grows about
# as n^3 and compiles in minutes beyond this many joints (14 joints, FS alone: 525 s, 8 min of it
# gcc on one 2.5 MB file); CT runs the whole chain.
COUPLED_MAX_JOINTS = 8
GENERATE_TIMEOUT_S = 420


@dataclass
class BenchSettings:
    repeats: int = 3            # timed passes of the C driver over the data
    peer_steps: int = 150       # steps the peers, the Python paths and the accuracy run on
    tests: int = 4              # step tests recorded per robot
    duration: float | None = None   # s per test (default: the step tests' own)
    cpu: int | None = None      # the core everything is timed on (default: the last one allowed)
    coupled_max_joints: int = COUPLED_MAX_JOINTS


@dataclass
class Recording:
    x: np.ndarray               # (K, n_states) the states the controller saw
    goal: np.ndarray            # (K, n_joints)
    start: np.ndarray           # (K,) True where a closed-loop run starts


def quantiles(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median_us": 1e6 * float(np.median(v)), "p99_us": 1e6 * float(np.percentile(v, 99))}


# --- one core ------------------------------------------------------------------------------------

def bench_cpu(settings: BenchSettings) -> int:
    return settings.cpu if settings.cpu is not None else max(os.sched_getaffinity(0))


class pinned:
    """This process on one core for the block (the Python-side timings)."""

    def __init__(self, cpu: int):
        self.cpu = cpu

    def __enter__(self):
        self.saved = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {self.cpu})

    def __exit__(self, *exc):
        os.sched_setaffinity(0, self.saved)


# --- generate, record --------------------------------------------------------------------------

def ensure_library(robot, parent: Path, progress, methods=None, solver=None) -> Path:
    """build/bench/<robot>/ with ``methods`` and the timing functions, regenerated only when
    stale or short of a method. ``solver``: every method on that solver (``robot`` must then be
    the file's robot ``with_mpc(solver=solver)``, whose library it is)."""
    folder = parent / robot.name
    methods = list(methods or method_names())
    try:
        manifest = CompiledLibrary(robot, folder).manifest
        kinds = {method_class(m).timing_name for m in methods}
        prefix = library_name(robot.name)
        if set(methods) <= set(manifest["methods"]) and \
                all(f"{prefix}_{k}_zoh" in manifest["functions"] for k in kinds):
            progress(f"{robot.name}: library up to date in {folder}")
            return folder
    except GeneratedCodeError:
        pass
    progress(f"{robot.name}: generating and compiling (timing functions included) ...")
    start = time.perf_counter()
    # A subprocess: a robot that compiles too long is given up on, and the loader of this
    # process never sees an old build of the same path.
    command = [sys.executable, "-c", "from linmpc.runtime.cli import main; main()", "generate",
               str(robot.folder),
               "--generated-dir", str(parent), "--timing", "--methods", ",".join(methods)]
    command += ["--solver", solver] if solver else []
    # Its own process group, so a timeout stops make's compilers too, not only the generator.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    try:
        _, stderr = process.communicate(timeout=GENERATE_TIMEOUT_S)
    except BaseException as err:   # the timeout, Ctrl-C (the group no longer sees it) or any other
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        if isinstance(err, subprocess.TimeoutExpired):
            raise GeneratedCodeError(f"{robot.name}: generation took over {GENERATE_TIMEOUT_S} s") from None
        raise
    if process.returncode != 0:
        raise GeneratedCodeError(f"{robot.name}: generation failed:\n{stderr[-2000:]}")
    progress(f"{robot.name}: generated in {time.perf_counter() - start:.0f} s")
    return folder


class RecordingController:
    """CompiledMpc behind the Controller interface that run_closed_loop drives; it records
    every (x, goal) it is asked for, and where a run starts."""

    def __init__(self, robot, method: str, folder: Path):
        self.robot, self.method = robot, method
        self.mpc = CompiledMpc(robot, method, folder)
        self.implementation = {"backend": "compiled", "solver": self.mpc.solver}
        self.x, self.goal, self.start = [], [], []
        self._new_run = True

    def reset(self):
        self.mpc.reset()
        self._new_run = True

    def step(self, x, goal) -> StepResult:
        self.x.append(np.array(x, dtype=float))
        self.goal.append(np.array(goal, dtype=float))
        self.start.append(self._new_run)
        self._new_run = False
        t = time.perf_counter()
        u, status, iterations = self.mpc.step(x, goal)
        return StepResult(u=u, status=status.name, ok=status == Status.OK, iterations=iterations,
                          time_s=time.perf_counter() - t, compute_s=self.mpc.info.step_s)


def record(robot, folder: Path, settings: BenchSettings, progress, methods) -> Recording:
    """Closed-loop step tests under the first of ``methods`` (TS where timed): the states every
    method is then timed on."""
    from .studies.closed_loop import run_closed_loop
    from .studies.steps import duration_for, step_tests

    method = "ts" if "ts" in methods else methods[0]
    controller = RecordingController(robot, method, folder)
    plant = Plant(robot)
    duration = settings.duration or duration_for(robot)
    for test in step_tests(robot)[:settings.tests]:
        run_closed_loop(controller, plant, test.start, test.goal, duration)
    progress(f"{robot.name}: recorded {len(controller.x)} steps ({method.upper()} in closed loop, "
             f"{settings.tests} step tests of {duration:g} s)")
    return Recording(np.array(controller.x), np.array(controller.goal), np.array(controller.start))


# --- the C driver ------------------------------------------------------------------------------

def build_driver(robot, folder: Path, methods: list[str]) -> Path:
    from linmpc.codegen.generate import _templates
    prefix = library_name(robot.name)
    kind = {m: method_class(m).timing_name for m in methods}
    kinds = sorted(set(kind.values()))
    context = {"robot": robot.name, "ROBOT": robot.name.upper(), "n_states": robot.n_states,
               "n_goal": robot.n_joints, "n_inputs": robot.n_inputs,
               "functions": [f"{prefix}_{k}{suffix}" for k in kinds for suffix in ("", "_zoh")],
               "methods": [{"method": m, "linearization": f"{prefix}_{kind[m]}",
                            "discretization": f"{prefix}_{kind[m]}_zoh"} for m in methods]}
    build = folder / "build"
    source = build / "bench_main.c"
    source.write_text(_templates().get_template("bench_main.c.j2").render(**context))
    _, static, _ = built_files(folder, robot.name)
    driver = build / "bench_main"
    result = subprocess.run([compiler(), "-O2", f"-I{folder / 'include'}", f"-I{folder / 'casadi'}",
                             "-o", str(driver), str(source), str(static), "-lm"],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise GeneratedCodeError(f"bench driver did not compile:\n{result.stderr[-2000:]}")
    return driver


def run_driver(robot, driver: Path, data: Recording, methods, settings: BenchSettings):
    """The driver's JSON, and per method the first pass's (u, step time, iterations) per step."""
    with tempfile.TemporaryDirectory() as scratch:
        data_file, u_file = Path(scratch) / "data.bin", Path(scratch) / "u.bin"
        records = np.hstack([data.x, data.goal, data.start[:, None].astype(float)])
        data_file.write_bytes(np.int64(len(records)).tobytes() + records.astype("<f8").tobytes())
        command = [str(driver), str(data_file), str(settings.repeats), str(u_file)]
        if shutil.which("taskset"):
            command = ["taskset", "-c", str(bench_cpu(settings))] + command
        result = subprocess.run(command, capture_output=True, text=True, check=True)
        per_step = np.fromfile(u_file, dtype="<f8").reshape(len(methods), len(records), -1)
    summary = json.loads(result.stdout)["methods"]
    m = robot.n_inputs
    return summary, {method: (per_step[i, :, :m], per_step[i, :, m], per_step[i, :, m + 1])
                     for i, method in enumerate(methods)}


# --- the Python side and the peers -------------------------------------------------------------

def python_step_times(robot, folder: Path, method: str, data: Recording, cpu: int):
    """CompiledMpc.step from Python over the data (after a warm-up pass): per-step wall time and
    the C step's own time from its info, so their difference is the Python-side cost."""
    mpc = CompiledMpc(robot, method, folder)
    wall, inside = [], []
    with pinned(cpu):
        for timed in (False, True):
            for x, goal, start in zip(data.x, data.goal, data.start):
                if start:
                    mpc.reset()
                t = time.perf_counter()
                mpc.step(x, goal)
                elapsed = time.perf_counter() - t
                if timed:
                    wall.append(elapsed)
                    inside.append(mpc.info.step_s)
    return np.array(wall), np.array(inside)


def peer_problems(robot, problem, u_c: np.ndarray, data: Recording, steps: int, folder: Path):
    """The QP data the C step solved at each of the first ``steps`` steps: (x, goal, u_prev, data)."""
    qp_data = CompiledLibrary(robot, folder).function(f"{problem.method}_qp_data")
    _, u_rest = robot.equilibrium()
    out = []
    for k in range(steps):
        u_prev = u_rest if data.start[k] else u_c[k - 1]
        x, goal = data.x[k], data.goal[k]
        out.append((x, goal, u_prev, [v.ravel() for v in qp_data(x, goal, u_prev, problem.parameters.defaults)]))
    return out


def make_peers(robot, problem, progress):
    from . import peers
    made = [peers.OsqpPython(problem), peers.CasadiConic(problem, "osqp")]
    has_states = len(problem.stages) > 1          # the sparse form: predicted states in z
    for factory, label in ((lambda: peers.CasadiConic(problem, "daqp"), "casadi-daqp"),
                           (lambda: peers.CasadiConic(problem, "hpipm", build_problem(
                                robot, problem.method, "condensed") if has_states else None),
                            "casadi-hpipm"),
                           (lambda: peers.CvxpyOsqp(problem, robot, make_linearization(robot, problem.method)),
                            "cvxpy")):
        try:
            made.append(factory())
        except Exception as err:   # a peer that cannot express the problem is reported, not fatal
            progress(f"  {problem.method}: {label} unavailable ({type(err).__name__}: {err})")
    return made


def time_peer(peer, problem, qps, robot, cpu):
    from .peers import CvxpyOsqp
    lin = make_linearization(robot, problem.method) if isinstance(peer, CvxpyOsqp) else None
    times, u0, iterations, failures = [], [], [], 0
    with pinned(cpu):
        for x, goal, u_prev, qp in qps:
            if lin is not None:
                blocks = lin.evaluate(x, u_prev)
                bounds = [(lo[:len(inputs)], hi[:len(inputs)]) for (_, _, _, lo, hi), inputs
                          in zip(problem.split(qp), problem.input_map)]
                t = time.perf_counter()
                u, it, ok = peer.solve(blocks, x, goal, u_prev, bounds)
            else:
                data = peer.data_for(x, goal, u_prev, qp)
                t = time.perf_counter()
                u, it, ok = peer.solve(data)
            times.append(time.perf_counter() - t)
            u0.append(u)
            iterations.append(it)
            failures += not ok
    return np.array(times), np.array(u0), np.array(iterations), failures


def python_path_times(problem, qps, cpu):
    """The pure-Python step: CasADi's qp_data Function, then OSQP's Python interface."""
    solver = PythonQpSolver(problem)
    times = []
    with pinned(cpu):
        for x, goal, u_prev, _ in qps:
            t = time.perf_counter()
            solver.solve(problem.data(x, goal, u_prev))
            times.append(time.perf_counter() - t)
    return np.array(times)


def u0_errors(u, reference) -> np.ndarray:
    return np.max(np.abs(np.asarray(u) - reference), axis=1)


def p99(values) -> float:
    return float(np.percentile(values, 99))


# --- one robot ---------------------------------------------------------------------------------

def bench_robot(robot, settings: BenchSettings, progress, methods=None, parent: Path = BENCH_DIR,
                peers_too: bool = True) -> list[dict]:
    from .peers import high_accuracy_inputs

    methods = list(methods or method_names())
    folder = ensure_library(robot, parent, progress, methods)
    data = record(robot, folder, settings, progress, methods)
    cpu = bench_cpu(settings)
    driver = build_driver(robot, folder, methods)
    progress(f"{robot.name}: C driver, {settings.repeats} passes over {len(data.x)} steps on core {cpu}")
    summary, per_step = run_driver(robot, driver, data, methods, settings)
    first_run = int(np.argmax(data.start[1:])) + 1 if data.start[1:].any() else len(data.x)
    steps = min(settings.peer_steps, first_run)
    rows, chosen = [], {}
    for method in methods:
        s = summary[method]
        u_c, t_c, it_c = per_step[method]
        problem = build_problem(robot, method)
        chosen[method] = problem.solver
        qps = peer_problems(robot, problem, u_c, data, steps, folder)
        progress(f"  {method}: reference solutions of {steps} QPs (OSQP at 1e-10)")
        reference = np.array([high_accuracy_inputs(problem, q[3]) for q in qps])
        err_c = u0_errors(u_c[:steps], reference)
        c_same_steps = float(np.median(t_c[:steps]))
        phases = {name: {k: s[name][k] for k in ("median_us", "p99_us")}
                  for name in ("qp_data", "update", "solve", "linearization", "discretization")}
        qp_build = s["qp_data"]["median_us"] - s["linearization"]["median_us"] \
            - s["discretization"]["median_us"]
        base = {"robot": robot.name, "method": method, "joints": robot.n_joints}
        rows.append({**base, "impl": "linmpc-c", "solver": problem.solver, "robot_file_solver": True,
                     "median_us": s["step"]["median_us"],
                     "p99_us": s["step"]["p99_us"], "u0_err_p99": p99(err_c),
                     "iters_median": s["iters_median"], "max_us": s["step"]["max_us"],
                     "samples": settings.repeats * len(data.x), "failures": s["failures"],
                     "phases": phases, "qp_build_us": qp_build,
                     "median_us_peer_steps": 1e6 * c_same_steps})
        wall, inside = python_step_times(robot, folder, method, data, cpu)
        rows.append({**base, "impl": "linmpc-python", "solver": problem.solver, **quantiles(wall), "u0_err_p99": p99(err_c),
                     "iters_median": s["iters_median"],
                     "python_overhead_us": 1e6 * float(np.median(wall - inside)),
                     "ratio": float(np.median(wall)) / (1e-6 * s["step"]["median_us"])})
        progress(f"  {method}: C step ({problem.solver}) {s['step']['median_us']:.0f} us median, "
                 f"{s['step']['p99_us']:.0f} us p99, {s['iters_median']:.0f} iterations, "
                 f"u0 error p99 {p99(err_c):.1e}; from Python {1e6 * np.median(wall):.0f} us")
        if not peers_too:
            continue
        times = python_path_times(problem, qps, cpu)
        rows.append({**base, "impl": "linmpc-python-casadi", "solver": "osqp", **quantiles(times),
                     "u0_err_p99": p99(err_c), "iters_median": s["iters_median"],
                     "ratio": float(np.median(times)) / c_same_steps})
        for peer in make_peers(robot, problem, progress):
            times, u0, iterations, failures = time_peer(peer, problem, qps, robot, cpu)
            err = u0_errors(u0, reference)
            rows.append({**base, "impl": peer.name, "solver": peer.solver_name, **quantiles(times),
                         "u0_err_p99": p99(err) if np.all(np.isfinite(err)) else float("nan"),
                         "iters_median": float(np.median(iterations)), "failures": failures,
                         "ratio": float(np.median(times)) / c_same_steps})
            progress(f"  {method}: {peer.name} {1e6 * np.median(times):.0f} us median "
                     f"({rows[-1]['ratio']:.1f}x linmpc-c), u0 error p99 {rows[-1]['u0_err_p99']:.1e}")
    file_medians = {r["method"]: r["median_us"] for r in rows if is_file_solver_row(r)}
    for row in other_solver_rows(robot, settings, progress, chosen, parent, data, steps):
        rows.append({**row, "ratio": row["median_us"] / file_medians[row["method"]]})
    return rows


def is_file_solver_row(row: dict) -> bool:
    """The generated C step with the solver the robot file chose (the bench's linmpc-c)."""
    return row["impl"] == "linmpc-c" and row.get("robot_file_solver", True)


def other_solver_rows(robot, settings, progress, chosen, parent, data, steps):
    """linmpc-c rows of the same steps with every other backend that can solve a method's QP
    (``robot_file_solver`` False): the C step on OSQP where the file chose DAQP, and so on
    (``chosen``: method -> the file's solver). u0 accuracy on the QPs that step itself solved
    (its own last inputs in the rate term)."""
    from linmpc.codegen.solvers import BACKENDS

    from .peers import high_accuracy_inputs
    rows = []
    for name in BACKENDS:
        variant = robot.with_mpc(solver=name)
        problems = {}                 # the methods this backend can solve, not the file's choice
        for method, solver in chosen.items():
            if solver == name:
                continue
            try:
                problems[method] = build_problem(variant, method)
            except ValueError as err:
                progress(f"  {method}: no {name} row ({err})")
        fits = list(problems)
        if not fits:
            continue
        try:
            folder = ensure_library(variant, parent / f"solver-{name}", progress, fits, solver=name)
        except GeneratedCodeError as err:
            progress(f"{robot.name}: no {name} rows ({err})")
            continue
        driver = build_driver(variant, folder, fits)
        summary, per_step = run_driver(variant, driver, data, fits, settings)
        for method in fits:
            s, (u_c, _, _) = summary[method], per_step[method]
            problem = problems[method]
            qps = peer_problems(variant, problem, u_c, data, steps, folder)
            err = u0_errors(u_c[:steps], np.array([high_accuracy_inputs(problem, q[3]) for q in qps]))
            rows.append({"robot": robot.name, "method": method, "joints": robot.n_joints,
                         "impl": "linmpc-c", "solver": name, "robot_file_solver": False,
                         "median_us": s["step"]["median_us"], "p99_us": s["step"]["p99_us"],
                         "u0_err_p99": p99(err), "iters_median": s["iters_median"],
                         "failures": s["failures"]})
            progress(f"  {method}: C step ({name}, not the file's solver) {s['step']['median_us']:.0f} us "
                     f"median, {s['step']['p99_us']:.0f} us p99, u0 error p99 {p99(err):.1e}")
    return rows


# --- scaling -----------------------------------------------------------------------------------

def chain_robots(sizes, parent: Path):
    from .synthetic_chain import write_chain
    return [load_robot(write_chain(parent, n)) for n in sizes]


def fit_scaling(rows: list[dict]) -> dict:
    """Per method, log-log least squares of linmpc-c's median step against joints:
    t = a * n^slope, with the fitted points' spread."""
    fits = {}
    for method in method_names():
        points = sorted((r["joints"], r["median_us"]) for r in rows
                        if r["method"] == method and is_file_solver_row(r))
        if len(points) < 2:
            continue
        n, t = np.log([p[0] for p in points]), np.log([p[1] for p in points])
        slope, intercept = np.polyfit(n, t, 1)
        residual = t - (slope * n + intercept)
        fits[method] = {"slope": float(slope), "a_us": float(math.exp(intercept)),
                        "joints": [p[0] for p in points], "median_us": [p[1] for p in points],
                        "max_log_residual": float(np.max(np.abs(residual)))}
    return fits


def plot_scaling(rows: list[dict], fits: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for method, fit in fits.items():
        n = np.array(fit["joints"], dtype=float)
        ax.plot(n, fit["median_us"], "o-", color=METHOD_COLORS.get(method),
                label=f"{method.upper()} linmpc-c (~n^{fit['slope']:.2f})")
        peer = sorted((r["joints"], r["median_us"]) for r in rows if r["method"] == method
                      and r["impl"] == "osqp-python" and r["joints"] in fit["joints"])
        if peer:
            ax.plot(*zip(*peer), "s--", color=METHOD_COLORS.get(method), alpha=0.5,
                    label=f"{method.upper()} osqp-python (solve only)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("joints (synthetic serial chain)")
    ax.set_ylabel("control step, median (us)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --- report ------------------------------------------------------------------------------------

def _fmt(value, digits=0):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}f}"


def markdown(rows: list[dict], fits: dict, settings: BenchSettings) -> str:
    lines = ["# linmpc benchmark", "",
             f"One core, medians and p99 over {settings.repeats} passes of recorded closed-loop data "
             f"(linmpc-c); peers and Python paths over the first {settings.peer_steps} steps of the "
             "first run, timed on their solve call only. Ratio: median over linmpc-c's median on the "
             "same steps. u0 error: p99 of max|u0 - u0_ref|, u0_ref solved by OSQP at 1e-10. "
             "linmpc-python: the generated step called from Python; linmpc-python-casadi: CasADi's "
             "QP data Function from Python, then OSQP's Python interface. The peers get the QP data "
             "free; casadi-hpipm gets the condensed form of the same MPC (CasADi gives HPIPM one "
             "stage, a dense IPM). linmpc-c rows whose solver is not the robot file's choice time "
             "the same C step generated with that solver instead (ratio against the file's).", "",
             "| robot | method | impl | solver | median (us) | p99 (us) | ratio vs linmpc-c | u0 err p99 (rad) | iterations |",
             "|---|---|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = 1.0 if is_file_solver_row(r) else r.get("ratio")
        lines.append(f"| {r['robot']} | {r['method'].upper()} | {r['impl']} | {r['solver']} | {_fmt(r['median_us'])} | "
                     f"{_fmt(r['p99_us'])} | {_fmt(ratio, 2)} | {r['u0_err_p99']:.1e} | "
                     f"{_fmt(r['iters_median'])} |")
    lines += ["", "## Where linmpc-c's step goes (medians, us)", "",
              "| robot | method | solver | step | QP data | = linearization | + discretization | + QP build | solver update | solver solve | from Python: extra |",
              "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    overhead = {(r["robot"], r["method"]): r.get("python_overhead_us") for r in rows
                if r["impl"] == "linmpc-python"}
    for r in rows:
        if not is_file_solver_row(r):
            continue
        p = r["phases"]
        lines.append(f"| {r['robot']} | {r['method'].upper()} | {r['solver']} | {_fmt(r['median_us'], 1)} | "
                     f"{_fmt(p['qp_data']['median_us'], 1)} | {_fmt(p['linearization']['median_us'], 1)} | "
                     f"{_fmt(p['discretization']['median_us'], 1)} | {_fmt(r['qp_build_us'], 1)} | "
                     f"{_fmt(p['update']['median_us'], 1)} | {_fmt(p['solve']['median_us'], 1)} | "
                     f"{_fmt(overhead.get((r['robot'], r['method'])), 1)} |")
    if fits:
        lines += ["", "## Growth with joints (synthetic chain, linmpc-c median, t = a n^slope)", "",
                  "| method | slope | a (us) | joints | max log residual |", "|---|---:|---:|---|---:|"]
        for method, f in fits.items():
            lines.append(f"| {method.upper()} | {f['slope']:.2f} | {f['a_us']:.2f} | "
                         f"{', '.join(map(str, f['joints']))} | {f['max_log_residual']:.2f} |")
    return "\n".join(lines) + "\n"


def run_bench(robots, chain_sizes, settings: BenchSettings, out: Path, json_file: Path | None,
              progress: Callable[[str], None] = stderr_progress, work: Path = BENCH_DIR) -> dict:
    from .studies.output import write_json
    start = time.perf_counter()
    rows, skipped = [], {}
    for name in robots:
        robot = load_robot(name)
        try:
            rows += bench_robot(robot, settings, progress, parent=work)
        except GeneratedCodeError as err:
            skipped[robot.name] = str(err).splitlines()[0]
            progress(f"{robot.name}: skipped ({skipped[robot.name]})")
    chain_rows = []
    if chain_sizes:
        for robot in chain_robots(chain_sizes, work / "robots"):
            methods = [m for m in method_names()
                       if m == "ct" or robot.n_joints <= settings.coupled_max_joints]
            progress(f"--- {robot.name}: {', '.join(methods)} ({time.perf_counter() - start:.0f} s so far)")
            try:
                chain_rows += bench_robot(robot, settings, progress, methods=methods, parent=work,
                                          peers_too=robot.n_joints in (min(chain_sizes), 7)
                                          or robot.n_joints == max(chain_sizes))
            except GeneratedCodeError as err:
                skipped[robot.name] = str(err).splitlines()[0]
                progress(f"{robot.name}: skipped ({skipped[robot.name]})")
    all_rows = rows + chain_rows
    fits = fit_scaling(chain_rows)
    result = {"rows": all_rows, "scaling": fits, "skipped": skipped,
              "settings": {**settings.__dict__, "cpu": bench_cpu(settings)},
              "seconds": time.perf_counter() - start}
    out.mkdir(parents=True, exist_ok=True)
    json_file = json_file or out / "bench.json"
    write_json(json_file, result)
    (out / "bench.md").write_text(markdown(all_rows, fits, settings))
    if fits:
        plot_scaling(chain_rows, fits, out / "bench_scaling.png")
    progress(f"wrote {json_file}, {out / 'bench.md'}"
             f"{', ' + str(out / 'bench_scaling.png') if fits else ''} "
             f"({time.perf_counter() - start:.0f} s)")
    return result


def missing(result: dict) -> list[str]:
    """What the benchmark left out, one phrase each: the robots it skipped and, where the peers
    ran, every implementation without a row (a peer that could not run)."""
    reasons = [f"{name} skipped ({why})" for name, why in result["skipped"].items()]
    present: dict[tuple[str, str], set] = {}
    for row in result["rows"]:
        present.setdefault((row["robot"], row["method"]), set()).add(row["impl"])
    absent: dict[tuple[str, str], list[str]] = {}
    for (robot, method), impls in present.items():
        if "linmpc-python-casadi" in impls:          # the peers were run for this robot
            for impl in IMPLS:
                if impl not in impls:
                    absent.setdefault((robot, impl), []).append(method)
    reasons += [f"no {impl} rows for {robot} {', '.join(methods)}"
                for (robot, impl), methods in absent.items()]
    return reasons


def _ints(ctx, param, value):
    try:
        return [int(v) for v in value.split(",") if v.strip()] if value else []
    except ValueError:
        raise click.BadParameter(f"expected comma-separated integers, got {value!r}") from None


@click.command("bench")
@click.option("--robots", default=",".join(DEFAULT_ROBOTS), show_default=True,
              help="Comma-separated robots (names under robots/ or folders); '' for none.")
@click.option("--chain", "chain_sizes", default=",".join(map(str, DEFAULT_CHAIN)), show_default=True,
              callback=_ints, help="Joint counts of the synthetic chain for the scaling fit; '' for none.")
@click.option("--json", "json_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write every row, the scaling fit and the settings here  [default: OUT/bench.json]")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("results"),
              show_default=True, help="Folder for bench.json, bench.md, bench_scaling.png.")
@click.option("--repeats", type=click.IntRange(min=1), default=BenchSettings.repeats, show_default=True,
              help="Timed passes of the C driver over the recorded data.")
@click.option("--peer-steps", type=click.IntRange(min=2), default=BenchSettings.peer_steps,
              show_default=True, help="Steps the peers, the Python paths and the u0 accuracy run on.")
@click.option("--tests", type=click.IntRange(min=1), default=BenchSettings.tests, show_default=True,
              help="Closed-loop step tests recorded per robot.")
@click.option("--duration", type=POSITIVE, default=None,
              help="Simulated time per step test, s [default: the robot's step-test duration].")
@click.option("--work", type=click.Path(file_okay=False, path_type=Path), default=BENCH_DIR,
              show_default=True, help="Generated libraries and chain robots, kept between runs.")
def bench_command(robots, chain_sizes, json_file, out, repeats, peer_steps, tests, duration, work):
    """Time every method's step (generated C, Python, peers) on recorded closed-loop data.

    Exits with status 1, what is missing on one line, if a robot was skipped or a peer could not
    run (the progress lines on stderr say why); the results it has are written first.
    """
    settings = BenchSettings(repeats=repeats, peer_steps=peer_steps, tests=tests, duration=duration)
    result = run_bench([r for r in robots.split(",") if r.strip()], chain_sizes, settings, out,
                       json_file, work=work)
    reasons = missing(result)
    if reasons:
        raise click.ClickException("incomplete benchmark: " + "; ".join(reasons))
