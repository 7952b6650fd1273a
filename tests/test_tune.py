"""`linmpc tune` (runtime/studies/tune/), the step tests as tasks (step_tasks.py) and where they
run (runtime/parallel.py): the score on known responses, a short study that improves on the
robot file or says it did not, resuming from storage, --apply, and a sweep giving the same numbers
in this process and on a dask LocalCluster."""
import json
import sys

import numpy as np
import pytest
from click.testing import CliRunner

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import linmpc
from linmpc.codegen.methods import method_names
from linmpc.codegen.mpc_settings import mpc_weights
from linmpc.codegen.robot_file import ROBOTS_DIR
from linmpc.codegen.shape import code_shape, shape_digest
from linmpc.runtime.cli import cli
from linmpc.runtime.parallel import Executor
from linmpc.runtime.studies.metrics import DIVERGED_COST, OVERSHOOT_COST_S, step_score
from linmpc.runtime.studies.robustness import monte_carlo_models
from linmpc.runtime.studies.step_tasks import ensure_generated, run_step_task, step_tasks
from linmpc.runtime.studies.steps import step_tests
from linmpc.runtime.studies.tune import (Tuning, WeightSpace, replace_method_weights,
                                         table_i_distance, weights_snippet)

from conftest import robot

DURATION_S = 0.5     # short step tests: the tuning machinery, not the tuned controller, is tested


# --- the score on responses whose score is known ------------------------------------------

def first_order(tau, duration=1.0, dt=1e-3, start=(0.0, 0.2), goal=(0.3, -0.1)):
    t = np.arange(0.0, duration + dt / 2, dt)
    start, goal = np.array(start), np.array(goal)
    q = goal - (goal - start) * np.exp(-t / tau)[:, None]
    return t, q, start, goal


def test_score_of_a_first_order_response_is_its_error_integral_plus_settling_time():
    """q = goal - step exp(-t/tau): the error integral is tau (the run is 20 tau long), the 5 %
    settling time tau ln 20, no overshoot."""
    tau = 0.05
    t, q, start, goal = first_order(tau)
    assert step_score(t, q, start, goal, 1.0) == pytest.approx(tau + tau * np.log(20.0), rel=1e-4)


def test_score_prices_overshoot_unreached_goals_failures_and_divergence():
    tau = 0.05
    t, q, start, goal = first_order(tau)
    base = step_score(t, q, start, goal, 1.0)
    # 10 % past the goal on both joints for the first half, back at the goal after
    overshot = q + 0.1 * (goal - start) * (np.abs(t - 0.25) < 0.05)[:, None] * np.sin(np.pi * (t - 0.2) / 0.1)[:, None]
    assert step_score(t, overshot, start, goal, 1.0) > base + OVERSHOOT_COST_S * 0.099
    # stopping 5 deg short of the goal: never settles (the run's length) and does not reach it
    short = q - np.deg2rad(5.0) * np.sign(goal - start)
    assert step_score(t, short, start, goal, 1.0) > 1.0 + 1.0
    assert step_score(t, q, start, goal, 1.0, held_steps=int(0.02 * len(t))) == pytest.approx(base + 1.0)
    assert step_score(t, q, start, goal, 1.0, held_steps=1) == pytest.approx(base)
    assert step_score(t[:50], q[:50], start, goal, 1.0, diverged=True) == DIVERGED_COST * 1.0


def test_table_i_distance_is_zero_at_the_paper_and_grows_with_the_gap():
    from linmpc.runtime.studies.study_settings import step_settings
    paper = step_settings(linmpc.load_robot("baxter")).table_i["fs"]     # the robot file's Table I
    assert paper["overshoot_pct"] == (62.2, 5.0, 22.4)
    assert table_i_distance(paper, paper) == 0.0
    off = {**paper, "overshoot_pct": [v + 10.0 for v in paper["overshoot_pct"]]}
    assert table_i_distance(off, paper) == pytest.approx(1.0 / 3.0)   # 1 unit on 3 of 9 terms
    missing = {**paper, "settle_s": [float("nan"), 0.23, 0.19]}
    assert table_i_distance(missing, paper) == pytest.approx(10.0 / 9.0)


# --- the search space -------------------------------------------------------------------------

