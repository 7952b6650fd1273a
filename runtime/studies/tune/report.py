"""The tuning's results as text and figures: a study's lines, the best value so far against
trials, and the tuning study's report with its Table I fit."""
from __future__ import annotations

from pathlib import Path

import numpy as np


from ..steps import METRIC_HEADERS, format_metric
from ..style import METHOD_COLORS, METHOD_LABELS, METHOD_LINESTYLES, pyplot, save_figure
from .search import NEAR_BEST_FRACTION, OBJECTIVES, TABLE_I_OVERSHOOT_SCALE_PCT, objective_of


def result_lines(result: dict) -> list[str]:
    """What `linmpc tune` prints: the study, the best against the file's weights."""
    label = OBJECTIVES[result["objective"]]
    unit = " s" if result["objective"] == "score" else ""
    lines = [f"{result['robot']} {METHOD_LABELS.get(result['method'], result['method'])}: "
             f"{result['trials']} trials in study '{result['study_name']}' "
             f"({result['storage'] or 'in memory'})"]
    if objective_of(result, "file") is not None:
        lines.append(f"  the file's weights: {label} {objective_of(result, 'file'):.4g}{unit}")
    lines.append(f"  best (trial {result['best_trial']}): {label} {objective_of(result, 'best'):.4g}{unit}"
                 f", within {100 * NEAR_BEST_FRACTION:g} % of it after "
                 f"{result['trials_to_near_best']} trials")
    best = result["best_summary"]
    lines.append(f"  at the best: goals reached {best['reached']}/{result['tests']}, mean rise "
                 f"{np.mean(best['rise_s']):.3f} s, settle {np.mean(best['settle_s']):.3f} s, "
                 f"overshoot {np.mean(best['overshoot_pct']):.1f} %")
    return lines


