"""What the model leaves out: the loop's effects (runtime/loop_effects.py) by hand, and
`linmpc mismatch` (runtime/studies/mismatch.py) on a small sweep."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from linmpc.runtime.loop_effects import LoopEffects

from conftest import robot


def test_the_ideal_loop_changes_nothing():
    rob = robot("baxter")
    loop = LoopEffects().loop(rob, np.zeros(3))
    x, u = np.arange(6.0), np.array([0.1, 0.2, 0.3])
    assert loop.measure(x) is x and np.array_equal(loop.actuate(u), u)


def test_a_delay_applies_the_input_of_periods_ago_and_a_lag_is_first_order():
    rob = robot("baxter")
    start = np.zeros(3)
    inputs = [np.full(3, float(k + 1)) for k in range(5)]
    delayed = LoopEffects(delay_periods=2).loop(rob, start)
    assert [float(delayed.actuate(u)[0]) for u in inputs] == [0.0, 0.0, 1.0, 2.0, 3.0]
    lag = 0.03
    lagged = LoopEffects(input_lag_s=lag).loop(rob, start)
    alpha = 1.0 - np.exp(-rob.dt / lag)
    values = [float(lagged.actuate(np.ones(3))[0]) for _ in range(4)]
    assert np.allclose(values, [1.0 - (1.0 - alpha) ** (k + 1) for k in range(4)], rtol=1e-14)


def test_the_sensors_quantize_and_add_noise_of_their_size():
    rob = robot("nightcrawler")
    x, _ = rob.equilibrium()
    n = rob.n_joints
    step = 0.09
    quantized = LoopEffects(quantization_q_deg=step).loop(rob, np.zeros(rob.n_inputs)).measure(x + 1e-3)
    counts = np.rad2deg(quantized[n:2 * n]) / step
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    assert np.allclose(quantized[:n], x[:n] + 1e-3)              # velocities and pressures exact
    assert np.abs(np.rad2deg(quantized[n:2 * n] - x[n:2 * n] - 1e-3)).max() <= step / 2 + 1e-12
    noisy = LoopEffects(noise_q_deg=0.2, noise_actuator=3.0, seed=1).loop(rob, np.zeros(rob.n_inputs))
    samples = np.array([noisy.measure(x) - x for _ in range(4000)])
    assert np.allclose(np.rad2deg(samples[:, n:2 * n]).std(axis=0), 0.2, rtol=0.05)
    assert np.allclose(samples[:, 2 * n:].std(axis=0), 3.0, rtol=0.05)
    assert np.all(samples[:, :n] == 0)
    with pytest.raises(ValueError, match="delay_periods must be a whole number of periods"):
        LoopEffects(delay_periods=1.5)


def test_the_sweep_has_each_magnitude_and_all_effects_together():
    from linmpc.runtime.loop_effects import EFFECTS_BY_NAME
    from linmpc.runtime.studies.mismatch import OBSERVER_GAIN, case_run, cases
    chosen = cases(["ct"], [EFFECTS_BY_NAME["friction"], EFFECTS_BY_NAME["delay_periods"]])
    assert [(c.effect, c.magnitude) for c in chosen if not c.observer] == [
        ("none", 0.0), ("friction", 1.0), ("friction", 2.0), ("friction", 4.0),
        ("delay_periods", 1.0), ("delay_periods", 2.0), ("delay_periods", 3.0), ("combined", None)]
    arm = robot("baxter")
    together = case_run(chosen[7], arm)          # each at its second magnitude
    assert together["plant"].options == ("friction=1",) and together["effects"].delay_periods == 1
    assert case_run(chosen[8], arm)["params"] == {"disturbance_observer_gain": OBSERVER_GAIN,
                                                  "input_delay_periods": 0}
    # offset-free MPC is told the loop's delay: the C step compensates it
    assert case_run(chosen[12], arm)["params"]["input_delay_periods"] == 1
    heavier = case_run(next(c for c in cases(["ts"], [EFFECTS_BY_NAME["mass_error"]])
                            if c.magnitude == 1.6), arm)
    assert heavier["plant_changes"] == {"mass_scale": 1.6, "inertia_scale": 1.6} and heavier["effects"] == LoopEffects()


def test_the_findings_say_which_case_reproduces_a_claim_and_where_the_methods_part():
    from linmpc.runtime.studies.mismatch import paper_findings

    def row(effect, magnitude, method, final, overshoot, reached, observer=False, diverged=False):
        return {"effect": effect, "magnitude": magnitude, "method": method, "observer": observer,
                "final_error_deg": final, "end_error_deg": final, "overshoot_pct": overshoot,
                "reached": reached, "tests": 1, "held_steps": 0, "diverged": diverged}
    result = {"effects": [{"name": "input_lag_s", "unit": "s"}, {"name": "friction", "unit": "x"}],
              "rows": [row("none", 0.0, "ts", 0.0, 1.0, 1), row("none", 0.0, "fs", 0.0, 1.0, 1),
                       row("input_lag_s", 0.06, "ts", 40.0, 500.0, 0),     # swinging: no overshoot
                       row("input_lag_s", 0.06, "fs", 0.5, 70.0, 1),
                       row("friction", 2.0, "ts", 0.2, 5.0, 1, diverged=True),
                       row("friction", 2.0, "fs", 31.0, 0.0, 0),
                       row("friction", 2.0, "fs", 0.0, 99.0, 1, observer=True)]}  # the observer's: left out
    lines = paper_findings(result, {"fs": {"final_error_deg_at_least": 30.0}},
                           {"fs": {"overshoot_pct": [62.0, 10.0]}, "ts": {"overshoot_pct": [8.0]}})
    text = "\n".join(lines)
    assert "TS-MPC: furthest from its goals under input_lag_s 0.06 s (40.00 deg" in text
    assert "diverged under friction 2 x" in text
    assert "kept over 30 deg of steady-state error on the real robot: reproduced here by friction 2 x." in text
    assert "largest FS-MPC overshoot is 62 %; the largest here where it reaches every goal, under " \
           "input_lag_s 0.06 s, is 70.0 % (TS-MPC 500.0 %): reproduced." in text
    assert "TS-MPC overshoot is 8 %" in text and "under friction 2 x, is 5.0 % (FS-MPC 0.0 %): not reproduced" in text
    assert "Where the methods part: input_lag_s 0.06 s (every goal reached by FS-MPC, not by TS-MPC); " \
           "friction 2 x (every goal reached by TS-MPC, not by FS-MPC)." in text


@pytest.mark.builds_c
def test_the_mismatch_sweep_runs_each_case_and_the_observer_removes_the_mass_error(tmp_path):
    from linmpc.runtime.cli import cli
    out = tmp_path / "mismatch.json"
    result = CliRunner().invoke(cli, ["mismatch", "nightcrawler", "--methods", "ts", "--effects",
                                      "mass_error", "--tests", "1", "--duration", "3",
                                      "--json", str(out), "--plot", str(tmp_path / "m.png")])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    # per observer setting: the ideal loop and the three magnitudes
    assert len(data["rows"]) == 2 * (1 + 3)
    heavy = {r["observer"]: r for r in data["rows"] if r["effect"] == "mass_error" and r["magnitude"] == 1.3}
    assert heavy[False]["final_error_deg"] > 2.0 and heavy[True]["final_error_deg"] < 0.1
    assert "| mass_error | 1.3 x the model's link masses and inertias, the plant only | TS-MPC |" in result.output
    assert (tmp_path / "m.png").stat().st_size > 10_000
    refused = CliRunner().invoke(cli, ["mismatch", "baxter", "--effects", "wind"])
    assert refused.exit_code == 2 and "no effect wind; the effects are friction" in refused.output
    refused = CliRunner().invoke(cli, ["mismatch", "baxter", "--effects", "chamber_stiffness"])
    assert refused.exit_code == 2 and "chamber_stiffness does not apply to baxter" in refused.output


def test_the_pressure_effects_apply_to_the_pneumatic_arm_only_and_the_gains_scale_each_arms():
    from linmpc.runtime.loop_effects import EFFECTS_BY_NAME
    from linmpc.runtime.studies.mismatch import case_run, cases, effects_for
    pressures = {"chamber_stiffness", "noise_pressure_kpa"}
    assert pressures <= {e.name for e in effects_for(robot("nightcrawler"))}
    impedance = {e.name for e in effects_for(robot("baxter"))}
    assert not pressures & impedance and {"friction", "actuation_error"} <= impedance
    weaker = next(c for c in cases(["ts"], [EFFECTS_BY_NAME["actuation_error"]]) if c.magnitude == 0.75)
    for name, gains in (("baxter", ("kp", "kd")), ("nightcrawler", ("gamma_plus", "gamma_minus"))):
        arm = robot(name)
        changes = case_run(weaker, arm)["plant_changes"]
        assert set(changes) == set(gains)
        for gain in gains:
            assert np.allclose(changes[gain], 0.75 * arm.actuation.values[gain], rtol=1e-15)
    noisy = next(c for c in cases(["ts"], [EFFECTS_BY_NAME["noise_pressure_kpa"]]) if c.magnitude == 2.0)
    assert case_run(noisy, robot("nightcrawler"))["effects"] == LoopEffects(noise_actuator=2.0)
