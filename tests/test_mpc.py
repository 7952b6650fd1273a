"""The MPC formulations (paper Eq. 38-40) as QP data: properties of the QPs themselves."""
import numpy as np
import pytest
import scipy.sparse as sp

from linmpc.codegen.linearization import make_linearization
from linmpc.codegen.mpc import build_problem
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.runtime.controller import Controller
from linmpc.runtime.peers import high_accuracy_inputs

from conftest import robot

_problems = {}


def problem(name, method, formulation):
    key = (name, method, formulation)
    if key not in _problems:
        _problems[key] = build_problem(robot(name), method, formulation)
    return _problems[key]


def moving_state(rob, seed, reach=0.4):
    rng = np.random.default_rng(seed)
    x, u = rob.equilibrium()
    n = rob.n_joints
    x[:n] = rng.uniform(-0.5, 0.5, n) * reach
    x[n:2 * n] += rng.uniform(-0.5, 0.5, n) * reach
    goal = np.clip(x[n:2 * n] + rng.uniform(-reach, reach, n), rob.q_lower, rob.q_upper)
    return x, goal, u


def blocks_of(pr, data):
    nv, nc = pr.n_variables, pr.n_constraints
    for px, q, ax, lo, hi in pr.split(data):
        pm = sp.csc_matrix((px, pr.P_sparsity.row(), pr.P_sparsity.colind()), (nv, nv))
        am = sp.csc_matrix((ax, pr.A_sparsity.row(), pr.A_sparsity.colind()), (nc, nv))
        yield pm, q, am, lo, hi


def solve_accurately(pm, q, am, lo, hi):
    """Exact minimizer by the KKT system of the equality rows, bounds checked to be inactive.

    (The tests pick states where no input bound binds, so no active-set search is needed.)
    """
    full = (pm + sp.triu(pm, 1).T).toarray()
    a = am.toarray()
    eq = lo == hi
    a_eq = a[eq]
    kkt = np.block([[full, a_eq.T], [a_eq, np.zeros((a_eq.shape[0],) * 2)]])
    z = np.linalg.solve(kkt, np.concatenate([-q, lo[eq]]))[:len(q)]
    rows = a[~eq] @ z
    assert np.all(rows > lo[~eq]) and np.all(rows < hi[~eq]), "a bound binds: pick another state"
    return z


def first_inputs(pr, data):
    u = np.empty(pr.n_inputs)
    for (pm, q, am, lo, hi), inputs in zip(blocks_of(pr, data), pr.input_map):
        u[inputs] = solve_accurately(pm, q, am, lo, hi)[:len(inputs)]
    return u


@pytest.mark.parametrize("name", ["baxter", "nightcrawler"])
@pytest.mark.parametrize("method", ["ts", "fs", "ct"])
def test_condensed_and_sparse_give_the_same_first_input(name, method):
    rob = robot(name)
    condensed, sparse = problem(name, method, "condensed"), problem(name, method, "sparse")
    scale = 1.0 if rob.actuation.gravity_compensated else 400.0   # rad, or kPa over the range
    for seed in range(3):
        x, goal, u = moving_state(rob, seed, reach=0.05)   # near the goal: no bound binds
        args = (x, goal, u)
        u_c = first_inputs(condensed, condensed.data(*args))
        u_s = first_inputs(sparse, sparse.data(*args))
        assert np.max(np.abs(u_c - u_s)) < 1e-6 * scale


def explicit_cost(rob, settings, blocks, inputs_per_step, x, goal, u_prev):
    """Eq. 38/39 evaluated by simulating each block's linear model with numpy."""
    n = rob.n_joints
    w = settings.weights
    total = 0.0
    for (a, b, c), (states, inputs) in blocks:
        xk = x[states]
        last = u_prev[inputs]
        for k, uk in enumerate(inputs_per_step):
            uk = uk[inputs]
            step = uk - last
            total += np.sum(w["input_rate"][inputs % n] * step ** 2)
            last = uk
            xk = a @ xk + b @ uk + c
            for row, s in enumerate(states):
                joint = s % n
                if n <= s < 2 * n:
                    total += w["tracking"][joint] * (xk[row] - goal[joint]) ** 2
                elif s < n:
                    weight = w["velocity"][joint]
                    if k == settings.horizon - 1:
                        weight += w["terminal_velocity"][joint]
                    total += weight * xk[row] ** 2
    return total


