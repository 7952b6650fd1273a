"""The linmpc command line: commands run and bad arguments get named errors."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from linmpc.runtime.cli import cli


def test_robots_lists_all_folders():
    result = CliRunner().invoke(cli, ["robots"])
    assert result.exit_code == 0, result.output
    for name in ("baxter", "baxter7", "nightcrawler", "ur5", "panda"):
        assert name in result.output


def test_simulate_writes_json_and_plot(tmp_path):
    result = CliRunner().invoke(cli, ["simulate", "baxter", "--duration", "0.5",
                                      "--json", str(tmp_path / "s.json"),
                                      "--plot", str(tmp_path / "s.png")])
    assert result.exit_code == 0, result.output
    # the result on stdout, what was written on stderr
    assert result.stdout.startswith("baxter: final joint angles (deg)") and "wrote" not in result.stdout
    assert f"wrote {tmp_path / 's.json'}" in result.stderr
    data = json.loads((tmp_path / "s.json").read_text())
    assert len(data["t_s"]) == len(data["q_rad"]) == len(data["qd_rad_per_s"]) == 151
    assert data["dt_s"] == pytest.approx(1 / 300) and len(data["input_rad"]) == 3
    # the held qdes is the start pose stepped 20 deg on every joint
    np.testing.assert_allclose(data["target_rad"], np.array(data["q_rad"][0]) + np.deg2rad(20))
    assert (tmp_path / "s.png").stat().st_size > 10_000


def test_unknown_robot_is_a_usage_error():
    result = CliRunner().invoke(cli, ["info", "nosuch"])
    assert result.exit_code == 2
    assert "unknown robot 'nosuch'" in result.output


def test_bad_duration():
    result = CliRunner().invoke(cli, ["simulate", "baxter", "--duration", "-1"])
    assert result.exit_code == 2
    assert "duration" in result.output


# --- streams and exit status of the closed-loop study ---------------------------------------

@pytest.mark.builds_c
def test_steps_prints_results_on_stdout_progress_on_stderr_and_succeeds(tmp_path):
    """The success path: CT reaches every goal of baxter's four tests within 1 s."""
    result = CliRunner().invoke(cli, ["steps", "baxter", "--methods", "ct", "--duration", "1.0",
                                      "--json", str(tmp_path / "t.json")])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == "baxter: mean over 4 step tests on the linmpc plant"
    assert lines[1].startswith("| method | link | 90% rise (s)")
    assert any(line.startswith("| baxter | CT-MPC |") for line in lines)
    assert "test 1/4" not in result.stdout and "wrote" not in result.stdout
    assert "baxter ct: test 4/4 (larger: 30, 30, 40 deg)" in result.stderr
    assert f"wrote {tmp_path / 't.json'}" in result.stderr
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["dt_s"] == pytest.approx(1 / 300) and data["duration_s"] == pytest.approx(1.0)
    assert data["joint_names"] == ["right_s0", "right_s1", "right_e0"]
    assert data["methods"]["ct"]["reached"] == [True] * 4


@pytest.mark.builds_c
def test_steps_that_miss_a_goal_exit_non_zero_with_the_reason():
    """0.15 s is too short for any test to settle: the table is printed, the status is 1 and
    stderr ends with one line naming what failed."""
    result = CliRunner().invoke(cli, ["steps", "baxter", "--methods", "ct", "--duration", "0.15"])
    assert result.exit_code == 1
    assert result.stdout.startswith("baxter: mean over 4 step tests on the linmpc plant")
    last = result.stderr.strip().splitlines()[-1]
    assert last == ("Error: baxter: CT-MPC did not reach 4 of 4 goals within 1 deg over the last "
                    "0.2 s (paper Fig. 4, Fig. 4's step back, mixed directions, larger: 30, 30, "
                    "40 deg)")


def test_progress_in_a_log_is_one_line_per_update_and_silent_when_off(capsys):
    from linmpc.runtime.cli_types import ProgressBar
    with ProgressBar(3, "tune baxter ct", "trial") as bar:       # pytest's stderr is no terminal
        bar.update()
        bar.update(2, best="0.25")
    with ProgressBar(2, "quiet", "task", enabled=False) as bar:
        bar.update(2)
    err = capsys.readouterr().err
    assert err.splitlines() == ["[tune baxter ct] 1/3 trials", "[tune baxter ct] 3/3 trials, best 0.25"]
    assert "\r" not in err


def test_every_command_that_writes_a_file_declares_it_with_the_shared_options():
    """--json and --plot: one declaration (cli_types), the same type everywhere: a file path."""
    from linmpc.runtime.cli_types import OUTPUT_FILE
    found = {}
    for name, command in cli.commands.items():
        for param in command.params:
            if param.name in ("json_file", "plot_file"):
                assert param.type is OUTPUT_FILE, (name, param.name)
                found.setdefault(param.name, []).append(name)
    assert len(found["json_file"]) >= 10 and len(found["plot_file"]) >= 7, found
