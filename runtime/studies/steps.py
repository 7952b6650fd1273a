"""Closed-loop step tests (paper Sec. VI, Table I, Fig. 4; Sec. VIII-B, Fig. 8; the 7-DoF case).

`linmpc steps ROBOT` runs each method's controller against the nonlinear plant on the robot's
four step tests and reports Table I's metrics averaged over them, the compute time per control
step and the control rate it sustains. On the paper's robots' files the same command is its
Nightcrawler study (the first test Fig. 8's 30/20/30 deg step) and its 7-DoF study.

The step tests and the simulated time per test are the robot file's ([studies.steps], read by
study_settings.py); a robot without them gets 20 deg steps around its start pose (out, back,
mixed, wider), 1.5 s each.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Callable

import click
import numpy as np

from linmpc.codegen.methods import method_names, methods_for
from linmpc.codegen.mpc_settings import INPUT_BOUNDS

from ..nmpc import BASELINES, controller_for
from ..mujoco_plant import MujocoPlantError
from ..plant import Plant
from ..plants import DEFAULT_PLANT, PLANTS, PlantChoice, PlantOptionError
from ..cli_types import POSITIVE, ROBOT, parse_methods, progress, json_option, plot_option, write_outputs
from linmpc.codegen.robot import Robot
from .study_settings import StepTest, step_settings
from .style import METHOD_COLORS, METHOD_LABELS, METHOD_LINESTYLES, METHOD_NAMES, pyplot, save_figure
from .closed_loop import ClosedLoopRun, run_closed_loop
from .metrics import MAX_HELD_FRACTION, METRIC_NAMES, REACHED_DEG, WINDOW_S, actuator_work

# The actuator's work on a step test, J: the integral of |tau qd| (``actuator_torque``).
ENERGY = "work_j"
METRIC_HEADERS = {"rise_s": "90% rise (s)", "settle_s": "±5% settle (s)",
                  "overshoot_pct": "overshoot (%)", "sse_deg": "ss error (deg)",
                  ENERGY: "actuator work (J)"}


def generic_tests(robot: Robot) -> list[StepTest]:
    """20 deg steps around the start pose for robots without their own tests."""
    start = np.rad2deg(robot.q_start)
    step = 20.0 * np.where(np.arange(robot.n_joints) % 2 == 0, 1.0, -1.0)
    lower, upper = np.rad2deg(robot.q_lower) + 1.0, np.rad2deg(robot.q_upper) - 1.0

    def test(a, b, note):
        a, b = np.clip(a, lower, upper), np.clip(b, lower, upper)
        if np.any(np.abs(b - a) < 1.0):
            raise ValueError(f"{robot.name}: start pose too close to the joint limits for 20 deg "
                             f"step tests (joints {np.flatnonzero(np.abs(b - a) < 1.0).tolist()})")
        return StepTest(tuple(a.tolist()), tuple(b.tolist()), note)

    return [test(start, start + step, "out"), test(start + step, start, "back"),
            test(start, start - step, "mixed, the other way"),
            test(start - step / 2, start + step, "wider: 30 deg")]


def step_tests(robot: Robot) -> list[StepTest]:
    """The robot file's [studies.steps] tests, else the generic ones."""
    return list(step_settings(robot).tests) or generic_tests(robot)


def with_input_bounds(robot: Robot, bounds: str | None) -> Robot:
    """A copy of robot whose MPC uses ``bounds`` for every method (None: as the robot file says)."""
    return robot if bounds is None else robot.with_mpc(input_bounds=bounds)


def duration_for(robot: Robot) -> float:
    return step_settings(robot).duration_s


def run_method(controller, plant: Plant, tests: list[StepTest], duration: float,
               progress: Callable[[str], None] | None = None) -> list[ClosedLoopRun]:
    runs = []
    for i, test in enumerate(tests):
        if progress:
            progress(f"  {plant.robot.name} {controller.method}: test {i + 1}/{len(tests)} ({test.note})")
        runs.append(run_closed_loop(controller, plant, test.start, test.goal, duration, progress))
    return runs


