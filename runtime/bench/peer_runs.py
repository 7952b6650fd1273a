"""The Python side and the peers, timed on the QPs the C step solved."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from linmpc.codegen.linearization import make_linearization
from linmpc.codegen.mpc import build_problem

from ..compiled import CompiledMpc
from ..controller import PythonQpSolver
from .common import PEERS, Recording, pinned


def python_step_times(robot, folder: Path, method: str, data: Recording, cpu: int):
    """CompiledMpc.step from Python over the data (after a warm-up pass): per-step wall time, the
    C step's own time from its info (their difference is the Python-side cost) and the
    instruction set its loops ran in."""
    mpc = CompiledMpc(robot, method, folder)
    wall, inside = [], []
    with pinned(cpu):
        for timed in (False, True):
            for x, goal, start in zip(data.x, data.goal, data.start):
                if start:
                    mpc.reset()
                t = time.perf_counter()
                mpc.step(x, goal)
                elapsed = time.perf_counter() - t
                if timed:
                    wall.append(elapsed)
                    inside.append(mpc.info.step_s)
    return np.array(wall), np.array(inside), mpc.isa


def peer_problems(robot, problem, u_c: np.ndarray, data: Recording, steps: int):
    """The QPs of the C step's first ``steps`` steps, at the state and last input it had:
    (x, goal, u_prev, data), the data whole, by CasADi (the C step computes the part its solver
    reads, equal to it to 1e-12: tests/test_generated.py)."""
    _, u_rest = robot.equilibrium()
    out = []
    for k in range(steps):
        u_prev = u_rest if data.start[k] else u_c[k - 1]
        x, goal = data.x[k], data.goal[k]
        out.append((x, goal, u_prev, problem.data(x, goal, u_prev)))
    return out


def make_peers(robot, problem, progress, work: Path, chosen=PEERS):
    """The ``chosen`` peers of one method (``work``: where cvxpygen's generated solvers go)."""
    from .. import peers
    has_states = len(problem.stages) > 1          # the sparse form: predicted states in z
    factories = {
        "osqp-python": lambda: peers.OsqpPython(problem),
        "casadi-osqp": lambda: peers.CasadiConic(problem, "osqp"),
        "casadi-daqp": lambda: peers.CasadiConic(problem, "daqp"),
        "casadi-hpipm": lambda: peers.CasadiConic(problem, "hpipm", build_problem(
            robot, problem.method, "condensed") if has_states else None),
        "cvxpy": lambda: peers.CvxpyOsqp(problem, robot, make_linearization(robot, problem.method)),
        "cvxpygen": lambda: peers.Cvxpygen(problem, robot, make_linearization(robot, problem.method),
                                           work / robot.name, progress)}
    made = []
    for label in chosen:
        try:
            made.append(factories[label]())
        except Exception as err:   # a peer that cannot express the problem is reported, not fatal
            progress(f"  {problem.method}: {label} unavailable ({type(err).__name__}: {err})")
    return made


def time_peer(peer, problem, qps, robot, cpu):
    """The peer's solve call over the QPs: per step its time (by its own clock where it has one,
    ``own_clock``), first inputs, iterations; and how many steps it did not solve."""
    from ..peers import CvxpyOsqp
    lin = make_linearization(robot, problem.method) if isinstance(peer, CvxpyOsqp) else None
    times, u0, iterations, failures = [], [], [], 0
    with pinned(cpu):
        for x, goal, u_prev, qp in qps:
            if lin is not None:
                blocks = lin.evaluate(x, u_prev)
                bounds = [(lo[:len(inputs)], hi[:len(inputs)]) for (_, _, _, lo, hi), inputs
                          in zip(problem.split(qp), problem.input_map)]
                t = time.perf_counter()
                u, it, ok = peer.solve(blocks, x, goal, u_prev, bounds)
            else:
                data = peer.data_for(x, goal, u_prev, qp)
                t = time.perf_counter()
                u, it, ok = peer.solve(data)
            elapsed = time.perf_counter() - t
            times.append(peer.seconds if getattr(peer, "own_clock", False) else elapsed)
            u0.append(u)
            iterations.append(it)
            failures += not ok
    return np.array(times), np.array(u0), np.array(iterations), failures


def python_path_times(problem, qps, cpu):
    """The pure-Python step: CasADi's qp_data Function, then OSQP's Python interface."""
    solver = PythonQpSolver(problem)
    times = []
    with pinned(cpu):
        for x, goal, u_prev, _ in qps:
            t = time.perf_counter()
            solver.solve(problem.data(x, goal, u_prev))
            times.append(time.perf_counter() - t)
    return np.array(times)
