"""``linmpc bench``: the control step's time, per method and robot, against the tools people would
otherwise use, on the same recorded closed-loop data; and its growth with the number of joints
(the synthetic chain) and with the horizon (robots/bench-horizons, runtime/bench/horizons.py).

Per robot: generate its library with the timing functions (``generate_robot(timing=True)``) into
build/bench/, record closed-loop data (the library's TS controller, or the first timed method's,
against the nonlinear plant on the robot's step tests), then, on that data:

- linmpc-c: the generated C step, replayed by a C driver on one core (bench_main.c.j2): full step
  and its phases (QP data, solver update, solve; linearization and discretization timed alone);
- linmpc-python: the same step called from Python through CompiledMpc (the extra is ctypes);
- linmpc-python-casadi: the pure-Python path (CasADi's qp_data + OSQP's Python interface), what
  the Controller does without a generated library;
- the peers of runtime/peers.py, each timed on its solve call alone, on the QPs the C step solved.

u0 accuracy: max |u0 - u0_ref| per step against ``high_accuracy_inputs`` of the same MPC (in the
form the file's Python oracle solves, ``reference_inputs``), p99 over
the first run's first ``peer_steps`` steps (the transient, the hardest part) where that reference
solved (the others are counted in ``unreferenced_steps``); every peer, and the
C step's timing used for the ratios against the peers, come from those same steps.
"""
from __future__ import annotations

import datetime
import importlib.util
import os
import platform

import time
from pathlib import Path
from typing import Callable

import click
import numpy as np

from linmpc.codegen.methods import method_class, methods_for
from linmpc.codegen.mpc import build_problem
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.codegen.robot_file import RobotFileError

from ..compiled import GeneratedCodeError
from ..cli_types import POSITIVE, progress as stderr_progress, json_option
from ..studies.study_settings import robots_for
from .common import (BENCH_DIR, COUPLED_MAX_JOINTS, BenchSettings, DEFAULT_CHAIN, DEFAULT_HORIZONS, PEER_MODULES, PEERS,
                     bench_cpu, is_file_solver_row, p99, quantiles, referenced, solved_u0_error, u0_errors)
from .drive import build_driver, run_driver
from .horizons import fit_horizons, horizon_problem, horizon_robot
from .peer_runs import make_peers, peer_problems, python_path_times, python_step_times, time_peer
from .record import ensure_library, record
from .report import markdown, missing
from .scaling import chain_robots, fit_scaling, plot_scaling
from linmpc.codegen.robot import load_robot


def reference_inputs(robot, problem, qps) -> tuple[np.ndarray, str]:
    """u0 of each recorded QP by OSQP at 1e-10 (NaN where it did not solve), in the form the
    file's Python oracle solves (``python_formulation``: the same MPC, where OSQP converges;
    Nightcrawler's sparse form takes it hundreds of iterations), and that form's name."""
    from ..peers import high_accuracy_inputs
    form = MpcSettings.from_robot(robot, problem.method).python_formulation or problem.formulation
    if form == problem.formulation:
        return np.array([high_accuracy_inputs(problem, q[3]) for q in qps]), form
    oracle = build_problem(robot, problem.method, form)
    return np.array([high_accuracy_inputs(oracle, oracle.data(*q[:3])) for q in qps]), form


