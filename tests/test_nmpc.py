"""The nonlinear MPC baseline (runtime/nmpc.py): on a linear arm it is TS's problem, so its first
input is TS's; in the study it is a controller like the others, named by its backend."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

import linmpc
from linmpc.codegen.mpc import build_problem
from linmpc.runtime.cli import cli
from linmpc.runtime.nmpc import NonlinearMpc
from linmpc.runtime.peers import high_accuracy_inputs
from linmpc.runtime.plant import Plant
from linmpc.runtime.studies.closed_loop import run_closed_loop
from linmpc.runtime.studies.steps import summarize
from linmpc.runtime.studies.style import METHOD_COLORS, METHOD_LABELS
from linmpc.runtime.synthetic_chain import write_chain


@pytest.fixture(scope="module")
def linear_arm(tmp_path_factory):
    """One joint turning about the vertical: I qdd = Kp (qdes - q) - Kd qd, linear dynamics
    (no gravity, no Coriolis), so TS's model is exact up to the hold."""
    robot = linmpc.load_robot(write_chain(tmp_path_factory.mktemp("robots"), 1))
    assert robot.gravity(np.array([0.9]))[0] == 0.0
    return robot


@pytest.mark.parametrize("goal_rad, bound_active", [(0.5, False), (2.0, True)])
def test_first_input_equals_ts_on_a_linear_arm(linear_arm, goal_rad, bound_active):
    """TS's exact hold against NMPC's 4 RK4 steps a period (error ~(h lambda)^5, h lambda = 0.06)
    and IPOPT's 1e-8 tolerance: the first inputs agree to 1e-6 rad, with the effort bound
    Kp (qdes - q0) <= 40 N*m inactive and active."""
    r = linear_arm
    x, u_rest = r.equilibrium(np.array([0.1]))
    goal = np.array([goal_rad])
    problem = build_problem(r, "ts")
    ts_first = high_accuracy_inputs(problem, problem.data(x, goal, u_rest))
    step = NonlinearMpc(r).step(x, goal)
    assert step.ok, step.status
    reach = r.effort_limit[0] / r.kp[0]
    assert (abs(ts_first[0] - (0.1 + reach)) < 1e-9) == bound_active
    np.testing.assert_allclose(step.u, ts_first, atol=1e-6)
    assert abs(step.u[0] - u_rest[0]) > 0.5        # a real move, not the rest input


def test_nmpc_runs_the_closed_loop_and_names_its_backend(linear_arm):
    r = linear_arm
    controller = NonlinearMpc(r)
    run = run_closed_loop(controller, Plant(r), np.array([0.1]), np.array([0.5]), 0.6)
    assert run.failures() == 0 and run.reached()
    summary = summarize(r, [run])
    assert summary["backend"] == "casadi-ipopt" and summary["solver"] == "ipopt"
    assert METHOD_LABELS["nmpc"] == "NMPC"
    assert METHOD_COLORS["nmpc"] == "black" and "nmpc" in list(METHOD_LABELS)


def test_steps_command_takes_nmpc_and_says_it_is_not_real_time(linear_arm, tmp_path):
    result = CliRunner().invoke(cli, ["steps", str(linear_arm.path), "--methods", "nmpc",
                                      "--duration", "0.4", "--json", str(tmp_path / "s.json")])
    assert result.exit_code == 0, result.output
    assert "casadi-ipopt (ipopt)" in result.stdout and "not real-time" in result.stdout
    data = json.loads((tmp_path / "s.json").read_text())
    assert data["methods"]["nmpc"]["backend"] == "casadi-ipopt"
    assert all(data["methods"]["nmpc"]["reached"])


def test_unknown_method_lists_nmpc():
    result = CliRunner().invoke(cli, ["steps", "baxter", "--methods", "nmpcx"])
    assert result.exit_code == 2 and "nmpc" in result.output


def test_the_gauss_newton_hessian_reaches_the_exact_hessians_solution(tmp_path):
    """On a nonlinear arm (two links under gravity, the defects curved) the default Gauss-Newton
    Hessian and the exact one solve to the same inputs along a closed loop, the Gauss-Newton
    solves in more iterations; an unknown Hessian is refused by name."""
    r = linmpc.load_robot(write_chain(tmp_path, 2))
    goal = r.q_start + np.array([0.4, -0.3])
    runs = {hessian: run_closed_loop(NonlinearMpc(r, hessian), Plant(r), r.q_start, goal, 0.05)
            for hessian in ("gauss-newton", "exact")}
    assert all(run.failures() == 0 for run in runs.values())
    np.testing.assert_allclose(runs["gauss-newton"].u, runs["exact"].u, atol=1e-7)    # rad
    assert np.sum(runs["gauss-newton"].iterations) > np.sum(runs["exact"].iterations)
    with pytest.raises(ValueError, match="hessian must be one of gauss-newton, exact, got 'bfgs'"):
        NonlinearMpc(r, "bfgs")
