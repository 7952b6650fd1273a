"""The accuracy and jacobians studies' click commands, registered in runtime/cli.py."""
from __future__ import annotations


import click

from ..cli_types import POSITIVE, ROBOT, progress, json_option, plot_option, write_outputs
from . import accuracy, error_bounds, jacobians


@click.command("accuracy")
@click.argument("robot", type=ROBOT)
@json_option("Write the errors (per method and joint, per horizon, horizon sweep) and, with "
             "--bounds, the error bounds' tightness here.")
@plot_option("Fig. 3-style PNG; the horizon-growth plot goes beside it as *_horizons.png, the "
             "bounds' as *_bounds.png.")
@click.option("--horizon", type=click.IntRange(min=1), default=accuracy.PAPER_HORIZON,
              show_default=True, help="Prediction steps between restarts from the true state.")
@click.option("--dt", type=POSITIVE, default=accuracy.PAPER_DT,
              show_default=True, help="Prediction step, s (the paper's Fig. 3 used 0.005 s).")
@click.option("--duration", type=POSITIVE,
              default=accuracy.DEFAULT_DURATION, show_default=True,
              help="Simulated time, s; only whole horizons are evaluated.")
@click.option("--bounds/--no-bounds", default=True, show_default=True,
              help="Also bound every prediction's error (from the plant's second derivatives, "
                   "CasADi) and check the bound on every sample.")
def accuracy_command(robot, json_file, plot_file, horizon, dt, duration, bounds):
    """Prediction error of TS, FS and CT against the nonlinear plant after a step (Sec. V, Fig. 3),
    and its bound against the horizon."""
    try:
        study = accuracy.run_accuracy_study(robot, horizon=horizon, dt=dt, duration=duration,
                                            progress=progress)
    except ValueError as err:
        raise click.UsageError(str(err)) from None
    result = study.to_json()
    click.echo(accuracy.format_table(result))
    bound = error_bounds.run_error_bounds(study, progress=progress) if bounds else None
    if bound is not None:
        result["error_bounds"] = bound.to_json()
        click.echo("\n" + error_bounds.format_table(result["error_bounds"]))

    write_outputs(result, json_file, plot_file, lambda path: error_bounds.plot_study(study, result, bound, path))


@click.command("jacobians")
@click.argument("robot", type=ROBOT)
@json_option("Write the errors, operation counts and evaluation times per Jacobian here.")
@click.option("--samples", type=click.IntRange(min=1), default=jacobians.DEFAULT_SAMPLES,
              show_default=True, help="Random states to compare the Jacobians at.")
def jacobians_command(robot, json_file, samples):
    """Forward and central differences against the exact TS Jacobian: error and cost."""
    result = jacobians.run_jacobian_study(robot, samples=samples, progress=progress)
    click.echo(jacobians.format_table(result))
    write_outputs(result, json_file)
