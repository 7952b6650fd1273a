"""Step-response metrics of Table I, per joint, from a sampled response.

Definitions (the paper names the metrics but does not define them; these are the usual ones):

- rise time: the paper's "90% rise time", the time from the step until the joint first reaches
  90% of the step (0-90%, not 10-90%), interpolated linearly between samples;
- settling time: the time after which the joint stays within +-5% of the step size around the
  goal (interpolated at the last exit from that band);
- overshoot: the largest travel past the goal, in % of the step size (0 if it never passes it);
- steady-state error: |q_goal - q| at the end of the response, in degrees.

A metric that does not exist in the response (never reached 90%, never settled) is NaN.

Reaching a goal is judged over the end of the run, not at its last sample: a joint oscillating
+-2 deg about the goal passes within 0.1 deg of it twice a period (``max_error_over_last``).

The tuning score (``step_score``, `linmpc tune`), in seconds, lower is better: per joint, the
integral of |q - q_goal| over the run as a fraction of the step (a first-order response with time
constant tau scores tau), plus its settling time (the run's length if it never settles), plus
OVERSHOOT_COST_S per 100 % overshoot, averaged over the joints; a run that does not reach its
goal adds its length, and so does one whose controller held its input (failed solves) on more
than MAX_HELD_FRACTION of its steps; a run that diverged scores DIVERGED_COST times its length.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RISE_FRACTION = 0.9
SETTLING_BAND = 0.05
METRIC_NAMES = ("rise_s", "settle_s", "overshoot_pct", "sse_deg")
# A run has reached its goal when every joint stays this close to it over the run's last
# WINDOW_S (the whole run if shorter).
REACHED_DEG = 1.0
WINDOW_S = 0.2
# A controller that held its last input (a failed solve) on more than this fraction of a run's
# steps has failed the run, whatever its metrics.
MAX_HELD_FRACTION = 0.01


@dataclass(frozen=True)
class StepMetrics:
    """Table I's metrics, one value per joint."""

    rise_s: np.ndarray
    settle_s: np.ndarray
    overshoot_pct: np.ndarray
    sse_deg: np.ndarray

    def as_dict(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in METRIC_NAMES}


def _first_crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y reaches level (y rising from below), interpolated; NaN if never."""
    above = np.flatnonzero(y >= level)
    if above.size == 0:
        return float("nan")
    k = above[0]
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (level - y[k - 1]) / (y[k] - y[k - 1]) * (t[k] - t[k - 1]))


def _settling_time(t: np.ndarray, error: np.ndarray, band: float) -> float:
    """Time after which |error| <= band for good; NaN if it is outside the band at the end."""
    outside = np.flatnonzero(np.abs(error) > band)
    if outside.size == 0:
        return float(t[0])
    k = outside[-1]
    if k == len(t) - 1:
        return float("nan")
    # interpolate where |error| comes back to the band between samples k and k+1
    e0, e1 = abs(error[k]), abs(error[k + 1])
    return float(t[k] + (e0 - band) / (e0 - e1) * (t[k + 1] - t[k]))


def step_metrics(t, q, q_start, q_goal) -> StepMetrics:
    """Metrics of a step response q (samples x joints, or one joint's samples) at times t (s, 0 = the step).

    Every joint must have a step (q_goal != q_start): the metrics are fractions of its size.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    q = q[:, None] if q.ndim == 1 else q
    q_start = np.broadcast_to(np.asarray(q_start, dtype=float), q.shape[1:])
    q_goal = np.broadcast_to(np.asarray(q_goal, dtype=float), q.shape[1:])
    if q.shape[0] != t.shape[0]:
        raise ValueError(f"response has {q.shape[0]} samples but t has {t.shape[0]}")
    step = q_goal - q_start
    if np.any(step == 0):
        raise ValueError(f"joints {np.flatnonzero(step == 0).tolist()} have no step (goal = start)")
    # progress: 0 at the start, 1 at the goal, whichever direction the joint steps
    progress = (q - q_start) / step
    n = q.shape[1]
    rise = np.array([_first_crossing(t, progress[:, j], RISE_FRACTION) for j in range(n)])
    settle = np.array([_settling_time(t, progress[:, j] - 1.0, SETTLING_BAND) for j in range(n)])
    overshoot = 100.0 * np.maximum(0.0, progress.max(axis=0) - 1.0)
    sse = np.rad2deg(np.abs(q_goal - q[-1]))
    return StepMetrics(rise, settle, overshoot, sse)


# The score's price of overshoot: 10 % costs as much as settling 0.1 s later.
OVERSHOOT_COST_S = 1.0
# A diverged run (stopped early) scores this many times its length: worse than any that ran.
DIVERGED_COST = 20.0


def step_score(t, q, q_start, q_goal, duration_s: float, held_steps: int = 0,
               diverged: bool = False) -> float:
    """The tuning score of one step response (s; see the module's docstring): q (samples x
    joints, rad) at times t (s) of a run meant to last ``duration_s``."""
    if diverged:
        return DIVERGED_COST * duration_s
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    q_start, q_goal = np.asarray(q_start, dtype=float), np.asarray(q_goal, dtype=float)
    metrics = step_metrics(t, q, q_start, q_goal)
    error = np.abs((q - q_goal) / (q_goal - q_start))
    iae = np.sum(0.5 * (error[1:] + error[:-1]) * np.diff(t)[:, None], axis=0)
    settle = np.where(np.isfinite(metrics.settle_s), metrics.settle_s, duration_s)
    score = float(np.mean(iae + settle + OVERSHOOT_COST_S * metrics.overshoot_pct / 100.0))
    if max_error_over_last(t, q, q_goal) > REACHED_DEG:
        score += duration_s
    if held_steps > MAX_HELD_FRACTION * (len(t) - 1):
        score += duration_s
    return score


def actuator_work(dt: float, qd, torque) -> np.ndarray:
    """Per joint, J: the integral of |tau qd| over the run, each control step's torque and
    velocity held over its period (samples x joints; the paper's future work, energy)."""
    power = np.abs(np.asarray(torque, dtype=float) * np.asarray(qd, dtype=float))
    return dt * np.sum(power, axis=0)


def max_error_over_last(t, q, q_goal, window_s: float = WINDOW_S) -> float:
    """The largest |q - q_goal| (deg) over every joint and the last window_s seconds of t
    (samples x joints, rad); inf if any sample there is not finite."""
    t = np.asarray(t, dtype=float)
    window = t >= t[-1] - window_s
    error_deg = np.rad2deg(np.abs(np.asarray(q, dtype=float)[window] - np.asarray(q_goal, dtype=float)))
    return float(np.max(error_deg)) if np.all(np.isfinite(error_deg)) else float("inf")

