"""The commands: `linmpc tune` (one method's weights) and `linmpc tune-study` (is CT easier to
tune?)."""
from __future__ import annotations

import time
from pathlib import Path

import click

from linmpc.codegen.methods import method_names

from ...cli_types import POSITIVE, ROBOT, json_option, plot_option, progress, write_outputs
from ...parallel import Executor, executor_options
from ..output import write_json
from ..steps import plant_option
from ..study_settings import robots_for
from ..style import METHOD_LABELS
from .apply import apply_weights, source_note, weights_snippet
from .report import plot_best_so_far, plot_tuning_study, result_lines, tuning_study_report
from .search import OBJECTIVES, Tuning, default_storage, objective_of
from .study import run_tuning_study


@click.command("tune")
@click.argument("robot", type=ROBOT)
@click.option("--method", type=click.Choice(method_names()), default="ct", show_default=True,
              help="The method whose weights to tune.")
@click.option("--trials", type=click.IntRange(min=1), default=50, show_default=True,
              help="Trials to run now (added to the study's earlier ones).")
@click.option("--objective", type=click.Choice(list(OBJECTIVES)), default="score", show_default=True,
              help="score: the tuning score of the step tests; table-i: closeness to the paper's "
                   "Table I (robots whose file gives it, [studies.steps.table_i]).")
@click.option("--storage", default=None,
              help="Optuna RDB storage URL  [default: sqlite:///results/tune_<robot>.db]")
@click.option("--study-name", default=None, help="[default: <robot>-<method>-<objective>]")
@click.option("--seed", type=int, default=0, show_default=True, help="The TPE sampler's seed.")
@executor_options
@click.option("--duration", type=POSITIVE, default=None,
              help="Simulated time per step test, s (default: the robot file's, as `linmpc steps`).")
@click.option("--apply", "apply_", is_flag=True,
              help="Write the best weights into the robot file ([mpc.<method>.weights], with a note).")
@json_option("Write the study's trials, best weights and metrics here.")
@plot_option("PNG of the best value so far against trials.")
@plant_option
def tune_command(robot, method, trials, objective, storage, study_name, seed, jobs, dask_address,
                 duration, apply_, json_file, plot_file, plant):
    """Tune a method's MPC weights per joint with Optuna (TPE) on the step tests.

    Each trial runs the robot's step tests through the compiled C with its weights as run-time
    parameters. A second run with the same storage continues the study. Prints the best weights
    as a [mpc.<method>.weights] snippet for the robot file.
    """
    storage = storage or default_storage(robot)
    started = time.perf_counter()
    with Executor(jobs, dask_address) as executor:
        tuning = Tuning(robot, method, objective, storage, study_name, seed, duration_s=duration, plant=plant)
        earlier = len(tuning.completed())
        progress(f"[tune] {robot.name} {method}: {trials} trials on {executor.where}"
                 + (f", continuing {earlier} earlier ones" if earlier else ""))
        tuning.run(trials, executor)
    result = tuning.result()
    result["wall_time_s"] = time.perf_counter() - started
    for line in result_lines(result):
        click.echo(line)
    command = f"linmpc tune {robot.name} --method {method}" + \
        (f" --objective {objective}" if objective != "score" else "")
    note = source_note(result, command)
    click.echo("")
    if result["improved"] or objective_of(result, "file") is None:
        click.echo(weights_snippet(method, result["best_weights"], note))
    else:
        click.echo(f"No trial improved on the file's weights ({objective_of(result, 'file'):.4g}); "
                   "nothing to apply.")
    curve = [(METHOD_LABELS.get(method, method), method, objective_of(result, "best_so_far"))]
    write_outputs(result, json_file, plot_file, lambda path: plot_best_so_far(
        curve, path, OBJECTIVES[objective], f"{robot.name}: Optuna TPE, study '{tuning.study_name}'"))
    if apply_ and result["improved"]:
        path = apply_weights(robot, method, result["best_weights"], note)
        progress(f"wrote the best {method} weights into {path}")


@click.command("tune-study")
@click.option("--trials", type=click.IntRange(min=1), default=100, show_default=True,
              help="Trials per robot and method.")
@click.option("--fit-trials", type=click.IntRange(min=0), default=None,
              help="Trials per method fitting the paper's Table I, on the robots whose file gives it "
              "(0: none)  [default: --trials]")
@click.option("--sensitivity-samples", type=click.IntRange(min=1), default=16, show_default=True,
              help="Perturbed weight sets around each best.")
@click.option("--robots", default=lambda: ",".join(robots_for("tune-study")),
              show_default="the robots whose file names the tune-study", help="Comma-separated robots.")
@click.option("--seed", type=int, default=0, show_default=True)
@executor_options
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("results"),
              show_default=True, help="Folder for tune_study.md, .json and .png.")
def tune_study_command(trials, fit_trials, sensitivity_samples, robots, seed, jobs, dask_address, out):
    """Is CT easier to tune? Every method of each robot tuned with the same budget (`make tune`)."""
    names = [name.strip() for name in robots.split(",") if name.strip()]
    started = time.perf_counter()
    with Executor(jobs, dask_address) as executor:
        result = run_tuning_study(executor, trials, sensitivity_samples,
                                  trials if fit_trials is None else fit_trials, names, seed=seed,
                                  progress=progress)
    result["wall_time_s"] = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    plot_tuning_study(result, out / "tune_study.png")
    text = "\n".join(["# Tuning study", "", *tuning_study_report(result, "tune_study.png"), "",
                      f"The study took {result['wall_time_s']:.0f} s.", ""])
    (out / "tune_study.md").write_text(text)
    write_json(out / "tune_study.json", result)
    click.echo(text)
    progress(f"wrote {out / 'tune_study.md'}, {out / 'tune_study.json'} and {out / 'tune_study.png'}")
