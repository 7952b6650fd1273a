"""The MPC formulations of the paper (Eq. 38 for Baxter, Eq. 39-40 for Nightcrawler) as QP data.

One cost serves both robot types, with weights per joint from the robot file's ``[mpc]`` section:

    sum_{k=1..N} ||q_goal - q_k||^2_tracking + ||qd_k||^2_velocity
    + sum_{k=0..N-1} ||u_k - u_{k-1}||^2_input_rate          (u_{-1}: the input applied last)
    + ||qd_N||^2_terminal_velocity

Baxter's Eq. 38 is tracking (alpha), velocity (beta) and input rate (gamma); Nightcrawler's
Eq. 39 is tracking (alpha), pressure rate (beta, on both chambers' inputs) and terminal velocity
(gamma). Eq. 40's "pdes constant over the last 5 steps" is ``hold_last = 5``: the last 5 inputs
repeat the one before them, by sharing one decision variable (move blocking), so it holds in
every solution by construction. Inputs are bounded per step: pressures within [p_min, p_max];
qdes so that the impedance torque Kp (qdes - q0) stays within the URDF's effort limit at the
measured q0 (the default; ``input_bounds = "none"`` drops the torque limit and keeps only a
sanity box: the joint range widened by 50 rad on each side). ``input_bounds = "torque"`` bounds
the impedance torque |Kp (qdes_k - q_k) - Kd qd_k| by the URDF effort at every stage k = 0..N-1 of
the prediction: rows of the constraint matrix (in the inputs when condensed, in inputs and
predicted states when sparse) in place of the box, one per input and stage; the first bounds
qdes_0 within a band about the measured q0, as the effort bound does.

Each linearization block becomes one QP in OSQP's form, either
- condensed (every method's default): z = the distinct inputs; states eliminated by the
  prediction; P dense and state-dependent, A the identity of the input bounds (the stage torque
  rows under input_bounds = "torque"), or
- sparse: z = [inputs, x_1..x_N] with the dynamics as equality rows; P constant, A carries
  Ad, Bd (condensing costs O(N^2) dense work; OSQP solves this form, DAQP does not).
Both are CasADi Functions of (x, goal, u_prev) and give the same minimizer.
"""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from .build import library_name
from .compiled_kernel import compiled_kernel, straight_line, times
from .linearization import Linearization, make_linearization
from .methods import methods_for
from .mpc_settings import MpcSettings
from .parameters import mpc_parameters
from .qp_problem import QpProblem, reference_point
from .solvers import BACKENDS, backend

QDES_SANITY_MARGIN_RAD = 50.0
# Above this many scalar operations the QP data stay an MX graph (compile time grows with the
# size of scalar C: ~1e5 operations compile in seconds, ~1e6 in minutes).
SX_INSTRUCTION_LIMIT = 300_000
# Condensed blocks above this many scalar operations each are condensed by the compiled kernel:
# its straight-line products at -O3 beat inline scalar code at -O1 there (the QP data of the 3-DoF
# Baxter's TS, 44k a block, and Nightcrawler's CT, 36k, were faster with it), and lose below it,
# where the kernel's calls cost more than they save (the 7-DoF Baxter's CT, 4.6k a block). Counted
# before the QP data took each subexpression once (14-25 % fewer), which leaves each on its side.
KERNEL_BLOCK_INSTRUCTIONS = 20_000
# the forms tried, in this order, for a method whose file chooses neither form nor solver
DEFAULT_FORMS = ("sparse", "condensed")


def _input_bounds(robot, settings: MpcSettings, x, inputs: np.ndarray, params: dict):
    """Per-step bounds of the block's inputs (CasADi expressions of the measured state x and the
    run-time parameters)."""
    n = robot.n_joints
    joints = list(map(int, inputs % n))
    if settings.input_bounds == "pressure":
        return params["p_min"][joints], params["p_max"][joints]
    if settings.input_bounds == "effort":
        reach = params["effort_limit"][joints] / params["kp"][joints]
        q0 = x[[n + j for j in joints]]
        return q0 - reach, q0 + reach
    # "none": no limit here, but qdes stays
    # within the joint range widened by a margin far beyond any useful command (unbounded, CT's
    # qdes reaches this box for a few steps on baxter's step tests), so an absurd measured state
    # cannot produce an absurd command that later input-rate terms would chase
    margin = QDES_SANITY_MARGIN_RAD
    return (ca.DM(robot.q_lower[joints] - margin), ca.DM(robot.q_upper[joints] + margin))