def actuator_torque(robot: Robot, run: ClosedLoopRun) -> np.ndarray:
    """(steps, joints) N*m: the actuation model's joint torque at each control step, with the
    input applied there: Kp (qdes - q) - Kd qd (impedance), or the chambers' torque less the
    joint's stiffness and damping (pneumatic)."""
    act = robot.actuation
    return np.array([act.joint_torque(q, qd, z, u)
                     for q, qd, z, u in zip(run.q[:-1], run.qd[:-1], run.z[:-1], run.u)])


def summarize(robot: Robot, runs: list[ClosedLoopRun]) -> dict:
    """One method's results over its tests: Table I metrics and the actuator's work averaged,
    per-test values, timing."""
    per_test = [{**run.metrics().as_dict(),
                 ENERGY: actuator_work(robot.dt, run.qd[:-1], actuator_torque(robot, run))}
                for run in runs]
    times = np.concatenate([run.step_time_s for run in runs])
    p99 = float(np.percentile(times, 99))
    summary = {name: np.mean([m[name] for m in per_test], axis=0) for name in (*METRIC_NAMES, ENERGY)}
    summary.update({
        "reached": [run.reached() for run in runs],
        "final_error_deg": [run.final_error_deg() for run in runs],
        "diverged": [run.diverged for run in runs],
        "solver_failures": [run.failures() for run in runs],
        "time_limited_steps": [run.time_limited() for run in runs],
        "control_steps": [len(run.status) for run in runs],
        # every run of a method has one controller: its backend and solver
        **runs[0].implementation,
        "step_time_ms": {"median": 1e3 * float(np.median(times)), "p99": 1e3 * p99,
                         "max": 1e3 * float(np.max(times))},
        # the rate the controller sustains on this machine: 1 / step time (median; and the
        # worst-case-ish rate from the 99th percentile, which a loaded machine inflates)
        "control_rate_hz": 1.0 / float(np.median(times)),
        "control_rate_p99_hz": 1.0 / p99,
        "iterations_median": float(np.median(np.concatenate([run.iterations for run in runs]))),
        "tests": per_test,
    })
    return summary


def run_steps(robot: Robot, methods, tests=None, duration=None, plant_robot: Robot | None = None,
              progress: Callable[[str], None] | None = None,
              time_budget: bool = False,
              plant: PlantChoice = PlantChoice(), observer_gain: float = 0.0) -> dict[str, list[ClosedLoopRun]]:
    """Every method on every test; the ``plant`` simulates ``plant_robot`` (default: the
    controller's robot). With ``time_budget`` each C step has the robot file's time budget, as on
    the robot (else none: the simulated plant waits); with ``observer_gain`` > 0, offset-free MPC
    (the C step's disturbance observer, its estimate reset at each test)."""
    tests = tests if tests is not None else step_tests(robot)
    duration = duration if duration is not None else duration_for(robot)
    plant = plant.make(plant_robot if plant_robot is not None else robot)
    runs = {}
    for method in methods:
        controller = controller_for(robot, method)
        if time_budget:
            controller.set_max_step_s(controller.robot_max_step_s)
        if observer_gain:
            controller.set_params(disturbance_observer_gain=observer_gain)
        runs[method] = run_method(controller, plant, tests, duration, progress)
    return runs


def steps_result(robot: Robot, runs: dict[str, list[ClosedLoopRun]], tests: list[StepTest]) -> dict:
    return {"robot": robot.name, "joint_names": robot.joint_names, "dt_s": robot.dt,
            "control_rate_robot_hz": 1.0 / robot.dt,
            "duration_s": float(next(iter(runs.values()))[0].t[-1]) if runs else 0.0,
            "tests": [{"start_deg": list(t.start_deg), "goal_deg": list(t.goal_deg), "note": t.note}
                      for t in tests],
            "methods": {method: summarize(robot, method_runs) for method, method_runs in runs.items()}}


def held_failures(result: dict) -> list[str]:
    """One phrase per method whose last input was held (failed solves) on more than
    MAX_HELD_FRACTION of its steps."""
    reasons = []
    for method, s in result["methods"].items():
        held, steps = sum(s["solver_failures"]), sum(s["control_steps"])
        if held > MAX_HELD_FRACTION * steps:
            reasons.append(f"{METHOD_LABELS.get(method, method)}'s solver failed on {held} of "
                           f"{steps} steps (more than {100 * MAX_HELD_FRACTION:g} %)")
    return reasons


