"""The bound on the linear models' prediction error (runtime/studies/error_bounds.py) against
predictions from random states of each paper robot, on the whole state."""
import numpy as np
import pytest

from conftest import PAPER_ROBOTS, robot
from linmpc.codegen.linearization import make_linearization
from linmpc.codegen.methods import method_class, methods_for
from linmpc.runtime.plant import Plant
from linmpc.runtime.studies.accuracy import predict, whole_state_model
from linmpc.runtime.studies.error_bounds import (curvature_function, propagated, restart_bounds,
                                                 segment_derivatives)

STEPS = 20


def random_start(model, rng):
    """A state away from rest (joint speeds up to 1 rad/s, angles inside the limits, the rest at
    equilibrium) and an input near the one that holds the start pose."""
    n = model.n_joints
    x, u = model.equilibrium()
    x[:n] = rng.uniform(-1, 1, n)
    x[n:2 * n] = rng.uniform(np.maximum(model.q_lower, -2), np.minimum(model.q_upper, 2))
    return x, u * rng.uniform(0.8, 1.2, u.shape)


@pytest.mark.parametrize("name", PAPER_ROBOTS)
def test_the_bound_holds_from_random_states(name):
    model = robot(name).with_changes(dt=0.005)
    rng = np.random.default_rng(3)
    curvature, plant = curvature_function(model), Plant(model)
    ratios = []
    for _ in range(3):
        x0, u = random_start(model, rng)
        x_true = plant.simulate(x0, np.tile(u, (STEPS, 1)))
        derivatives = segment_derivatives(curvature, x_true, u, STEPS, 1)
        for method in [m for m in methods_for(model) if method_class(m).prediction_model_of is None]:
            linearization = make_linearization(model, method)
            error = np.abs(predict(linearization, x0, u, STEPS) - x_true)
            bound = restart_bounds(linearization, derivatives, x_true, u, STEPS)[0]
            assert np.all(error <= bound * (1 + 1e-9) + 1e-12), (method, np.max(error - bound))
            measurable = error[1:] > 1e-9
            ratios.append(np.median(bound[1:][measurable] / error[1:][measurable]))
    # not vacuous: the bound's median is within a few times the error it bounds
    assert max(ratios) < 5, ratios


def test_the_propagation_is_the_models_own_error_recursion():
    """With the exact one-step residuals in place of their bounds and a model whose powers are
    non-negative, the propagated bound is the error itself: e_k = sum_j Ad^(k-1-j) rho(x_j)."""
    rng = np.random.default_rng(0)
    ad = rng.uniform(0, 0.5, (4, 4))
    residuals = rng.uniform(0, 1, (6, 4))
    error = np.zeros((7, 4))
    for k in range(6):
        error[k + 1] = ad @ error[k] + residuals[k]
    np.testing.assert_allclose(propagated(ad, residuals), error, rtol=1e-13)


def test_whole_state_model_places_cts_blocks_and_predicts_as_they_do():
    model = robot("baxter").with_changes(dt=0.005)
    linearization = make_linearization(model, "ct")
    x0, u = model.equilibrium()
    x0[:model.n_joints] = 0.3
    ad, bd, c = whole_state_model(linearization, x0, u)
    for (a, b, offset), block in zip(linearization.evaluate(x0, u), linearization.blocks):
        s, others = block.states, np.setdiff1d(np.arange(model.n_states), block.states)
        np.testing.assert_array_equal(ad[np.ix_(s, s)], a)
        assert not np.any(ad[np.ix_(s, others)])      # a joint's block sees only its own states
        np.testing.assert_array_equal(c[s], offset)
    np.testing.assert_allclose(predict(linearization, x0, u, 1)[1], ad @ x0 + bd @ u + c, rtol=1e-14)