class _BlockCost:
    """The weights of one block, laid out over its states and inputs: CasADi columns of the
    run-time weights, structurally zero where the robot file's weight is zero."""

    def __init__(self, robot, states: np.ndarray, inputs: np.ndarray, params: dict, output=None):
        n = robot.n_joints
        kind = type(params["weight_tracking"])

        def entry(name, joint, applies):
            return params[f"weight_{name}"][int(joint)] if applies else kind(1, 1)

        self.stage = ca.vertcat(*[                   # diagonal weight on x_k, k = 1..N
            entry("velocity", s, True) if s < n else entry("tracking", s % n, s < 2 * n and output is None)
            for s in states])
        # the method's tracked output (Linearization.tracked_output) in place of the joint angles:
        # ||C x_k - y||^2 weighted by weight_tracking[0], i.e. x' Q x - 2 x' C' w y, Q = w C'C
        self.output = None
        ns = len(states)
        # its stage term x'Qx - 2x'g (Q = w C'C, g = w C'y), structurally zero without one
        self.output_weight, self.output_target = kind(ns, ns), kind(ns, 1)
        if output is not None:
            c_mat, y = output
            weight = params["weight_tracking"][0]
            self.output = (c_mat, y, weight)
            self.output_weight, self.output_target = weight * (c_mat.T @ c_mat), weight * (c_mat.T @ y)
        self.terminal = ca.vertcat(*[entry("terminal_velocity", s, s < n) for s in states])
        self.rate = params["weight_input_rate"][list(map(int, inputs % n))]   # on u_k - u_{k-1}
        is_angle = (states >= n) & (states < 2 * n)
        self.angle_rows = np.flatnonzero(is_angle)
        self.angle_joints = (states % n)[is_angle]


def torque_state_rows(states, joints, kp, kd, n: int):
    """The rows S with S x = Kp q + Kd qd of the given joints, over a block's states (qd_j is
    state j, q_j state n + j), for any CasADi type of the per-joint kp and kd."""
    kind = type(kp)
    return ca.vertcat(*[ca.horzcat(*[kp[j] if r == n + j else kd[j] if r == j else kind(1, 1)
                                     for r in map(int, states)]) for j in map(int, joints)])


def _torque_rows(robot, settings, block, x0, us, z, params, states=None):
    """(G, lower, upper): the stage torques Kp u_k - (Kp q_k + Kd qd_k) of the block's joints,
    k = 0..N-1, as rows G z within the effort limits. Sparse form (``states``: the predicted
    x_1..x_N, parts of the variables z): x_k are those variables. Condensed (z = v): x_k =
    s_k + sum_{j<k} L_{k-1-j} u_j, so G is block lower-triangular Toeplitz in S L_l, l = 0..N-2
    (S x = Kp q + Kd qd), placed rather than differentiated."""
    n, horizon = robot.n_joints, settings.horizon
    joints = list(map(int, np.asarray(block.inputs) % n))
    m = len(joints)
    kp_of, kd_of = params["kp"], params["kd"]
    select = torque_state_rows(block.states, joints, kp_of, kd_of, n)
    kp = ca.diag(kp_of[joints])
    limit = ca.repmat(params["effort_limit"][joints], horizon, 1)
    if states is not None:
        predicted = [x0] + list(states[:-1])
        torque = ca.vertcat(*[kp @ us[k] - select @ predicted[k] for k in range(horizon)])
        G = ca.jacobian(torque, z)
        constant = ca.substitute(torque, z, ca.DM.zeros(z.numel()))
        return G, -limit - constant, limit - constant
    distinct = horizon - settings.hold_last
    kind = type(block.A)
    power, weighted = block.B, []                     # S L_l, l = 0..N-2
    for _ in range(horizon - 1):
        weighted.append(select @ power)
        power = block.A @ power
    free, constants = x0, []                          # -S s_k, s_0 = x0
    for _ in range(horizon):
        constants.append(-(select @ free))
        free = block.A @ free + block.c
    blocks = [[kind(m, m) for _ in range(distinct)] for _ in range(horizon)]
    for k in range(horizon):
        blocks[k][min(k, distinct - 1)] = blocks[k][min(k, distinct - 1)] + kp
        for j in range(k):
            blocks[k][min(j, distinct - 1)] = blocks[k][min(j, distinct - 1)] - weighted[k - 1 - j]
    G = ca.vertcat(*[ca.horzcat(*row) for row in blocks])
    constant = ca.vertcat(*constants)
    return G, -limit - constant, limit - constant


