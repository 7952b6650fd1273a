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
from ..robot import Robot

from .metrics import WINDOW_S
from .output import write_json
from .steps import (METHOD_LABELS, closed_loop_arguments, metrics_table, plot_responses, run_steps,
                    step_tests, steps_result, with_input_bounds)

INERTIA_SCALES = (0.25, 0.5, 1.0, 1.5, 2.0)
KD_FACTOR = 3.0
STABLE_DEG = 2.0


def variants(robot: Robot) -> list[tuple[str, str, Robot]]:
    """(key, label, controller model) for each perturbation."""
    out = [(f"inertia_x{s:g}", f"mass & inertia x{s:g}", robot.with_changes(inertia_scale=s))
           for s in INERTIA_SCALES]
    if "kd" in robot.actuation.values:
        out.append((f"kd_x{KD_FACTOR:g}", f"Kd x{KD_FACTOR:g}",
                    robot.with_changes(kd=KD_FACTOR * robot.actuation.values["kd"])))
    return out


def is_stable(run) -> bool:
    return run.reached(STABLE_DEG, WINDOW_S)


def run_robustness(robot: Robot, methods, progress=None) -> tuple[dict, dict]:
    """(JSON result, runs per variant and method) over every variant."""
    tests = step_tests(robot)
    result = {"robot": robot.name, "joint_names": robot.joint_names, "inertia_scales": list(INERTIA_SCALES),
              "kd_factor": KD_FACTOR, "stable_deg": STABLE_DEG, "stable_window_s": WINDOW_S,
              "variants": {}}
    all_runs = {}
    for key, label, model in variants(robot):
        if progress:
            progress(f"[robustness] {robot.name}: controller model with {label}")
        runs = run_steps(model, methods, tests, plant_robot=robot, progress=progress)
        summary = steps_result(robot, runs, tests)
        for method, method_runs in runs.items():
            summary["methods"][method]["stable"] = all(is_stable(r) for r in method_runs)
        result["variants"][key] = {"label": label, **summary}
        all_runs[key] = runs
    return result, all_runs


def robustness_tables(result: dict) -> str:
    """A stability overview (variant x method), then Table I per variant."""
    methods = list(next(iter(result["variants"].values()))["methods"])
    lines = ["| controller model | " + " | ".join(METHOD_LABELS[m] for m in methods) + " |",
             "|---|" + "---|" * len(methods)]
    for v in result["variants"].values():
        cells = ["stable" if v["methods"][m]["stable"] else "**unstable**" for m in methods]
        lines.append(f"| {v['label']} | " + " | ".join(cells) + " |")
    blocks = []
    for v in result["variants"].values():
        blocks.append(f"\n{result['robot']}, controller model with {v['label']} (mean over the step tests):\n")
        blocks.append(metrics_table([(f"{METHOD_LABELS[m]} ({'stable' if s['stable'] else 'unstable'})", s)
                                     for m, s in v["methods"].items()], result["joint_names"]))
    return "\n".join(lines) + "\n" + "\n".join(blocks)


def plot_sweep(robot: Robot, all_runs: dict, path: Path) -> None:
    """The first step test under every inertia scale: rows links, columns methods."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = [k for k in all_runs if k.startswith("inertia_x")]
    methods = list(all_runs[keys[0]])
    n = robot.n_joints
    fig, axes = plt.subplots(n, len(methods), figsize=(3.6 * len(methods), 1.6 * n + 0.8),
                             sharex=True, sharey="row", squeeze=False)
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(keys)))
    for c, method in enumerate(methods):
        for color, key in zip(colors, keys):
            run = all_runs[key][method][0]
            for j in range(n):
                axes[j, c].plot(run.t, np.rad2deg(run.q[:, j]), color=color, label=key.replace("inertia_", ""))
        for j in range(n):
            axes[j, c].axhline(np.rad2deg(run.q_goal[j]), color="k", ls=":")
            axes[j, c].grid(alpha=0.3)
            axes[j, 0].set_ylabel(f"Link {j + 1} (deg)")
        axes[0, c].set_title(f"{METHOD_LABELS[method]}: model mass & inertia scaled", fontsize=9)
        axes[-1, c].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_robustness(robot: Robot, all_runs: dict, path: Path) -> Path:
    """Fig. 5 (Kd x3, first test) at ``path``; the inertia sweep beside it as *_sweep.png."""
    path = Path(path)
    kd_key = f"kd_x{KD_FACTOR:g}"
    if kd_key in all_runs:
        plot_responses(robot, {m: r[0] for m, r in all_runs[kd_key].items()}, path,
                       f"{robot.name}: controller's Kd x{KD_FACTOR:g}, plant nominal (Fig. 5)")
    sweep = path.with_name(path.stem + "_sweep.png")
    plot_sweep(robot, all_runs, sweep)
    return sweep


@click.command("robustness")
@closed_loop_arguments
@click.option("--json", "json_file", type=click.Path(dir_okay=False, path_type=Path),
              help="Write stability and metrics per variant, method and link here.")
@click.option("--plot", "plot_file", type=click.Path(dir_okay=False, path_type=Path),
              help="Fig. 5-style PNG (Kd x3); the inertia sweep goes beside it as *_sweep.png.")
def robustness_command(robot, methods, input_bounds, json_file, plot_file):
    """Controller model with mass/inertia scaled 0.25-2x and Kd x3, plant nominal (Sec. VII)."""
    robot = with_input_bounds(robot, input_bounds)
    result, all_runs = run_robustness(robot, methods, progress=progress)
    click.echo(robustness_tables(result))
    if json_file:
        write_json(json_file, result)
        progress(f"wrote {json_file}")
    if plot_file:
        sweep = plot_robustness(robot, all_runs, plot_file)
        progress(f"wrote {plot_file} and {sweep}")
