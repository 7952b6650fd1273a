"""Closed-loop MPC: every method reaches a step goal on baxter, baxter7 and nightcrawler;
Nightcrawler's pressure bounds and last-5-steps hold in every QP solution; Table I's metrics on
analytic responses; solver failures reported and handled by holding the last safe input."""
from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

import linmpc

from linmpc.codegen.methods import BUILTIN as METHODS
from linmpc.codegen.mpc import _blocked_inputs
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.runtime.controller import INFEASIBLE_BOUNDS, Controller, PythonQpSolver
from linmpc.runtime.plant import Plant
from linmpc.runtime.studies.closed_loop import ClosedLoopRun, run_closed_loop
from linmpc.runtime.studies.metrics import actuator_work, max_error_over_last, step_metrics
from linmpc.runtime.studies.steps import (actuator_torque, failures, run_method, spring_torque, step_tests,
                                         steps_result, summarize)

from conftest import robot

# Simulated time that every method needs to come within 1 deg on the robot's first step test
# (Fig. 4 for the Baxters, Fig. 8 for Nightcrawler).
REACH_DURATION_S = {"baxter": 1.0, "baxter7": 1.5, "nightcrawler": 2.5}


@pytest.fixture(scope="module")
def python_controller():
    """(robot name, method) -> the Python oracle's Controller, built once per module: building the
    QP Functions is the slow part."""
    built = {}

    def get(name, method):
        if (name, method) not in built:
            built[(name, method)] = Controller(robot(name), method, backend="python")
        return built[(name, method)]
    return get


@pytest.mark.parametrize("name", list(REACH_DURATION_S))
@pytest.mark.parametrize("method", METHODS)
def test_each_method_reaches_the_step_goal_within_one_degree(name, method, python_controller):
    r = robot(name)
    test = step_tests(r)[0]
    run = run_closed_loop(python_controller(name, method), Plant(r), test.start, test.goal,
                          REACH_DURATION_S[name])
    assert not run.diverged
    assert run.failures() == 0, sorted(set(run.status))
    assert np.max(run.final_error_deg()) < 1.0, run.final_error_deg()
    # the run says what ran it, and the study's summary carries it into JSON and the report
    assert run.implementation == {"backend": "python", "solver": "osqp"}
    summary = summarize(r, [run])
    assert {"backend": "python", "solver": "osqp"}.items() <= summary.items()
    assert summary["work_j"].shape == (r.n_joints,) and np.all(summary["work_j"] > 0)
    # it moved the whole step, not just ended near a goal it started at
    assert np.all(np.abs(test.goal - test.start) > np.deg2rad(15))


@pytest.mark.parametrize("method", METHODS)
def test_nightcrawler_pressures_within_bounds_and_last_five_held_in_every_solution(method, python_controller):
    r = robot("nightcrawler")
    c = python_controller("nightcrawler", method)
    settings = MpcSettings.from_robot(r, method)
    assert settings.hold_last == 5
    p_min, p_max = r.actuation.values["p_min"], r.actuation.values["p_max"]
    plant = Plant(r)
    test = step_tests(r)[0]
    x, _ = r.equilibrium(test.start)
    c.reset()
    tol = 1e-3  # kPa: OSQP's primal tolerance at eps 1e-6 on ~400 kPa
    saw_bound = False
    for _ in range(int(0.6 / r.dt)):
        step = c.step(x, test.goal)
        assert step.ok, step.status
        for z, inputs in zip(c.backend.solver.last_solutions, c.backend.problem.input_map):
            m = len(inputs)
            # the QP's inputs are the distinct ones; the horizon's inputs are rebuilt from them
            sequence = np.array([np.asarray(u, dtype=float) for u in
                                 _blocked_inputs(settings.horizon, settings.hold_last, z, m)])
            assert sequence.shape == (settings.horizon, m)
            joints = np.asarray(inputs) % r.n_joints
            assert np.all(sequence >= p_min[joints] - tol) and np.all(sequence <= p_max[joints] + tol)
            held = sequence[-settings.hold_last - 1:]
            assert np.allclose(held, held[0], atol=0.0), "the last 5 inputs must repeat the one before"
            saw_bound |= bool(np.any(sequence < p_min[joints] + 1.0) or np.any(sequence > p_max[joints] - 1.0))
        u = step.u
        assert np.all(u >= np.tile(p_min, 2) - tol) and np.all(u <= np.tile(p_max, 2) + tol)
        x = plant.step(x, u)
    # the pressure bounds were active at some point, so the check above was not vacuous
    assert saw_bound


