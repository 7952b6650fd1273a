"""The QP solver backends a generated controller can run, one module each (osqp, daqp).

``BACKENDS`` lists them in order of preference: a method whose robot file names no solver gets
the first that can solve its QP (DAQP for condensed problems, which `linmpc bench` shows faster
and exact; OSQP for the rest). ``select`` checks a named choice against the problem.
"""
from __future__ import annotations

from .base import SolverBackend, SolverError, close_match
from .daqp import DAQP
from .osqp import OSQP

BACKENDS: dict[str, SolverBackend] = {b.name: b for b in (DAQP, OSQP)}


def backend(name: str) -> SolverBackend:
    if name not in BACKENDS:
        raise SolverError(f"unknown solver {name!r}{close_match(name, BACKENDS)}; "
                          f"the solvers are {', '.join(BACKENDS)}")
    return BACKENDS[name]


__all__ = ["BACKENDS", "SolverBackend", "SolverError", "backend"]
