"""Bounds on the linear models' prediction error against the horizon (the paper's future work,
Sec. IX: "bounds on the approximation error"), checked on every sample of the accuracy study.

Every method predicts with an affine model built at the measured state x_0 and the held input u,
on the whole state x^_{k+1} = Ad x^_k + Bd u + c (``whole_state_model``: CT's per-joint blocks in
their places); the plant steps x_{k+1} = F(x_k, u), F its RK4 (``rk4_step``). The prediction
error e_k = x_k - x^_k, e_0 = 0, obeys exactly

    e_{k+1} = Ad e_k + rho(x_k),   rho(x) = F(x, u) - Ad x - Bd u - c,

so e_k = sum_{j<k} Ad^(k-1-j) rho(x_j) and, componentwise, |e_k| <= sum_{j<k} |Ad^(k-1-j)| |rho(x_j)|.
The model is affine in x, so rho's second derivative is the dynamics' own, and Taylor's theorem
with the integral remainder about x_0, delta = x_j - x_0, gives

    |rho(x_j)| <= |rho(x_0) + rho'(x_0) delta| + 1/2 max_{0<=t<=1} |F''(x_0 + t delta)[delta, delta]|,

rho'(x_0) = F'(x_0) - Ad. The parts say where each method's error comes from: rho(x_0) is the
model's error at its own point (the hold of a model that is exact only at x_0: O(dt^2)); the
first-order term is what a method's Jacobian leaves out (TS's is exact, so only the hold's
O(dt^2) is left; FS drops the derivative of A(x) and B(x), CT the coupling between joints); the
second-order term is the dynamics' curvature over the distance travelled, the only part that
grows as its square. F'(x_0) delta and F''[delta, delta] are CasADi's forward derivatives of the
plant's RK4 along delta.

Assumptions: the input is held at the linearization input (the accuracy study's case; an input
that moves adds u - u_0 to delta in the same formula); the max over t is taken at CURVATURE_POINTS
evenly spaced points of the segment, not over the whole of it; the plant is the model's own RK4
with the model's parameters (a plant with what the model leaves out adds its difference to rho);
the states x_j the plant passes through are known, so the bound is a posteriori, in the distances
travelled.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from linmpc.codegen.linearization import make_linearization

from ..nmpc import rk4_step
from .accuracy import (AccuracyStudy, horizon_plot_path, plot_horizon_sweep, plot_predictions,
                       whole_state_model)
from .style import METHOD_COLORS, METHOD_NAMES, pyplot, save_figure

# The segment's ends and middle: 2, 5 and 9 points give the same bound / error medians to 4
# digits on baxter7's accuracy study (its curvature varies little over one segment).
CURVATURE_POINTS = 3
# The plant integrates Pinocchio's ABA and F linmpc's symbolic one: they agree to ~1e-13 rad over
# a step, so every comparison of an error with its bound allows this much (deg) of slack.
ERROR_FLOOR_DEG = 1e-9
RATIO_ERROR_MIN_DEG = 1e-6   # ratios bound / error are reported where the error is at least this


def curvature_function(robot) -> ca.Function:
    """(x0, delta, u, t) -> (F(x0 + t delta, u), F' delta, F''[delta, delta]) at x0 + t delta:
    the plant's RK4 and its first and second derivatives along delta (d/dt and d2/dt2)."""
    step = rk4_step(robot)
    n = robot.n_states
    x0, delta = ca.SX.sym("x0", n), ca.SX.sym("delta", n)
    u, t = ca.SX.sym("u", robot.n_inputs), ca.SX.sym("t")
    value = step(x0 + t * delta, u)
    slope = ca.jtimes(value, t, ca.DM.ones(1))
    curvature = ca.jtimes(slope, t, ca.DM.ones(1))
    return ca.Function("rk4_along", [x0, delta, u, t], [value, slope, curvature],
                       ["x0", "delta", "u", "t"], ["x", "slope", "curvature"])


@dataclass
class SegmentDerivatives:
    """The plant's RK4 along the segments from each restart's x_0 to the states it passes."""

    at_start: np.ndarray    # (restarts, n_states): F(x_0, u)
    slope: np.ndarray       # (restarts, horizon, n_states): F'(x_0) delta_j, j = 0 .. horizon - 1
    curvature: np.ndarray   # (restarts, horizon, n_states): max over t of |F''(x_0 + t delta_j)[delta_j, delta_j]|


def segment_derivatives(curvature: ca.Function, x_true: np.ndarray, u, horizon: int, count: int,
                        points: int = CURVATURE_POINTS) -> SegmentDerivatives:
    """F, F' delta and the largest |F''[delta, delta]| over ``points`` points of each segment, for
    ``count`` restarts every ``horizon`` steps of the true trajectory, in one mapped evaluation."""
    if points < 2:
        raise ValueError(f"the curvature needs at least 2 points per segment (its ends), got {points}")
    n = x_true.shape[1]
    starts = np.repeat(x_true[0:count * horizon:horizon], horizon, axis=0)          # (count*h, n)
    ends = np.concatenate([x_true[j * horizon: (j + 1) * horizon] for j in range(count)])
    deltas = ends - starts
    t = np.linspace(0.0, 1.0, points)
    columns = len(starts) * points
    mapped = curvature.map(columns)
    value, slope, second = (np.array(v).T for v in mapped(
        np.repeat(starts, points, axis=0).T, np.repeat(deltas, points, axis=0).T,
        np.tile(np.asarray(u, float).reshape(-1, 1), (1, columns)), np.tile(t, len(starts))))
    shape = (count, horizon, points, n)
    value, slope, second = value.reshape(shape), slope.reshape(shape), second.reshape(shape)
    return SegmentDerivatives(at_start=value[:, 0, 0], slope=slope[:, :, 0],
                              curvature=np.max(np.abs(second), axis=2))


def propagated(ad: np.ndarray, residuals: np.ndarray) -> np.ndarray:
    """(h + 1, n): sum_{j<k} |Ad^(k-1-j)| r_j for k = 0 .. h, from the residual bounds r_0 .. r_(h-1)."""
    horizon, n = residuals.shape
    powers = [np.eye(n)]
    for _ in range(horizon - 1):
        powers.append(ad @ powers[-1])
    magnitudes = np.abs(np.array(powers))
    bound = np.zeros((horizon + 1, n))
    for k in range(1, horizon + 1):
        bound[k] = np.einsum("jab,jb->a", magnitudes[k - 1::-1], residuals[:k])
    return bound


def restart_bounds(linearization, derivatives: SegmentDerivatives, x_true: np.ndarray, u,
                   horizon: int) -> np.ndarray:
    """(restarts, horizon + 1, n_states): the bound on |x_k - x^_k| of every restarted prediction."""
    u = np.asarray(u, float)
    bounds = []
    for j, start in enumerate(derivatives.at_start):
        x0 = x_true[j * horizon]
        ad, bd, c = whole_state_model(linearization, x0, u)
        deltas = x_true[j * horizon: (j + 1) * horizon] - x0
        at_point = start - ad @ x0 - bd @ u - c                      # rho(x_0)
        first_order = derivatives.slope[j] - deltas @ ad.T           # rho'(x_0) delta
        residuals = np.abs(at_point + first_order) + 0.5 * derivatives.curvature[j]
        bounds.append(propagated(ad, residuals))
    return np.stack(bounds)


def q_bounds_deg(robot, bounds: np.ndarray) -> np.ndarray:
    return np.rad2deg(bounds[..., robot.n_joints: 2 * robot.n_joints])


def tightness(bound_deg: np.ndarray, error_deg: np.ndarray) -> dict:
    """Whether the bound holds on every predicted sample (step >= 1, every joint), and how far
    above the measured error it is: bound / error where the error is at least RATIO_ERROR_MIN_DEG,
    over all steps and at each prediction's last."""
    bound, error = bound_deg[:, 1:], error_deg[:, 1:]
    held = error <= bound * (1 + 1e-9) + ERROR_FLOOR_DEG
    measurable = error >= RATIO_ERROR_MIN_DEG
    ratio = bound[measurable] / error[measurable]
    last = bound[:, -1][measurable[:, -1]] / error[:, -1][measurable[:, -1]]
    return {"samples": int(held.size), "held": int(held.sum()),
            "worst_margin_deg": float(np.min(bound - error)),
            "ratio_median": float(np.median(ratio)) if ratio.size else None,
            "ratio_min": float(np.min(ratio)) if ratio.size else None,
            "ratio_max": float(np.max(ratio)) if ratio.size else None,
            "ratio_median_at_last_step": float(np.median(last)) if last.size else None}


@dataclass
class ErrorBounds:
    """Every method's bound on the accuracy study's predictions, main horizons and sweep."""

    study: AccuracyStudy
    points: int
    main: dict     # method -> (horizons, horizon + 1, n_joints): bound on |q error|, deg
    sweep: dict    # horizon length -> method -> as main

    def to_json(self) -> dict:
        study = self.study
        return {
            "robot": study.robot.name, "dt_s": study.robot.dt, "horizon_steps": study.horizon,
            "curvature_points": self.points,
            "methods": {m: {"main": tightness(self.main[m], study.errors[m]),
                            "horizon_sweep": {str(h): tightness(self.sweep[h][m], study.sweep[h][m])
                                              for h in sorted(self.sweep)}}
                        for m in self.main},
        }


def run_error_bounds(study: AccuracyStudy, points: int = CURVATURE_POINTS,
                     progress: Callable[[str], None] = lambda line: None) -> ErrorBounds:
    """The bound on every prediction of ``study``, the main horizons' and every sweep length's."""
    robot, u = study.robot, study.u
    curvature = curvature_function(robot)
    lengths = sorted({*study.sweep, study.horizon})
    main_count = study.horizon_count
    main, sweep = {}, {h: {} for h in study.sweep}
    linearizations = {m: make_linearization(robot, m) for m in study.errors}
    for h in lengths:
        count = (len(study.x_sweep) - 1) // h if h in study.sweep else main_count
        progress(f"{robot.name}: error bounds over {count} horizons of {h} steps "
                 f"({count * h * points} derivatives of the plant's RK4)")
        derivatives = segment_derivatives(curvature, study.x_sweep, u, h, count, points)
        for method, linearization in linearizations.items():
            bound = q_bounds_deg(robot, restart_bounds(linearization, derivatives, study.x_sweep, u, h))
            if h in study.sweep:
                sweep[h][method] = bound
            if h == study.horizon:
                main[method] = bound[:main_count]
    return ErrorBounds(study, points, main, sweep)


def format_table(result: dict) -> str:
    """Markdown: per method and horizon length, the samples the bound holds on and bound / error."""
    lengths = sorted(int(h) for h in next(iter(result["methods"].values()))["horizon_sweep"])
    lines = [f"{result['robot']}: bound on the prediction error in q against the measured error, "
             f"every predicted step and joint of the accuracy study (dt {result['dt_s']:g} s); "
             "held = samples within the bound, bound / error median (at the horizon's last step)", "",
             "| method | " + " | ".join(f"{h} steps" for h in lengths) + " |",
             "|---|" + "---:|" * len(lengths)]
    for method, stats in result["methods"].items():
        cells = []
        for h in lengths:
            s = stats["horizon_sweep"][str(h)]
            cells.append(f"{s['held']}/{s['samples']}, {_ratio(s['ratio_median'])} "
                         f"({_ratio(s['ratio_median_at_last_step'])})")
        lines.append(f"| {METHOD_NAMES.get(method, method)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _ratio(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def plot_bounds(bounds: ErrorBounds, path: Path) -> None:
    """Per method: the measured error in q (worst joint, solid) and its bound (dashed) over the
    main study's restarted horizons, log scale."""
    plt = pyplot()
    study = bounds.study
    methods = list(bounds.main)
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 3.4), sharey=True,
                             squeeze=False)
    for ax, method in zip(axes[0], methods):
        color = METHOD_COLORS.get(method)
        for j in range(study.horizon_count):
            t = study.t[j * study.horizon: (j + 1) * study.horizon + 1][1:]
            ax.plot(t, study.errors[method][j, 1:].max(axis=1), color=color, lw=1.4,
                    label="measured" if j == 0 else None)
            ax.plot(t, bounds.main[method][j, 1:].max(axis=1), "--", color=color, lw=1.2,
                    label="bound" if j == 0 else None)
        ax.set_yscale("log")
        ax.set_title(f"{METHOD_NAMES.get(method, method)}", fontsize=9)
        ax.set_xlabel("time (s)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("|q pred - q|, worst joint (deg)")
    fig.suptitle(f"{study.robot.name}: prediction error and its bound, restarts every "
                 f"{study.horizon} steps of {study.robot.dt:g} s", fontsize=9)
    save_figure(fig, path)


def bounds_plot_path(plot_path: Path) -> Path:
    """Where the bound figure goes: beside the Fig. 3 plot, with a suffix."""
    return plot_path.with_name(f"{plot_path.stem}_bounds{plot_path.suffix or '.png'}")


def plot_study(study: AccuracyStudy, result: dict, bounds: ErrorBounds | None, path: Path) -> list[Path]:
    """The accuracy study's figures: Fig. 3 at ``path`` and, beside it, the error against the
    horizon and (with ``bounds``) the bounds; returns the paths beside."""
    beside = [horizon_plot_path(path)]
    plot_predictions(study, path)
    plot_horizon_sweep(result, beside[0])
    if bounds is not None:
        beside.append(bounds_plot_path(path))
        plot_bounds(bounds, beside[-1])
    return beside
