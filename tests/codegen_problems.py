"""Small MPC QPs written directly in CasADi, standing in for the real TS/FS/CT formulations in the
code generation tests: a condensed MPC over a fixed zero-order-hold model linearized at the
robot's equilibrium, coupled (one block) or per joint (one block per joint, CT-like).
"""
import casadi as ca
import numpy as np
import scipy.linalg

from linmpc.codegen.parameters import Parameter, ParameterVector
from linmpc.codegen.qp_problem import OSQP_INFTY, QpProblem

SETTINGS = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 20000}
# One run-time parameter: a factor on the whole cost (its minimizer does not depend on it), or on
# the gradient alone where P must stay constant.
COST_SCALE = ParameterVector([Parameter("cost_scale", "1", "factor on the cost", np.ones(1),
                                        np.full(1, 0.1), np.full(1, 10.0))])
Q_WEIGHT, QD_WEIGHT, DU_WEIGHT = 1000.0, 1.0, 1.0


def discrete_model(robot):
    """(Ad, Bd) of the dynamics linearized at the equilibrium, zero-order hold over dt."""
    x0, u0 = robot.equilibrium()
    x, u = ca.SX.sym("x", robot.n_states), ca.SX.sym("u", robot.n_inputs)
    xdot = robot.symbolic.dynamics(x, u)
    jac = ca.Function("linearization", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
    a, b = (np.array(m) for m in jac(x0, u0))
    n, m = robot.n_states, robot.n_inputs
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n], augmented[:n, n:] = a, b
    phi = scipy.linalg.expm(augmented * robot.dt)
    return phi[:n, :n], phi[:n, n:]


def input_bounds(robot):
    if robot.actuation.name == "impedance":   # the input is the desired joint angle
        return robot.q_lower, robot.q_upper
    values = robot.actuation.values   # per joint, for both chambers' inputs
    return np.tile(values["p_min"], 2), np.tile(values["p_max"], 2)


def _condensed_qp(ad, bd, x_bar, u_bar, x, goal, u_prev, q_rows, qd_rows, lower, upper, horizon,
                  du_weight):
    """Cost, decision vector and box rows of a condensed MPC of x+ = x_bar + Ad (x - x_bar) + Bd (u - u_bar)."""
    m = bd.shape[1]
    z = ca.SX.sym("z", horizon * m)
    cost, state, previous = 0, x, u_prev
    for k in range(horizon):
        u_k = z[k * m:(k + 1) * m]
        state = x_bar + ca.mtimes(ad, state - x_bar) + ca.mtimes(bd, u_k - u_bar)
        cost += Q_WEIGHT * ca.sumsqr(state[q_rows] - goal) + QD_WEIGHT * ca.sumsqr(state[qd_rows])
        cost += ca.sumsqr(ca.mtimes(np.diag(np.sqrt(du_weight)), u_k - previous))
        previous = u_k
    return cost, z, np.tile(lower, horizon), np.tile(upper, horizon)


def _qp_outputs(cost, z, scale):
    """(P, q) of scale * cost as nonzero vectors, P the upper triangle of the Hessian."""
    hessian = ca.hessian(cost, z)[0]
    gradient = ca.substitute(ca.gradient(cost, z), z, ca.DM.zeros(z.numel()))
    upper = ca.triu(hessian)
    return upper.sparsity(), scale * ca.vertcat(*upper.nonzeros()), scale * gradient