def bench_robot(robot, settings: BenchSettings, progress, methods=None, parent: Path = BENCH_DIR,
                peers_too: bool = True, other_solvers: bool = True) -> list[dict]:
    methods = list(methods or methods_for(robot))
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
        record_c = per_step[method]
        problem = build_problem(robot, method)
        chosen[method] = problem.solver
        qps = peer_problems(robot, problem, record_c.u, data, steps)
        reference, form = reference_inputs(robot, problem, qps)
        progress(f"  {method}: reference solutions of {steps} QPs (OSQP at 1e-10, {form} form)")
        accuracy = solved_u0_error(record_c, reference, steps)
        c_same_steps = float(np.median(record_c.step_s[:steps]))
        phases = {name: {k: s[name][k] for k in ("median_us", "p99_us")}
                  for name in ("qp_data", "update", "solve", "linearization", "discretization")}
        qp_build = s["qp_data"]["median_us"] - s["linearization"]["median_us"] \
            - s["discretization"]["median_us"]
        base = {"robot": robot.name, "method": method, "joints": robot.n_joints, "horizon": problem.horizon}
        rows.append({**base, "impl": "linmpc-c", "solver": problem.solver, "isa": s["isa"], "robot_file_solver": True,
                     "median_us": s["step"]["median_us"],
                     "p99_us": s["step"]["p99_us"], **accuracy,
                     "p99_best_pass_us": s["step_best_pass"]["p99_us"],
                     "iters_median": s["iters_median"], "max_us": s["step"]["max_us"],
                     "samples": settings.repeats * len(data.x), "failures": s["failures"],
                     "time_limited": s["time_limited"],
                     "phases": phases, "qp_build_us": qp_build,
                     "median_us_peer_steps": 1e6 * c_same_steps})
        wall, inside, isa = python_step_times(robot, folder, method, data, cpu)
        rows.append({**base, "impl": "linmpc-python", "solver": problem.solver, "isa": isa,
                     **quantiles(wall), **accuracy,
                     "iters_median": s["iters_median"],
                     "python_overhead_us": 1e6 * float(np.median(wall - inside)),
                     "ratio": float(np.median(wall)) / (1e-6 * s["step"]["median_us"])})
        progress(f"  {method}: C step ({problem.solver}, {s['isa']}) {s['step']['median_us']:.0f} us median, "
                 f"{s['step']['p99_us']:.0f} us p99 ({s['step_best_pass']['p99_us']:.0f} over each "
                 f"step's best pass), {s['iters_median']:.0f} iterations, "
                 f"u0 error p99 {accuracy['u0_err_p99']:.1e} ({accuracy['held_steps']} held, "
                 f"{accuracy['unreferenced_steps']} without a reference); "
                 f"from Python {1e6 * np.median(wall):.0f} us")
        if not peers_too:
            continue
        times = python_path_times(problem, qps, cpu)
        rows.append({**base, "impl": "linmpc-python-casadi", "solver": "osqp", **quantiles(times),
                     **accuracy, "iters_median": s["iters_median"],
                     "ratio": float(np.median(times)) / c_same_steps})
        for peer in make_peers(robot, problem, progress, parent / "cvxpygen", settings.peers):
            times, u0, iterations, failures = time_peer(peer, problem, qps, robot, cpu)
            known = referenced(reference)
            err = u0_errors(u0[known], reference[known])
            rows.append({**base, "impl": peer.name, "solver": peer.solver_name, **quantiles(times),
                         "u0_err_p99": p99(err) if np.all(np.isfinite(err)) else float("nan"),
                         "iters_median": float(np.median(iterations)), "failures": failures,
                         "ratio": float(np.median(times)) / c_same_steps})
            progress(f"  {method}: {peer.name} {1e6 * np.median(times):.0f} us median "
                     f"({rows[-1]['ratio']:.1f}x linmpc-c), u0 error p99 {rows[-1]['u0_err_p99']:.1e}")
    file_medians = {r["method"]: r["median_us"] for r in rows if is_file_solver_row(r)}
    for row in other_solver_rows(robot, settings, progress, chosen, parent, data, steps) if other_solvers else ():
        rows.append({**row, "ratio": row["median_us"] / file_medians[row["method"]]})
    return rows


def other_solver_rows(robot, settings, progress, chosen, parent, data, steps):
    """linmpc-c rows of the same steps with every other backend that can solve a method's QP
    (``robot_file_solver`` False): the C step on OSQP where the file chose DAQP, and so on
    (``chosen``: method -> the file's solver). u0 accuracy on the QPs that step itself solved
    (its own last inputs in the rate term)."""
    from linmpc.codegen.solvers import BACKENDS, solver_override

    rows = []
    for name in BACKENDS:
        variant = robot.with_mpc(**solver_override(name))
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
            s, record_c = summary[method], per_step[method]
            problem = problems[method]
            qps = peer_problems(variant, problem, record_c.u, data, steps)
            accuracy = solved_u0_error(record_c, reference_inputs(variant, problem, qps)[0],
                                       steps)
            rows.append({"robot": robot.name, "method": method, "joints": robot.n_joints,
                         "horizon": problem.horizon, "impl": "linmpc-c", "solver": name, "isa": s["isa"],
                         "robot_file_solver": False,
                         "median_us": s["step"]["median_us"], "p99_us": s["step"]["p99_us"],
                         "p99_best_pass_us": s["step_best_pass"]["p99_us"],
                         **accuracy, "iters_median": s["iters_median"],
                         "failures": s["failures"], "time_limited": s["time_limited"]})
            progress(f"  {method}: C step ({name}, {s['isa']}, not the file's solver) {s['step']['median_us']:.0f} us "
                     f"median, {s['step']['p99_us']:.0f} us p99, u0 error p99 {accuracy['u0_err_p99']:.1e} "
                     f"over its {accuracy['u0_err_steps']} solved steps ({accuracy['held_steps']} held, "
                     f"{accuracy['unreferenced_steps']} without a reference)")
    return rows


