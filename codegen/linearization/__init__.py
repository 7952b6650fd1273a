"""Linearization methods: TS, FS and CT, one module each, one interface (``Linearization``).

A fourth method is one more module, named in codegen/methods.py (or registered there at run time).
"""
from .base import LinearBlock, Linearization
from .coupling_torque import CouplingTorque
from .fixed_state import FixedState
from .taylor_series import TaylorSeries



def make_linearization(robot, method: str, **options) -> Linearization:
    from ..methods import method_class
    return method_class(method)(robot, **options)


__all__ = ["LinearBlock", "Linearization", "make_linearization",
           "TaylorSeries", "FixedState", "CouplingTorque"]
