"""Robustness to model error (paper Sec. VII, Fig. 5): the controller's model is wrong, the plant
is not.

The paper perturbed the controller model's masses and inertias "by +-100%" and, separately,
tripled its Kd. -100% would be a massless model (no dynamics to predict with), so the sweep
scales every link's mass and inertia by 0.25, 0.5, 1 (nominal), 1.5 and 2, i.e. -75% to +100%;
the Kd test triples the controller's Kd. Each variant runs the robot's four step tests
(runtime/studies/steps.py) against the unchanged nominal plant.

Stable: in every test the arm stays bounded (never pi rad from its goal) and spends the last
WINDOW_S (0.2 s) within STABLE_DEG of the goal on every joint, i.e. it has come to rest near the goal
rather than diverging or oscillating.

The Monte Carlo sweep (``--monte-carlo SAMPLES``) draws the controller model's errors at random
instead: each link's mass and rotational inertia scaled by independent factors log-uniform in
[1/MC_SCALE, MC_SCALE], each joint's Kd by one log-uniform in [1/KD_FACTOR, KD_FACTOR], and a
payload on the last link the model believes in, uniform in [0, the payload study's mass] at that
study's position (runtime/studies/payload.py). Every sample runs the step tests of every method
as tasks (runtime/studies/step_tasks.py) through joblib: here, in local processes (``--jobs``) or
on a dask cluster (``--dask``), with the same numbers wherever they run.
"""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from ..cli_types import progress, json_option, plot_option, write_outputs
from ..parallel import Executor, executor_options
from ..plants import PlantChoice
from linmpc.codegen.robot import Robot

from .metrics import WINDOW_S
from .study_settings import payload_settings
from .steps import (check_methods_available, closed_loop_arguments, format_value, plant_option, plot_responses,
                    run_steps, step_tests, steps_result, with_input_bounds)
from .style import METHOD_COLORS, METHOD_LABELS, METHOD_LINESTYLES, pyplot, save_figure

INERTIA_SCALES = (0.25, 0.5, 1.0, 1.5, 2.0)
KD_FACTOR = 3.0
STABLE_DEG = 2.0
MC_SCALE = 2.0


def variants(robot: Robot, scales=INERTIA_SCALES) -> list[tuple[str, str, Robot]]:
    """(key, label, controller model) for each perturbation."""
    out = [(f"inertia_x{s:g}", f"mass & inertia x{s:g}", robot.with_changes(mass_scale=s, inertia_scale=s))
           for s in scales]
    if "kd" in robot.actuation.values:
        out.append((f"kd_x{KD_FACTOR:g}", f"Kd x{KD_FACTOR:g}",
                    robot.with_changes(kd=KD_FACTOR * robot.actuation.values["kd"])))
    return out


def is_stable(run) -> bool:
    return run.reached(STABLE_DEG, WINDOW_S)


def run_robustness(robot: Robot, methods, progress=None, scales=INERTIA_SCALES, tests=None,
                   duration=None, plant: PlantChoice = PlantChoice()) -> tuple[dict, dict]:
    """(JSON result, runs per variant and method) over every variant (``scales``, Kd) on the
    ``plant``; ``tests`` and ``duration`` as run_steps takes them (default: the robot's four step
    tests and time)."""
    tests = tests if tests is not None else step_tests(robot)
    result = {"robot": robot.name, "joint_names": robot.joint_names, "inertia_scales": list(scales),
              "kd_factor": KD_FACTOR, "stable_deg": STABLE_DEG, "stable_window_s": WINDOW_S,
              **plant.describe(), "variants": {}}
    all_runs = {}
    for key, label, model in variants(robot, scales):
        if progress:
            progress(f"[robustness] {robot.name}: controller model with {label}")
        runs = run_steps(model, methods, tests, duration, plant_robot=robot, progress=progress, plant=plant)
        summary = steps_result(robot, runs, tests)
        for method, method_runs in runs.items():
            summary["methods"][method]["stable"] = all(is_stable(r) for r in method_runs)
            summary["methods"][method]["end_error_deg"] = max(r.end_error_deg() for r in method_runs)
        result["variants"][key] = {"label": label, **summary}
        all_runs[key] = runs
    return result, all_runs


def _mean(values) -> float:
    """Mean over links, NaN (a metric that does not exist) if any link's is."""
    return float(np.mean(np.asarray(values, dtype=float)))


