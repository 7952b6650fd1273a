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
"""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from ..cli_types import progress
from linmpc.codegen.robot import Robot

from .metrics import WINDOW_S
from .output import write_json
from .steps import (check_methods_available, closed_loop_arguments, format_value, plot_responses, run_steps, step_tests,
                    steps_result, with_input_bounds)
from .style import METHOD_COLORS, METHOD_LABELS, METHOD_LINESTYLES

INERTIA_SCALES = (0.25, 0.5, 1.0, 1.5, 2.0)
KD_FACTOR = 3.0
STABLE_DEG = 2.0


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
                   duration=None) -> tuple[dict, dict]:
    """(JSON result, runs per variant and method) over every variant (``scales``, Kd); ``tests``
    and ``duration`` as run_steps takes them (default: the robot's four step tests and time)."""
    tests = tests if tests is not None else step_tests(robot)
    result = {"robot": robot.name, "joint_names": robot.joint_names, "inertia_scales": list(scales),
              "kd_factor": KD_FACTOR, "stable_deg": STABLE_DEG, "stable_window_s": WINDOW_S,
              "variants": {}}
    all_runs = {}
    for key, label, model in variants(robot, scales):
        if progress:
            progress(f"[robustness] {robot.name}: controller model with {label}")
        runs = run_steps(model, methods, tests, duration, plant_robot=robot, progress=progress)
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
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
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
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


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


@click.command("robustness")
@closed_loop_arguments
@click.option("--json", "json_file", type=click.Path(dir_okay=False, path_type=Path),
              help="Write stability and metrics per variant, method and link here.")
@click.option("--plot", "plot_file", type=click.Path(dir_okay=False, path_type=Path),
              help="Fig. 5-style PNG (Kd x3); the metrics against the perturbation go beside it "
                   "as *_metrics.png.")
def robustness_command(robot, methods, input_bounds, json_file, plot_file):
    """Controller model with mass/inertia scaled 0.25-2x and Kd x3, plant nominal (Sec. VII)."""
    check_methods_available(robot, methods)
    robot = with_input_bounds(robot, input_bounds)
    result, all_runs = run_robustness(robot, methods, progress=progress)
    click.echo(robustness_table(result))
    if json_file:
        write_json(json_file, result)
        progress(f"wrote {json_file}")
    if plot_file:
        metrics = plot_robustness(robot, result, all_runs, plot_file)
        progress(f"wrote {plot_file} and {metrics}")