def _blocked_inputs(horizon: int, hold_last: int, v, m: int):
    """u_0 .. u_{N-1} from the distinct inputs v (the last ``hold_last`` repeat the one before)."""
    distinct = horizon - hold_last
    return [v[m * min(k, distinct - 1): m * min(k, distinct - 1) + m] for k in range(horizon)]


def _condensed_cost(a, b, c, x0, target, stage, extra_terminal, output_weight, output_target, rate,
                    u_last, horizon, hold_last):
    """OSQP's (P, q) of the cost over the distinct inputs, states eliminated by the prediction
    x_{k+1} = a x_k + b u_k + c, with the diagonal weights ``stage`` on x_k - target (k = 1..N),
    ``extra_terminal`` on x_N - target besides, a tracked output's x_k'Qx_k - 2x_k'g
    (``output_weight`` Q, ``output_target`` g; structurally zero without one) and ``rate`` on
    u_k - u_{k-1}.

    x_k = s_k + sum_{j<k} L_{k-1-j} u_j with L_l = A^l B and s_k the free response. The Hessian
    blocks H_ij = sum_{k>j} L_{k-1-i}' W_k L_{k-1-j} (i <= j) depend on d = j - i and on how many
    terms the sum has, so they come from running sums over the offset: O(N^2 m^2 n) operations,
    against O(N^3) for AD through the prediction (a tenth of the expression at 4 states/joint).
    """
    # structurally sparse weights: the products with states that carry no weight (pressures, a
    # zero terminal weight) vanish from the graph instead of being computed as zeros; the small
    # products are straight-line code (compiled_kernel.straight_line)
    def add_transposed_times(total, x, y):           # total + x' y
        return straight_line("add_transposed_times", lambda t, p, q: t + p.T @ q, total, x, y)

    m = b.shape[1]
    kind = type(a)                                      # SX, or MX for large problems
    powers = [b]                                        # L_0 .. L_{N-1}
    for _ in range(1, horizon):
        powers.append(times(a, powers[-1]))
    free, residual = x0, []                             # W_k (s_k - target), k = 1..N
    for k in range(1, horizon + 1):
        free = times(a, free) + c
        weight = stage + (extra_terminal if k == horizon else 0)
        residual.append(weight * (free - target) + output_weight @ free - output_target)
    # weighted powers once each, reused by every offset d
    weighted = [straight_line("weigh", lambda s, w, p: s * p + w @ p, stage, output_weight, power)
                for power in powers]
    weighted_end = [extra_terminal * power for power in powers]
    hess = [[None] * horizon for _ in range(horizon)]
    for d in range(horizon):
        running = kind(m, m)
        for t in range(horizon - d):                  # t = N-1-j: the number of terms less one
            running = add_transposed_times(running, powers[t + d], weighted[t])
            j = horizon - 1 - t
            hess[j - d][j] = (add_transposed_times(running, powers[t + d], weighted_end[t])
                              if weighted_end[t].nnz() else running)
    grad = []
    for j in range(horizon):
        total = kind(m, 1)
        for k in range(j + 1, horizon + 1):
            total = add_transposed_times(total, powers[k - 1 - j], residual[k - 1])
        grad.append(total)
    # input-rate terms on u_0 - u_prev, u_1 - u_0, ...
    for k in range(horizon):
        hess[k][k] = hess[k][k] + ca.diag(rate * (2 if k < horizon - 1 else 1))
        if k + 1 < horizon:
            hess[k][k + 1] = hess[k][k + 1] - ca.diag(rate)
    grad[0] = grad[0] - rate * u_last
    # move blocking: the last hold_last inputs share the variable of the one before them
    distinct = horizon - hold_last
    var = [min(k, distinct - 1) for k in range(horizon)]
    blocked = [[kind(m, m) for _ in range(distinct)] for _ in range(distinct)]
    blocked_grad = [kind(m, 1) for _ in range(distinct)]
    for i in range(horizon):
        blocked_grad[var[i]] = blocked_grad[var[i]] + grad[i]
        for j in range(i, horizon):
            row, col = var[i], var[j]
            blocked[row][col] = blocked[row][col] + hess[i][j]
            if row == col and i != j:                   # a lower block folded onto the diagonal
                blocked[row][col] = blocked[row][col] + hess[i][j].T
    return _twice_upper_triangle(blocked), 2 * ca.vertcat(*blocked_grad)