def failures(result: dict) -> list[str]:
    """Why a steps result fails, one phrase per method and reason: goals not reached, or its
    last input held on more than MAX_HELD_FRACTION of its steps."""
    reasons = []
    for method, s in result["methods"].items():
        missed = [test["note"] for test, reached in zip(result["tests"], s["reached"]) if not reached]
        if missed:
            reasons.append(f"{METHOD_LABELS.get(method, method)} did not reach {len(missed)} of "
                           f"{len(s['reached'])} goals within {REACHED_DEG:g} deg over the last "
                           f"{WINDOW_S:g} s ({', '.join(missed)})")
    return reasons + held_failures(result)


# --- output: one table printer, one response plot, JSON --------------------------------------

def format_value(value: float, digits: int) -> str:
    return "—" if not math.isfinite(value) else f"{value:.{digits}f}"


# The digits each metric is printed with (s to the ms, % and J to the tenth or hundredth)
METRIC_DIGITS = {"rise_s": 3, "settle_s": 3, "overshoot_pct": 1, "sse_deg": 2, ENERGY: 2}


def format_metric(metric: str, values) -> str:
    """A metric's per-joint values, comma-separated, at its digits ("—" where not finite)."""
    return ", ".join(format_value(float(v), METRIC_DIGITS[metric]) for v in values)


