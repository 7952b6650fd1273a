"""The model-accuracy study (paper Sec. V, Fig. 3) and the numeric-vs-symbolic Jacobian study."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import PAPER_ROBOTS, robot
from linmpc.runtime.cli import cli
from linmpc.runtime.studies.accuracy import run_accuracy_study

METHODS = ("ts", "fs", "ct")
SHORT_DURATION = "0.3"   # two paper horizons of 30 x 0.005 s


@pytest.fixture(scope="module", params=PAPER_ROBOTS)
def accuracy_run(request, tmp_path_factory):
    """(robot name, CLI output, JSON, folder) of a short accuracy run."""
    folder = tmp_path_factory.mktemp(f"accuracy_{request.param}")
    result = CliRunner().invoke(cli, ["accuracy", request.param, "--duration", SHORT_DURATION,
                                      "--json", str(folder / "a.json"),
                                      "--plot", str(folder / "a.png")])
    assert result.exit_code == 0, result.output
    return request.param, result.output, json.loads((folder / "a.json").read_text()), folder


def test_accuracy_prints_its_table(accuracy_run):
    name, output, _, _ = accuracy_run
    assert f"{name}: prediction error in q (deg) after a 20 deg step, 2 horizons of 30 steps" in output
    rows = output.splitlines()
    # Markdown tables (the report pastes them as they are): a header row, then its separator
    header = rows.index("| method | joint | 0.000-0.150 s | 0.150-0.300 s | overall |")
    assert rows[header + 1] == "|---|---|---:|---:|---:|"
    assert rows[header + 2].startswith(f"| TS | {robot(name).joint_names[0]} | ")
    sweep = rows.index("| method | 5 | 10 | 15 | 20 | 30 | 40 | 50 | 60 |")
    for method in METHODS:
        # one row per joint in the first table, starting with the method's; one in the sweep's
        # and one in the bounds'
        assert sum(line.startswith(f"| {method.upper()} | ") for line in rows) == 3
        assert any(line.startswith(f"| {method.upper()} | ") for line in rows[sweep:])
    table = rows[header:header + 2 + len(METHODS) * robot(name).n_joints]
    assert all(line.count("|") == rows[header].count("|") for line in table)


def test_accuracy_json_has_the_required_finite_errors(accuracy_run):
    name, _, data, folder = accuracy_run
    n = robot(name).n_joints
    assert data["robot"] == name
    assert data["dt_s"] == pytest.approx(0.005) and data["duration_s"] == pytest.approx(0.3)
    assert data["horizon_steps"] == 30 and data["horizon_count"] == 2
    assert set(data["methods"]) == set(METHODS)
    for stats in data["methods"].values():
        for key in ("rms_deg", "max_deg"):
            values = np.array(stats[key])
            assert values.shape == (n,)
            assert np.all(np.isfinite(values)) and np.all(values >= 0)
            assert np.array(stats["per_horizon"][key]).shape == (2, n)
    assert (folder / "a.png").stat().st_size > 10_000
    assert (folder / "a_horizons.png").stat().st_size > 10_000
    assert (folder / "a_bounds.png").stat().st_size > 10_000


def test_accuracy_bounds_hold_on_every_sample(accuracy_run):
    """The error bound (runtime/studies/error_bounds.py) holds on every predicted step and joint of
    every horizon length, and is not vacuous: its median is within 5x of the measured error."""
    name, output, data, _ = accuracy_run
    assert f"{name}: bound on the prediction error in q against the measured error" in output
    bounds = data["error_bounds"]
    assert set(bounds["methods"]) == set(METHODS)
    for method, stats in bounds["methods"].items():
        for length, tight in [("main", stats["main"]), *stats["horizon_sweep"].items()]:
            assert tight["samples"] > 0 and tight["held"] == tight["samples"], (method, length, tight)
            assert 1 <= tight["ratio_median"] < 5, (method, length, tight)


# baxter's errors (deg, per joint) of `linmpc accuracy baxter --duration 0.3`, measured on this
# commit's code (two horizons of 30 x 5 ms after the 20 deg step): a change of the models, the
# plant or the study moves them out of these 5 % bands.
BAXTER_RMS_DEG = {"ts": [0.0694, 0.0620, 0.0441], "fs": [0.1759, 0.1600, 0.3910],
                  "ct": [0.4284, 0.1506, 0.2154]}
BAXTER_MAX_DEG = {"ts": [0.1767, 0.1728, 0.1442], "fs": [0.5922, 0.4612, 1.3085],
                  "ct": [1.3957, 0.4363, 0.7189]}


def test_accuracy_reproduces_the_measured_errors_and_the_papers_verdict(accuracy_run):
    """TS predicts best (mean RMS error over the joints), as in the paper's Sec. V, on every
    paper robot; baxter's errors are the pinned ones."""
    name, _, data, _ = accuracy_run
    mean_rms = {m: float(np.mean(s["rms_deg"])) for m, s in data["methods"].items()}
    assert min(mean_rms, key=mean_rms.get) == "ts", mean_rms
    if name == "baxter":
        for method, stats in data["methods"].items():
            np.testing.assert_allclose(stats["rms_deg"], BAXTER_RMS_DEG[method], rtol=0.05)
            np.testing.assert_allclose(stats["max_deg"], BAXTER_MAX_DEG[method], rtol=0.05)


