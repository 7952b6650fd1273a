"""The weight search of `linmpc tune`: the search space from the robot file's [tune] ranges,
the objectives, and one Optuna study of a robot's method (``Tuning``) with its sensitivity."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from linmpc.codegen.methods import method_names
from linmpc.codegen.mpc_settings import WEIGHT_NAMES, mpc_weights
from linmpc.codegen.robot import Robot
from linmpc.codegen.robot_file import RobotFileError, unknown_keys

from ...cli_types import ProgressBar
from ...parallel import Executor, require_tune_extra
from ...plants import PlantChoice
from ..metrics import METRIC_NAMES
from ..step_tasks import StepTask, ensure_generated, run_step_task, step_tasks
from ..steps import duration_for, step_tests
from ..study_settings import robots_with, step_settings

DEFAULT_RANGE_FACTOR = 30.0
OBJECTIVES = {"score": "tuning score", "table-i": "distance to the paper's Table I"}
# The JSON name of each objective's values, with its unit (the distance has none)
OBJECTIVE_KEYS = {"score": "score_s", "table-i": "distance"}
TABLE_I_OVERSHOOT_SCALE_PCT = 10.0
# A Table I metric the run does not have (never rose to 90 %, never settled) counts as this many
# relative errors.
TABLE_I_MISSING = 10.0
# "Trials to come within this fraction of the best score"; the sensitivity study's perturbation.
NEAR_BEST_FRACTION = 0.10
PERTURBATION = 0.20
SIGNIFICANT_DIGITS = 6


def check_tune_table(path: Path, tune: dict) -> None:
    """[tune] (``linmpc tune``'s search ranges): a weights table and one per method, each weight a
    log-uniform range [low, high] with 0 < low <= high (low = high: that weight is held there).
    Nothing in it enters the generated code."""
    if not isinstance(tune, dict):
        raise RobotFileError(f"{path}: 'tune' must be a table ([tune]), not {type(tune).__name__}")
    methods = method_names()
    unknown_keys(path, "tune", tune, ["weights", *methods])
    for section, table in [("tune", tune), *((f"tune.{m}", tune[m]) for m in methods if m in tune)]:
        if section != "tune":
            if not isinstance(table, dict):
                raise RobotFileError(f"{path}: [tune] '{section[5:]}' must be a table ([{section}])")
            unknown_keys(path, section, table, ["weights"])
        weights = table.get("weights", {})
        if not isinstance(weights, dict):
            raise RobotFileError(f"{path}: [{section}] 'weights' must be a table ([{section}.weights])")
        unknown_keys(path, f"{section}.weights", weights, WEIGHT_NAMES)
        for name, bounds in weights.items():
            numbers = bounds if isinstance(bounds, list) else []
            if not (len(numbers) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               and math.isfinite(v) for v in numbers)
                    and 0 < numbers[0] <= numbers[1]):
                raise RobotFileError(f"{path}: [{section}.weights] {name} must be a range [low, high] "
                                     f"with 0 < low <= high, got {bounds!r}")


def tune_ranges(robot, method: str) -> dict[str, tuple[float, float]]:
    """The method's weight ranges the file's [tune] states (``[tune.<method>.weights]`` over
    ``[tune.weights]``, key by key); weights it does not name are absent."""
    tune = robot.table.get("tune", {})
    check_tune_table(robot.path, tune)
    ranges = {**tune.get("weights", {}), **tune.get(method, {}).get("weights", {})}
    return {name: (float(low), float(high)) for name, (low, high) in ranges.items()}


@dataclass(frozen=True)
class Dimension:
    key: str          # the Optuna parameter name, e.g. "velocity[right_s1]"
    weight: str       # tracking, velocity, input_rate, terminal_velocity
    joint: int
    low: float
    high: float


class WeightSpace:
    """The weights a method's tuning searches: the file's weights, and a log-uniform dimension per
    joint and nonzero weight (a range of one value holds that weight there, outside the search)."""

    def __init__(self, robot: Robot, method: str):
        self.robot, self.method = robot, method
        self.file_weights = mpc_weights(robot, method)
        ranges = tune_ranges(robot, method)
        self.fixed: dict[tuple[str, int], float] = {}
        self.dimensions: list[Dimension] = []
        for name, values in self.file_weights.items():
            for j, value in enumerate(values):
                if value == 0:          # structurally zero in the generated code
                    continue
                low, high = ranges.get(name, (value / DEFAULT_RANGE_FACTOR, value * DEFAULT_RANGE_FACTOR))
                if low == high:
                    self.fixed[(name, j)] = low
                else:
                    self.dimensions.append(Dimension(f"{name}[{robot.joint_names[j]}]", name, j, low, high))
        if not self.dimensions:
            raise click.UsageError(f"{robot.name} {method}: no weight to tune (every weight is zero "
                                   "in the file or held by a [tune] range of one value)")

    def distributions(self) -> dict:
        from optuna.distributions import FloatDistribution
        return {d.key: FloatDistribution(d.low, d.high, log=True) for d in self.dimensions}

    def weights(self, values: dict[str, float]) -> dict[str, np.ndarray]:
        """The weights per joint with ``values`` (by dimension key) and the held ones set."""
        weights = {name: array.copy() for name, array in self.file_weights.items()}
        for (name, j), value in self.fixed.items():
            weights[name][j] = value
        for d in self.dimensions:
            weights[d.weight][d.joint] = values[d.key]
        return weights

    def file_values(self) -> dict[str, float]:
        return {d.key: float(self.file_weights[d.weight][d.joint]) for d in self.dimensions}

    def describe(self) -> list[dict]:
        return [{"key": d.key, "weight": d.weight, "joint": self.robot.joint_names[d.joint],
                 "low": d.low, "high": d.high} for d in self.dimensions]


def round_weights(weights: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Weights to SIGNIFICANT_DIGITS digits: what the snippet prints and --apply writes."""
    return {name: np.array([float(f"{v:.{SIGNIFICANT_DIGITS}g}") for v in values])
            for name, values in weights.items()}


def summarize_tests(outcomes: list[dict]) -> dict:
    """A trial's tests: the mean score, Table I's metrics per link (mean over the tests), the
    goals reached and solver failures."""
    summary = {"score_s": float(np.mean([o["score_s"] for o in outcomes]))}
    for name in METRIC_NAMES:
        summary[name] = np.mean([o[name] for o in outcomes], axis=0).tolist()
    summary["reached"] = sum(o["reached"] for o in outcomes)
    summary["diverged"] = sum(o["diverged"] for o in outcomes)
    summary["held_steps"] = sum(o["held_steps"] for o in outcomes)
    return summary


def table_i_distance(summary: dict, paper: dict) -> float:
    """The ``table-i`` objective (see the module's docstring): ``paper`` is the robot file's
    Table I of the method, per metric and joint."""
    terms = []
    for metric, values in paper.items():
        for measured, target in zip(summary[metric], values):
            if not math.isfinite(measured):
                terms.append(TABLE_I_MISSING)
            elif metric == "overshoot_pct":
                terms.append(abs(measured - target) / TABLE_I_OVERSHOOT_SCALE_PCT)
            else:
                terms.append(abs(measured - target) / target)
    return float(np.mean(terms))


def objective_value(summary: dict, robot: Robot, method: str, objective: str) -> float:
    if objective == "score":
        return summary["score_s"]
    return table_i_distance(summary, step_settings(robot).table_i[method])


def check_objective(robot: Robot, method: str, objective: str) -> None:
    if objective not in OBJECTIVES:
        raise click.BadParameter(f"unknown objective {objective!r}; choose from {', '.join(OBJECTIVES)}")
    if objective == "table-i" and method not in step_settings(robot).table_i:
        raise click.UsageError(f"the table-i objective fits the paper's Table I, which {robot.path} "
                               f"does not give for {method} ([studies.steps.table_i.{method}]); "
                               f"robots that give it: {', '.join(robots_with('steps', 'table_i')) or 'none'}")


def default_storage(robot: Robot) -> str:
    return f"sqlite:///results/tune_{robot.name}.db"


def _prepare_storage(storage: str | None):
    """Optuna's storage for a URL (None: in memory); a SQLite file's folder is created."""
    import optuna
    if storage is None:
        return optuna.storages.InMemoryStorage()
    if storage.startswith("sqlite:///"):
        Path(storage[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
    return storage


class Tuning:
    """One Optuna study of a robot's method: created, or continued from its storage."""

    def __init__(self, robot: Robot, method: str, objective: str = "score", storage: str | None = None,
                 study_name: str | None = None, seed: int = 0, tests=None, duration_s: float | None = None,
                 plant: PlantChoice = PlantChoice()):
        require_tune_extra("optuna")
        import optuna
        check_objective(robot, method, objective)
        self.robot, self.method, self.objective, self.seed = robot, method, objective, seed
        self.plant = plant
        self.space = WeightSpace(robot, method)
        self.tests = tests if tests is not None else step_tests(robot)
        self.duration_s = float(duration_s if duration_s is not None else duration_for(robot))
        self.storage_url = storage
        self.study_name = study_name or f"{robot.name}-{method}-{objective}"
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        # constant_liar: the trials of a batch, asked before any is told, spread out
        sampler = optuna.samplers.TPESampler(seed=seed, constant_liar=True)
        from sqlalchemy.exc import SQLAlchemyError
        try:
            self.study = optuna.create_study(storage=_prepare_storage(storage), study_name=self.study_name,
                                             sampler=sampler, direction="minimize", load_if_exists=True)
        except (SQLAlchemyError, ValueError, OSError) as err:
            raise click.BadParameter(f"cannot open Optuna storage {storage!r}: {err}",
                                     param_hint="'--storage'") from None
        setup = {"robot_file": str(robot.path), "objective": objective, "duration_s": self.duration_s,
                 "tests_deg": [[list(t.start_deg), list(t.goal_deg)] for t in self.tests],
                 "space": self.space.describe(), "plant": self.plant.describe()}
        recorded = {key: self.study.user_attrs[key] for key in setup if key in self.study.user_attrs}
        if recorded and recorded != {key: setup[key] for key in recorded}:
            differs = ", ".join(key for key in recorded if recorded[key] != setup[key])
            raise click.UsageError(f"study '{self.study_name}' in {storage} was run with another "
                                   f"{differs}; give another --study-name or --storage")
        for key, value in setup.items():
            self.study.set_user_attr(key, value)
        if not self.study.trials:     # the file's own weights first: what the search must beat
            self.study.enqueue_trial(self.space.file_values(), user_attrs={"file_weights": True})

    def tasks(self, weights: dict[str, np.ndarray]) -> list[StepTask]:
        return step_tasks(self.robot, self.method, self.tests, self.duration_s,
                          {f"weight_{name}": value for name, value in weights.items()}, self.plant)

    def evaluate(self, weight_sets: list[dict], executor: Executor) -> list[dict]:
        """Each weight set's test summary, every test of every set one task of one batch."""
        tasks = [task for weights in weight_sets for task in self.tasks(weights)]
        outcomes = executor.map(run_step_task, tasks)
        per = len(self.tests)
        return [summarize_tests(outcomes[i * per:(i + 1) * per]) for i in range(len(weight_sets))]

    def run(self, trials: int, executor: Executor, bar: bool = True) -> None:
        """``trials`` more trials, in batches as wide as the executor."""
        from optuna.trial import TrialState
        ensure_generated(self.robot)
        distributions = self.space.distributions()
        done = 0
        with ProgressBar(trials, f"tune {self.robot.name} {self.method}", "trial", enabled=bar) as progress_bar:
            while done < trials:
                batch = [self.study.ask(distributions) for _ in range(min(executor.width, trials - done))]
                summaries = self.evaluate([self.space.weights(t.params) for t in batch], executor)
                for trial, summary in zip(batch, summaries):
                    trial.set_user_attr("summary", summary)
                    self.study.tell(trial, objective_value(summary, self.robot, self.method, self.objective),
                                    state=TrialState.COMPLETE)
                done += len(batch)
                progress_bar.update(len(batch), best=f"{self.study.best_value:.4g}")

    # --- what the study found ------------------------------------------------------------

    def completed(self):
        from optuna.trial import TrialState
        return [t for t in self.study.trials if t.state == TrialState.COMPLETE]

    def file_trial(self):
        return next((t for t in self.completed() if t.user_attrs.get("file_weights")), None)

    def best_weights(self) -> dict[str, np.ndarray]:
        return round_weights(self.space.weights(self.study.best_trial.params))

    def result(self) -> dict:
        trials = self.completed()
        values = np.array([t.value for t in trials])
        best_so_far = np.minimum.accumulate(values)
        best = self.study.best_trial
        file_trial = self.file_trial()
        key = OBJECTIVE_KEYS[self.objective]
        return {"robot": self.robot.name, "method": self.method, "objective": self.objective,
                "storage": self.storage_url, "study_name": self.study_name, "seed": self.seed,
                "duration_s": self.duration_s, "tests": len(self.tests), **self.plant.describe(),
                "joint_names": self.robot.joint_names, "dt_s": self.robot.dt,
                "trials": len(trials), "space": self.space.describe(),
                f"trial_{key}": values.tolist(), f"best_so_far_{key}": best_so_far.tolist(),
                f"best_{key}": float(best.value), "best_trial": best.number,
                f"file_{key}": float(file_trial.value) if file_trial else None,
                "improved": file_trial is not None and best.number != file_trial.number
                and best.value < file_trial.value,
                "trials_to_near_best": trials_to_near_best(best_so_far),
                "best_weights": self.best_weights(), "best_summary": best.user_attrs["summary"],
                "file_summary": file_trial.user_attrs["summary"] if file_trial else None}


def objective_of(result: dict, what: str):
    """A result's objective values: ``what`` is trial, best_so_far, best or file."""
    return result[f"{what}_{OBJECTIVE_KEYS[result['objective']]}"]


def trials_to_near_best(best_so_far, fraction: float = NEAR_BEST_FRACTION) -> int:
    """Trials until the best so far is within ``fraction`` of the final best (1-based)."""
    best_so_far = np.asarray(best_so_far, dtype=float)
    target = best_so_far[-1] + fraction * abs(best_so_far[-1])
    return int(np.flatnonzero(best_so_far <= target)[0]) + 1


def sensitivity(tuning: Tuning, executor: Executor, samples: int, seed: int = 0) -> dict:
    """The objective around the best weights: every tuned weight times an independent factor drawn
    uniformly from [1 - PERTURBATION, 1 + PERTURBATION], ``samples`` times; the objective's change
    against the best (%): the median of its size, and the largest increase."""
    rng = np.random.default_rng(seed)
    best = tuning.study.best_trial
    weight_sets = []
    for _ in range(samples):
        values = {key: value * rng.uniform(1 - PERTURBATION, 1 + PERTURBATION)
                  for key, value in best.params.items()}
        weight_sets.append(tuning.space.weights(values))
    values = np.array([objective_value(s, tuning.robot, tuning.method, tuning.objective)
                       for s in tuning.evaluate(weight_sets, executor)])
    change = 100.0 * (values / best.value - 1.0)
    return {"samples": samples, "perturbation_pct": 100 * PERTURBATION,
            "change_pct": change.tolist(), "change_median_size_pct": float(np.median(np.abs(change))),
            "change_max_pct": float(np.max(change))}
