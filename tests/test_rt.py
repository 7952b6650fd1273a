"""`linmpc rt`: the generated C controller in a real-time loop against MuJoCo's C library, on
absolute deadlines; a 2-second run's figures."""
import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from linmpc.runtime.cli import cli

pytestmark = pytest.mark.builds_c


def test_a_two_second_loop_runs_its_count_on_deadlines_and_reports_finite_figures(tmp_path):
    out = tmp_path / "rt.json"
    result = CliRunner().invoke(cli, ["rt", "baxter", "--method", "ct", "--seconds", "2", "--json", str(out)])
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert figures["steps"] == round(2 / figures["dt_s"]) == sum(figures["status_counts"].values())
    assert figures["clock"] == "CLOCK_MONOTONIC, clock_nanosleep TIMER_ABSTIME"
    assert set(figures["status_counts"]) <= {"ok", "time_limit"} and figures["status_counts"]["ok"] > 0
    for name in ("compute_us", "wakeup_latency_us"):
        stats = figures[name]
        assert all(math.isfinite(v) and v >= 0 for v in stats.values())
        assert stats["median"] <= stats["p99"] <= stats["max"]
    assert 0 <= figures["deadline_misses"] <= figures["steps"]
    assert figures["final_error_deg"] < 1.0          # the 10 deg step, reached in 2 s
    assert isinstance(figures["sched_fifo"], bool) and isinstance(figures["mlockall"], bool)
    assert "periods of 3.33333 ms on absolute deadlines against MuJoCo" in result.output
    # the generated folder's own loop, built by its Makefile
    program = Path(figures["program"])
    assert program.parts[-3:] == ("baxter", "build", "rt_main") and (program.parent.parent / "rt_main.c").is_file()


def test_the_model_is_kept_on_request_and_must_be_compiled(tmp_path):
    result = CliRunner().invoke(cli, ["rt", "baxter", "--seconds", "1", "--model", str(tmp_path / "arm.xml")])
    assert result.exit_code == 2 and "the model is MuJoCo's compiled model; name it .mjb" in result.output


def test_the_pneumatic_arm_has_no_loop_against_mujoco():
    result = CliRunner().invoke(cli, ["rt", "nightcrawler", "--seconds", "1"])
    assert result.exit_code == 1 and "nightcrawler: the pneumatic model's actuator states" in result.output
