import numpy as np
import pytest

import linmpc

PAPER_ROBOTS = ("baxter", "baxter7", "nightcrawler")
ALL_ROBOTS = PAPER_ROBOTS + ("ur5", "panda")

_cache = {}


def robot(name):
    """Robots are constant; load each once per session."""
    if name not in _cache:
        _cache[name] = linmpc.load_robot(name)
    return _cache[name]


def random_states(rob, count, seed=0):
    """Random states within the joint limits with moderate velocities and in-range pressures."""
    rng = np.random.default_rng(seed)
    n = rob.n_joints
    q = rng.uniform(np.maximum(rob.q_lower, -3), np.minimum(rob.q_upper, 3), (count, n))
    qd = rng.uniform(-2, 2, (count, n))
    z_size = rob.n_states - 2 * n
    if z_size:
        z = rng.uniform(0, 400, (count, z_size))
    else:
        z = np.zeros((count, 0))
    u = rng.uniform(-1, 1, (count, rob.n_inputs)) + np.tile(rob.equilibrium()[1], (count, 1))
    return np.hstack([qd, q, z]), u


@pytest.fixture(params=ALL_ROBOTS)
def any_robot(request):
    return robot(request.param)
