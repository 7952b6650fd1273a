"""The tuning study (is CT easier to tune?): every method of each robot tuned with the same
budget, and the fit of the paper's Table I on the robots whose file gives it."""
from __future__ import annotations

import time

from linmpc.codegen.robot import load_robot

from ...cli_types import progress
from ...parallel import Executor
from ..study_settings import robots_for, robots_with, step_settings
from .search import NEAR_BEST_FRACTION, PERTURBATION, Tuning, sensitivity


STUDY_METHODS = ("ts", "fs", "ct")


def run_tuning_study(executor: Executor, trials: int, sensitivity_samples: int, fit_trials: int,
                     robots=None, methods=STUDY_METHODS, seed: int = 0,
                     progress=None) -> dict:
    """Every method of every robot (default: those whose file names the tune-study) tuned with
    the same trial budget (a fresh study in memory each, the same seed), and the sensitivity
    around each best; then, on each of those robots whose file gives the paper's Table I, each
    method's weights fitted to it (``fit_trials`` each, none if 0)."""
    robots = robots_for("tune-study") if robots is None else robots
    result = {"trials": trials, "seed": seed, "sensitivity_samples": sensitivity_samples,
              "perturbation_pct": 100 * PERTURBATION, "near_best_pct": 100 * NEAR_BEST_FRACTION,
              "where": executor.where, "robots": {}, "table_i_fit": {}}
    for name in robots:
        robot = load_robot(name)
        result["robots"][name] = {"joint_names": robot.joint_names, "dt_s": robot.dt, "methods": {}}
        for method in methods:
            if progress:
                progress(f"[tune study] {name} {method}: {trials} trials")
            started = time.perf_counter()
            tuning = Tuning(robot, method, seed=seed)
            tuning.run(trials, executor)
            entry = tuning.result()
            entry["sensitivity"] = sensitivity(tuning, executor, sensitivity_samples, seed)
            entry["wall_time_s"] = time.perf_counter() - started
            result["robots"][name]["methods"][method] = entry
    for name in robots_with("steps", "table_i", names=robots) if fit_trials else []:
        robot = load_robot(name)
        fitted = [m for m in methods if m in step_settings(robot).table_i]
        result["table_i_fit"][name] = {"paper": {m: step_settings(robot).table_i[m] for m in fitted},
                                       "methods": {}}
        for method in fitted:
            if progress:
                progress(f"[tune study] {name} {method}: fitting Table I, {fit_trials} trials")
            tuning = Tuning(robot, method, objective="table-i", seed=seed)
            tuning.run(fit_trials, executor)
            result["table_i_fit"][name]["methods"][method] = tuning.result()
    return result