def run_bench(robots, chain_sizes, settings: BenchSettings, out: Path, json_file: Path | None,
              progress: Callable[[str], None] = stderr_progress, work: Path = BENCH_DIR,
              horizons=(), horizon_robots=()) -> dict:
    """Every robot's rows; each of ``horizon_robots`` again at each of ``horizons`` (its file's
    solver; a straight-line fit in N); the synthetic chain at ``chain_sizes`` joints (a power-law
    fit)."""
    from ..studies.output import write_json
    start = time.perf_counter()
    rows, skipped = [], {}

    def bench(robot, **only):
        try:
            return bench_robot(robot, settings, progress, parent=work, **only)
        except GeneratedCodeError as err:
            skipped[robot.name] = str(err).splitlines()[0]
            progress(f"{robot.name}: skipped ({skipped[robot.name]})")
            return []
    # the copies first: a horizon a robot cannot take is said before anything runs
    families = []
    for name in horizon_robots if horizons else ():
        base = load_robot(name)
        families.append((base, [horizon_robot(base, n, work / "robots") for n in horizons]))
    for name in robots:
        rows += bench(load_robot(name))
    horizon_fits = {}
    for base, family in families:
        if base.name not in {r["robot"] for r in rows}:
            family.insert(0, base)
        for robot in family:       # the file's solver only: the scaling, not the comparison
            rows += bench(robot, peers_too=False, other_solvers=False)
        names = {base.name} | {robot.name for robot in family}
        horizon_fits[base.name] = fit_horizons([r for r in rows if r["robot"] in names])
    chain_rows = []
    if chain_sizes:
        for robot in chain_robots(chain_sizes, work / "robots"):
            methods = [m for m in methods_for(robot)
                       if not method_class(m).coupled or robot.n_joints <= settings.coupled_max_joints]
            progress(f"--- {robot.name}: {', '.join(methods)} ({time.perf_counter() - start:.0f} s so far)")
            chain_rows += bench(robot, methods=methods,
                                peers_too=robot.n_joints in (min(chain_sizes), 7, max(chain_sizes)))
    all_rows = rows + chain_rows
    fits = fit_scaling(chain_rows)
    result = {"rows": all_rows, "scaling": fits, "horizon_scaling": horizon_fits, "skipped": skipped,
              "settings": {**settings.__dict__, "cpu": bench_cpu(settings)},
              "seconds": time.perf_counter() - start}
    out.mkdir(parents=True, exist_ok=True)
    json_file = json_file or out / "bench.json"
    write_json(json_file, result)
    (out / "bench.md").write_text(markdown(all_rows, fits, settings,
                                           machine_line(robots, chain_sizes, settings, horizons,
                                                        horizon_robots), horizon_fits))
    if fits:
        plot_scaling(chain_rows, fits, out / "bench_scaling.png")
    progress(f"wrote {json_file}, {out / 'bench.md'}"
             f"{', ' + str(out / 'bench_scaling.png') if fits else ''} "
             f"({time.perf_counter() - start:.0f} s)")
    return result


def machine_line(robots, chain_sizes, settings: BenchSettings, horizons=(), horizon_robots=()) -> str:
    """What ran the benchmark, for the report: the command, the CPU, the date."""
    cpuinfo = Path("/proc/cpuinfo")
    names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
             if line.startswith("model name")] if cpuinfo.is_file() else []
    cpu = names[0] if names else platform.processor() or "an unknown CPU"

    def listed(items) -> str:
        return ",".join(map(str, items)) or "''"
    command = (f"linmpc bench --robots {listed(robots)} --chain {listed(chain_sizes)} "
               f"--horizons {listed(horizons)} --horizon-robots {listed(horizon_robots)} --peers "
               f"{listed(settings.peers)} --repeats {settings.repeats} --peer-steps "
               f"{settings.peer_steps} --tests {settings.tests}"
               + (f" --duration {settings.duration:g}" if settings.duration else ""))
    return (f"Written by `{command}` on {cpu} ({os.cpu_count()} cores, timed on core "
            f"{bench_cpu(settings)}), {datetime.date.today().isoformat()}.")


