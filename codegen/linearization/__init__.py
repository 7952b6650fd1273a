"""Linearization methods: TS, FS and CT, one module each, one interface (``Linearization``).

A fourth method is one more module registered in ``METHODS``.
"""
from .base import LinearBlock, Linearization
from .coupling_torque import CouplingTorque
from .fixed_state import FixedState
from .taylor_series import TaylorSeries

METHODS: dict[str, type[Linearization]] = {
    TaylorSeries.name: TaylorSeries,
    FixedState.name: FixedState,
    CouplingTorque.name: CouplingTorque,
}


def make_linearization(robot, method: str, **options) -> Linearization:
    if method not in METHODS:
        raise ValueError(f"unknown linearization method '{method}'; known: {', '.join(METHODS)}")
    return METHODS[method](robot, **options)


__all__ = ["LinearBlock", "Linearization", "METHODS", "make_linearization",
           "TaylorSeries", "FixedState", "CouplingTorque"]