def coupled_problem(robot, method="coupled", horizon=8, matrices_change=True, settings=None):
    """One QP in all inputs. With matrices_change, the whole cost is scaled by 1 + qd_0**2 (same
    minimizer, P changes) and a constraint row u_0[0] + qd_0 u_0[1] (a structural nonzero that is
    0.0 at rest) is added, with infinite bounds. ``settings`` override the OSQP settings."""
    ad, bd = discrete_model(robot)
    x_bar, u_bar = robot.equilibrium()
    n, m = robot.n_joints, robot.n_inputs
    x, goal, u_prev = ca.SX.sym("x", robot.n_states), ca.SX.sym("goal", n), ca.SX.sym("u_prev", m)
    lower, upper = input_bounds(robot)
    span = upper - lower
    cost, z, l_box, u_box = _condensed_qp(ad, bd, x_bar, u_bar, x, goal, u_prev,
                                          list(range(n, 2 * n)), list(range(n)), lower, upper,
                                          horizon, DU_WEIGHT / span ** 2)
    p = ca.SX.sym("p", COST_SCALE.size)
    if matrices_change:
        P_sp, P, q = _qp_outputs(cost, z, (1 + x[0] ** 2) * p[0])
    else:   # P constant (OSQP's 'vectors' mode): the parameter scales the gradient only
        P_sp, P, q = _qp_outputs(cost, z, 1)
        q = p[0] * q
    rows = [ca.DM.eye(horizon * m)]
    l_parts, u_parts = [l_box], [u_box]
    if matrices_change:
        coupling = ca.SX(1, horizon * m)
        coupling[0, 0], coupling[0, 1] = 1, x[0]
        rows.append(coupling)
        l_parts.append([-OSQP_INFTY])
        u_parts.append([OSQP_INFTY])
    a_matrix = ca.vertcat(*rows)
    qp_data = ca.Function(f"{method}_qp_data", [x, goal, u_prev, p],
                          [P, q, ca.vertcat(*a_matrix.nonzeros()),
                           ca.DM(np.concatenate(l_parts)), ca.DM(np.concatenate(u_parts))],
                          ["x", "goal", "u_prev", "p"], ["P", "q", "A", "l", "u"])
    return QpProblem(robot.name, method, qp_data, P_sp, a_matrix.sparsity(), 1, np.arange(m)[None, :],
                     matrices_change, horizon, {**SETTINGS, **(settings or {})},
                     parameters=COST_SCALE)


def per_joint_problem(robot, method="perjoint", horizon=8):
    """One QP per joint on the joint's own rows of the model (coupling ignored), P scaled per
    block by 1 + qd_j**2: n_blocks = n_joints, one OSQP solver for all of them."""
    ad, bd = discrete_model(robot)
    x_bar, u_bar = robot.equilibrium()
    n, m = robot.n_joints, robot.n_inputs
    per_joint = m // n
    x, goal, u_prev = ca.SX.sym("x", robot.n_states), ca.SX.sym("goal", n), ca.SX.sym("u_prev", m)
    p = ca.SX.sym("p", COST_SCALE.size)
    lower, upper = input_bounds(robot)
    outputs = [[] for _ in range(5)]
    extra = (robot.n_states - 2 * n) // n
    for j in range(n):
        states = [j, n + j] + [2 * n + j + k * n for k in range(extra)]
        inputs = [j + k * n for k in range(per_joint)]
        cost, z, l_box, u_box = _condensed_qp(
            ad[np.ix_(states, states)], bd[np.ix_(states, inputs)], x_bar[states], u_bar[inputs],
            x[states], goal[j], u_prev[inputs], [1], [0], lower[inputs], upper[inputs], horizon,
            DU_WEIGHT / (upper[inputs] - lower[inputs]) ** 2)
        P_sp, P, q = _qp_outputs(cost, z, (1 + x[j] ** 2) * p[0])
        A_sp = ca.Sparsity.diag(horizon * per_joint)
        for out, value in zip(outputs, (P, q, ca.DM.ones(A_sp.nnz()), ca.DM(l_box), ca.DM(u_box))):
            out.append(value)
    qp_data = ca.Function(f"{method}_qp_data", [x, goal, u_prev, p], [ca.vertcat(*o) for o in outputs],
                          ["x", "goal", "u_prev", "p"], ["P", "q", "A", "l", "u"])
    input_map = np.array([[j + k * n for k in range(per_joint)] for j in range(n)])
    return QpProblem(robot.name, method, qp_data, P_sp, A_sp, n, input_map, True, horizon,
                     dict(SETTINGS), parameters=COST_SCALE)