def _twice_upper_triangle(blocks):
    """2 triu of the block matrix whose upper blocks are ``blocks[row][col]`` (col >= row): one
    indexed copy of the blocks' nonzeros into the triangle's CSC order. As straight-line code (a
    store per entry) it took most of a kernel's compile time (over a minute at -O3 for 7 inputs
    and 20 steps); as a concatenation of the blocks, ten times the copy's run time."""
    m = blocks[0][0].shape[0]
    rows, cols, sources, nonzeros, offset = [], [], [], [], 0
    for r, blocks_of_row in enumerate(blocks):
        for c in range(r, len(blocks)):
            block = blocks_of_row[c]
            block_rows, block_cols = block.sparsity().get_triplet()
            for k, (i, j) in enumerate(zip(block_rows, block_cols)):
                if r * m + i <= c * m + j:
                    rows.append(r * m + i)
                    cols.append(c * m + j)
                    sources.append(offset + k)
            nonzeros.append(block.nz[:])
            offset += block.nnz()
    order = np.lexsort((rows, cols))                    # column by column: CSC
    size = m * len(blocks)
    pattern = ca.Sparsity.triplet(size, size, list(np.array(rows)[order]), list(np.array(cols)[order]))
    values = ca.vertcat(*nonzeros)
    return type(values)(pattern, 2 * values[list(np.array(sources)[order])])


CONDENSING_INPUTS = ("A", "B", "c", "x0", "target", "stage", "terminal", "output_weight",
                     "output_target", "rate", "u_last")
# inputs whose structural zeros shape the kernel (the others are dense)
SPARSE_CONDENSING_INPUTS = ("stage", "terminal", "output_weight", "output_target", "rate")


def _condensing_kernel(prefix: str, arguments, horizon: int, hold_last: int) -> ca.Function:
    """``_condensed_cost`` for arguments of these shapes (the weights' structural zeros kept) as a
    compiled kernel: loops of matrix products in a file of their own, compiled at -O3."""
    symbols = [ca.MX.sym(name, value.sparsity() if name in SPARSE_CONDENSING_INPUTS
                         else ca.Sparsity.dense(*value.shape))
               for name, value in zip(CONDENSING_INPUTS, arguments)]
    condense = ca.Function("condense", symbols, list(_condensed_cost(*symbols, horizon, hold_last)),
                           list(CONDENSING_INPUTS), ["P", "q"])
    return compiled_kernel(prefix, condense)


def _block_qp(robot, settings, block, x, goal, u_prev, params, output=None,
              kernel_prefix: str | None = None):
    """(P, q, A, l, u) of one block as CasADi expressions, P upper-triangular. ``output``: the
    linearization's tracked output (C, y) over the block's states, None for the joint angles;
    ``kernel_prefix``: the condensing as a compiled kernel of that library, else inline."""
    horizon, hold_last = settings.horizon, settings.hold_last
    ns, m = len(block.states), len(block.inputs)
    distinct = horizon - hold_last
    cost = _BlockCost(robot, block.states, block.inputs, params, output)
    x0 = x[list(block.states)]
    kind = type(x)
    target = kind.zeros(ns)
    target[list(cost.angle_rows)] = goal[list(cost.angle_joints)]
    v = kind.sym("v", m * distinct)
    us = _blocked_inputs(horizon, hold_last, v, m)
    u_last = u_prev[list(block.inputs)]
    torque = settings.input_bounds == "torque"
    if not torque:
        lower, upper = _input_bounds(robot, settings, x, block.inputs, params)

    if settings.formulation == "condensed":
        arguments = (block.A, block.B, block.c, x0, target, cost.stage, cost.terminal,
                     cost.output_weight, cost.output_target, cost.rate, u_last)
        if kernel_prefix is None:
            p_mat, q_vec = _condensed_cost(*arguments, horizon, hold_last)
        else:
            p_mat, q_vec = _condensing_kernel(kernel_prefix, arguments, horizon, hold_last)(*arguments)
        if torque:      # the rows of stages 0..D-1 first (staged), the held stages' after them
            a_mat, lo, hi = _torque_rows(robot, settings, block, x0, us, v, params)   # z = v
        else:
            a_mat = ca.DM.eye(m * distinct)
            lo, hi = ca.repmat(lower, distinct, 1), ca.repmat(upper, distinct, 1)
        return p_mat, q_vec, a_mat, lo, hi
    xs = kind.sym("xs", ns * horizon)
    states = [xs[ns * k: ns * (k + 1)] for k in range(horizon)]
    z = ca.vertcat(v, xs)
    # x_{k+1} - A x_k - B u_k = c, with the measured x_0 moved to the right-hand side
    rows = [states[0] - block.B @ us[0]]
    rhs = [block.A @ x0 + block.c]
    for k in range(1, horizon):
        rows.append(states[k] - block.A @ states[k - 1] - block.B @ us[k])
        rhs.append(block.c)
    if torque:   # stages 0..D-1 in the inputs' rows, the held stages' after the dynamics
        G, bound_lo, bound_hi = _torque_rows(robot, settings, block, x0, us, z, params, states)
        bound_rows = G @ z
    else:
        bound_rows, bound_lo, bound_hi = v, ca.repmat(lower, distinct, 1), ca.repmat(upper, distinct, 1)
    staged = m * distinct
    constraint = ca.vertcat(bound_rows[:staged], *rows, bound_rows[staged:])
    lo = ca.vertcat(bound_lo[:staged], *rhs, bound_lo[staged:])
    hi = ca.vertcat(bound_hi[:staged], *rhs, bound_hi[staged:])
    objective = 0
    for k, xk in enumerate(states):
        weight = cost.stage + (cost.terminal if k == horizon - 1 else 0)
        err = xk - target
        objective += ca.dot(err, weight * err)
        if cost.output is not None:
            c_mat, y, w = cost.output
            objective += w * ca.sumsqr(c_mat @ xk - y)
    for k in range(horizon):
        step = us[k] - (u_last if k == 0 else us[k - 1])
        objective += ca.dot(step, cost.rate * step)
    # OSQP's cost is 1/2 z'Pz + q'z; P does not depend on (x, goal, u_prev) here
    hessian, gradient = ca.hessian(objective, z)
    zero = ca.DM.zeros(z.numel())
    p_mat = ca.triu(ca.substitute(hessian, z, zero))
    q_vec = ca.substitute(gradient, z, zero)
    a_mat = ca.jacobian(constraint, z)
    return p_mat, q_vec, a_mat, lo, hi


