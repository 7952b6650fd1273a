"""Long closed-loop runs of the generated controllers: ``linmpc longrun ROBOT``.

Each method's compiled C step (CompiledMpc) drives the nonlinear plant for many steps towards
random reachable goals, a new one every 1-2 s, drawn within the joint limits shrunk by a margin.
Per method it counts the steps by status (a step that is not OK holds the last input), checks
every input and state for NaN or infinity, reads the process's resident memory at the start, the
middle and the end, and compares the median step time of the first and the last 1000 steps: a
controller that leaks or slows down over time shows it here.
"""
from __future__ import annotations

import resource
import time
from pathlib import Path

import click
import numpy as np

from .cli_types import ROBOT, parse_methods, progress, json_option, write_outputs
from .compiled import CompiledLibrary, CompiledMpc, GeneratedCodeError, Status
from .plants import PlantChoice
from .studies.steps import plant_option
from .studies.metrics import MAX_HELD_FRACTION, WINDOW_S

GOAL_PERIOD_S = (1.0, 2.0)
GOAL_MARGIN = 0.1         # of each joint's range, on each side
# a goal counts as reached when every joint stays this close to it over the last WINDOW_S of its
# period (as the studies' reached: a joint oscillating about the goal has not reached it)
REACHED_RAD = 0.05
TIMING_WINDOW = 1000      # steps at the start and at the end whose median step time is compared
PROGRESS_PARTS = 10


