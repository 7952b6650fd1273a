"""Numeric against symbolic Jacobians of the TS linearization.

At random states, the forward- and central-difference Jacobians [df/dx, df/du] (the paper's
numeric route, Sec. IV-A) are compared with the exact ones from CasADi's AD, and each CasADi
Function ``TaylorSeries(robot, jacobian=...).continuous`` is timed. Timing uses the Function's
buffer interface, which skips the Python argument conversion, so it measures the
evaluation itself; the operation count is what predicts the cost of the generated C.
"""
from __future__ import annotations

import time
from typing import Callable

import casadi as ca
import numpy as np

from linmpc.codegen.linearization.taylor_series import JACOBIANS, TaylorSeries

from linmpc.codegen.robot import Robot

DEFAULT_SAMPLES = 20
TIMING_REPEATS = 15
TIMING_BATCH_SECONDS = 0.01   # each timed repeat runs enough calls to last about this long
SPEED_RANGE = 2.0             # rad/s, joint velocities sampled in +-this
ACTUATOR_SPREAD = 0.2         # actuator states sampled within +-20% of their holding values


def random_states(robot: Robot, count: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(x, u) pairs: poses within the joint limits, moving, actuator states near their holding
    values, and the input that holds the pose (the actuation is affine in u, so u sets only the
    finite-difference step's scale)."""
    rng = np.random.default_rng(seed)
    n = robot.n_joints
    pairs = []
    for _ in range(count):
        q = rng.uniform(np.maximum(robot.q_lower, -3), np.minimum(robot.q_upper, 3))
        x, u = robot.equilibrium(q)
        x[:n] = rng.uniform(-SPEED_RANGE, SPEED_RANGE, n)
        x[2 * n:] *= rng.uniform(1 - ACTUATOR_SPREAD, 1 + ACTUATOR_SPREAD, x.size - 2 * n)
        pairs.append((x, u))
    return pairs


def jacobian_matrix(function: ca.Function, x, u) -> np.ndarray:
    """[df/dx, df/du] at (x, u) from a ``continuous`` Function (outputs f, df_dx, df_du)."""
    _, df_dx, df_du = function(x, u)
    return np.hstack([np.array(df_dx, dtype=float), np.array(df_du, dtype=float)])


def evaluation_seconds(function: ca.Function, x, u) -> float:
    """Median time of one evaluation through the buffer interface (no argument conversion)."""
    buffer, trigger = function.buffer()
    arguments = [np.array(x, dtype=float), np.array(u, dtype=float)]
    results = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
    for i, a in enumerate(arguments):
        buffer.set_arg(i, memoryview(a))
    for i, r in enumerate(results):
        buffer.set_res(i, memoryview(r))
    start = time.perf_counter()
    trigger()
    batch = max(1, int(TIMING_BATCH_SECONDS / max(time.perf_counter() - start, 1e-9)))
    per_call = []
    for _ in range(TIMING_REPEATS):
        start = time.perf_counter()
        for _ in range(batch):
            trigger()
        per_call.append((time.perf_counter() - start) / batch)
    return float(np.median(per_call))


def python_call_seconds(function: ca.Function, x, u) -> float:
    """Median time of one ordinary call with numpy arguments, conversion included."""
    per_call = []
    for _ in range(TIMING_REPEATS):
        start = time.perf_counter()
        function(x, u)
        per_call.append(time.perf_counter() - start)
    return float(np.median(per_call))


def run_jacobian_study(robot: Robot, samples: int = DEFAULT_SAMPLES, seed: int = 0,
                       progress: Callable[[str], None] = lambda line: None) -> dict:
    """Errors of the finite-difference Jacobians against the exact one, and each one's cost.

    The relative error at a state is max |J_fd - J_exact| / max |J_exact| (entries of J span many
    magnitudes and some are zero, so an entrywise ratio would be meaningless); reported is the
    worst over the states.
    """
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    states = random_states(robot, samples, seed)
    functions = {}
    for scheme in JACOBIANS:
        progress(f"{robot.name}: building the {scheme} TS Jacobian Function")
        functions[scheme] = TaylorSeries(robot, jacobian=scheme).continuous
    exact = [jacobian_matrix(functions["exact"], x, u) for x, u in states]
    result = {"robot": robot.name, "samples": samples, "seed": seed, "methods": {}}
    for scheme, function in functions.items():
        progress(f"{robot.name}: {scheme}: errors at {samples} states, timing")
        entry = {"n_instructions": function.n_instructions()}
        if scheme != "exact":
            absolute, relative = [], []
            for (x, u), reference in zip(states, exact):
                difference = np.max(np.abs(jacobian_matrix(function, x, u) - reference))
                absolute.append(difference)
                relative.append(difference / np.max(np.abs(reference)))
            entry["max_abs_error"] = float(max(absolute))
            entry["max_rel_error"] = float(max(relative))
        x, u = states[0]
        entry["eval_us"] = 1e6 * evaluation_seconds(function, x, u)
        entry["python_call_us"] = 1e6 * python_call_seconds(function, x, u)
        result["methods"][scheme] = entry
    return result


def format_table(result: dict) -> str:
    lines = [f"{result['robot']}: TS Jacobians [df/dx df/du] at {result['samples']} random states, "
             "against the exact (AD) ones",
             f"{'jacobian':9s} {'max abs err':>12s} {'max rel err':>12s} {'ops':>9s} "
             f"{'eval (us)':>10s} {'python call (us)':>17s}"]
    for scheme, entry in result["methods"].items():
        absolute = f"{entry['max_abs_error']:12.2e}" if "max_abs_error" in entry else f"{'-':>12s}"
        relative = f"{entry['max_rel_error']:12.2e}" if "max_rel_error" in entry else f"{'-':>12s}"
        lines.append(f"{scheme:9s} {absolute} {relative} {entry['n_instructions']:9d} "
                     f"{entry['eval_us']:10.1f} {entry['python_call_us']:17.1f}")
    return "\n".join(lines)
