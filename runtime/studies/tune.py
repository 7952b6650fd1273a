"""`linmpc tune ROBOT --method ct`: the method's MPC weights per joint, searched by Optuna.

The search: Optuna's TPE sampler (seeded) over every weight that is nonzero in the robot file, one
value per joint, log-uniform in the range the file's ``[tune]`` table gives (``[tune.<method>.
weights]`` over ``[tune.weights]``; default: the file's value divided and multiplied by
DEFAULT_RANGE_FACTOR). A weight that is zero in the file is structurally zero in the generated
code and stays zero. The study's first trial is the file's own weights, so the study always
knows what it has to beat.

A trial runs the robot's step tests (runtime/studies/steps.py) through the compiled C with the
trial's weights as run-time parameters (no regeneration), each test a task that joblib runs here,
in local processes or on a dask cluster (runtime/parallel.py); a batch of trials as wide as the
backend is asked of the study at once (Optuna's ask-and-tell interface). Objectives, lower is
better:

- ``score``: the tuning score (runtime/studies/metrics.py ``step_score``), s, averaged over the
  tests: the integral of the tracking error as a fraction of the step, plus the settling time,
  plus a price on overshoot, unreached goals and failed solves;
- ``table-i``: how far the step tests' Table I metrics (per link, the mean over the tests) are
  from the paper's Table I (for the robots whose file gives it, [studies.steps.table_i]): the mean over links and metrics of |measured - paper|
  relative to the paper's value for rise and settling time, and in units of
  TABLE_I_OVERSHOOT_SCALE_PCT for overshoot (the paper has a 0.0 %).

The trials live in Optuna's RDB storage (default ``sqlite:///results/tune_<robot>.db``; a
PostgreSQL URL works unchanged for many workers), one study per robot, method and objective: a
second run with the same storage continues the study. The best weights are printed as a
``[mpc.<method>.weights]`` snippet; ``--apply`` writes them into the robot file with a comment
saying where they came from.
"""
from __future__ import annotations

import datetime
import math
import os
import re
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from linmpc.codegen.methods import method_names
from linmpc.codegen.mpc_settings import WEIGHT_NAMES, mpc_weights
from linmpc.codegen.robot import Robot, load_robot
from linmpc.codegen.robot_file import RobotFileError, available_robots, unknown_keys

from ..cli_types import POSITIVE, ROBOT, ProgressBar, json_option, plot_option, progress, write_outputs
from ..parallel import Executor, executor_options, require_tune_extra
from .metrics import METRIC_NAMES
from .output import write_json
from .step_tasks import StepTask, ensure_generated, run_step_task, step_tasks
from .steps import duration_for, step_tests
from .study_settings import robots_for, step_settings
from .style import METHOD_COLORS, METHOD_LABELS, METHOD_LINESTYLES, pyplot, save_figure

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
                               f"robots that give it: {', '.join(robots_with_table_i()) or 'none'}")


def robots_with_table_i(names=None) -> list[str]:
    """Of ``names`` (default: every robot folder), those whose file gives the paper's Table I."""
    names = available_robots() if names is None else names
    return [name for name in names if step_settings(load_robot(name)).table_i]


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
                 study_name: str | None = None, seed: int = 0, tests=None, duration_s: float | None = None):
        require_tune_extra("optuna")
        import optuna
        check_objective(robot, method, objective)
        self.robot, self.method, self.objective, self.seed = robot, method, objective, seed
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
                 "space": self.space.describe()}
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
                          {f"weight_{name}": value for name, value in weights.items()})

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
                "duration_s": self.duration_s, "tests": len(self.tests),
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


# --- the robot file ----------------------------------------------------------------------------