# baxter's Table I (mean over its four step tests of 1 s, per link), as `linmpc steps baxter`
# reports it, measured on this commit's code with the Python path (OSQP; the generated C's DAQP
# solves the same QPs more exactly, within these bands); the peak |Kp (qdes - q)| / effort is
# what robots/baxter/robot.toml quotes.
PINNED_TABLE_I = {
    "ts": {"rise_s": [0.1348, 0.1138, 0.1186], "settle_s": [0.1686, 0.1472, 0.1477],
           "overshoot_pct": [0.0, 0.0, 0.0], "sse_deg": [0.0, 0.0, 0.0], "peak_effort": 19.7},
    "fs": {"rise_s": [0.1345, 0.1159, 0.1181], "settle_s": [0.1688, 0.1493, 0.1476],
           "overshoot_pct": [0.0, 0.0, 0.0], "sse_deg": [0.0, 0.0, 0.0], "peak_effort": 20.4},
    "ct": {"rise_s": [0.0786, 0.1138, 0.0726], "settle_s": [0.3135, 0.1923, 0.3751],
           "overshoot_pct": [7.06, 2.74, 11.61], "sse_deg": [0.058, 0.019, 0.046], "peak_effort": 31.1},
}
# 5 %, and absolute floors for the values near zero: a third of a 300 Hz sample, half a percent
# of overshoot, a hundredth of a degree
PINNED_ATOL = {"rise_s": 1e-3, "settle_s": 1e-3, "overshoot_pct": 0.5, "sse_deg": 0.01}


def test_baxter_table_i_reproduces_the_pinned_metrics(python_controller):
    r = robot("baxter")
    tests = step_tests(r)
    runs = {m: run_method(python_controller("baxter", m), Plant(r), tests, 1.0) for m in METHODS}
    result = steps_result(r, runs, tests)
    assert failures(result) == []
    for method, pinned in PINNED_TABLE_I.items():
        summary = result["methods"][method]
        for key, atol in PINNED_ATOL.items():
            np.testing.assert_allclose(summary[key], pinned[key], rtol=0.05, atol=atol,
                                       err_msg=f"{method} {key}")
        peak = max(np.max(np.abs(spring_torque(r, run)) / r.effort_limit) for run in runs[method])
        assert peak == pytest.approx(pinned["peak_effort"], rel=0.05), method
    # the report's verdicts on these numbers: CT overshoots most and rises fastest, TS and FS
    # do not overshoot (the paper's FS overshot 62 % on link 1)
    mean = {m: {k: np.mean(result["methods"][m][k]) for k in PINNED_ATOL} for m in METHODS}
    assert max(METHODS, key=lambda m: mean[m]["overshoot_pct"]) == "ct"
    assert min(METHODS, key=lambda m: mean[m]["rise_s"]) == "ct"


# --- metrics on analytic second-order and first-order responses -----------------------------

def second_order(t, zeta, wn):
    wd = wn * math.sqrt(1 - zeta ** 2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))


@pytest.mark.parametrize("zeta, wn", [(0.2, 10.0), (0.5, 25.0), (0.7, 4.0)])
def test_metrics_of_an_underdamped_second_order_step(zeta, wn):
    wd = wn * math.sqrt(1 - zeta ** 2)
    peak_time = math.pi / wd
    overshoot = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    # 0-90% rise: the first crossing of 0.9, before the peak (closed form, root-found)
    rise = brentq(lambda s: second_order(s, zeta, wn) - 0.9, 1e-9, peak_time)
    # 5% settling: the last time |y - 1| = 0.05, found on a fine grid and refined
    fine = np.linspace(0, 12 / (zeta * wn), 400001)
    last_out = np.flatnonzero(np.abs(second_order(fine, zeta, wn) - 1) > 0.05)[-1]
    settle = brentq(lambda s: abs(second_order(s, zeta, wn) - 1) - 0.05, fine[last_out], fine[last_out + 1])
    dt = 1e-3 * peak_time
    t = np.arange(0, 12 / (zeta * wn), dt)
    y = second_order(t, zeta, wn)
    # three joints: rad, stepping up, down, and from a non-zero start
    start = np.array([0.0, 0.5, -0.8])
    goal = np.array([0.35, -0.1, -0.45])
    q = start + (goal - start) * y[:, None]
    m = step_metrics(t, q, start, goal)
    np.testing.assert_allclose(m.rise_s, rise, atol=dt * 0.1)
    np.testing.assert_allclose(m.overshoot_pct, overshoot, rtol=1e-4)
    np.testing.assert_allclose(m.settle_s, settle, atol=dt * 0.1)
    np.testing.assert_allclose(m.sse_deg, np.rad2deg(np.abs(goal - start) * abs(1 - y[-1])), rtol=1e-9)