def test_prediction_error_grows_with_horizon_length(accuracy_run):
    _, _, data, _ = accuracy_run
    sweep = data["horizon_sweep"]
    short, long = sweep["horizon_steps"].index(5), sweep["horizon_steps"].index(60)
    for method, stats in sweep["methods"].items():
        rms = [np.sqrt(np.mean(np.square(r))) for r in stats["rms_deg"]]
        # Open-loop error of a linear model grows at least quadratically in the lead time.
        assert rms[long] > 10 * rms[short], (method, rms)


@pytest.mark.parametrize("name", PAPER_ROBOTS)
def test_predictions_restart_from_the_true_state(name):
    study = run_accuracy_study(robot(name), duration=0.3)
    restarts = study.x_true[::study.horizon][:study.horizon_count]
    for method in METHODS:
        np.testing.assert_array_equal(study.predictions[method][:, 0], restarts)
        errors = study.errors[method]
        assert np.all(errors[:, 0] == 0)
        # One step from the true state is accurate to O(dt^2) (about 1e-4 deg at 5 ms) ...
        assert np.max(errors[:, 1]) < 1e-3, (method, np.max(errors[:, 1]))
        # ... and far better than the end of the horizon, where the frozen model has drifted.
        assert np.max(errors[:, 1]) < 1e-2 * np.max(errors[:, -1])


def test_accuracy_dt_and_horizon_options():
    result = CliRunner().invoke(cli, ["accuracy", "baxter", "--dt", "0.0025", "--horizon", "20",
                                      "--duration", "0.1", "--no-bounds"])
    assert result.exit_code == 0, result.output
    assert "2 horizons of 20 steps x 0.0025 s" in result.output
    assert "bound on the prediction error" not in result.output


def test_accuracy_duration_shorter_than_a_horizon_is_named():
    result = CliRunner().invoke(cli, ["accuracy", "baxter", "--duration", "0.1"])
    assert result.exit_code == 2
    assert "duration 0.1 s is shorter than one horizon (30 steps of 0.005 s = 0.15 s)" in result.output


def test_jacobians_central_beats_forward(tmp_path):
    result = CliRunner().invoke(cli, ["jacobians", "baxter", "--samples", "5",
                                      "--json", str(tmp_path / "j.json")])
    assert result.exit_code == 0, result.output
    assert "max abs err" in result.output and "central" in result.output
    methods = json.loads((tmp_path / "j.json").read_text())["methods"]
    assert set(methods) == {"exact", "forward", "central"}
    assert "max_rel_error" not in methods["exact"]
    forward, central = methods["forward"], methods["central"]
    # Truncation error: O(h) at h = sqrt(eps) for forward, O(h^2) at h = cbrt(eps) for central.
    assert forward["max_rel_error"] < 1e-6
    assert central["max_rel_error"] < 1e-8
    assert central["max_rel_error"] < 0.1 * forward["max_rel_error"]
    assert central["max_abs_error"] < forward["max_abs_error"]
    for entry in methods.values():
        assert entry["n_instructions"] > 0 and entry["eval_us"] > 0
    # Central differences evaluate the dynamics about twice as often as forward ones.
    assert methods["exact"]["n_instructions"] < forward["n_instructions"] < central["n_instructions"]