def plot_best_so_far(curves: list[tuple[str, str, list[float]]], path: Path, ylabel: str,
                     title: str) -> None:
    """Best-so-far against trials, one line per (label, method, best_so_far)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for label, method, best in curves:
        ax.plot(np.arange(1, len(best) + 1), best, color=METHOD_COLORS.get(method),
                ls=METHOD_LINESTYLES.get(method, "-"), label=label)
    ax.set_xlabel("trial")
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    save_figure(fig, path)


def _within(entry: dict) -> str:
    return f"{entry['trials_to_near_best']}/{entry['trials']}"


def tuning_study_report(result: dict, figure: str) -> list[str]:
    """The study as Markdown: per robot and method the file's and the best score, the trials to
    come within NEAR_BEST_FRACTION of the best, the spread under the perturbations; the Table I
    fit against the paper."""
    lines = [f"Optuna TPE (seed {result['seed']}), {result['trials']} trials per robot and method "
             f"on {result['where']}, the first the robot file's weights; the objective the tuning "
             "score (s, lower is better: runtime/studies/metrics.py) over the robot's four step "
             f"tests. Sensitivity: the best weights each times a factor uniform in "
             f"±{result['perturbation_pct']:g} %, {result['sensitivity_samples']} samples; the score's "
             "change against the best: the median of its size (the largest increase).", "",
             "| robot | method | weights tuned | file's score (s) | best score (s) | trials to within "
             f"{result['near_best_pct']:g} % | score change at ±{result['perturbation_pct']:g} % (%) "
             "| best: goals reached |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for name, robot in result["robots"].items():
        for method, e in robot["methods"].items():
            s = e["sensitivity"]
            lines.append(f"| {name} | {METHOD_LABELS[method]} | {len(e['space'])} | {objective_of(e, 'file'):.3f} "
                         f"| {objective_of(e, 'best'):.3f} | {_within(e)} | {s['change_median_size_pct']:.1f} "
                         f"({s['change_max_pct']:+.1f}) | {e['best_summary']['reached']}/{e['tests']} |")
    lines += ["", f"![best score so far against trials]({figure})", ""]
    for name, robot in result["robots"].items():
        entries = robot["methods"]
        if "ct" not in entries or len(entries) < 2:
            continue
        others = [m for m in entries if m != "ct"]
        ct = entries["ct"]
        slower = [METHOD_LABELS[m] for m in others
                  if ct["trials_to_near_best"] > entries[m]["trials_to_near_best"]]
        flatter = all(ct["sensitivity"]["change_median_size_pct"]
                      <= entries[m]["sensitivity"]["change_median_size_pct"] for m in others)
        kept = [METHOD_LABELS[m] for m, e in entries.items() if not e["improved"]]
        lines.append(f"- {name}: CT came within {result['near_best_pct']:g} % of its best after "
                     f"{ct['trials_to_near_best']} trial(s) ("
                     + ", ".join(f"{METHOD_LABELS[m]} {entries[m]['trials_to_near_best']}" for m in others)
                     + "): " + (f"more than {' and '.join(slower)}" if slower else "no more than the others")
                     + "; its score moves by "
                     f"{ct['sensitivity']['change_median_size_pct']:.1f} % (median) under the perturbations, "
                     + ("the least" if flatter else "not the least") + " of the methods"
                     + (f"; no trial improved on the file's weights for {', '.join(kept)}" if kept else "")
                     + ".")
    for name, fit in (result.get("table_i_fit") or {}).items():
        lines += _table_i_fit_report(name, fit["paper"], fit["methods"])
    return lines


def _table_i_fit_report(name: str, paper: dict, fit: dict) -> list[str]:
    """The Table I fit of one robot against the paper's values (its file's)."""
    links = f"links 1-{len(next(iter(paper.values()))['rise_s'])}"
    lines = ["", f"### Fitting the paper's Table I ({name})", "",
              f"Weights searched ({next(iter(fit.values()))['trials']} trials per method) for the "
              "step tests' Table I metrics (mean over the tests) closest to the paper's: the "
              "distance is the mean over links and metrics of the relative error of rise and "
              f"settling time and the overshoot error in units of {TABLE_I_OVERSHOOT_SCALE_PCT:g} "
              "percentage points (0 = Table I exactly; the file's weights give the first trial's).", "",
              f"| method | distance: file's weights | best | metric | paper ({links}) | best fit ({links}) |",
              "|---|---:|---:|---|---|---|"]
    for method, e in fit.items():
        for k, metric in enumerate(("rise_s", "settle_s", "overshoot_pct")):
            published = ", ".join(f"{v:g}" for v in paper[method][metric])
            ours = format_metric(metric, e["best_summary"][metric])
            head = (f"| {METHOD_LABELS[method]} | {objective_of(e, 'file'):.3f} | {objective_of(e, 'best'):.3f} |" if k == 0
                    else "| | | |")
            lines.append(f"{head} {METRIC_HEADERS[metric]} | {published} | {ours} |")
    if {"ts", "fs"} <= set(fit):
        fs_os, ts_os = (fit[m]["best_summary"]["overshoot_pct"][0] for m in ("fs", "ts"))
        paper_fs, paper_ts = (paper[m]["overshoot_pct"][0] for m in ("fs", "ts"))
        both = (abs(fs_os - paper_fs) <= TABLE_I_OVERSHOOT_SCALE_PCT
                and abs(ts_os - paper_ts) <= TABLE_I_OVERSHOOT_SCALE_PCT)
        lines += ["", f"- Link 1 overshoot at the best fits: FS {fs_os:.1f} % (the paper {paper_fs:g} %), "
                  f"TS {ts_os:.1f} % (the paper {paper_ts:g} %): "
                  + (f"both within {TABLE_I_OVERSHOOT_SCALE_PCT:g} points of the paper, so weights of "
                     "their own reproduce FS's large overshoot beside TS's small one." if both else
                     f"not both within {TABLE_I_OVERSHOOT_SCALE_PCT:g} points of the paper: these "
                     "searches found no weights reproducing FS's overshoot with TS's.")]
    return lines


def plot_tuning_study(result: dict, path: Path) -> None:
    """Best score so far against trials: a panel per robot, a line per method; the Table I fit's
    distance in a last panel."""
    plt = pyplot()
    panels = [(name, "tuning score (s)", robot["methods"]) for name, robot in result["robots"].items()]
    panels += [(f"{name}: fit to Table I", "distance to Table I", fit["methods"])
               for name, fit in (result.get("table_i_fit") or {}).items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False)
    for ax, (title, ylabel, entries) in zip(axes[0], panels):
        for method, e in entries.items():
            best = objective_of(e, "best_so_far")
            ax.plot(np.arange(1, len(best) + 1), best, color=METHOD_COLORS.get(method),
                    ls=METHOD_LINESTYLES.get(method, "-"), label=METHOD_LABELS[method])
        ax.set_yscale("log")
        ax.set_xlabel("trial", fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(f"Optuna TPE, seed {result['seed']}: best value so far (trial 1: the robot file's weights)",
                 fontsize=9)
    save_figure(fig, path)
