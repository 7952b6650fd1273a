"""The interface every actuation model implements."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

from types import MappingProxyType

import numpy as np


@dataclass(frozen=True)
class ParameterSpec:
    """A parameter a model needs from the robot file: its unit and what values are allowed."""

    unit: str
    per_joint: bool = True
    allow_zero: bool = False   # False: strictly positive; True: non-negative
    description: str = ""
    enters_dynamics: bool = True   # False: only bounds or the equilibrium read it (p_min, p_max)


def is_casadi(value) -> bool:
    """Whether value is a CasADi SX, MX or DM (told without importing CasADi: the numeric model
    and reading a generated folder do not need it)."""
    return type(value).__module__.startswith("casadi")


def like(value, reference):
    """``value`` in the array type of ``reference``, so one law serves numpy and CasADi (a
    CasADi value, a run-time parameter's symbol, stays as it is)."""
    # numpy first: the plant evaluates the laws a few hundred thousand times a study
    if type(reference) is np.ndarray or is_casadi(value) or not is_casadi(reference):
        return value
    import casadi as ca
    return ca.DM(value)


class ActuationModel(ABC):
    """Joint torque and actuator-state rates of one kind of actuated arm.

    The state is x = [qd, q, z] (z: actuator states, ``extra_states_per_joint`` per joint, stacked
    by kind: all joints' first actuator state, then all joints' second, as the paper orders
    [p+, p-]). Both laws must be affine in (x, u) with constant coefficients: the rigid body
    supplies the nonlinearity, and the fixed-state form A(x), B(x) is derived from that.
    The laws take numpy arrays or CasADi columns alike; ``values`` may hold CasADi symbols (the
    run-time parameters of codegen/parameters.py).
    """

    name: str = ""
    extra_states_per_joint: int = 0
    inputs_per_joint: int = 1
    gravity_compensated: bool = False
    parameters: dict[str, ParameterSpec] = {}
    input_names: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()
    extra_state_names: tuple[str, ...] = ()
    extra_state_units: tuple[str, ...] = ()
    law: str = ""             # the model in one sentence (the generated header quotes it)
    # the gains the actuation delivers its torque through (the mismatch sweep's actuation_error
    # scales them together in a plant: Kp and Kd, a chamber's torque per pressure)
    gains: tuple[str, ...] = ()
    # whether its actuator states are chamber pressures (chamber_torque_sum then gives the
    # chambers' summed torque magnitudes)
    chambers: bool = False
    # the parameters that bound its inputs from below and above (pneumatic: the pressures), or None
    input_limits: tuple[str, str] | None = None

    def __init__(self, values: dict[str, np.ndarray]):
        """``values``: each parameter's value (numbers, or CasADi symbols in the symbolic model);
        numbers kept read-only (a robot's model never changes; a variant has a model of its own)."""
        constant = {}
        for key, value in values.items():
            if not is_casadi(value):
                value = np.array(value, dtype=float)
                value.setflags(write=False)
            constant[key] = value
        self.values = MappingProxyType(constant)

    def __getattr__(self, key):
        values = self.__dict__.get("values", {})
        if key in values:
            return values[key]
        raise AttributeError(key)

    def p(self, key: str, reference):
        return like(self.values[key], reference)

    @abstractmethod
    def joint_torque(self, q, qd, z, u):
        """Actuator torque at the joints (before gravity compensation, if any)."""

    def actuator_rate(self, z, u):
        """dz/dt of the actuator states; models without any return an empty vector."""
        return like(np.zeros(0), u)

    @abstractmethod
    def equilibrium(self, q: np.ndarray, gravity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Actuator states z and input u that hold the arm at rest at q."""
