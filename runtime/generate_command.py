"""``linmpc generate ROBOT``: the robot's MPC methods as a compiled C library in generated/<robot>/.

``generate_robot`` is the one place that decides what a robot's library holds: every method's (or
the chosen methods') QP data and solver and, with ``timing=True`` (``linmpc bench``, ``linmpc generate --timing``), the
linearization and the discretization alone, so the QP data's time can be split into linearization,
discretization and QP construction.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import casadi as ca
import click

from linmpc.codegen.methods import method_names
from linmpc.codegen.solvers import BACKENDS, solver_override

from .cli_types import ROBOT, parse_methods

def timing_functions(robot, problems) -> list[ca.Function]:
    """For the problems of linmpc's methods: ``<kind>`` (x, u_prev) -> (A, B, w), the continuous
    affine model, and ``<kind>_<hold>`` (A, B, w) -> three outputs, the method's hold
    (``Linearization.timing_name``, ``hold_name``, ``timed_hold``)."""
    from linmpc.codegen.linearization import make_linearization
    from linmpc.codegen.methods import method_class, method_names

    x, u = ca.SX.sym("x", robot.n_states), ca.SX.sym("u", robot.n_inputs)
    # methods that share a continuous model (FS and CT) share its Function, and a hold its own
    kinds, holds = {}, {}
    for problem in problems:
        if problem.method in method_names():
            cls = method_class(problem.method)
            kinds.setdefault(cls.timing_name, problem.method)
            holds.setdefault(cls.hold_function_name(), problem.method)
    lins = {method: make_linearization(robot, method) for method in {*kinds.values(), *holds.values()}}
    functions, continuous = [], {}
    for kind, method in kinds.items():
        continuous[kind] = list(lins[method].continuous_affine(x, u))
        functions.append(ca.Function(kind, [x, u], continuous[kind], ["x", "u_prev"], ["A", "B", "w"]))
    for hold, method in holds.items():
        lin = lins[method]
        a, b, w = (ca.SX.sym(name, e.sparsity()) for name, e in zip("ABw", continuous[lin.timing_name]))
        functions.append(ca.Function(hold, [a, b, w], list(lin.timed_hold(a, b, w)), ["A", "B", "w"],
                                     ["hold0", "hold1", "hold2"]))
    return functions


NATIVE_FLAGS = "-march=native"


def generate_robot(robot, out_dir: Path | None = None, problems=None, timing: bool = False,
                   methods=None, native: bool = False, reuse: bool = False):
    """Generate and build the robot's library (default problems: ``methods``, default every
    method the robot generates, as the robot file configures them); returns (folder, problems).
    ``reuse``: keep a folder that is up to date (``codegen.generate.up_to_date``)."""
    from linmpc.codegen.generate import generate
    from linmpc.codegen.mpc import build_problems

    if problems is None:
        problems = build_problems(robot, methods)
    problems = list(problems)
    extras = timing_functions(robot, problems) if timing else ()
    folder = generate(robot, problems, out_dir=out_dir, extra_functions=extras,
                      cpu_flags=NATIVE_FLAGS if native else "", reuse=reuse)
    return folder, problems


@click.command("generate")
@click.argument("robot", type=ROBOT)
@click.option("--generated-dir", "--out", "generated_dir",
              type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder to write the generated <robot>/ folder into (--out: its former name, "
                   "kept)  [default: "
                   "$LINMPC_GENERATED_DIR, else generated/ in a checkout, else "
                   "~/.cache/linmpc/generated]")
@click.option("--timing", is_flag=True,
              help="Also emit the linearization and discretization alone (as `linmpc bench` does).")
@click.option("--methods", default=None,
              callback=lambda ctx, param, value: value and parse_methods(value, method_names()),
              help="Comma-separated methods to generate (CT alone compiles in seconds where TS and "
                   "FS take minutes, e.g. beyond 8 joints)  [default: every method the robot file "
                   "generates: ts, fs, ct, and any opt-in method it has a [mpc.<method>] table for]")
@click.option("--solver", type=click.Choice(list(BACKENDS)), default=None,
              help="Solve every method's QPs with this solver instead of the robot file's choice, "
                   "in the form it solves ("
                   + "; ".join(f"{b.name}: {b.formulations[0]}" for b in BACKENDS.values()
                               if len(b.formulations) == 1) + "); the folder then "
                   "serves only a robot with that override, as `linmpc bench` uses it.")
@click.option("--native", is_flag=True,
              help=f"Compile for this machine's CPU ({NATIVE_FLAGS}): faster, but the library "
                   "then runs only on CPUs with the same instruction set.")
@click.option("--force", is_flag=True,
              help="Generate and compile even when the folder is up to date (the same code shape, "
                   "problems, compiler and build variables, its sources and build intact), "
                   "which it is otherwise kept as it is.")
def generate_command(robot, generated_dir, timing, methods, solver, native, force):
    """Generate and build the robot's controllers as C: CasADi's C, each method's QP solver
    (DAQP, OSQP, the Riccati solver or HPIPM), a C API, a CMake package and a pkg-config file."""
    from linmpc.codegen.build import BuildError, built_files
    from linmpc.codegen.generate import GenerationError

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    start = time.perf_counter()
    if solver is not None:
        robot = robot.with_mpc(**solver_override(solver))
    try:
        folder, problems = generate_robot(robot, out_dir=generated_dir, timing=timing,
                                          methods=methods, native=native, reuse=not force)
    except (BuildError, GenerationError, ValueError) as err:
        raise click.ClickException(str(err)) from None
    shared, static, example = built_files(folder, robot.name)
    click.echo(f"{robot.name}: {', '.join(p.method for p in problems)} in {folder} "
               f"({time.perf_counter() - start:.1f} s)")
    click.echo(f"  libraries: {shared.name}, {static.name}; example: {example}")