def build_problem(robot, method: str, formulation: str | None = None,
                  linearization: Linearization | None = None) -> QpProblem:
    """The QpProblem of one method (ts, fs, ct) on a robot, as the robot file configures it.

    ``formulation`` overrides the file's; where the file's solver does not solve that form
    (DAQP the sparse one, the Riccati solver the condensed one), the default solver of that form
    solves it, and the problem says which."""
    settings = MpcSettings.from_robot(robot, method, formulation)
    if formulation is not None and settings.solver is not None and \
            formulation not in backend(settings.solver).formulations:
        settings = dataclasses.replace(settings, solver=None)
    lin = linearization or make_linearization(robot, method)
    if settings.formulation is None and settings.solver is not None:
        settings = dataclasses.replace(settings, formulation=backend(settings.solver).only_formulation
                                       or lin.default_formulation)
    if settings.formulation is not None:
        return _problem(robot, method, settings, lin)
    # the file chooses neither: the form whose solver ranks first in BACKENDS (the order `linmpc
    # bench` measures: the Riccati solver on the sparse form, baxter's TS 16 us against DAQP's 38
    # on the condensed one, baxter7's 104 against 268, nightcrawler's 114 against 687)
    rank = list(BACKENDS).index
    candidates = []
    for form in DEFAULT_FORMS:
        problem = _problem(robot, method, dataclasses.replace(settings, formulation=form), lin)
        if rank(problem.solver) == 0:
            return problem
        candidates.append(problem)
    return min(candidates, key=lambda problem: rank(problem.solver))


