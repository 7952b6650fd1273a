"""Linearization methods: TS, FS and CT, one module each, one interface (``Linearization``), and
the opt-in ones beyond the paper (the Cartesian-position MPC, CT-J).

Another method is one more module, named in codegen/methods.py (or registered there at run time).
"""
from .base import LinearBlock, Linearization
from .coupling_torque import CouplingTorque
from .coupling_torque_joint import CouplingTorqueJointHold
from .fixed_state import FixedState
from .taylor_series import TaylorSeries



def make_linearization(robot, method: str, **options) -> Linearization:
    from ..methods import method_class
    return method_class(method)(robot, **options)


__all__ = ["LinearBlock", "Linearization", "make_linearization",
           "TaylorSeries", "FixedState", "CouplingTorque",
           "CouplingTorqueJointHold"]