def _peer_names(ctx, param, value):
    names = [v.strip() for v in value.split(",") if v.strip()]
    unknown = [n for n in names if n not in PEERS]
    if unknown:
        raise click.BadParameter(f"unknown peer(s) {', '.join(unknown)}; the peers are {', '.join(PEERS)}")
    return names


def _ints(ctx, param, value):
    try:
        return [int(v) for v in value.split(",") if v.strip()] if value else []
    except ValueError:
        raise click.BadParameter(f"expected comma-separated integers, got {value!r}") from None


@click.command("bench")
@click.option("--robots", default=lambda: ",".join(robots_for("bench")),
              show_default="the robots whose file names the bench",
              help="Comma-separated robots (names under robots/ or folders); '' for none.")
@click.option("--chain", "chain_sizes", default=",".join(map(str, DEFAULT_CHAIN)), show_default=True,
              callback=_ints, help="Joint counts of the synthetic chain for the scaling fit; '' for none.")
@click.option("--horizons", default=",".join(map(str, DEFAULT_HORIZONS)), show_default=True,
              callback=_ints, help="The --horizon-robots again at these horizons (steps), for a "
                                   "straight-line fit in N; '' for none.")
@click.option("--horizon-robots", default=lambda: ",".join(robots_for("bench-horizons")),
              show_default="the robots whose file names bench-horizons",
              help="Comma-separated robots the --horizons take.")
@json_option("Write every row, the scaling fits (joints, horizon) and the settings here  "
             "[default: OUT/bench.json]")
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
@click.option("--peers", "peer_names", default=",".join(PEERS), show_default=True,
              callback=_peer_names, help="Comma-separated peers to time beside linmpc; '' for none.")
@click.option("--coupled-max-joints", type=click.IntRange(min=1), default=COUPLED_MAX_JOINTS,
              show_default=True, help="The chain's largest robot TS and FS (one coupled QP) are "
                                      "benched on; CT takes the whole chain.")
def bench_command(robots, chain_sizes, horizons, horizon_robots, json_file, out, repeats, peer_steps,
                  tests, duration, work, peer_names, coupled_max_joints):
    """Time every method's step (generated C, Python, peers) on recorded closed-loop data.

    The C step runs its loops in the instruction set its init takes, the fastest this CPU runs
    (each linmpc-c and linmpc-python row names it); LINMPC_ISA=portable in the environment times
    the portable build.

    Checks first that every peer it is to run can run (cvxpy and cvxpygen come with the bench
    extra). Exits with status 1, what is missing on one line, if a robot was skipped or a peer
    could not run (the progress lines on stderr say why); the results it has are written first.
    """
    absent = sorted({m for peer in peer_names for m in PEER_MODULES[peer] if importlib.util.find_spec(m) is None})
    if absent:
        without = ",".join(p for p in peer_names if not set(PEER_MODULES[p]) & set(absent))
        raise click.UsageError(f"{' and '.join(absent)} {'is' if len(absent) == 1 else 'are'} not installed, "
                               "which the chosen peers need: install the bench extra (`make bench`, or "
                               f"pip install 'linmpc[bench]'), or leave them out (--peers '{without}')")
    settings = BenchSettings(repeats=repeats, peer_steps=peer_steps, tests=tests, duration=duration,
                             peers=tuple(peer_names), coupled_max_joints=coupled_max_joints)
    if any(n < 2 for n in horizons):
        raise click.BadParameter(f"a horizon is at least 2 steps, got {horizons}", param_hint="'--horizons'")
    lengthened = [r for r in horizon_robots.split(",") if r.strip()] if horizons else []
    try:
        problems = [p for name in lengthened for n in horizons if (p := horizon_problem(load_robot(name), n))]
    except RobotFileError as err:
        raise click.BadParameter(str(err), param_hint="'--horizon-robots'") from None
    if problems:
        raise click.BadParameter("; ".join(problems), param_hint="'--horizons'")
    result = run_bench([r for r in robots.split(",") if r.strip()], chain_sizes, settings, out,
                       json_file, work=work, horizons=horizons, horizon_robots=lengthened)
    reasons = missing(result)
    if reasons:
        raise click.ClickException("incomplete benchmark: " + "; ".join(reasons))