def _problem(robot, method: str, settings: MpcSettings, lin: Linearization) -> QpProblem:
    """The QpProblem of ``settings`` (its formulation chosen; its solver, or None for the first
    backend that solves it)."""
    # Built as an MX graph of matrix operations, so a large condensed QP stays a few thousand
    # nodes of generated loops; expanded to SX scalar code where that stays small (faster C).
    x = ca.MX.sym("x", robot.n_states)
    goal = ca.MX.sym("goal", robot.n_joints)
    u_prev = ca.MX.sym("u_prev", robot.n_inputs)
    parameters = lin.parameters + mpc_parameters(robot, settings.weights)
    p = ca.MX.sym("p", parameters.size)
    params = parameters.symbols(p)
    evaluated = lin.function(x, u_prev, p[:lin.parameters.size])
    evaluated = evaluated if isinstance(evaluated, (list, tuple)) else [evaluated]
    blocks = [type(b)(evaluated[3 * i], evaluated[3 * i + 1], evaluated[3 * i + 2], b.states, b.inputs)
              for i, b in enumerate(lin.blocks)]
    output = lin.tracked_output(x, goal, p[:lin.parameters.size])
    if output is not None and len(blocks) != 1:
        raise ValueError(f"method {method!r}: a tracked output needs one block over the whole state")

    def qp_data_of(kernel_prefix=None):
        parts = [_block_qp(robot, settings, block, x, goal, u_prev, params, output, kernel_prefix)
                 for block in blocks]
        # one pattern for all blocks, so one solver serves them in turn
        p_pattern, a_pattern = parts[0][0].sparsity(), parts[0][2].sparsity()
        for p_mat, _, a_mat, _, _ in parts[1:]:
            p_pattern, a_pattern = p_pattern.unite(p_mat.sparsity()), a_pattern.unite(a_mat.sparsity())
        outputs = [ca.vertcat(*[ca.project(part[0], p_pattern).nz[:] for part in parts]),
                   ca.densify(ca.vertcat(*[part[1] for part in parts])),
                   ca.vertcat(*[ca.project(part[2], a_pattern).nz[:] for part in parts]),
                   ca.densify(ca.vertcat(*[part[3] for part in parts])),
                   ca.densify(ca.vertcat(*[part[4] for part in parts]))]
        function = ca.Function(f"{method}_qp_data", [x, goal, u_prev, p], outputs,
                               ["x", "goal", "u_prev", "p"], ["P", "q", "A", "l", "u"])
        return function, p_pattern, a_pattern

    qp_data, p_pattern, a_pattern = qp_data_of()
    # each subexpression once (the stages' repeats of the model's terms): 14-25 % fewer operations
    expanded = qp_data.expand(qp_data.name(), {"cse": True})
    if settings.formulation == "condensed" and \
            expanded.n_instructions() > KERNEL_BLOCK_INSTRUCTIONS * len(blocks):
        # the condensing's loops become a kernel compiled at -O3
        qp_data, p_pattern, a_pattern = qp_data_of(library_name(robot.name))
    elif expanded.n_instructions() <= SX_INSTRUCTION_LIMIT:
        qp_data = expanded
    # whether P or A follow the step's arguments (a parameter change updates them once)
    matrices_change = any(qp_data.sparsity_jac(i, o).nnz() > 0 for o in (0, 2) for i in range(3))
    input_map = np.array([b.inputs for b in blocks], dtype=int)
    problem = QpProblem(robot=robot.name, method=method, qp_data=qp_data, P_sparsity=p_pattern,
                        A_sparsity=a_pattern, n_blocks=len(blocks), input_map=input_map,
                        matrices_change=matrices_change, horizon=settings.horizon,
                        osqp_settings=dict(settings.osqp_settings), parameters=parameters,
                        instances=settings.instances, max_step_s=settings.max_step_s,
                        formulation=settings.formulation,
                        same_stage_dynamics=settings.formulation == "sparse",   # _block_qp's rows
                        stages=_stages(settings, len(blocks[0].states), len(blocks[0].inputs)))
    return with_solver(robot, problem, settings)


def with_solver(robot, problem: QpProblem, settings: MpcSettings) -> QpProblem:
    """The problem with its solver: the robot file's choice, checked against the QP, or the first
    backend that can solve it; settings from ``[mpc.<solver>]`` over the backend's defaults."""
    data = problem.data(*reference_point(robot))
    where = f"{robot.path}: [mpc] (method {problem.method})"
    if settings.solver is not None:
        chosen = backend(settings.solver)
        reason = chosen.unsupported(problem, data)
        if reason:
            raise ValueError(f"{where} solver {chosen.name!r} cannot solve this QP: {reason}")
    else:
        chosen = next(b for b in BACKENDS.values() if b.unsupported(problem, data) is None)
    return dataclasses.replace(problem, solver=chosen.name,
                               solver_settings=settings.solver_settings[chosen.name])


def _stages(settings, n_states: int, n_inputs: int) -> tuple[tuple[int, int], ...]:
    """The stage layout ``_block_qp`` gives z and the constraint rows: the distinct inputs (and
    their bound rows), then for the sparse form the predicted states (and the dynamics rows)."""
    inputs = (settings.horizon - settings.hold_last, n_inputs)
    return (inputs,) if settings.formulation == "condensed" else (inputs, (settings.horizon, n_states))


def build_problems(robot, methods=None) -> list[QpProblem]:
    """The QpProblems of these methods (default: every one the robot generates)."""
    return [build_problem(robot, method) for method in methods or methods_for(robot)]
