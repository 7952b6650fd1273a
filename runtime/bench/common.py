"""Constants, settings and the shared measures of the benchmark."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from linmpc.codegen.paths import work_dir

from ..compiled import Status


BENCH_DIR = work_dir("bench")
# The tools people would otherwise use, timed on the same QPs, with the modules each needs beyond
# linmpc's own dependencies (the bench extra: `make bench` or pip install 'linmpc[bench]')
PEER_MODULES = {"osqp-python": (), "casadi-osqp": (), "casadi-daqp": (), "casadi-hpipm": (),
                "cvxpy": ("cvxpy",), "cvxpygen": ("cvxpy", "cvxpygen")}
PEERS = tuple(PEER_MODULES)
LINMPC_IMPLS = ("linmpc-c", "linmpc-python", "linmpc-python-casadi")
IMPLS = (*LINMPC_IMPLS, *PEERS)
ROW_KEYS = ("robot", "method", "impl", "solver", "median_us", "p99_us", "u0_err_p99", "iters_median")
DEFAULT_CHAIN = (2, 3, 4, 6, 8, 10, 12, 14, 17, 20)
# the step again at these horizons, of the robots whose file lists bench-horizons, for a fit in N
DEFAULT_HORIZONS = (50, 100)
# TS and FS stop at this many joints by default (--coupled-max-joints); CT runs the whole chain.
# Beyond it TS and FS take 1-2 minutes a robot to generate on the sparse form, and again for each
# other solver's rows (chain14 with them: 12 minutes, `--coupled-max-joints 14`).
COUPLED_MAX_JOINTS = 8
GENERATE_TIMEOUT_S = 420


@dataclass
class BenchSettings:
    repeats: int = 3            # timed passes of the C driver over the data
    peer_steps: int = 150       # steps the peers, the Python paths and the accuracy run on
    tests: int = 4              # step tests recorded per robot
    duration: float | None = None   # s per test (default: the step tests' own)
    cpu: int | None = None      # the core everything is timed on (default: the last one allowed)
    coupled_max_joints: int = COUPLED_MAX_JOINTS
    peers: tuple[str, ...] = PEERS  # the peers timed beside linmpc


@dataclass
class Recording:
    x: np.ndarray               # (K, n_states) the states the controller saw
    goal: np.ndarray            # (K, n_joints)
    start: np.ndarray           # (K,) True where a closed-loop run starts


def quantiles(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median_us": 1e6 * float(np.median(v)), "p99_us": 1e6 * float(np.percentile(v, 99))}


# --- one core ------------------------------------------------------------------------------------

def bench_cpu(settings: BenchSettings) -> int:
    return settings.cpu if settings.cpu is not None else max(os.sched_getaffinity(0))


class pinned:
    """This process on one core for the block (the Python-side timings)."""

    def __init__(self, cpu: int):
        self.cpu = cpu

    def __enter__(self):
        self.saved = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {self.cpu})

    def __exit__(self, *exc):
        os.sched_setaffinity(0, self.saved)


def u0_errors(u, reference) -> np.ndarray:
    return np.max(np.abs(np.asarray(u) - reference), axis=1)


def referenced(reference) -> np.ndarray:
    """The steps whose reference solved (``high_accuracy_inputs`` is NaN where OSQP did not)."""
    return np.all(np.isfinite(reference), axis=1)


def solved_u0_error(record, reference, steps: int) -> dict:
    """The u0 error of the generated step's own solutions over the first ``steps`` steps: its p99
    over the steps that applied their solution and have a reference, apart from the steps that
    held the last input (a time limit or a failed solve) and the solved ones whose reference
    did not solve: both counted, not compared."""
    solved = record.status[:steps] == Status.OK
    compared = solved & referenced(reference)
    err = u0_errors(record.u[:steps][compared], reference[compared])
    return {"u0_err_p99": p99(err) if len(err) else float("nan"),
            "u0_err_steps": int(np.count_nonzero(compared)),
            "held_steps": int(steps - np.count_nonzero(solved)),
            "unreferenced_steps": int(np.count_nonzero(solved & ~compared))}


def p99(values) -> float:
    return float(np.percentile(values, 99))


def is_file_solver_row(row: dict) -> bool:
    """The generated C step with the solver the robot file chose (the bench's linmpc-c)."""
    return row["impl"] == "linmpc-c" and row.get("robot_file_solver", True)
