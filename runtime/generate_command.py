"""``linmpc generate ROBOT``: the robot's MPC methods as a compiled C library in generated/<robot>/."""
from __future__ import annotations

import logging
import time
from pathlib import Path

import click

from .cli import ROBOT


@click.command("generate")
@click.argument("robot", type=ROBOT)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Parent folder of the generated <robot>/ folder  [default: generated/ in the repository]")
def generate_command(robot, out):
    """Generate and build the robot's controllers as C: CasADi's C, OSQP's solvers, a C API."""
    try:
        from linmpc.codegen.mpc import build_problems
    except ImportError as err:
        raise click.ClickException(
            f"cannot build the MPC problems: linmpc.codegen.mpc.build_problems is not available "
            f"({err})") from None
    from linmpc.codegen.build import BuildError, built_files
    from linmpc.codegen.generate import GenerationError, generate

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    start = time.perf_counter()
    problems = build_problems(robot)
    try:
        folder = generate(robot, problems, out_dir=out)
    except (BuildError, GenerationError) as err:
        raise click.ClickException(str(err)) from None
    shared, static, example = built_files(folder, robot.name)
    click.echo(f"{robot.name}: {', '.join(p.method for p in problems)} in {folder} "
               f"({time.perf_counter() - start:.1f} s)")
    click.echo(f"  libraries: {shared.name}, {static.name}; example: {example}")
