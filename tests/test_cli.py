"""The linmpc command line: commands run and bad arguments get named errors."""
import json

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
    data = json.loads((tmp_path / "s.json").read_text())
    assert len(data["t"]) == len(data["q"]) == 151
    assert (tmp_path / "s.png").stat().st_size > 10_000


def test_unknown_robot_is_a_usage_error():
    result = CliRunner().invoke(cli, ["info", "nosuch"])
    assert result.exit_code == 2
    assert "unknown robot 'nosuch'" in result.output


def test_bad_duration():
    result = CliRunner().invoke(cli, ["simulate", "baxter", "--duration", "-1"])
    assert result.exit_code == 2
    assert "duration" in result.output
