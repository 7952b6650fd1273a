"""Property-based tests (hypothesis) of the model and linearization identities over random states."""
import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from linmpc.codegen.linearization import make_linearization

from conftest import robot

ROBOTS = ("baxter", "nightcrawler", "ur5")
_lin = {}


def lin(name, method):
    if (name, method) not in _lin:
        _lin[name, method] = make_linearization(robot(name), method)
    return _lin[name, method]


@st.composite
def state_and_input(draw):
    name = draw(st.sampled_from(ROBOTS))
    rob = robot(name)
    n = rob.n_joints
    unit = st.floats(-1, 1, allow_nan=False)
    qd = np.array([draw(unit) for _ in range(n)]) * 3
    fraction = np.array([draw(st.floats(0, 1)) for _ in range(n)])
    lo, hi = np.maximum(rob.q_lower, -3), np.minimum(rob.q_upper, 3)
    q = lo + fraction * (hi - lo)
    pressures = np.array([draw(st.floats(0, 400)) for _ in range(rob.n_states - 2 * n)])
    x = np.concatenate([qd, q, pressures])
    u = rob.equilibrium(q)[1] + np.array([draw(unit) for _ in range(rob.n_inputs)]) * (
        0.5 if rob.actuation.gravity_compensated else 100)
    return name, x, u


SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def pose(draw):
    name = draw(st.sampled_from(ROBOTS))
    rob = robot(name)
    fraction = np.array([draw(st.floats(0.05, 0.95)) for _ in range(rob.n_joints)])
    lo, hi = np.maximum(rob.q_lower, -3), np.minimum(rob.q_upper, 3)
    return name, lo + fraction * (hi - lo)


@SETTINGS
@given(pose())
def test_every_method_holds_an_equilibrium_over_the_horizon(case):
    """At rest with the input that holds the pose (f = 0 there), each method's discrete model,
    built there, predicts the arm stays put over a 20-step horizon: the affine terms and their
    zero-order hold are consistent. A wrong w, c or d moves the prediction by dt * |error|."""
    name, q = case
    rob = robot(name)
    x, u = rob.equilibrium(q)
    assert np.max(np.abs(rob.dynamics(x, u))) < 1e-8
    scale = np.maximum(1.0, np.abs(x))          # pressures are hundreds of kPa
    for method in ("ts", "fs", "ct"):
        linearization = lin(name, method)
        blocks = linearization.evaluate(x, u)
        xk = x.copy()
        for _ in range(20):
            nxt = np.empty_like(xk)
            for (a, b, c), block in zip(blocks, linearization.blocks):
                nxt[block.states] = a @ xk[block.states] + b @ u[block.inputs] + c
            xk = nxt
        assert np.max(np.abs(xk - x) / scale) < 1e-9, (method, np.max(np.abs(xk - x)))


@SETTINGS
@given(state_and_input())
def test_ts_model_reproduces_f_at_its_point(case):
    """The continuous TS model equals f at the linearization point, and TS's discrete
    one-step prediction from there agrees with FS's to O(dt^2)."""
    name, x, u = case
    rob = robot(name)
    f0, jx, ju = (np.array(v, dtype=float) for v in lin(name, "ts").continuous(x, u))
    assert np.allclose(f0.ravel(), rob.dynamics(x, u), rtol=1e-9, atol=1e-9)
    (ad, bd, cd), = lin(name, "ts").evaluate(x, u)
    (af, bf, cf), = lin(name, "fs").evaluate(x, u)
    ts_step, fs_step = ad @ x + bd @ u + cd, af @ x + bf @ u + cf
    # both are x + dt f + O(dt^2)
    scale = rob.dt ** 2 * (1 + np.abs(jx).max()) * (1 + np.abs(f0).max()) * 10
    assert np.max(np.abs(ts_step - fs_step)) < scale
