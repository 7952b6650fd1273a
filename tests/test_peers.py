"""The CVXPY peer (runtime/peers.py) writes the same MPC as linmpc's QP: its minimizer, solved
tightly by Clarabel, equals DAQP's exact solution of linmpc's condensed QP data, for a
joint-space method and for the Cartesian MPC's tracked output; it refuses the bound it does not
write.
CVXPY is an optional dependency (the bench extra): without it these tests skip."""
import numpy as np
import pytest

from linmpc.codegen.linearization import make_linearization
from linmpc.codegen.mpc import build_problem
from linmpc.runtime import peers

from conftest import robot

cp = pytest.importorskip("cvxpy")


@pytest.mark.parametrize("method", ["ts", "cartesian"])
def test_the_cvxpy_model_has_linmpc_qps_minimizer(method):
    rob = robot("baxter7")
    problem = build_problem(rob, method)
    lin = make_linearization(rob, method)
    peer = peers.CvxpyOsqp(problem, rob, lin)
    condensed = build_problem(rob, method, "condensed")
    exact = peers.CasadiConic(condensed, "daqp")
    peer.solve_options = {"solver": cp.CLARABEL, "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10,
                          "tol_feas": 1e-10}
    x, u_prev = rob.equilibrium()
    rng = np.random.default_rng(3)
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
        lo, hi = (np.concatenate([b[i] for b in bounds]) for i in (0, 1))
        inputs = np.concatenate(problem.input_map)
        bounded += int(np.sum(np.isclose(u[inputs], lo, atol=1e-6) | np.isclose(u[inputs], hi, atol=1e-6)))
    assert bounded > 0      # the bounds' parameters took part

def test_the_cvxpy_model_refuses_the_stage_torque_bound():
    rob = robot("baxter7").with_mpc(input_bounds="torque")
    with pytest.raises(ValueError, match="torque rows are not written"):
        peers.CvxpyOsqp(build_problem(rob, "fs"), rob, make_linearization(rob, "fs"))
