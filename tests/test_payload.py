"""The payload pick-up study (the paper's future work) through the compiled C controllers."""
import pytest
from click.testing import CliRunner

from linmpc.runtime.cli import cli
from linmpc.runtime.studies.payload import run_payload_study

from conftest import robot


@pytest.mark.builds_c
def test_a_told_or_estimated_payload_holds_nightcrawler_on_its_goal():
    """Nightcrawler carries the payload's weight: with the nominal model CT settles degrees off
    the goal; told the payload, or estimating it, it reaches the goal, and the estimate comes
    within 10 % of the true mass."""
    result, _ = run_payload_study(robot("nightcrawler"), methods=("ct",))
    runs = {r["model"]: r for r in result["runs"]}
    assert runs["nominal"]["end_error_deg"] > 2.0 and not runs["nominal"]["reached"]
    assert runs["told"]["reached"] and runs["estimated"]["reached"]
    assert abs(runs["estimated"]["final_mass_estimate_kg"] - result["payload_kg"]) < 0.1 * result["payload_kg"]
    assert runs["estimated"]["estimate_settle_s"] is not None
    assert all(r["backend"] == "compiled" and r["solver_failures"] == 0 for r in result["runs"])


@pytest.mark.builds_c
def test_payload_command_prints_the_table(tmp_path):
    result = CliRunner().invoke(cli, ["payload", "baxter", "--methods", "ts",
                                      "--json", str(tmp_path / "p.json")])
    assert result.exit_code == 0, result.output
    assert "| TS-MPC | estimated |" in result.stdout and (tmp_path / "p.json").is_file()
