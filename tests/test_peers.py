"""The CVXPY peer (runtime/peers.py) writes the same MPC as linmpc's QP: its minimizer, solved
tightly by Clarabel, equals DAQP's exact solution of linmpc's condensed QP data, for a
joint-space method, for the Cartesian MPC's tracked output and under the stage torque bound,
with bounds active.
CVXPY is an optional dependency (the bench extra): without it these tests skip."""
import numpy as np
import pytest

from linmpc.codegen.linearization import make_linearization
from linmpc.codegen.mpc import build_problem
from linmpc.runtime import peers

from conftest import robot

cp = pytest.importorskip("cvxpy")


@pytest.mark.parametrize("method, changes", [("ts", {}), ("cartesian", {}),
                                             ("fs", {"input_bounds": "torque"})])
def test_the_cvxpy_model_has_linmpc_qps_minimizer(method, changes):
    rob = robot("baxter7").with_mpc(**changes)
    problem = build_problem(rob, method)
    lin = make_linearization(rob, method)
    peer = peers.CvxpyOsqp(problem, rob, lin)
    condensed = build_problem(rob, method, "condensed")
    exact = peers.CasadiConic(condensed, "daqp")
    peer.solve_options = {"solver": cp.CLARABEL, "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10,
                          "tol_feas": 1e-10}
    x, u_prev = rob.equilibrium()
    rng = np.random.default_rng(3)
    # each input's first row (stage 0): E u_0 within its bounds (E = 1 for a box, Kp for the
    # torque), the row's one nonzero
    rows = np.array(problem.A_sparsity.get_triplet()[0])
    first = [int(np.flatnonzero(rows == i)[0]) for i in range(problem.n_inputs)]
    bounded = 0
    for offset in (0.3, -0.5):
        goal = np.clip(rob.q_start + offset, rob.q_lower, rob.q_upper)
        state = x + 0.05 * rng.standard_normal(len(x))
        data = problem.data(state, goal, u_prev)
        bounds = [(lo[:len(inputs)], hi[:len(inputs)]) for (_, _, _, lo, hi), inputs
                  in zip(problem.split(data), problem.input_map)]
        u, _, ok = peer.solve(lin.evaluate(state, u_prev), state, goal, u_prev, bounds)
        assert ok
        expected, _, solved = exact.solve(condensed.data(state, goal, u_prev))
        assert solved
        np.testing.assert_allclose(u, expected, atol=1e-5)
        row = data[2][first] * u[np.concatenate(problem.input_map)]
        lo, hi = data[3][:problem.n_inputs], data[4][:problem.n_inputs]
        bounded += int(np.sum(np.isclose(row, lo, atol=1e-5) | np.isclose(row, hi, atol=1e-5)))
    assert bounded > 0      # the bounds took part