@pytest.mark.parametrize("name,method", [("baxter", "fs"), ("baxter", "ct"), ("nightcrawler", "ct")])
def test_condensed_qp_is_the_paper_cost(name, method):
    """1/2 z'Pz + q'z differs from the explicit cost by a constant, over random input sequences."""
    rob = robot(name)
    settings = MpcSettings.from_robot(rob, method, "condensed")
    pr = problem(name, method, "condensed")
    lin = make_linearization(rob, method)
    x, goal, u_prev = moving_state(rob, 7)
    blocks = list(zip(lin.evaluate(x, u_prev), [(b.states, b.inputs) for b in lin.blocks]))
    data = list(blocks_of(pr, pr.data(x, goal, u_prev)))
    distinct = settings.horizon - settings.hold_last
    rng = np.random.default_rng(0)
    gaps = []
    for _ in range(4):
        v = rng.normal(size=(distinct, rob.n_inputs)) * (0.1 if rob.actuation.gravity_compensated else 20)
        v += u_prev
        sequence = [v[min(k, distinct - 1)] for k in range(settings.horizon)]
        qp_value = 0.0
        for (pm, q, _, _, _), inputs in zip(data, pr.input_map):
            z = v[:, inputs].ravel()
            full = pm + sp.triu(pm, 1).T
            qp_value += 0.5 * z @ full @ z + q @ z
        gaps.append(explicit_cost(rob, settings, blocks, sequence, x, goal, u_prev) - qp_value)
    assert np.ptp(gaps) < 1e-8 * max(1.0, abs(gaps[0]))


def test_sparse_constraints_are_the_linear_prediction():
    rob = robot("baxter")
    pr = problem("baxter", "fs", "sparse")
    settings = MpcSettings.from_robot(rob, "fs", "sparse")
    x, goal, u_prev = moving_state(rob, 3)
    (ad, bd, cd), = make_linearization(rob, "fs").evaluate(x, u_prev)
    v = np.random.default_rng(1).normal(size=(settings.horizon, rob.n_inputs)) * 0.1 + u_prev
    states, xk = [], x
    for uk in v:
        xk = ad @ xk + bd @ uk + cd
        states.append(xk)
    z = np.concatenate([v.ravel(), np.concatenate(states)])
    (pm, q, am, lo, hi), = blocks_of(pr, pr.data(x, goal, u_prev))
    rows = slice(v.size, None)
    assert np.allclose((am @ z)[rows], lo[rows], atol=1e-10)
    assert np.array_equal(lo[rows], hi[rows])