def test_metrics_of_a_first_order_step_and_of_a_response_that_never_arrives():
    tau, dt = 0.1, 1e-4
    t = np.arange(0, 1.0, dt)
    y = 1 - np.exp(-t / tau)
    m = step_metrics(t, 0.2 * y, 0.0, 0.2)
    assert m.rise_s[0] == pytest.approx(-tau * math.log(0.1), abs=dt * 0.01)
    assert m.settle_s[0] == pytest.approx(-tau * math.log(0.05), abs=dt * 0.01)
    assert m.overshoot_pct[0] == 0.0
    assert m.sse_deg[0] == pytest.approx(np.rad2deg(0.2 * math.exp(-t[-1] / tau)), rel=1e-9)
    stalled = step_metrics(t, 0.2 * 0.8 * y, 0.0, 0.2)
    assert math.isnan(stalled.rise_s[0]) and math.isnan(stalled.settle_s[0])
    assert stalled.sse_deg[0] == pytest.approx(np.rad2deg(0.2 - 0.16 * y[-1]))
    with pytest.raises(ValueError, match="no step"):
        step_metrics(t, np.zeros_like(t), 0.1, 0.1)


def synthetic_run(t, q, q_goal, diverged=False):
    n = q.shape[1]
    return ClosedLoopRun(robot="baxter", method="ct", dt=t[1] - t[0], q_start=np.zeros(n),
                         q_goal=q_goal, t=t, q=q, qd=np.gradient(q, t, axis=0), z=np.zeros((len(t), 0)),
                         u=q[:-1], status=["solved"] * (len(t) - 1), ok=np.ones(len(t) - 1, bool),
                         iterations=np.ones(len(t) - 1), step_time_s=np.full(len(t) - 1, 1e-4),
                         diverged=diverged, implementation={"backend": "python", "solver": "osqp"})


def test_an_arm_oscillating_about_the_goal_has_not_reached_it():
    """+-2 deg at 6 Hz about the goal, the run ending as the oscillation passes through it (final
    error 0): not reached. The same run decaying to 0.5 deg over its last 0.2 s is."""
    dt = 1 / 300
    t = np.arange(0, 1.0 + dt / 2, dt)
    goal = np.deg2rad([20.0, -30.0, 70.0])
    phase = 2 * np.pi * 6.0 * (t - t[-1])               # sin(phase) = 0 at the last sample
    oscillating = goal + np.deg2rad(2.0) * np.sin(phase)[:, None]
    run = synthetic_run(t, oscillating, goal)
    assert np.max(run.final_error_deg()) < 1e-9        # the old test (final error only) passed it
    assert not run.reached()
    assert run.reached(tolerance_deg=2.01)             # within 2 deg it does stay
    decaying = goal + np.deg2rad(2.0) * np.sin(phase)[:, None] * np.exp(-(t / 0.1))[:, None]
    assert synthetic_run(t, decaying, goal).reached()
    # one sample 1.1 deg off in the last 0.2 s is enough to fail; the same sample earlier is not
    late, early = decaying.copy(), decaying.copy()
    late[-30, 1] += np.deg2rad(1.1)
    early[-90, 1] += np.deg2rad(1.1)
    assert max_error_over_last(t, late, goal) == pytest.approx(1.1, abs=0.01)
    assert max_error_over_last(t, early, goal) < 0.01
    assert not synthetic_run(t, late, goal).reached() and synthetic_run(t, early, goal).reached()
    assert not synthetic_run(t, decaying, goal, diverged=True).reached()


# --- solver failures --------------------------------------------------------------------------

def with_osqp_settings(r, **settings):
    table = copy.deepcopy(r.table)
    table["mpc"].setdefault("osqp", {}).update(settings)
    return r.with_file_table(table)


@pytest.mark.parametrize("method", ["ts", "ct"])
def test_unconverged_solves_are_reported_and_the_last_safe_input_held(method):
    r = robot("baxter")
    c = Controller(with_osqp_settings(r, max_iter=1, check_termination=1), method, backend="python")
    test = step_tests(r)[0]
    run = run_closed_loop(c, Plant(r), test.start, test.goal, 0.05)
    assert len(run.status) == int(round(0.05 / r.dt))
    assert run.failures() == len(run.status)
    assert set(run.status) == {"maximum iterations reached"}
    # no solution was ever usable: the input holding the start pose stays applied
    hold = r.equilibrium(test.start)[1]
    np.testing.assert_array_equal(run.u, np.tile(hold, (len(run.u), 1)))
    # and the study calls it a failure, naming the method and the count
    reasons = failures(steps_result(r, {method: [run]}, [test]))
    assert f"{method.upper()}-MPC's solver failed on 15 of 15 steps (more than 1 %)" in reasons


