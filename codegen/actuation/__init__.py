"""Actuation models: how joint torque and actuator states follow from the state and the input.

Each model is one module with one class; ``MODELS`` maps the ``model`` key of a robot file to it.
A new kind of actuator is a new module here, registered below.
"""
from .base import ActuationModel, ParameterSpec
from .impedance import ImpedanceActuation
from .pneumatic import PneumaticActuation

MODELS: dict[str, type[ActuationModel]] = {
    ImpedanceActuation.name: ImpedanceActuation,
    PneumaticActuation.name: PneumaticActuation,
}

__all__ = ["ActuationModel", "ParameterSpec", "MODELS", "ImpedanceActuation", "PneumaticActuation"]