def metrics_table(blocks: list[tuple[str, dict]], joint_names: list[str]) -> str:
    """Table I as Markdown: one block of link rows per (label, summary)."""
    columns = (*METRIC_NAMES, ENERGY)
    lines = ["| method | link | " + " | ".join(METRIC_HEADERS[m] for m in columns) + " |",
             "|---|---|" + "---:|" * len(columns)]
    for label, summary in blocks:
        for j, joint in enumerate(joint_names):
            cells = [format_value(float(summary[m][j]), METRIC_DIGITS[m]) for m in columns]
            first = label if j == 0 else ""
            lines.append(f"| {first} | Link {j + 1} ({joint}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def timing_table(results: list[tuple[str, dict]]) -> str:
    """Compute time per control step and the rate it sustains, one row per (robot, method)."""
    headers = ["robot", "method", "backend (solver)", "robot rate (Hz)", "step median (ms)", "step p99 (ms)",
               "step max (ms)", "rate = 1/median (Hz)", "1/p99 (Hz)", "median iterations",
               "solver failures (time limit)", f"tests reached (≤{REACHED_DEG:g} deg over the last {WINDOW_S:g} s)"]
    lines = ["| " + " | ".join(headers) + " |", "|---|---|---|" + "---:|" * (len(headers) - 3)]
    for name, result in results:
        for method, s in result["methods"].items():
            t = s["step_time_ms"]
            cells = [name, METHOD_LABELS.get(method, method), f"{s['backend']} ({s['solver']})",
                     f"{result['control_rate_robot_hz']:.0f}",
                     f"{t['median']:.2f}", f"{t['p99']:.2f}", f"{t['max']:.2f}",
                     f"{s['control_rate_hz']:.0f}", f"{s['control_rate_p99_hz']:.0f}",
                     f"{s['iterations_median']:.0f}",
                     f"{sum(s['solver_failures'])} ({sum(s['time_limited_steps'])})",
                     f"{sum(s['reached'])}/{len(s['reached'])}"]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def baseline_note(summary: dict) -> str:
    """What a baseline's row in the timing table is: a Python solve, not a real-time step."""
    return (f"{summary['backend']} ({summary['solver']}) is the nonlinear MPC baseline, solved in Python: "
            f"median {summary['step_time_ms']['median']:.0f} ms a step, not real-time; the upper "
            "bound on control quality the linearizations are compared with.")


def spring_torque(robot: Robot, run: ClosedLoopRun) -> np.ndarray:
    """(steps, joints) N*m: the impedance controller's Kp (qdes - q) at each step of the run,
    what ``input_bounds = "effort"`` keeps within the URDF effort limit."""
    return robot.actuation.values["kp"] * (run.u - run.q[:-1])


def input_panel(robot: Robot, run: ClosedLoopRun) -> tuple[list, str, list]:
    """What a run's inputs look like against their bounds, per joint: (curves, unit, bound lines).

    Pneumatic: the desired pressures p+des and p-des against p_min and p_max. Impedance: the
    spring torque Kp (qdes - q) the input asks for, against +-the URDF effort limit (what
    ``input_bounds = "effort"`` bounds; unbounded, it shows how far past it the MPC goes).
    """
    n = robot.n_joints
    values = robot.actuation.values
    if robot.actuation.input_limits:
        low, high = robot.actuation.input_limits
        per_input = robot.actuation.inputs_per_joint
        curves = [np.stack([run.u[:, k * n + j] for k in range(per_input)], axis=1) for j in range(n)]
        unit = robot.actuation.input_units[0]
        return curves, unit, [(values[low], f"${low}$"), (values[high], f"${high}$")]
    torque = spring_torque(robot, run)
    return ([torque[:, [j]] for j in range(n)], "N*m",
            [(-robot.effort_limit, "-effort"), (robot.effort_limit, "+effort")])


def plot_responses(robot: Robot, runs: dict[str, ClosedLoopRun], path: Path, title: str,
                   inputs: bool = False) -> None:
    """Fig. 4 / 5 / 8 style: one panel per link, the goal and each method's joint angle; with
    ``inputs``, beside each a panel of the inputs against their bounds (``input_panel``)."""
    plt = pyplot()
    n = robot.n_joints
    columns = 2 if inputs else 1
    fig, axes = plt.subplots(n, columns, figsize=(6.5 * columns, 1.7 * n + 0.6), sharex=True,
                             squeeze=False)
    first = next(iter(runs.values()))
    for j in range(n):
        ax = axes[j, 0]
        ax.plot(first.t, np.full_like(first.t, np.rad2deg(first.q_goal[j])), "k:", label="$q_{goal}$")
        for method, run in runs.items():
            ax.plot(run.t, np.rad2deg(run.q[:, j]), color=METHOD_COLORS.get(method),
                    ls=METHOD_LINESTYLES.get(method, "-"), label=f"$q_{{{METHOD_NAMES[method]}}}$")
        ax.set_ylabel(f"Link {j + 1}\n(deg)")
        ax.grid(alpha=0.3)
    if inputs:
        for method, run in runs.items():
            curves = input_panel(robot, run)[0]
            for j in range(n):
                for k, curve in enumerate(curves[j].T):
                    # p+des solid, p-des dotted; a joint's torque is one curve
                    axes[j, 1].plot(run.t[:-1], curve, color=METHOD_COLORS.get(method),
                                    ls="-" if k == 0 else ":", lw=1.2,
                                    label=METHOD_LABELS.get(method, method) if j == 0 and k == 0 else None)
        _, unit, bounds = input_panel(robot, first)
        pneumatic = robot.actuation.name == "pneumatic"
        what = "$p_{des}$ (solid +, dotted -)" if pneumatic else "$K_p (q_{des} - q)$"
        for j in range(n):
            for bound, label in bounds:
                axes[j, 1].axhline(bound[j], color="k", ls="--", lw=0.8)
            axes[j, 1].set_ylabel(f"{what}\n({unit})", fontsize=8)
            axes[j, 1].grid(alpha=0.3)
        axes[0, 1].legend(loc="best", fontsize=7)
        axes[0, 1].set_title("inputs; dashed: " + " and ".join(label for _, label in bounds), fontsize=9)
        axes[-1, 1].set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", fontsize=8, ncol=4)
    axes[0, 0].set_title(title, fontsize=10)
    axes[-1, 0].set_xlabel("time (s)")
    save_figure(fig, path)


def planned_inputs(problem, solutions) -> np.ndarray:
    """(horizon, inputs): the input sequence one QP solution plans, its held tail included (the
    first segment of ``problem.stages`` holds the distinct inputs; the rest repeat the last)."""
    distinct, size = problem.stages[0]
    plan = np.empty((problem.horizon, problem.n_inputs))
    for z, block_inputs in zip(solutions, problem.input_map):
        for k in range(problem.horizon):
            start = size * min(k, distinct - 1)
            plan[k, block_inputs] = z[start:start + size]
    return plan


def plot_planned_pressures(robot: Robot, runs: dict[str, ClosedLoopRun], path: Path) -> None:
    """Each method's plan at the step of its run where an applied pressure is nearest a bound:
    p+des and p-des per joint over the horizon (the QP solved to 1e-10 at that state) against
    p_min and p_max, with the tail of repeated inputs (``hold_last``, Eq. 40) shaded."""
    plt = pyplot()
    from linmpc.codegen.mpc import build_problem
    from ..peers import high_accuracy_solutions

    n = robot.n_joints
    values = robot.actuation.values
    low, high = robot.actuation.input_limits          # the parameters bounding the inputs
    per_input = robot.actuation.inputs_per_joint
    p_min, p_max = np.tile(values[low], per_input), np.tile(values[high], per_input)
    fig, axes = plt.subplots(n, 1, figsize=(6.5, 1.7 * n + 0.8), sharex=True, squeeze=False)
    plant = Plant(robot)
    for order, (method, run) in enumerate(runs.items()):
        margin = np.minimum(run.u - p_min, p_max - run.u).min(axis=1)
        k = max(1, int(np.argmin(margin)))           # the step whose input is nearest a bound
        x = plant.simulate(robot.equilibrium(run.q_start)[0], run.u[:k])[-1]
        problem = build_problem(robot, method)
        solutions = high_accuracy_solutions(problem, problem.data(x, run.q_goal, run.u[k - 1]))
        plan = planned_inputs(problem, solutions)
        for j in range(n):
            for index, ls in ((j, "-"), (n + j, ":")):
                axes[j, 0].step(np.arange(problem.horizon), plan[:, index], where="post",
                                color=METHOD_COLORS.get(method), ls=ls, lw=2.6 - 0.7 * order,
                                label=f"{METHOD_LABELS.get(method, method)}, t = {run.t[k]:.3f} s"
                                if j == 0 and index == j else None)
    distinct = problem.stages[0][0]
    for j in range(n):
        ax = axes[j, 0]
        ax.axhline(values[low][j], color="k", ls="--", lw=0.8)
        ax.axhline(values[high][j], color="k", ls="--", lw=0.8)
        ax.axvspan(distinct - 1, problem.horizon - 1, color="0.9", zorder=0)
        ax.set_ylabel(f"Link {j + 1}\n$p_{{des}}$ (kPa)", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=7)
    axes[0, 0].set_title(f"{robot.name}: planned pressures where one is at its bound; shaded: "
                         f"the last {problem.horizon - distinct} repeat the one before", fontsize=8)
    axes[-1, 0].set_xlabel(f"prediction step ({robot.dt:g} s); solid p+des, dotted p-des, "
                           "dashed p_min and p_max")
    save_figure(fig, path)


# --- command -----------------------------------------------------------------------------------

def check_methods_available(robot: Robot, methods) -> None:
    """A usage error naming a method the robot does not generate (an opt-in one its file has no
    [mpc.<method>] table for)."""
    available = methods_for(robot) + list(BASELINES)
    missing = [m for m in methods if m not in available]
    if missing:
        raise click.UsageError(f"{robot.name} does not generate {', '.join(missing)} (an opt-in "
                               f"method needs a [mpc.<method>] table in the robot file); it has "
                               f"{', '.join(available)}")


def closed_loop_arguments(command):
    """ROBOT, --methods and --input-bounds: what every closed-loop study command takes."""
    command = click.option(
        "--input-bounds", type=click.Choice(INPUT_BOUNDS), default=None,
        help="Override the robot file's MPC input bounds ('none': the paper's "
             "torque-unlimited simulation, as the 3-DoF Baxter's file says; 'effort' keeps Kp (qdes - q) in the URDF limit at the "
             "measured state; 'torque' keeps Kp (qdes - q) - Kd qd in it at every stage of the "
             "horizon).")(command)
    command = click.option(
        "--methods", default="ts,fs,ct", show_default=True,
        help="Comma-separated methods; 'nmpc' adds the nonlinear MPC baseline (TS's problem on the "
             "nonlinear model, solved by IPOPT in Python: the upper bound on quality, not real-time).",
        callback=lambda ctx, param, value: parse_methods(value, method_names() + list(BASELINES)))(command)
    return click.argument("robot", type=ROBOT)(command)


def observer_option(command):
    """--observer-gain: offset-free MPC, the generated step's disturbance observer."""
    return click.option(
        "--observer-gain", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True,
        help="Offset-free MPC: each C step moves its estimate of the joint torque from outside the "
             "model (external_torque) this fraction of the way to what the last period's motion "
             "shows, and predicts with it (0: off).")(command)


def plant_option(command):
    """--plant, --real-limits and --plant-option: what a closed-loop study's controllers run
    against, given to the command as ``plant`` (a PlantChoice)."""
    @functools.wraps(command)
    def with_plant(*args, plant_kind, real_limits, plant_options, **kwargs):
        try:
            plant = PlantChoice(plant_kind, real_limits, tuple(plant_options))
        except PlantOptionError as err:
            raise click.BadParameter(str(err), param_hint="--plant-option") from None
        try:
            return command(*args, plant=plant, **kwargs)
        except MujocoPlantError as err:
            raise click.UsageError(str(err)) from None
    options = [
        click.option("--plant", "plant_kind", type=click.Choice(list(PLANTS)), default=DEFAULT_PLANT,
                     show_default=True,
                     help="What the controllers run against: linmpc's RK4 of the robot's model, or "
                          "MuJoCo's reading of the robot's URDF (impedance arms: the impedance law "
                          "as MuJoCo actuators, gravity compensated)."),
        click.option("--real-limits", is_flag=True,
                     help="A plant with the arm's real limits: the actuator torque clamped at the "
                          "URDF effort limits, and the URDF joint damping (the model has neither)."),
        click.option("--plant-option", "plant_options", multiple=True, metavar="NAME[=MAGNITUDE]",
                     help="Add to the plant what the model leaves out (repeatable): " + "; ".join(
                              f"{name} ({kind} plant): {text}" for kind, plant in PLANTS.items()
                              for name, text in plant.OPTIONS.items()) + "."),
    ]
    for option in reversed(options):
        with_plant = option(with_plant)
    return with_plant


@click.command("steps")
@closed_loop_arguments
@click.option("--duration", type=POSITIVE, default=None,
              help="Simulated time per test, s (default: the robot file's [studies.steps] duration_s, "
                   "else 1.5).")
@json_option("Write metrics per method and link, per test, and step times here.")
@plot_option("Fig. 4-style PNG of the first step test, with each joint's inputs against their "
             "bounds beside it.")
@click.option("--time-budget", is_flag=True,
              help="Give each C step the robot file's time budget ([mpc] max_step_s, default 0.8 "
                   "dt), as on the robot: a step that spends it holds the last input and is "
                   "counted (else the simulated plant waits for the controller).")
@observer_option
@plant_option
def steps_command(robot, methods, input_bounds, duration, json_file, plot_file, time_budget, observer_gain,
                  plant):
    """Closed-loop step tests: Table I metrics and compute time per step (Sec. VI, VIII).

    Exits with status 1, the reason on one line, if a method does not reach a goal (within 1 deg
    over the last 0.2 s of the test) or its solver fails on more than 1 % of the steps.
    """
    check_methods_available(robot, methods)
    baselines = [m for m in methods if m in BASELINES]
    if time_budget and baselines:
        raise click.UsageError(f"--time-budget is the generated C's; the baseline {', '.join(baselines)} "
                               "is not a real-time controller and has none")
    if observer_gain and baselines:
        raise click.UsageError(f"--observer-gain is the generated C's; the baseline {', '.join(baselines)} "
                               "has no disturbance observer")
    robot = with_input_bounds(robot, input_bounds)
    tests = step_tests(robot)
    runs = run_steps(robot, methods, tests, duration, progress=progress, time_budget=time_budget,
                     plant=plant, observer_gain=observer_gain)
    result = {**steps_result(robot, runs, tests), **plant.describe(), "time_budget": time_budget,
              "observer_gain": observer_gain}
    click.echo(f"{robot.name}: mean over {len(tests)} step tests on the {plant.label}")
    click.echo(metrics_table([(METHOD_LABELS[m], s) for m, s in result["methods"].items()],
                             robot.joint_names))
    click.echo("")
    click.echo(timing_table([(robot.name, result)]))
    for method in methods:
        if method in BASELINES:
            click.echo(f"\n{baseline_note(result['methods'][method])}")
    write_outputs(result, json_file, plot_file, lambda path: plot_responses(
        robot, {m: r[0] for m, r in runs.items()}, path,
        f"{robot.name}: closed-loop step ({tests[0].note})", inputs=True))
    reasons = failures(result)
    if reasons:
        raise click.ClickException(f"{robot.name}: " + "; ".join(reasons))
