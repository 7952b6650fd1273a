"""`linmpc bench` smoke test (tiny sizes, baxter) and the step's per-phase times; no timing claims."""
import importlib.util
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from linmpc.codegen.c_api import INSTRUCTION_SETS
from linmpc.runtime.bench.common import IMPLS, PEER_MODULES, PEERS, ROW_KEYS
from linmpc.runtime.cli import cli
from linmpc.runtime.compiled import CompiledMpc
from linmpc.codegen.robot import load_robot

from conftest import TEST_CACHE


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """The bench's results in a new folder; its libraries in the test cache, where the bench reuses
    those that fit (as `make bench` reuses build/bench/)."""
    root = tmp_path_factory.mktemp("bench")
    arguments = ["bench", "--robots", "baxter", "--chain", "", "--horizons", "", "--out", str(root / "results"),
                 "--work", str(TEST_CACHE / "bench"), "--repeats", "2", "--peer-steps", "4",
                 "--tests", "1", "--duration", "0.03"]
    # CVXPY and cvxpygen are optional (the bench extra): without them the bench refuses before it
    # starts, in one line that says how to install them or run without them, and writes nothing
    missing = [name for name in ("cvxpy", "cvxpygen") if importlib.util.find_spec(name) is None]
    if missing:
        refused = CliRunner().invoke(cli, arguments)
        assert refused.exit_code == 2 and not (root / "results").exists(), refused.output
        line = refused.stderr.strip().splitlines()[-1]
        assert line.startswith(f"Error: {' and '.join(missing)} ") and "make bench" in line, line
        assert "pip install 'linmpc[bench]'" in line and "--peers 'osqp-python,casadi-osqp," in line
        available = [p for p in PEERS if not set(PEER_MODULES[p]) & set(missing)]
        arguments += ["--peers", ",".join(available)]
    result = CliRunner().invoke(cli, arguments)
    assert result.exit_code == 0, result.output
    assert "rows for" not in result.stdout and "C driver" in result.stderr
    return root, json.loads((root / "results" / "bench.json").read_text())


@pytest.mark.builds_c
def test_bench_rows(bench):
    root, result = bench
    rows = result["rows"]
    assert {(r["method"], r["impl"]) for r in rows} >= {(m, "linmpc-c") for m in ("ts", "fs", "ct")}
    for row in rows:
        assert set(ROW_KEYS) <= set(row)
        assert row["robot"] == "baxter" and row["impl"] in IMPLS
        for key in ("median_us", "p99_us", "u0_err_p99", "iters_median"):
            assert isinstance(row[key], (int, float)) and math.isfinite(row[key]), (row, key)
    # every row names its solver; the file's choice (DAQP) and, as extra rows, the same C step on
    # the other backends
    file_rows = {r["method"]: r for r in rows if r["impl"] == "linmpc-c" and r["robot_file_solver"]}
    other_rows = {(r["method"], r["solver"]): r for r in rows
                  if r["impl"] == "linmpc-c" and not r["robot_file_solver"]}
    assert {r["solver"] for r in file_rows.values()} == {"daqp"}
    # OSQP on the file's form; the Riccati solver and HPIPM on the sparse form they solve
    assert set(other_rows) == {(m, s) for m in ("ts", "fs", "ct") for s in ("osqp", "riccati", "hpipm")}
    assert {r["solver"] for r in rows if r["impl"] == "casadi-daqp"} == {"daqp"}
    # the generated step's rows, from C and from Python, name the instruction set its loops ran in
    generated = [r for r in rows if r["impl"] in ("linmpc-c", "linmpc-python")]
    assert {r["impl"] for r in generated} == {"linmpc-c", "linmpc-python"}
    assert {r["isa"] for r in generated} <= {i.request for i in INSTRUCTION_SETS}, generated
    # the C step's u0 error is over the steps it solved; the held ones are counted apart
    for row in list(file_rows.values()) + list(other_rows.values()):
        assert row["u0_err_steps"] + row["held_steps"] + row["unreferenced_steps"] == 4, row
        assert row["held_steps"] <= row["failures"], row
        # each step's best of the 2 passes is at most either; over these few steps the p99 is the
        # slowest step, so the best passes' p99 is at most the p99 over both passes
        assert 0 < row["p99_best_pass_us"] <= row["p99_us"], row
    assert (root / "results" / "bench.md").read_text().startswith("# linmpc benchmark")