def rss_kib() -> int:
    """The process's resident set size now (Linux /proc), else its peak (getrusage), in KiB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def goal_schedule(robot, steps: int, rng) -> list[tuple[int, np.ndarray]]:
    """(first step, goal) per goal period, covering ``steps`` control steps."""
    span = robot.q_upper - robot.q_lower
    lower, upper = robot.q_lower + GOAL_MARGIN * span, robot.q_upper - GOAL_MARGIN * span
    schedule, step = [], 0
    while step < steps:
        schedule.append((step, rng.uniform(lower, upper)))
        step += max(1, round(rng.uniform(*GOAL_PERIOD_S) / robot.dt))
    return schedule


def run_method(robot, controller: CompiledMpc, steps: int, seed: int = 0, progress=None,
               plant: PlantChoice = PlantChoice()) -> dict:
    """One method's closed loop of ``steps`` control steps against the ``plant``; the figures as a dict."""
    method = controller.method
    plant = plant.make(robot)
    schedule = goal_schedule(robot, steps, np.random.default_rng(seed))
    starts = [s for s, _ in schedule] + [steps]
    x, _ = robot.equilibrium()
    n = robot.n_joints
    # Filled now, so their pages are resident before the first RSS reading (fresh pages of an
    # empty array would count as growth as the loop writes them).
    times = np.full(steps, np.nan)
    statuses = np.full(steps, -1)
    iterations = np.full(steps, -1)
    nonfinite_inputs = nonfinite_states = reached = 0
    rss = {}
    report_every = max(1, steps // PROGRESS_PARTS)
    window_steps = max(1, round(WINDOW_S / robot.dt))
    for g, (first, goal) in enumerate(schedule):
        end_error = 0.0           # the largest |q - goal| over the period's last WINDOW_S
        for k in range(first, starts[g + 1]):
            start = time.perf_counter()
            u, status, iterations[k] = controller.step(x, goal)
            times[k] = time.perf_counter() - start
            statuses[k] = status
            nonfinite_inputs += not np.all(np.isfinite(u))
            x = plant.step(x, u)
            nonfinite_states += not np.all(np.isfinite(x))
            if k >= starts[g + 1] - window_steps:
                # np.max, not max: a NaN state must make the error NaN, not be skipped
                end_error = float(np.max([end_error, *np.abs(x[n:2 * n] - goal)]))
            if k == 0:
                rss["start"] = rss_kib()
            if k == steps // 2:
                rss["middle"] = rss_kib()
            if progress and (k + 1) % report_every == 0:
                progress(f"{robot.name} {method}: {k + 1}/{steps} steps, "
                         f"{int(np.sum(statuses[:k + 1] != Status.OK))} held, "
                         f"RSS {rss_kib()} KiB")
        reached += end_error < REACHED_RAD      # False for a NaN state too
    rss["end"] = rss_kib()
    window = min(TIMING_WINDOW, steps)
    return {
        "steps": steps,
        "statuses": {s.name: int(np.sum(statuses == s)) for s in Status},
        "held": int(np.sum(statuses != Status.OK)),
        "nonfinite_inputs": int(nonfinite_inputs),
        "nonfinite_states": int(nonfinite_states),
        "goals": len(schedule),
        "goals_reached": int(reached),
        "rss_kib": rss,
        "rss_growth_kib": rss["end"] - rss["start"],
        "step_time_us": {"first_median": 1e6 * float(np.median(times[:window])),
                         "last_median": 1e6 * float(np.median(times[-window:])),
                         "max": 1e6 * float(np.max(times))},
        # The two windows track different goals: equal iteration counts with a longer step time
        # mean a slowdown, more iterations mean a harder QP.
        "iterations_median": {"first": float(np.median(iterations[:window])),
                              "last": float(np.median(iterations[-window:]))},
    }


def run_longrun(robot, methods, steps: int, seed: int = 0, folder: Path | None = None,
                progress=None, plant: PlantChoice = PlantChoice()) -> dict:
    plant.make(robot)                # a plant that cannot be is said before the controllers load
    # Every controller is loaded (and its manifest checked) before the first long loop starts.
    controllers = [CompiledMpc(robot, m, folder) for m in methods]
    return {"robot": robot.name, "dt_s": robot.dt, "steps": steps, "seed": seed, **plant.describe(),
            "methods": {c.method: run_method(robot, c, steps, seed, progress, plant) for c in controllers}}


def failures(result: dict) -> list[str]:
    """Why a long run fails, one phrase per failing method: non-finite inputs or states, or more
    than MAX_HELD_FRACTION of its steps held."""
    reasons = []
    for method, r in result["methods"].items():
        if r["nonfinite_inputs"] or r["nonfinite_states"]:
            reasons.append(f"{method} had {r['nonfinite_inputs']} non-finite inputs and "
                           f"{r['nonfinite_states']} non-finite states")
        if r["held"] > MAX_HELD_FRACTION * r["steps"]:
            reasons.append(f"{method} held its last input (failed solve) on {r['held']} of "
                           f"{r['steps']} steps (more than {100 * MAX_HELD_FRACTION:g} %)")
    return reasons


def summary_lines(result: dict) -> list[str]:
    lines = []
    for method, r in result["methods"].items():
        t, rss = r["step_time_us"], r["rss_kib"]
        lines.append(
            f"{result['robot']} {method}: {r['steps']} steps, {r['held']} held "
            f"({', '.join(f'{k} {v}' for k, v in r['statuses'].items() if v)}), "
            f"{r['nonfinite_inputs']} non-finite inputs, {r['nonfinite_states']} non-finite states, "
            f"{r['goals_reached']}/{r['goals']} goals reached; RSS {rss['start']} -> "
            f"{rss['middle']} -> {rss['end']} KiB; median step {t['first_median']:.1f} us, "
            f"{r['iterations_median']['first']:g} iterations (first {TIMING_WINDOW}) -> "
            f"{t['last_median']:.1f} us, {r['iterations_median']['last']:g} iterations "
            f"(last {TIMING_WINDOW}), max {t['max']:.0f} us")
    return lines


@click.command("longrun")
@click.argument("robot", type=ROBOT)
@click.option("--steps", type=click.IntRange(min=1), default=100_000, show_default=True,
              help="Closed-loop control steps per method.")
@click.option("--methods", default=None,
              help="Comma-separated methods  [default: every method of the generated library]")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the random goals.")
@click.option("--generated-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder holding the generated <robot>/ folder (as `linmpc generate "
                   "--generated-dir` wrote it)  [default: as `linmpc generate`'s]")
@json_option("Write the status counts, memory readings and step times per method here.")
@plant_option
def longrun_command(robot, steps, methods, seed, generated_dir, json_file, plant):
    """Long closed loop of the generated C controllers against the plant: holds, NaN, memory, slowdown.

    Exits with status 1, the reason on one line, if any input or state was not finite or a
    method held its last input (a failed solve) on more than 1 % of its steps.
    """
    folder = generated_dir / robot.name if generated_dir is not None else None
    try:
        available = list(CompiledLibrary(robot, folder).manifest["methods"])
    except GeneratedCodeError as err:
        raise click.ClickException(str(err)) from None
    chosen = available if methods is None else parse_methods(methods, available, "the generated library has")
    result = run_longrun(robot, chosen, steps, seed, folder, progress=progress, plant=plant)
    for line in summary_lines(result):
        click.echo(line)
    write_outputs(result, json_file)
    reasons = failures(result)
    if reasons:
        raise click.ClickException(f"{robot.name}: " + "; ".join(reasons))