def test_stages_are_the_layout_of_z_and_the_rows():
    """The sparse z is [inputs per stage, predicted states per stage], its rows the input bounds
    then the dynamics; shifting moves stage k+1 to k, the last stage repeated."""
    rob = robot("baxter")
    pr = problem("baxter", "fs", "sparse")
    settings = MpcSettings.from_robot(rob, "fs", "sparse")
    n, m, horizon = rob.n_states, rob.n_inputs, settings.horizon
    (count, size), (n_stages, n_size) = pr.stages
    assert (size, n_stages, n_size) == (m, horizon, n)
    v = count * m                                       # the distinct inputs
    x, goal, u_prev = moving_state(rob, 3)
    (ad, bd, cd), = make_linearization(rob, "fs").evaluate(x, u_prev)
    (pm, q, am, lo, hi), = blocks_of(pr, pr.data(x, goal, u_prev))
    # rows: the bounds of the distinct inputs, then one dynamics row block per predicted state
    assert np.array_equal(am[:v].toarray(), np.eye(v, pr.n_variables))
    z = solve_accurately(pm, q, am, lo, hi)
    inputs, states = z[:v].reshape(count, m), z[v:].reshape(horizon, n)
    assert np.allclose(states[0], ad @ x + bd @ inputs[0] + cd, atol=1e-9)
    assert np.allclose(states[1], ad @ states[0] + bd @ inputs[min(1, count - 1)] + cd, atol=1e-9)
    shifted = pr.shift_stages(z)
    assert np.array_equal(shifted[:v - m], z[m:v])
    assert np.array_equal(shifted[v - m:v], inputs[-1])
    assert np.array_equal(shifted[v:v + (horizon - 1) * n], z[v + n:])
    assert np.array_equal(shifted[-n:], states[-1])
    condensed = problem("nightcrawler", "ct", "condensed")
    assert condensed.stages == ((condensed.n_variables // 2, 2),)


def test_stages_that_do_not_fit_are_rejected():
    pr = problem("baxter", "ct", "condensed")
    with pytest.raises(ValueError, match="do not fit"):
        type(pr)(**{**pr.__dict__, "stages": ((pr.n_variables, 2),)})
    with pytest.raises(ValueError, match="do not fit"):
        type(pr)(**{**pr.__dict__, "stages": ((0, 1),)})


def test_effort_bounds_on_qdes():
    rob = robot("baxter7")
    pr = problem("baxter7", "ct", "condensed")
    x, goal, u_prev = moving_state(rob, 4)
    q0 = x[rob.n_joints:]
    reach = rob.effort_limit / rob.actuation.kp
    for (_, _, am, lo, hi), inputs in zip(blocks_of(pr, pr.data(x, goal, u_prev)), pr.input_map):
        j = inputs[0]
        assert np.allclose(lo, q0[j] - reach[j]) and np.allclose(hi, q0[j] + reach[j])
        assert np.allclose(am.toarray(), np.eye(pr.n_variables))


def test_pressure_bounds_and_hold_last():
    rob = robot("nightcrawler")
    settings = MpcSettings.from_robot(rob, "ct")
    pr = problem("nightcrawler", "ct", "condensed")
    assert pr.n_variables == 2 * (settings.horizon - settings.hold_last)
    x, goal, u_prev = moving_state(rob, 5)
    for _, _, _, lo, hi in blocks_of(pr, pr.data(x, goal, u_prev)):
        assert np.all(lo == rob.actuation.p_min[0]) and np.all(hi == rob.actuation.p_max[0])


def test_which_matrices_change():
    assert problem("baxter", "ct", "condensed").matrices_change       # P holds Ad, Bd
    assert problem("baxter", "fs", "sparse").matrices_change          # A holds Ad, Bd
    assert problem("baxter", "ct", "condensed").n_blocks == 3
    assert problem("baxter", "fs", "sparse").n_blocks == 1


def test_method_tables_override_weights_and_osqp_settings_key_by_key():
    import copy
    table = copy.deepcopy(robot("baxter").table)
    table["mpc"]["osqp"] = {"eps_abs": 1e-7, "alpha": 1.3}
    table["mpc"]["ct"] = {"osqp": {"alpha": 1.2}, "weights": {"velocity": 2.0}}
    rob = robot("baxter").with_file_table(table)
    ct, fs = MpcSettings.from_robot(rob, "ct"), MpcSettings.from_robot(rob, "fs")
    assert (ct.osqp_settings["eps_abs"], ct.osqp_settings["alpha"]) == (1e-7, 1.2)
    assert (fs.osqp_settings["eps_abs"], fs.osqp_settings["alpha"]) == (1e-7, 1.3)
    assert ct.osqp_settings["max_iter"] == fs.osqp_settings["max_iter"] == 4000   # the default
    assert np.all(ct.weights["velocity"] == 2.0)
    assert np.array_equal(ct.weights["tracking"], fs.weights["tracking"])


@pytest.mark.parametrize("edit,message", [
    (lambda t: t.pop("mpc"), "has no \\[mpc\\] section"),
    (lambda t: t["mpc"].update(horizon=1), "horizon must be an integer >= 2"),
    (lambda t: t["mpc"].update(hold_last=30), "hold_last must be an integer"),
    (lambda t: t["mpc"].update(max_step_s=0), "max_step_s must be a number of seconds > 0, got 0"),
    (lambda t: t["mpc"].update(max_step_s="1 ms"), "max_step_s must be a number of seconds"),
    (lambda t: t["mpc"].update(formulation="dense"), "formulation must be one of condensed, sparse"),
    (lambda t: t["mpc"].update(input_bounds="pressure"), "needs a pneumatic robot"),
    (lambda t: t["mpc"]["weights"].update(velocity=[1.0, 2.0]), "weights.velocity must be"),
    (lambda t: t["mpc"]["weights"].update(tracking=-1.0), "weights.tracking must be"),
])
def test_bad_mpc_settings_are_named(edit, message):
    import copy
    table = copy.deepcopy(robot("baxter").table)
    edit(table)
    with pytest.raises(ValueError, match=message):
        MpcSettings.from_robot(robot("baxter").with_file_table(table), "fs")


def edited(name, edit):
    import copy
    table = copy.deepcopy(robot(name).table)
    edit(table)
    return robot(name).with_file_table(table)


def test_time_budget_defaults_to_most_of_the_period():
    rob = robot("baxter")
    assert MpcSettings.from_robot(rob, "ts").max_step_s == pytest.approx(0.8 * rob.dt)
    chosen = edited("baxter", lambda t: t["mpc"].update(max_step_s=0.002, ct={"max_step_s": 0.001}))
    assert MpcSettings.from_robot(chosen, "ts").max_step_s == 0.002
    assert MpcSettings.from_robot(chosen, "ct").max_step_s == 0.001


def test_solver_default_and_choice():
    """The first of riccati, daqp, osqp that can solve the QP in its form: DAQP the condensed
    form, the Riccati solver the sparse one where its bounds are one per input and stage, else
    OSQP; a method table picks its own, and its settings override key by key."""
    assert problem("baxter", "ct", "condensed").solver == "daqp"
    assert problem("baxter", "fs", "sparse").solver == "riccati"
    held = edited("baxter", lambda t: t["mpc"].update(input_bounds="torque", hold_last=2))
    assert build_problem(held, "fs", "sparse").solver == "osqp"
    rob = edited("baxter", lambda t: t["mpc"].update(
        solver="daqp", daqp={"primal_tol": 1e-7}, ct={"solver": "osqp"}, fs={"daqp": {"iter_limit": 50}}))
    ct, fs = build_problem(rob, "ct"), build_problem(rob, "fs")
    assert ct.solver == "osqp" and ct.solver_settings == ct.osqp_settings
    assert fs.solver == "daqp"
    assert (fs.solver_settings["primal_tol"], fs.solver_settings["iter_limit"]) == (1e-7, 50)
    assert fs.solver_settings["warm_start"] is True          # the backend's default


def test_a_file_that_names_no_solver_nor_form_gets_the_fastest():
    """The Riccati solver on the sparse form wherever it solves the QP, else DAQP on the
    condensed form; the Python oracle the condensed form unless the file says otherwise."""
    def unnamed(edit=lambda mpc: None):
        def change(table):
            table["mpc"].pop("formulation"), table["mpc"].pop("solver")
            edit(table["mpc"])
        return edited("baxter", change)
    for method in ("ts", "fs", "ct"):
        chosen = build_problem(unnamed(), method)
        assert (chosen.formulation, chosen.solver) == ("sparse", "riccati"), method
        assert MpcSettings.from_robot(unnamed(), method).python_formulation == "condensed"
    # a hold of the last inputs under stage-wise torque bounds: rows the Riccati solver has not
    fallback = build_problem(unnamed(lambda mpc: mpc.update(input_bounds="torque", hold_last=2)), "ts")
    assert (fallback.formulation, fallback.solver) == ("condensed", "daqp")
    # a solver of one form named alone takes that form
    alone = build_problem(unnamed(lambda mpc: mpc.update(solver="riccati")), "ct")
    assert (alone.formulation, alone.solver) == ("sparse", "riccati")


def test_the_python_oracle_solves_the_form_the_file_gives_it():
    """nightcrawler's C solves the sparse form (Riccati), its Python oracle the condensed one
    (python_formulation), which shapes no generated code; formulation= overrides it."""
    from linmpc.codegen.methods import method_names
    from linmpc.codegen.shape import code_shape, shape_digest
    rob = robot("nightcrawler")
    settings = MpcSettings.from_robot(rob, "fs")
    assert (settings.formulation, settings.solver, settings.python_formulation) == \
        ("sparse", "riccati", "condensed")
    assert Controller(rob, "fs", backend="python").backend.problem.formulation == "condensed"
    overridden = Controller(rob, "fs", backend="python", formulation="sparse")
    assert overridden.backend.problem.formulation == "sparse"
    other = edited("nightcrawler", lambda t: t["mpc"].update(python_formulation="sparse"))
    assert shape_digest(code_shape(other, method_names())) == shape_digest(code_shape(rob, method_names()))


@pytest.mark.parametrize("edit,message", [
    (lambda t: t["mpc"].update(solver="daqpp"), r"unknown solver 'daqpp' \(did you mean 'daqp'\?\)"),
    (lambda t: t["mpc"].update(daqp={"primal_tl": 1e-6}),
     r"\[mpc\] \(method fs\) daqp: unknown daqp setting 'primal_tl' \(did you mean 'primal_tol'\?\)"),
    (lambda t: t["mpc"].update(daqp={"iter_limit": 2.5}), "'iter_limit' must be a finite int"),
    # a misspelt table of a solver the method does not use is refused all the same
    (lambda t: t["mpc"].update(solver="osqp", daqp={"warm_strat": False}),
     r"unknown daqp setting 'warm_strat' \(did you mean 'warm_start'\?\)"),
    (lambda t: t["mpc"].update(osqp={"eps_abss": 1e-6}), "unknown osqp setting 'eps_abss'"),
    (lambda t: t["mpc"].update(solver="daqp", formulation="sparse"),
     "solver 'daqp' cannot solve this QP: it has equality rows"),
])
def test_bad_solver_settings_are_named(edit, message):
    with pytest.raises(ValueError, match=message):
        build_problem(edited("baxter", edit), "fs")


@pytest.mark.parametrize("hold_last", [0, 5])
@pytest.mark.parametrize("method", ["ts", "ct"])
def test_torque_bound_condensed_and_sparse_agree_where_it_binds(method, hold_last):
    """With input_bounds = "torque" the two formulations (rows in the inputs, or in inputs and
    predicted states) give the same first input on states far from the goal, where the bound
    binds: the first-step torque sits on the effort limit for some joint. hold_last 5: the
    condensed rows of the held stages fold onto the last distinct input."""
    rob = robot("baxter").with_mpc(input_bounds="torque", hold_last=hold_last)
    condensed, sparse = (build_problem(rob, method, f) for f in ("condensed", "sparse"))
    n, binding = rob.n_joints, 0
    for seed in range(3):
        x, goal, u = moving_state(rob, seed, reach=0.6)
        u_c = high_accuracy_inputs(condensed, condensed.data(x, goal, u))
        u_s = high_accuracy_inputs(sparse, sparse.data(x, goal, u))
        assert np.max(np.abs(u_c - u_s)) < 1e-6
        torque = rob.actuation.kp * (u_c - x[n:2 * n]) - rob.actuation.kd * x[:n]
        assert np.all(np.abs(torque) <= rob.effort_limit * (1 + 1e-6))
        binding += bool(np.any(np.abs(torque) > rob.effort_limit * (1 - 1e-6)))
    assert binding > 0


def test_condensing_kernel_equals_the_inline_condensing(tmp_path, monkeypatch):
    """The condensing compiled as a kernel (what QP data with large condensed blocks call) gives the
    inline expression's (P, q), structural zeros of the weights and a tracked output included."""
    import casadi as ca
    from linmpc.codegen.mpc import _condensed_cost, _condensing_kernel
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    rng = np.random.default_rng(4)
    n, m, horizon, hold_last = 6, 2, 8, 3
    stage = ca.DM(rng.uniform(0.5, 2.0, n))
    stage[4] = 0                                           # a state without weight (a pressure)
    output = rng.normal(size=(3, n))                       # a tracked output C x (Cartesian MPC)
    arguments = (ca.DM(0.3 * rng.normal(size=(n, n))), ca.DM(rng.normal(size=(n, m))),
                 ca.DM(rng.normal(size=n)), ca.DM(rng.normal(size=n)), ca.DM(rng.normal(size=n)),
                 ca.sparsify(stage), ca.sparsify(ca.DM([0, 3.0, 0, 0, 0, 0])),
                 ca.DM(output.T @ output), ca.DM(output.T @ rng.normal(size=3)),
                 ca.DM(rng.uniform(0.1, 1.0, m)), ca.DM(rng.normal(size=m)))
    kernel = _condensing_kernel("linmpc_test", arguments, horizon, hold_last)
    assert kernel.is_a("External")
    for got, expected in zip(kernel(*arguments), _condensed_cost(*arguments, horizon, hold_last)):
        expected = np.array(ca.densify(expected))
        assert np.allclose(np.array(ca.densify(got)), expected, rtol=1e-13, atol=1e-12 * abs(expected).max())
