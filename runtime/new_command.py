"""``linmpc new NAME``: a robot folder written from a URDF (codegen/scaffold.py), then checked the
way a user would check it: each method's model accuracy against the nonlinear plant, and the
file's step tests run by each method's generated C controller. A method that misses a goal is
named with the joint that missed it and what to change; the command then exits non-zero.
"""
from __future__ import annotations

import time
from pathlib import Path

import click
import numpy as np

from linmpc.codegen.robot import load_robot
from linmpc.codegen.robot_file import ROBOTS_DIR, RobotFileError
from linmpc.codegen.scaffold import MAX_CONDITION, ScaffoldError, UrdfSource, scaffold, write_folder

from .cli_types import POSITIVE, progress


def _locks(values: tuple[str, ...]) -> dict[str, float]:
    locks = {}
    for value in values:
        joint, sep, number = value.partition("=")
        try:
            if not sep or not joint:
                raise ValueError
            locks[joint] = float(number)
        except ValueError:
            raise click.BadParameter(f"'{value}' is not JOINT=VALUE (rad, or m for a prismatic joint)",
                                     param_hint="--lock") from None
    return locks


def check_robot(robot, say) -> list[str]:
    """The accuracy of each method's model and its step tests in generated C; the problems found,
    each with what to change (empty: every goal reached)."""
    from .studies.accuracy import run_accuracy_study
    from .studies.metrics import REACHED_DEG, WINDOW_S
    from .studies.steps import held_failures, run_steps, step_tests, steps_result
    from .studies.style import METHOD_NAMES
    from linmpc.codegen.methods import methods_for
    from linmpc.codegen.mpc_settings import MpcSettings

    horizon = MpcSettings.from_robot(robot, "ts").horizon
    study = run_accuracy_study(robot, horizon=horizon, dt=None, duration=max(0.5, horizon * robot.dt),
                               progress=say)
    for method, errors in study.errors.items():
        say(f"{robot.name}: {METHOD_NAMES.get(method, method)}'s model predicts q over {horizon} "
            f"steps after a {study.step_deg:g} deg step within {float(np.max(errors)):.3g} deg "
            f"(RMS {float(np.sqrt(np.mean(np.square(errors)))):.3g} deg)")
    methods = methods_for(robot)
    tests = step_tests(robot)
    runs = run_steps(robot, methods, tests=tests, progress=say)
    result = steps_result(robot, runs, tests)
    problems = []
    for method, method_runs in runs.items():
        label = METHOD_NAMES.get(method, method)
        summary = result["methods"][method]
        for test, run, reached in zip(tests, method_runs, summary["reached"]):
            if reached:
                continue
            last = run.t >= run.t[-1] - WINDOW_S       # the window "reached" is judged over
            error = np.max(np.abs(np.rad2deg(run.q[last] - run.q_goal)), axis=0)
            joint = robot.joint_names[int(np.argmax(error))]
            change = (f"raise [mpc.{method}.weights] input_rate (its inputs change too fast for its "
                      "model)" if run.diverged else
                      f"raise [mpc.{method}.weights] velocity, or lower the file's kp on {joint}")
            problems.append(f"{label} missed the goal of test '{test.note}': {joint} was up to "
                            f"{float(np.max(error)):.2f} deg from it over the last {WINDOW_S:g} s "
                            f"(within {REACHED_DEG:g} deg is reached); {change}")
        say(f"{robot.name}: {label} reached {sum(summary['reached'])} of {len(tests)} step goals "
            f"({summary['backend']} / {summary['solver']}, median step "
            f"{summary['step_time_ms']['median']:.3f} ms)")
    return problems + held_failures(result)    # the goals missed are above, per test and joint


@click.command("new")
@click.argument("name")
@click.option("--urdf", type=click.Path(dir_okay=False), default=None,
              help="The arm's URDF file (copied into the folder).")
@click.option("--from", "from_spec", metavar="example-robot-data:PATH", default=None,
              help="A URDF of the example-robot-data package by its path in the package's robots "
                   "folder (<arm>_description/urdf/<arm>.urdf; referenced, not copied).")
@click.option("--tip", metavar="LINK", default=None,
              help="The arm's tip link where the tree branches  [default: the tree's longest arm]")
@click.option("--free", metavar="J1,J2,...", default=None,
              help="The free joints, base first  [default: the chain's revolute and continuous "
                   "joints but a hand's or gripper's and mimic joints]")
@click.option("--lock", multiple=True, metavar="JOINT=VALUE",
              help="A locked joint's value, rad (m for a prismatic joint); repeatable  [default: "
                   "0, or mid-range where 0 is outside its limits]")
@click.option("--dt", type=POSITIVE, default=None,
              help="Control period, s  [default: from the gains' bandwidth]")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="The robot folder to write  [default: robots/NAME]")
@click.option("--package-dir", multiple=True, type=click.Path(file_okay=False, path_type=Path),
              help="A folder holding the ROS packages the URDF's package:// paths name (or one "
                   "such package); repeatable, searched before $ROS_PACKAGE_PATH.")
@click.option("--force", is_flag=True, help="Replace an existing robot file.")
@click.option("--no-check", is_flag=True,
              help="Write the folder only: no accuracy check, no generation, no step tests.")
def new_command(name, urdf, from_spec, tip, free, lock, dt, out, package_dir, force, no_check):
    """Write a robot folder from a URDF by stated rules, then check it: each method's model
    accuracy and step tests in generated C; exits non-zero when a goal is missed."""
    start = time.perf_counter()
    try:
        source = UrdfSource.parse(urdf, from_spec)
        chosen = scaffold(name, source, tip=tip, free=[j.strip() for j in free.split(",")] if free else None,
                          locks=_locks(lock), dt=dt, package_dirs=list(package_dir))
        path = write_folder(chosen, out if out is not None else ROBOTS_DIR / name, force=force)
    except ScaffoldError as err:
        raise click.ClickException(str(err)) from None
    click.echo(f"{name}: wrote {path}: {len(chosen.free)} free joints ({', '.join(chosen.free)}), "
               f"tip {chosen.tip}, {len(chosen.locked)} locked, dt {chosen.dt.value:g} s, the tip's "
               f"Jacobian condition number {chosen.start_condition:.3g} at the start")
    click.echo("  review the values whose source says 'scaffold:' (gains, dt, start) and the "
               "'# scaffold:' comments (weights, step tests)")
    if chosen.start_condition > MAX_CONDITION:
        click.echo(f"  warning: the start pose is near singular (condition {chosen.start_condition:.3g}); "
                   "choose start.q by hand", err=True)
    if no_check:
        return
    try:
        robot = load_robot(path.parent)
    except RobotFileError as err:
        raise click.ClickException(f"the written file does not load: {err}") from None
    problems = check_robot(robot, progress)
    elapsed = time.perf_counter() - start
    if problems:
        raise click.ClickException(f"{name}: {len(problems)} problems ({elapsed:.0f} s):\n  "
                                   + "\n  ".join(problems))
    click.echo(f"{name}: every method reached every step goal ({elapsed:.0f} s, generation included)")
