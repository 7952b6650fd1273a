"""Run-time parameters: what a generated controller lets its user change without regenerating.

The QP data of every method are CasADi Functions of (x, goal, u_prev, p). p stacks named
parameters, each a vector with a unit, a default (the robot file's value) and an allowed range:

- the rigid body: ``mass_scale`` and ``inertia_scale`` per link (the link's mass, and its
  rotational inertia about its centre of mass, times the factor), and a ``payload`` on the last
  link: ``payload_mass`` at ``payload_com`` (in the last joint's frame);
- the actuation model's parameters (Kp, Kd, or the pneumatic ones), as its ``parameters`` table
  lists them;
- the MPC: the weights per joint and, for impedance arms, the effort limit the bounds use.

What changes the generated code's shape stays compiled in: joints, horizon, formulation, solver,
dt, and which entries are structurally zero: a weight or actuation parameter that is zero in the
robot file is zero in the code (its range is [0, 0]), so it costs nothing; give it a nonzero value
in the file to make it settable.

The ranges keep the parameters where the generated hold (its number of squarings, chosen at
generation from the defaults) stays accurate: scale factors within [1/RANGE, RANGE] and
parameters that enter the dynamics within RANGE times their default (tests measure the hold's
error at the range's corners).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RANGE = 8.0
OBSERVER_GAIN = "disturbance_observer_gain"
INPUT_DELAY = "input_delay_periods"
MAX_INPUT_DELAY = 4       # periods the step can look ahead: a driver's pipeline is one or two
DBL_MIN = float(np.finfo(float).tiny)     # "strictly positive" as an inclusive lower bound


class ParameterError(ValueError):
    """A run-time parameter that is unknown, misshapen or outside its range."""


@dataclass(frozen=True)
class Parameter:
    """One named run-time parameter: ``size`` entries with a unit, defaults and inclusive bounds;
    ``whole``: only whole numbers (a count)."""

    name: str
    unit: str
    description: str
    default: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    whole: bool = False

    @property
    def size(self) -> int:
        return int(self.default.size)


def _parameter(name, unit, description, default, lower, upper, whole=False) -> Parameter:
    default = np.atleast_1d(np.asarray(default, dtype=float)).copy()
    lower = np.broadcast_to(np.asarray(lower, dtype=float), default.shape).copy()
    upper = np.broadcast_to(np.asarray(upper, dtype=float), default.shape).copy()
    return Parameter(name, unit, description, default, lower, upper, whole)


def _scaled_range(name, unit, description, default, positive: bool) -> Parameter:
    """A parameter that enters the dynamics: within RANGE times its default either way (zero
    entries stay zero: structurally absent)."""
    default = np.atleast_1d(np.asarray(default, dtype=float))
    lower = np.where(default > 0, default / RANGE, 0.0) if positive else np.zeros_like(default)
    return _parameter(name, unit, description, default, lower, default * RANGE)


class ParameterVector:
    """The layout of p: the parameters in order, each at its offset."""

    def __init__(self, parameters):
        self.parameters: tuple[Parameter, ...] = tuple(parameters)
        names = [p.name for p in self.parameters]
        if len(set(names)) != len(names):
            raise ValueError(f"parameter names must be unique: {names}")
        self.offsets, offset = {}, 0
        for p in self.parameters:
            self.offsets[p.name] = offset
            offset += p.size
        self.size = offset

    @classmethod
    def from_description(cls, entries: list[dict]) -> "ParameterVector":
        """The layout ``describe`` wrote (a generated folder's manifest), read back."""
        return cls([_parameter(e["name"], e["unit"], e["description"], e["default"], e["lower"],
                               e["upper"], e["whole"]) for e in entries])

    def __add__(self, other: "ParameterVector") -> "ParameterVector":
        return ParameterVector(self.parameters + other.parameters)

    def __getitem__(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise ParameterError(f"no run-time parameter {name!r}; known: {', '.join(self.names)}")

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.parameters]

    @property
    def defaults(self) -> np.ndarray:
        return np.concatenate([p.default for p in self.parameters]) if self.parameters else np.zeros(0)

    @property
    def lower(self) -> np.ndarray:
        return np.concatenate([p.lower for p in self.parameters]) if self.parameters else np.zeros(0)

    @property
    def upper(self) -> np.ndarray:
        return np.concatenate([p.upper for p in self.parameters]) if self.parameters else np.zeros(0)

    @property
    def whole(self) -> np.ndarray:
        """Per entry of p: 1 where only whole numbers are allowed."""
        return (np.concatenate([np.full(p.size, int(p.whole)) for p in self.parameters])
                if self.parameters else np.zeros(0, dtype=int))

    def split(self, p) -> dict:
        """Each parameter's part of p (a CasADi column or a numpy vector)."""
        return {q.name: p[self.offsets[q.name]:self.offsets[q.name] + q.size] for q in self.parameters}

    def symbols(self, p):
        """Each parameter's part of the symbol p (SX or MX), entries whose range is one value as
        that constant (structural zeros for zero), so the code built on them folds them."""
        import casadi as ca
        kind, parts = type(p), {}
        for q in self.parameters:
            part = p[self.offsets[q.name]:self.offsets[q.name] + q.size]
            fixed = q.lower == q.upper
            if np.any(fixed):
                part = ca.vertcat(*[(kind(1, 1) if q.lower[k] == 0 else kind(q.lower[k]))
                                    if fixed[k] else part[k] for k in range(q.size)])
            parts[q.name] = part
        return parts

    def vector(self, base=None, **values) -> np.ndarray:
        """p with the named parameters replaced (scalars broadcast), checked against the ranges."""
        p = self.defaults if base is None else np.array(base, dtype=float)
        if p.shape != (self.size,):
            raise ParameterError(f"a parameter vector has {self.size} entries, got shape {p.shape}")
        for name, value in values.items():
            q = self[name]
            array = np.asarray(value, dtype=float)
            if array.ndim == 0:
                array = np.full(q.size, float(array))
            if array.shape != (q.size,):
                raise ParameterError(f"parameter {name} has {q.size} entries, got shape {array.shape}")
            p[self.offsets[name]:self.offsets[name] + q.size] = array
        self.check(p)
        return p

    def check(self, p) -> None:
        """Raises ParameterError naming the first entry that is not finite, is out of range or,
        where the parameter counts, is not a whole number."""
        p = np.asarray(p, dtype=float)
        for q in self.parameters:
            values = p[self.offsets[q.name]:self.offsets[q.name] + q.size]
            for k, value in enumerate(values):
                label = q.name if q.size == 1 else f"{q.name}[{k}]"
                if not np.isfinite(value):
                    raise ParameterError(f"parameter {label} must be finite, got {value}")
                if q.whole and value != np.floor(value):
                    raise ParameterError(f"parameter {label} counts {q.unit}: a whole number, got {value:g}")
                if not q.lower[k] <= value <= q.upper[k]:
                    why = (" (zero in the robot file, so structurally zero in the generated code)"
                           if q.lower[k] == q.upper[k] == 0 else "")
                    raise ParameterError(f"parameter {label} = {value:g} {q.unit} is outside its "
                                         f"range [{q.lower[k]:g}, {q.upper[k]:g}]{why}")

    def describe(self) -> list[dict]:
        """The layout as plain data (manifest, header)."""
        return [{"name": q.name, "unit": q.unit, "description": q.description,
                 "offset": self.offsets[q.name], "size": q.size, "default": q.default.tolist(),
                 "lower": q.lower.tolist(), "upper": q.upper.tolist(), "whole": q.whole}
                for q in self.parameters]


def body_parameters(robot) -> ParameterVector:
    """The rigid body's run-time parameters, defaults from the robot (``with_changes`` sets them)."""
    n, values = robot.n_joints, robot.body_parameters
    return ParameterVector([
        _parameter("mass_scale", "1", "factor on each link's mass", values["mass_scale"],
                   1 / RANGE, RANGE),
        _parameter("inertia_scale", "1", "factor on each link's rotational inertia about its "
                   "centre of mass", values["inertia_scale"], 1 / RANGE, RANGE),
        _parameter("payload_mass", "kg", "a point mass carried by the last link",
                   values["payload_mass"], 0.0, np.inf),
        _parameter("payload_com", "m", "the payload's position in the last joint's frame (x, y, z)",
                   values["payload_com"], -np.inf, np.inf),
        # what offset-free MPC's disturbance observer estimates (the step writes it when on)
        _parameter("external_torque", "N*m", "a constant torque on each joint from outside the model",
                   values["external_torque"], -robot.effort_limit, robot.effort_limit),
    ]) if n else ParameterVector([])


def actuation_parameters(robot) -> ParameterVector:
    """The actuation model's parameters: those entering the dynamics within RANGE of the default."""
    act = robot.actuation
    out = []
    for key, spec in act.parameters.items():
        default = np.atleast_1d(act.values[key])
        if spec.enters_dynamics:
            out.append(_scaled_range(key, spec.unit, spec.description, default,
                                     positive=not spec.allow_zero))
        else:
            out.append(_parameter(key, spec.unit, spec.description, default,
                                  0.0 if spec.allow_zero else DBL_MIN, np.inf))
    return ParameterVector(out)


def model_parameters(robot) -> ParameterVector:
    """Everything the symbolic model reads: the body, then the actuation."""
    return body_parameters(robot) + actuation_parameters(robot)


def mpc_parameters(robot, weights: dict[str, np.ndarray]) -> ParameterVector:
    """The MPC's run-time parameters: its weights (zero in the file: structurally zero) and, for
    impedance arms, the effort limit its bounds use."""
    out = [_parameter(f"weight_{name}", "1", f"MPC weight '{name}' per joint", value, 0.0,
                      np.where(value > 0, np.inf, 0.0)) for name, value in weights.items()]
    if robot.actuation.name == "impedance":
        out.append(_parameter("effort_limit", "N*m", "joint torque limit of the input bounds",
                              robot.effort_limit, 0.0, np.inf))
    out.append(_parameter(OBSERVER_GAIN, "1", "offset-free MPC: each step moves external_torque this "
                          "fraction of the way to the torque the last period's motion shows (0: off, "
                          "external_torque as set)", 0.0, 0.0, 1.0))
    out.append(_parameter(INPUT_DELAY, "periods", "control periods between a measurement and its input "
                          "acting on the arm: the step plans from the state predicted that far ahead under "
                          "the inputs still on their way, and the observer pairs each period's motion with "
                          "the input that acted over it (0: none)", 0.0, 0.0, MAX_INPUT_DELAY, whole=True))
    return ParameterVector(out)