def test_space_tunes_every_nonzero_weight_per_joint_and_leaves_zeros_alone():
    baxter = robot("baxter")
    space = WeightSpace(baxter, "ct")
    # baxter's terminal_velocity is zero in the file: structurally zero, not searched
    assert {d.weight for d in space.dimensions} == {"tracking", "velocity", "input_rate"}
    assert len(space.dimensions) == 3 * baxter.n_joints
    tracking = next(d for d in space.dimensions if d.weight == "tracking")
    assert (tracking.low, tracking.high) == pytest.approx((1000.0 / 30, 1000.0 * 30))
    weights = space.weights({d.key: 2.0 for d in space.dimensions})
    assert np.all(weights["terminal_velocity"] == 0) and np.all(weights["velocity"] == 2.0)


def _copy_baxter(tmp_path, extra=""):
    folder = tmp_path / "baxter"
    folder.mkdir()
    text = (ROBOTS_DIR / "baxter" / "robot.toml").read_text()
    (folder / "robot.toml").write_text(text + extra)
    return folder / "robot.toml"


def test_tune_ranges_come_from_the_file_and_a_one_value_range_holds_the_weight(tmp_path):
    path = _copy_baxter(tmp_path, "\n[tune.weights]\ntracking = [1000.0, 1000.0]\n"
                                  "[tune.ct.weights]\nvelocity = [0.5, 5.0]\n")
    copy = linmpc.load_robot(path)
    space = WeightSpace(copy, "ct")
    assert {d.weight for d in space.dimensions} == {"velocity", "input_rate"}
    assert all((d.low, d.high) == (0.5, 5.0) for d in space.dimensions if d.weight == "velocity")
    # TS takes [tune.weights] but not [tune.ct.weights]
    assert all((d.low, d.high) == pytest.approx((1.5 / 30, 1.5 * 30))
               for d in WeightSpace(copy, "ts").dimensions if d.weight == "velocity")
    # a [tune] table is not part of the generated code's shape
    original = robot("baxter")
    assert shape_digest(code_shape(copy, method_names())) == shape_digest(code_shape(original, method_names()))


# --- studies through the command ---------------------------------------------------------------

def _tune(args, tmp_path, name="t"):
    storage = f"sqlite:///{tmp_path / 'tune.db'}"
    result = CliRunner().invoke(cli, ["tune", *args, "--storage", storage, "--duration", str(DURATION_S),
                                      "--json", str(tmp_path / f"{name}.json")])
    assert result.exit_code == 0, result.output
    return result, json.loads((tmp_path / f"{name}.json").read_text())


@pytest.mark.builds_c
@pytest.mark.slow
def test_tune_improves_on_the_file_or_says_so_and_resumes_from_its_storage(tmp_path):
    first, data = _tune(["baxter", "--method", "ct", "--trials", "6"], tmp_path, "first")
    assert data["trials"] == 6 and len(data["trial_score_s"]) == 6
    # trial 0 is the file's weights; the best is never worse than them
    assert data["trial_score_s"][0] == data["file_score_s"] and data["best_score_s"] <= data["file_score_s"]
    assert data["best_so_far_score_s"] == list(np.minimum.accumulate(data["trial_score_s"]))
    if data["improved"]:
        assert data["best_score_s"] < data["file_score_s"]
        snippet = first.stdout[first.stdout.index("# Tuned by"):]
        table = tomllib.loads(snippet)["mpc"]["ct"]["weights"]
        assert table["tracking"] == data["best_weights"]["tracking"]
    else:
        assert "No trial improved on the file's weights" in first.stdout
    assert "[tune] baxter ct: 6 trials on this process" in first.stderr

    second, resumed = _tune(["baxter", "--method", "ct", "--trials", "3"], tmp_path, "second")
    assert "continuing 6 earlier ones" in second.stderr
    assert resumed["trials"] == 9 and resumed["trial_score_s"][:6] == data["trial_score_s"]
    assert resumed["best_score_s"] <= data["best_score_s"]