def toml_array(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def weights_snippet(method: str, weights: dict[str, np.ndarray], note: str) -> str:
    """A ``[mpc.<method>.weights]`` table with every weight per joint, the note as a comment above."""
    lines = [f"# {line}" for line in note.splitlines()]
    lines.append(f"[mpc.{method}.weights]")
    lines += [f"{name} = {toml_array(weights[name])}" for name in WEIGHT_NAMES if name in weights]
    return "\n".join(lines)


def source_note(result: dict, command: str) -> str:
    label = OBJECTIVES[result["objective"]]
    unit = " s" if result["objective"] == "score" else ""
    before = (f"; the file's weights {objective_of(result, 'file'):.4g}{unit}" if objective_of(result, "file") is not None
              else "")
    return (f"Tuned by `{command}` on {datetime.date.today().isoformat()}: {label} "
            f"{objective_of(result, 'best'):.4g}{unit}{before};\n"
            f"best of {result['trials']} trials (Optuna TPE, seed {result['seed']}) of study "
            f"'{result['study_name']}' in {result['storage'] or 'memory'}.")


_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\s]+?)\s*\]\s*(#.*)?$")


def replace_method_weights(text: str, method: str, snippet: str) -> str:
    """The robot file's text with its ``[mpc.<method>.weights]`` table (and a comment right above
    it written by an earlier --apply) replaced by ``snippet``, or the snippet appended."""
    lines = text.splitlines()
    target = f"mpc.{method}.weights"
    start = next((i for i, line in enumerate(lines)
                  if (m := _HEADER.match(line)) and m.group(1).replace(" ", "") == target), None)
    if start is None:
        return text.rstrip("\n") + "\n\n" + snippet + "\n"
    end = next((i for i in range(start + 1, len(lines)) if _HEADER.match(lines[i])), len(lines))
    while end > start + 1 and (not lines[end - 1].strip() or lines[end - 1].lstrip().startswith("#")):
        end -= 1     # comments and blank lines at the table's end belong to what follows
    first = start
    if first > 0 and lines[first - 1].startswith("# Tuned by `linmpc tune"):
        first -= 1
    elif first > 1 and lines[first - 2].startswith("# Tuned by `linmpc tune"):
        first -= 2
    return "\n".join(lines[:first] + snippet.splitlines() + lines[end:]) + "\n"


def apply_weights(robot: Robot, method: str, weights: dict[str, np.ndarray], note: str) -> Path:
    """Writes the weights into the robot file as ``[mpc.<method>.weights]`` with the note, after
    checking that the new file loads and gives these weights; atomically (a temporary file renamed
    over the old), so the file is never half-written."""
    path = Path(robot.path)
    text = replace_method_weights(path.read_text(), method, weights_snippet(method, weights, note))
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=".robot.", suffix=".toml")
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
        written = Robot(Path(temporary))
        got = mpc_weights(written, method)
        if any(not np.array_equal(got[name], weights[name]) for name in weights):
            raise RuntimeError(f"{path}: the rewritten file gives other {method} weights than the tuned "
                               "ones; left unchanged")
        os.chmod(temporary, path.stat().st_mode & 0o777)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


# --- output ----------------------------------------------------------------------------------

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
def tune_command(robot, method, trials, objective, storage, study_name, seed, jobs, dask_address,
                 duration, apply_, json_file, plot_file):
    """Tune a method's MPC weights per joint with Optuna (TPE) on the step tests.

    Each trial runs the robot's step tests through the compiled C with its weights as run-time
    parameters. A second run with the same storage continues the study. Prints the best weights
    as a [mpc.<method>.weights] snippet for the robot file.
    """
    storage = storage or default_storage(robot)
    started = time.perf_counter()
    with Executor(jobs, dask_address) as executor:
        tuning = Tuning(robot, method, objective, storage, study_name, seed, duration_s=duration)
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


# --- the tuning study: is CT easier to tune? ------------------------------------------------------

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
    for name in robots_with_table_i(robots) if fit_trials else []:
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
            fmt = "{:.1f}" if metric == "overshoot_pct" else "{:.3f}"
            published = ", ".join(f"{v:g}" for v in paper[method][metric])
            ours = ", ".join("—" if not math.isfinite(v) else fmt.format(v)
                             for v in e["best_summary"][metric])
            head = (f"| {METHOD_LABELS[method]} | {objective_of(e, 'file'):.3f} | {objective_of(e, 'best'):.3f} |" if k == 0
                    else "| | | |")
            lines.append(f"{head} {_METRIC_LABELS[metric]} | {published} | {ours} |")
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


_METRIC_LABELS = {"rise_s": "90% rise (s)", "settle_s": "±5% settle (s)", "overshoot_pct": "overshoot (%)"}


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
