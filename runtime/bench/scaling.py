"""Scaling: the synthetic chain's step time against the number of joints."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from linmpc.codegen.methods import method_class, method_names

from ..studies.style import METHOD_COLORS, pyplot, save_figure
from .common import is_file_solver_row
from linmpc.codegen.robot import load_robot


def chain_robots(sizes, parent: Path):
    from ..synthetic_chain import write_chain
    return [load_robot(write_chain(parent, n)) for n in sizes]


def fit_scaling(rows: list[dict]) -> dict:
    """Per method, log-log least squares of linmpc-c's median step against joints:
    t = a * n^slope, with the fitted points' spread."""
    fits = {}
    for method in method_names():
        points = sorted((r["joints"], r["median_us"]) for r in rows
                        if r["method"] == method and is_file_solver_row(r))
        if len(points) < 2:
            continue
        n, t = np.log([p[0] for p in points]), np.log([p[1] for p in points])
        slope, intercept = np.polyfit(n, t, 1)
        residual = t - (slope * n + intercept)
        fits[method] = {"slope": float(slope), "a_us": float(math.exp(intercept)),
                        "joints": [p[0] for p in points], "median_us": [p[1] for p in points],
                        "max_log_residual": float(np.max(np.abs(residual)))}
    return fits


def plot_scaling(rows: list[dict], fits: dict, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for method, fit in fits.items():
        n = np.array(fit["joints"], dtype=float)
        ax.plot(n, fit["median_us"], "o-", color=METHOD_COLORS.get(method),
                label=f"{method_class(method).label} linmpc-c (~n^{fit['slope']:.2f})")
        peer = sorted((r["joints"], r["median_us"]) for r in rows if r["method"] == method
                      and r["impl"] == "osqp-python" and r["joints"] in fit["joints"])
        if peer:
            ax.plot(*zip(*peer), "s--", color=METHOD_COLORS.get(method), alpha=0.5,
                    label=f"{method_class(method).label} osqp-python (solve only)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("joints (synthetic serial chain)")
    ax.set_ylabel("control step, median (us)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    save_figure(fig, path)