@pytest.mark.builds_c
@pytest.mark.slow
def test_the_best_weights_score_again_what_the_study_recorded(tmp_path):
    """A trial is a pure function of its weights: re-running the best weights (as rounded for the
    robot file) scores what the study stored, to the rounding."""
    baxter = robot("baxter")
    tuning = Tuning(baxter, "ct", duration_s=DURATION_S, tests=step_tests(baxter)[:2])
    with Executor() as executor:
        tuning.run(4, executor, bar=False)
        again = tuning.evaluate([tuning.best_weights()], executor)[0]["score_s"]
    assert again == pytest.approx(tuning.study.best_value, rel=1e-4)


@pytest.mark.builds_c
@pytest.mark.slow
def test_apply_writes_a_robot_file_that_loads_with_the_tuned_weights(tmp_path):
    path = _copy_baxter(tmp_path)
    before = linmpc.load_robot(path)
    result, data = _tune([str(path), "--method", "ct", "--trials", "12", "--apply"], tmp_path)
    after = linmpc.load_robot(path)
    if not data["improved"]:
        assert path.read_text() == (ROBOTS_DIR / "baxter" / "robot.toml").read_text()
        pytest.skip("no trial improved on the file's weights, so nothing was applied")
    assert f"wrote the best ct weights into {path}" in result.stderr
    weights = mpc_weights(after, "ct")
    for name in ("tracking", "velocity", "input_rate", "terminal_velocity"):
        np.testing.assert_array_equal(weights[name], data["best_weights"][name])
    # the other methods keep the shared weights; the code shape is unchanged (no regeneration)
    for method in ("ts", "fs"):
        for name, value in mpc_weights(before, method).items():
            np.testing.assert_array_equal(mpc_weights(after, method)[name], value)
    assert shape_digest(code_shape(after, method_names())) == shape_digest(code_shape(before, method_names()))
    text = path.read_text()
    assert "# Tuned by `linmpc tune baxter --method ct`" in text and text.count("[mpc.ct.weights]") == 1
    assert not list(path.parent.glob(".robot.*"))    # no temporary file left behind


def test_replacing_a_method_table_keeps_what_follows_it():
    text = ("[mpc]\nhorizon = 20\n# Tuned by `linmpc tune x --method ct` on a day: ...\n# best of 3\n"
            "[mpc.ct.weights]\ntracking = 5.0\n\n# the solver\n[mpc.daqp]\nprimal_tol = 1e-6\n")
    weights = {"tracking": np.array([1.0, 2.0]), "velocity": np.array([0.5, 0.5])}
    new = replace_method_weights(text, "ct", weights_snippet("ct", weights, "Tuned by `linmpc tune x`\nnew"))
    parsed = tomllib.loads(new)
    assert parsed["mpc"]["ct"]["weights"] == {"tracking": [1.0, 2.0], "velocity": [0.5, 0.5]}
    assert parsed["mpc"]["daqp"] == {"primal_tol": 1e-6} and "# the solver" in new
    assert "on a day" not in new and new.count("# Tuned by") == 1
    appended = replace_method_weights("[mpc]\nhorizon = 20\n", "fs", weights_snippet("fs", weights, "n"))
    assert tomllib.loads(appended)["mpc"]["fs"]["weights"]["tracking"] == [1.0, 2.0]


def test_table_i_objective_takes_only_robots_whose_file_gives_table_i():
    result = CliRunner().invoke(cli, ["tune", "nightcrawler", "--objective", "table-i", "--trials", "1",
                                      "--storage", "sqlite:///:memory:"])
    assert result.exit_code == 2
    assert "the table-i objective fits the paper's Table I, which " in result.output
    assert ("does not give for ct ([studies.steps.table_i.ct]); robots that give it: baxter"
            in " ".join(result.output.split()))


# --- the same numbers wherever the tasks run --------------------------------------------------

@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    ensure_generated(robot("baxter"))     # workers never generate
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as local:
        yield local


