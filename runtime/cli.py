"""The ``linmpc`` command line.

Each study or tool lives in its own module and registers one click command here.
"""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from .cli_types import FINITE, POSITIVE, ROBOT, progress, json_option, plot_option, write_outputs
from linmpc.codegen.robot import load_robot
from linmpc.codegen.robot_file import available_robots


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="linmpc")
def cli():
    """linmpc: linearized (TS, FS, CT) model predictive control for robot arms.

    ROBOT is a folder name under robots/ (see `linmpc robots`) or a path to a robot folder.
    """


@cli.command("robots")
def robots_command():
    """List the robots under robots/."""
    for name in available_robots():
        robot = load_robot(name)
        click.echo(f"{name:14s} {robot.actuation.name:10s} {robot.n_joints} joints  "
                   f"dt={robot.dt:.5g} s  {robot.description}")


@cli.command("info")
@click.argument("robot", type=ROBOT)
def info_command(robot):
    """Show a robot's joints, parameters and model size."""
    click.echo(repr(robot))
    click.echo(f"urdf:    {robot.urdf_path}")
    click.echo(f"states:  {robot.n_states}   inputs: {robot.n_inputs}")
    for name, lo, hi in zip(robot.joint_names, robot.q_lower, robot.q_upper):
        click.echo(f"  {name:24s} [{lo:+.3f}, {hi:+.3f}] rad")
    for key, value in robot.actuation.values.items():
        spec = robot.actuation.parameters[key]
        click.echo(f"  {key:12s} {np.array2string(value, precision=4)} {spec.unit}")
    sym = robot.symbolic
    click.echo(f"symbolic: dynamics {sym.dynamics.n_instructions()} ops, "
               f"state_space {sym.state_space.n_instructions()} ops")


@cli.command("simulate")
@click.argument("robot", type=ROBOT)
@click.option("--step-deg", type=FINITE, default=20.0, show_default=True,
              help="Step added to every joint's desired angle (impedance) or held equilibrium input.")
@click.option("--duration", type=POSITIVE, default=2.0,
              show_default=True, help="Simulated time, s.")
@plot_option("PNG of each joint's angle against time, with the pose the input holds.")
@json_option("Write the sampled response (times, joint angles and velocities, the held input, the "
             "target pose) here.")
def simulate_command(robot, step_deg, duration, plot_file, json_file):
    """Open-loop step response of the nonlinear plant under a constant input."""
    from .open_loop import plot_step_response, step_response, step_response_json
    result = step_response(robot, step_deg, duration)
    final = np.rad2deg(result["q"][-1])
    click.echo(f"{robot.name}: final joint angles (deg) {np.array2string(final, precision=2)}")
    write_outputs(step_response_json(robot, result), json_file, plot_file,
                  lambda path: plot_step_response(robot, result, path))


@cli.command("demo")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("results"),
              show_default=True, help="Folder for the report, figures and JSON.")
@click.option("--jobs", type=click.IntRange(min=1), default=None,
              help="Processes running the report's sections in parallel  [default: one per core]")
def demo_command(out, jobs):
    """Run the study and write results/ (report, figures, JSON)."""
    from .demo import run_demo
    report = run_demo(out, progress=progress, jobs=jobs)
    click.echo(f"wrote {report}")


# Each study or tool is its own module with one click command.
from .bench import bench_command  # noqa: E402
from .generate_command import generate_command  # noqa: E402
from .longrun import longrun_command  # noqa: E402
from .new_command import new_command  # noqa: E402
from .rt_command import rt_command  # noqa: E402
from .studies.commands import accuracy_command, jacobians_command  # noqa: E402
from .studies.mismatch import mismatch_command  # noqa: E402
from .studies.payload import payload_command  # noqa: E402
from .studies.poses import poses_command  # noqa: E402
from .studies.robustness import robustness_command  # noqa: E402
from .studies.steps import steps_command  # noqa: E402
from .studies.tune import tune_command, tune_study_command  # noqa: E402
from .video import sim_command  # noqa: E402

for command in (accuracy_command, jacobians_command, steps_command, robustness_command,
                payload_command, poses_command, tune_command, tune_study_command, generate_command,
                bench_command, longrun_command, new_command, sim_command, rt_command, mismatch_command):
    cli.add_command(command)

def main():
    cli()


if __name__ == "__main__":
    main()
