"""The QP solver backends a generated controller can run, one module each (daqp, osqp, riccati,
hpipm).

``BACKENDS`` lists them in order of preference, the order `linmpc bench` ranks them in: a method
whose robot file names no solver gets the first that can solve its QP (the Riccati solver for the
sparse form where its bounds are one per input, DAQP for condensed problems, both exact; OSQP
for the rest). HPIPM's interior point serves the sparse form where a file chooses it
(``solver = "hpipm"``): slower here (the wheel's generic BLASFEO). ``backend`` checks a name.
"""
from __future__ import annotations

from .base import SolverBackend, SolverError, close_match
from .daqp import DAQP
from .hpipm import HPIPM
from .osqp import OSQP
from .riccati import RICCATI

BACKENDS: dict[str, SolverBackend] = {b.name: b for b in (RICCATI, DAQP, OSQP, HPIPM)}


def backend(name: str) -> SolverBackend:
    if name not in BACKENDS:
        raise SolverError(f"unknown solver {name!r}{close_match(name, BACKENDS)}; "
                          f"the solvers are {', '.join(BACKENDS)}")
    return BACKENDS[name]


def solver_override(name: str) -> dict:
    """The ``[mpc]`` settings that put every method on this solver (``Robot.with_mpc``): its name
    and, for a backend of one form (DAQP: condensed, Riccati: sparse), that form."""
    form = backend(name).only_formulation
    return {"solver": name, **({"formulation": form} if form else {})}


__all__ = ["BACKENDS", "SolverBackend", "SolverError", "backend", "solver_override"]