@pytest.mark.builds_c
@pytest.mark.slow
def test_a_sweep_gives_identical_numbers_here_and_on_a_dask_cluster(cluster):
    baxter = robot("baxter")
    tests = step_tests(baxter)[:2]
    tasks = (step_tasks(baxter, "ct", tests, DURATION_S)
             + step_tasks(baxter, "ct", tests, DURATION_S, {"weight_velocity": [0.8, 2.0, 1.2]})
             + [t for model in monte_carlo_models(baxter, 2, seed=3)
                for t in step_tasks(baxter, "ts", tests, DURATION_S, model)])
    with Executor() as here:
        local = here.map(run_step_task, tasks)
    with Executor(dask_address=cluster.scheduler_address) as remote:
        assert remote.width == 2
        distributed = remote.map(run_step_task, tasks)
    # identical to the last digit (JSON: floats as their shortest round-trip text, NaN as NaN)
    assert json.dumps(local) == json.dumps(distributed)
    # the tasks differ from one another: the parameters reached the controllers
    assert len({json.dumps(o, sort_keys=True) for o in local}) == len(tasks)


@pytest.mark.builds_c
@pytest.mark.slow
def test_tune_runs_its_trials_on_a_dask_cluster(cluster, tmp_path):
    result, data = _tune(["baxter", "--method", "ct", "--trials", "2", "--dask", cluster.scheduler_address],
                         tmp_path)
    assert f"on dask cluster {cluster.scheduler_address} (2 worker threads)" in result.stderr
    assert data["trials"] == 2


@pytest.mark.parametrize("args,message", [
    (["--storage", "not a url"], "Invalid value for '--storage': cannot open Optuna storage 'not a url'"),
    (["--jobs", "0"], "Invalid value for '--jobs': 0 is neither a number of processes nor -1"),
    (["--method", "xy"], "Invalid value for '--method'"),
])
def test_bad_tune_arguments_are_usage_errors(args, message):
    result = CliRunner().invoke(cli, ["tune", "baxter", "--trials", "1", *args])
    assert result.exit_code == 2 and message in result.output


@pytest.mark.builds_c
@pytest.mark.slow
def test_monte_carlo_sweep_in_local_processes_matches_this_process(tmp_path):
    runs = {}
    for jobs in ("1", "2"):
        result = CliRunner().invoke(cli, ["robustness", "baxter", "--methods", "ct", "--monte-carlo", "2",
                                          "--jobs", jobs, "--json", str(tmp_path / f"mc{jobs}.json")])
        assert result.exit_code == 0, result.output
        assert "| CT-MPC |" in result.stdout
        runs[jobs] = (tmp_path / f"mc{jobs}.json").read_text()
    assert runs["1"] == runs["2"]
    data = json.loads(runs["1"])
    assert len(data["models"]) == len(data["methods"]["ct"]) == 2
    model = data["models"][0]
    assert all(0.5 <= f <= 2.0 for f in model["mass_scale"] + model["inertia_scale"])
    assert 0.0 <= model["payload_kg"] <= 2.0 and model["payload_com_m"] == [0.0, 0.0, 0.1]
    assert all(1 / 3 - 1e-12 <= f <= 3 + 1e-12 for f in model["kd_scale"])


@pytest.mark.builds_c
@pytest.mark.slow
def test_tune_study_writes_its_report_json_and_figure(tmp_path):
    result = CliRunner().invoke(cli, ["tune-study", "--robots", "baxter", "--trials", "2",
                                      "--sensitivity-samples", "1", "--fit-trials", "0", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith("# Tuning study")
    data = json.loads((tmp_path / "tune_study.json").read_text())
    entries = data["robots"]["baxter"]["methods"]
    assert set(entries) == {"ts", "fs", "ct"} and data["table_i_fit"] == {}
    for e in entries.values():
        assert e["trials"] == 2 and len(e["sensitivity"]["change_pct"]) == 1
        assert e["best_score_s"] <= e["file_score_s"] and 1 <= e["trials_to_near_best"] <= 2
    assert (tmp_path / "tune_study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| baxter | CT-MPC | 9 |" in (tmp_path / "tune_study.md").read_text()


def test_local_processes_end_with_their_executor():
    """joblib keeps loky's workers for its next call; the Executor ends them on exit, so a process
    that ran one (a demo section in a worker) exits without waiting for their idle timeout."""
    import math
    import multiprocessing
    def children():      # beside those of the tests before it (a dask cluster's)
        return {child.pid for child in multiprocessing.active_children()} - before

    before = set()
    before = children()
    with Executor(2) as executor:
        assert executor.map(math.sqrt, [4.0, 9.0]) == [2.0, 3.0]
        assert len(children()) >= 2       # loky's workers, alive
    assert children() == set()