@pytest.mark.builds_c
def test_step_phase_times(bench):
    robot = load_robot("baxter")
    x, u = robot.equilibrium()
    goal = robot.q_start + 0.2
    for method in ("ts", "fs", "ct"):
        mpc = CompiledMpc(robot, method, TEST_CACHE / "bench" / "baxter")
        for _ in range(3):
            mpc.step(x, goal)
            info = mpc.info
            phases = [info.qp_data_s, info.update_s, info.solve_s]
            assert all(t >= 0 for t in phases) and info.step_s > 0
            assert sum(phases) <= info.step_s
            assert np.isfinite(info.step_s)


def test_u0_error_leaves_out_held_steps_and_steps_without_a_reference():
    """A held step (time limit) and a step whose reference did not solve (NaN) are counted apart;
    the p99 is over the others."""
    from linmpc.runtime.bench.common import solved_u0_error
    from linmpc.runtime.bench.drive import StepRecord
    from linmpc.runtime.compiled import Status
    u = np.array([[0.0], [1.0], [5.0], [2.0]])
    status = np.array([Status.OK, Status.OK, Status.TIME_LIMIT, Status.OK])
    record = StepRecord(u, np.zeros(4), np.ones(4), status)
    reference = np.array([[1e-3], [np.nan], [0.0], [2.0]])
    accuracy = solved_u0_error(record, reference, 4)
    assert (accuracy["u0_err_steps"], accuracy["held_steps"], accuracy["unreferenced_steps"]) == (2, 1, 1)
    assert accuracy["u0_err_p99"] == pytest.approx(np.percentile([1e-3, 0.0], 99))


def test_a_robot_at_another_horizon_and_the_fit_in_n(tmp_path):
    """The horizon rows' robot: a copy of the folder whose file says the horizon (every method's),
    under its own name; the fit is a straight line through the file-solver rows."""
    from linmpc.codegen.mpc_settings import MpcSettings
    from linmpc.runtime.bench.horizons import fit_horizons, horizon_robot
    from linmpc.runtime.bench.horizons import horizon_problem
    assert horizon_problem(load_robot("nightcrawler"), 5) == \
        "nightcrawler holds its last 5 inputs: a horizon of 5 steps is too short"
    with pytest.raises(ValueError, match="too short"):
        horizon_robot(load_robot("nightcrawler"), 4, tmp_path)
    assert not list(tmp_path.iterdir())                     # nothing half-written
    longer = horizon_robot(load_robot("nightcrawler"), 60, tmp_path)
    assert longer.name == "nightcrawler_n60" and (tmp_path / "nightcrawler_n60" / "nightcrawler.urdf").is_file()
    assert {MpcSettings.from_robot(longer, m).horizon for m in ("ts", "fs", "ct")} == {60}
    assert longer.n_joints == 3 and MpcSettings.from_robot(longer, "ts").hold_last == 5
    rows = [{"method": "ts", "impl": "linmpc-c", "robot_file_solver": True, "horizon": n,
             "median_us": 10.0 + 2.5 * n} for n in (20, 50, 100)]
    rows.append({"method": "ts", "impl": "linmpc-c", "robot_file_solver": False, "horizon": 50,
                 "median_us": 1e6})             # another solver's row: not fitted
    fit = fit_horizons(rows)["ts"]
    assert fit["slope_us_per_step"] == pytest.approx(2.5) and fit["a_us"] == pytest.approx(10.0)
    assert fit["horizons"] == [20, 50, 100] and fit["max_residual_us"] < 1e-9
    from linmpc.runtime.bench.common import BenchSettings
    from linmpc.runtime.bench.report import markdown
    report = markdown([], {}, BenchSettings(), "", {"nightcrawler": {"ts": fit}})
    assert "| nightcrawler | TS | 2.50 | 10.0 | 20, 50, 100 | 60, 135, 260 | 0.0 |" in report