def robustness_table(result: dict) -> str:
    """Markdown, one row per controller model, one cell per method: stable or not, and the mean
    over links of Table I's rise, settling time and overshoot."""
    methods = list(next(iter(result["variants"].values()))["methods"])
    lines = [f"Mean over links and step tests: 90% rise (s) / ±5% settle (s) / overshoot (%); "
             f"stable: bounded and within {result['stable_deg']:g} deg of the goal over the last "
             f"{result['stable_window_s']:g} s of every test.", "",
             "| controller model | " + " | ".join(METHOD_LABELS[m] for m in methods) + " |",
             "|---|" + "---|" * len(methods)]
    for v in result["variants"].values():
        cells = []
        for m in methods:
            s = v["methods"][m]
            numbers = " / ".join(format_value(_mean(s[key]), digits) for key, digits in
                                 (("rise_s", 3), ("settle_s", 3), ("overshoot_pct", 1)))
            cells.append(f"{numbers}" if s["stable"] else f"**unstable** ({numbers})")
        lines.append(f"| {v['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_metrics(result: dict, path: Path) -> None:
    """Table I's metrics (mean over links) and the end error against the controller model's
    mass & inertia scale, one line per method; the Kd variant as its own point at the right."""
    plt = pyplot()
    variants_ = result["variants"]
    keys = list(variants_)
    positions = np.arange(len(keys))
    inertia = [i for i, k in enumerate(keys) if k.startswith("inertia_")]
    methods = list(variants_[keys[0]]["methods"])
    panels = (("rise_s", "90% rise (s)"), ("settle_s", "±5% settling (s)"),
              ("overshoot_pct", "overshoot (%)"), ("end_error_deg", "largest error, last "
                                                   f"{result['stable_window_s']:g} s (deg)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(14, 3.4), squeeze=False)
    for ax, (key, title) in zip(axes[0], panels):
        for method in methods:
            values = np.array([_mean(variants_[k]["methods"][method][key]) for k in keys])
            stable = np.array([variants_[k]["methods"][method]["stable"] for k in keys])
            color = METHOD_COLORS.get(method)
            ax.plot(positions[inertia], values[inertia], color=color,
                    ls=METHOD_LINESTYLES.get(method, "-"), label=METHOD_LABELS[method])
            ax.plot(positions[stable], values[stable], "o", color=color)
            ax.plot(positions[~stable], values[~stable], "x", color=color, ms=9, mew=2)
        if key == "end_error_deg":
            ax.set_yscale("log")
            ax.axhline(result["stable_deg"], color="k", ls="--", lw=0.8)
        ax.set_xticks(positions, [variants_[k]["label"].replace("mass & inertia ", "")
                                  for k in keys], fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[0, 0].set_xlabel("controller model: mass & inertia scale, Kd", fontsize=8)
    fig.suptitle(f"{result['robot']}: controller model perturbed, plant nominal (o stable, "
                 f"x unstable; dashed: the {result['stable_deg']:g} deg stability limit)", fontsize=9)
    save_figure(fig, path)


def plot_robustness(robot: Robot, result: dict, all_runs: dict, path: Path) -> Path:
    """Fig. 5 (Kd x3, first test) at ``path``; the metrics against the perturbation beside it
    as *_metrics.png, whose path is returned."""
    path = Path(path)
    kd_key = f"kd_x{KD_FACTOR:g}"
    if kd_key in all_runs:
        plot_responses(robot, {m: r[0] for m, r in all_runs[kd_key].items()}, path,
                       f"{robot.name}: controller's Kd x{KD_FACTOR:g}, plant nominal (Fig. 5)")
    metrics = path.with_name(path.stem + "_metrics.png")
    plot_metrics(result, metrics)
    return metrics


def monte_carlo_models(robot: Robot, samples: int, seed: int = 0) -> list[dict]:
    """The controller model's run-time parameters of each Monte Carlo sample (see the module)."""
    settings = payload_settings(robot)
    payload_kg, payload_com = settings.mass_kg, settings.com_m
    rng = np.random.default_rng(seed)
    n = robot.n_joints

    def log_uniform(factor, size):
        return np.exp(rng.uniform(-np.log(factor), np.log(factor), size))

    models = []
    for _ in range(samples):
        model = {"mass_scale": log_uniform(MC_SCALE, n), "inertia_scale": log_uniform(MC_SCALE, n),
                 "payload_mass": [rng.uniform(0.0, payload_kg)], "payload_com": list(payload_com)}
        if "kd" in robot.actuation.values:
            model["kd"] = robot.actuation.values["kd"] * log_uniform(KD_FACTOR, n)
        models.append(model)
    return models


def _model_json(robot: Robot, model: dict) -> dict:
    """A sample's controller model for the JSON, quantities with their units in the keys."""
    out = {"mass_scale": model["mass_scale"], "inertia_scale": model["inertia_scale"],
           "payload_kg": model["payload_mass"][0], "payload_com_m": model["payload_com"]}
    if "kd" in model:
        out["kd_scale"] = np.asarray(model["kd"]) / np.where(robot.kd > 0, robot.kd, 1.0)
    return out


def run_monte_carlo(robot: Robot, methods, samples: int, executor: Executor, seed: int = 0,
                    tests=None, duration=None, plant: PlantChoice = PlantChoice()) -> dict:
    """Every method on the step tests with each sample's controller model, the ``plant`` nominal:
    per method and sample, stable or not and the mean over tests and links of Table I's metrics."""
    from .step_tasks import ensure_generated, run_step_task, step_tasks
    from .steps import duration_for
    tests = tests if tests is not None else step_tests(robot)
    duration = duration if duration is not None else duration_for(robot)
    models = monte_carlo_models(robot, samples, seed)
    ensure_generated(robot)
    tasks = [task for method in methods for model in models
             for task in step_tasks(robot, method, tests, duration, model, plant)]
    outcomes = executor.map(run_step_task, tasks, bar=f"monte carlo {robot.name}")
    per_sample = len(tests)
    result = {"robot": robot.name, "joint_names": robot.joint_names, "dt_s": robot.dt,
              "duration_s": duration, **plant.describe(), "samples": samples, "seed": seed, "mass_inertia_factor_max": MC_SCALE,
              "kd_factor_max": KD_FACTOR, "stable_deg": STABLE_DEG, "stable_window_s": WINDOW_S,
              "models": [_model_json(robot, model) for model in models], "methods": {}}
    for m, method in enumerate(methods):
        rows = []
        for k in range(samples):
            start = (m * samples + k) * per_sample
            runs = outcomes[start:start + per_sample]
            rows.append({"stable": all(not r["diverged"] and r["end_error_deg"] <= STABLE_DEG for r in runs),
                         "end_error_deg": max(r["end_error_deg"] for r in runs),
                         **{key: _mean([r[key] for r in runs]) for key in ("rise_s", "settle_s", "overshoot_pct")}})
        result["methods"][method] = rows
    return result


def monte_carlo_table(result: dict) -> str:
    """Markdown, one row per method: the share of stable samples and the median and worst of the
    metrics over the samples."""
    lines = [f"{result['samples']} controller models: each link's mass and inertia x"
             f"[1/{result['mass_inertia_factor_max']:g}, {result['mass_inertia_factor_max']:g}], each "
             f"Kd x[1/{result['kd_factor_max']:g}, {result['kd_factor_max']:g}] (log-uniform), a payload "
             "the plant does not carry; the plant nominal. Median (worst) over the samples of the mean "
             "over links and tests (—: the sample's arm did not rise or settle in some test).", "",
             "| method | stable | 90% rise (s) | ±5% settle (s) | overshoot (%) | largest error, last "
             f"{result['stable_window_s']:g} s (deg) |", "|---|---:|---:|---:|---:|---:|"]
    for method, rows in result["methods"].items():
        cells = [f"{sum(r['stable'] for r in rows)}/{len(rows)}"]
        for key, digits in (("rise_s", 3), ("settle_s", 3), ("overshoot_pct", 1), ("end_error_deg", 2)):
            # a metric a sample does not have (never settled) ranks as the worst
            values = np.nan_to_num(np.array([r[key] for r in rows], dtype=float), nan=np.inf)
            cells.append(f"{format_value(float(np.median(values)), digits)} "
                         f"({format_value(float(np.max(values)), digits)})")
        lines.append(f"| {METHOD_LABELS[method]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


@click.command("robustness")
@closed_loop_arguments
@json_option("Write stability and metrics per variant, method and link here.")
@plot_option("Fig. 5-style PNG (Kd x3); the metrics against the perturbation go beside it as "
             "*_metrics.png.")
@click.option("--monte-carlo", "samples", type=click.IntRange(min=1), default=None, metavar="SAMPLES",
              help="Instead: this many random controller models (mass, inertia, Kd, payload).")
@click.option("--seed", type=int, default=0, show_default=True, help="The Monte Carlo draws' seed.")
@executor_options
@plant_option
def robustness_command(robot, methods, input_bounds, json_file, plot_file, samples, seed, jobs,
                       dask_address, plant):
    """Controller model with mass/inertia scaled 0.25-2x and Kd x3, plant nominal (Sec. VII);
    or, with --monte-carlo, random controller models."""
    check_methods_available(robot, methods)
    if samples is None and (jobs != 1 or dask_address is not None):
        raise click.UsageError("--jobs and --dask run the Monte Carlo sweep's tasks: add --monte-carlo SAMPLES")
    if samples is not None and input_bounds is not None:
        raise click.UsageError("--input-bounds changes the generated code, and the Monte Carlo tasks run "
                               "the robot file's: set input_bounds in the file instead")
    robot = with_input_bounds(robot, input_bounds)
    if samples is not None:
        if plot_file:
            raise click.UsageError("--plot is the fixed sweep's; the Monte Carlo sweep has --json")
        with Executor(jobs, dask_address) as executor:
            progress(f"[robustness] {robot.name}: {samples} random controller models on {executor.where}")
            result = run_monte_carlo(robot, methods, samples, executor, seed, plant=plant)
        click.echo(monte_carlo_table(result))
        write_outputs(result, json_file)
        return
    result, all_runs = run_robustness(robot, methods, progress=progress, plant=plant)
    click.echo(robustness_table(result))
    write_outputs(result, json_file, plot_file, lambda path: plot_robustness(robot, result, all_runs, path))