@pytest.mark.parametrize("method", ["fs", "ct"])
def test_infeasible_bounds_are_reported_and_the_last_safe_input_held(method):
    r = robot("nightcrawler")
    crossed = r.with_changes(p_min=450.0)          # above p_max = 400 kPa: no feasible pressure
    c = Controller(crossed, method, backend="python")
    test = step_tests(r)[0]
    run = run_closed_loop(c, Plant(r), test.start, test.goal, 0.05)
    assert run.failures() == len(run.status) > 0
    assert set(run.status) == {INFEASIBLE_BOUNDS}
    hold = crossed.equilibrium(test.start)[1]
    np.testing.assert_array_equal(run.u, np.tile(hold, (len(run.u), 1)))


def test_a_failure_mid_run_holds_the_input_of_the_last_good_step():
    r = robot("baxter")
    c = Controller(r, "ct", backend="python")
    test = step_tests(r)[0]
    plant = Plant(r)
    x, _ = r.equilibrium(test.start)
    for _ in range(10):
        step = c.step(x, test.goal)
        assert step.ok
        x = plant.step(x, step.u)
    last_good = step.u
    # the same controller, its solver now limited to one iteration: every step fails and holds
    backend = c.backend
    backend.problem = dataclasses.replace(backend.problem, osqp_settings=dict(
        backend.problem.osqp_settings, max_iter=1, check_termination=1))
    backend.solver = PythonQpSolver(backend.problem)
    for _ in range(3):
        step = c.step(x, test.goal)
        assert not step.ok and step.status == "maximum iterations reached"
        np.testing.assert_array_equal(step.u, last_good)
        x = plant.step(x, step.u)


def test_actuator_work_is_the_spring_and_damper_power_integrated(python_controller):
    """Baxter's impedance work over a step test equals the integral of |(Kp (qdes - q) - Kd qd) qd|
    computed here from the run's arrays; and a held arm does no work."""
    r = robot("baxter")
    test = step_tests(r)[0]
    run = run_closed_loop(python_controller("baxter", "ts"), Plant(r), test.start, test.goal, 0.5)
    torque = r.kp * (run.u - run.q[:-1]) - r.kd * run.qd[:-1]
    expected = r.dt * np.abs(torque * run.qd[:-1]).sum(axis=0)
    np.testing.assert_allclose(actuator_work(r.dt, run.qd[:-1], actuator_torque(r, run)), expected,
                               rtol=1e-12)
    assert np.all(expected > 0.01)        # a 20 deg step moves every link with some joules
    still = run_closed_loop(python_controller("baxter", "ts"), Plant(r), test.start, test.start, 0.2)
    assert np.max(actuator_work(r.dt, still.qd[:-1], actuator_torque(r, still))) < 1e-9


def test_actuator_work_equals_the_analytic_value_on_one_joint(tmp_path):
    """A 1-DoF arm turning about the vertical (no gravity) under a constant qdes is a damped
    oscillator, I qdd = Kp (qdes - q) - Kd qd = tau, so |tau qd| = |d(I qd^2 / 2)/dt|: from rest
    the work is twice the kinetic energy at each peak of |qd|, summed. The peaks fall by
    exp(-zeta pi / sqrt(1 - zeta^2)) a half period, so the work is I qd_1^2 / (1 - r^2) with
    qd_1 = A wn exp(-zeta wn t_1), t_1 = atan2(sqrt(1 - zeta^2), zeta) / wd."""
    from linmpc.runtime.synthetic_chain import write_chain
    # lightly damped (zeta 0.11: about 20 oscillations in 3 s); dt 1 ms, so the sampled
    # integral's error, O((wd dt)^2), is about 1e-4 (at the chain's 5 ms it is 2e-3)
    r = linmpc.load_robot(write_chain(tmp_path, 1)).with_changes(kd=0.15, dt=0.001)
    assert r.gravity(np.array([0.7]))[0] == 0.0
    inertia = r.mass_matrix(np.zeros(1))[0, 0]
    kp, kd = r.kp[0], r.kd[0]
    wn = math.sqrt(kp / inertia)
    zeta = kd / (2 * math.sqrt(kp * inertia))
    root = math.sqrt(1 - zeta ** 2)
    step_rad = 0.3
    t1 = math.atan2(root, zeta) / (wn * root)
    first_peak = step_rad * wn * math.exp(-zeta * wn * t1)
    expected = inertia * first_peak ** 2 / (1 - math.exp(-2 * zeta * math.pi / root))

    x, _ = r.equilibrium(np.zeros(1))
    u = np.array([step_rad])
    states = Plant(r).simulate(x, np.tile(u, (int(round(3.0 / r.dt)), 1)))[:-1]
    qd, q = states[:, :1], states[:, 1:2]
    torque = np.array([r.actuation.joint_torque(qj, qdj, np.zeros(0), u) for qj, qdj in zip(q, qd)])
    work = actuator_work(r.dt, qd, torque)
    assert expected > 1.0                     # joules: a real swing, not a rounding-sized one
    np.testing.assert_allclose(work, [expected], rtol=5e-4)
