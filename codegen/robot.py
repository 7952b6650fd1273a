"""Robots, the pipeline's first stage: the model of a robot folder (read by robot_reading.py),
constant, and its workspace apart, as Pinocchio keeps Model and Data apart.

A robot folder ``robots/<name>/`` holds ``robot.toml`` (every parameter with its unit and source)
and, optionally, its own URDF. Adding a robot is adding a folder. See docs/robots.md for the
file format. A Robot never changes: a variant (other run-time parameters, other MPC settings) is
a new Robot (robot_variants.py), and each user of the numeric quantities holds its own
``RobotData`` (the Plant does), so copies share no buffers.
"""
from __future__ import annotations

import copy
import math
import os
from functools import cached_property
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pinocchio as pin

from . import robot_variants
from .mpc_settings import check_mpc
from .robot_file import resolve_robot_file
from .robot_reading import RobotDescription, read_robot

# A goal this close outside a joint limit is taken as on it (Python and the generated C alike):
# limits printed to a few digits, or rounded through another tool, must not make a goal invalid.
GOAL_TOLERANCE_RAD = 1e-5
# RK4 is stable for h*|lambda| < 2.78; staying at 0.5 keeps its error far below any MPC effect.
RK4_STABILITY_MARGIN = 0.5


def _constant(array) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


class RobotData:
    """The workspace of a robot's numeric quantities (Pinocchio Data of its two models): one per
    user, passed to the Robot's methods (``robot.create_data()``); a method given none makes one."""

    def __init__(self, robot: "Robot"):
        self.model = robot.pinocchio_model.createData()
        self.dynamics = robot._dynamics_model.createData()


class Robot:
    """A robot: its reduced Pinocchio model, actuation law and parameters; constant.

    Numeric quantities come from Pinocchio's compiled algorithms; ``symbolic`` holds the same
    quantities as CasADi Functions (built on first use).
    """

    def __init__(self, path: Path):
        d: RobotDescription = read_robot(path)
        n = d.base_model.nv
        self._set(path=d.path, folder=d.path.parent, name=d.name, description=d.description,
                  urdf_path=d.urdf_path, joint_names=list(d.joint_names),
                  locked_joints=MappingProxyType(dict(d.locked_joints)), n_joints=n, dt=d.dt, actuation=d.actuation,
                  n_states=n * (2 + d.actuation.extra_states_per_joint),
                  n_inputs=n * d.actuation.inputs_per_joint,
                  q_lower=_constant(d.base_model.lowerPositionLimit),
                  q_upper=_constant(d.base_model.upperPositionLimit),
                  effort_limit=_constant(d.base_model.effortLimit), q_start=_constant(d.q_start),
                  # the sections later stages read (MPC weights, study settings), as parsed
                  table=d.table,
                  # the URDF's model; the run-time parameters (defaults: as the file has it) act on it
                  base_model=d.base_model,
                  body_parameters=MappingProxyType({
                      "mass_scale": _constant(np.ones(n)), "inertia_scale": _constant(np.ones(n)),
                      "payload_mass": _constant(np.zeros(1)), "payload_com": _constant(np.zeros(3)),
                      "external_torque": _constant(np.zeros(n))}),
                  # True for a copy whose generated code differs from the file's
                  shape_variant=False)
        self._set_numeric_models()
        check_mpc(self)               # every method's MPC settings, checked once, here

    def __setattr__(self, name, value):
        raise AttributeError(f"a Robot is constant (setting {name!r}): make a variant with "
                             "with_changes, with_mpc or with_file_table")

    def _set(self, **fields) -> None:
        for key, value in fields.items():
            object.__setattr__(self, key, value)

    def _variant(self, model_changed: bool, **fields) -> "Robot":
        """A copy with ``fields`` replaced (robot_variants.py makes them); with ``model_changed``,
        its numeric and symbolic models are built anew."""
        other = copy.copy(self)
        other._set(**fields)
        if model_changed:
            other.__dict__.pop("symbolic", None)
            other._set_numeric_models()
        return other

    def _set_numeric_models(self) -> None:
        """``pinocchio_model``: the base model with the body parameters applied (as the symbolic
        model applies them), and the one the numeric dynamics use: gravity removed where the
        actuator compensates it."""
        body = self.body_parameters
        model = self.base_model.copy()
        for i in range(1, model.njoints):
            inertia = model.inertias[i]
            model.inertias[i] = pin.Inertia(inertia.mass * body["mass_scale"][i - 1], inertia.lever,
                                            inertia.inertia * body["inertia_scale"][i - 1])
        last = model.njoints - 1
        model.inertias[last] = model.inertias[last] + pin.Inertia(
            float(body["payload_mass"][0]), body["payload_com"].copy(), np.zeros((3, 3)))
        dynamics_model = model.copy()
        if self.actuation.gravity_compensated:
            dynamics_model.gravity = pin.Motion.Zero()
        self._set(pinocchio_model=model, _dynamics_model=dynamics_model)

    def create_data(self) -> RobotData:
        return RobotData(self)

    # --- variants (robot_variants.py) ----------------------------------------------------------

    def with_changes(self, mass_scale=None, inertia_scale=None, payload_mass=None, payload_com=None,
                     dt: float | None = None, external_torque=None, **parameters) -> "Robot":
        """A copy with its run-time parameters changed: see robot_variants.with_changes."""
        return robot_variants.with_changes(self, mass_scale, inertia_scale, payload_mass, payload_com,
                                           dt, external_torque, **parameters)

    def with_mpc(self, **settings) -> "Robot":
        """A copy whose MPC takes these ``[mpc]`` settings for every method: see
        robot_variants.with_mpc."""
        return robot_variants.with_mpc(self, **settings)

    def with_file_table(self, table: dict) -> "Robot":
        """A copy whose later stages read ``table`` as its parsed robot file (what each reads
        checked there): see robot_variants.with_file_table."""
        return robot_variants.with_file_table(self, table)

    # --- numeric quantities (Pinocchio) -----------------------------------------------------

    def _vector(self, value, size: int, what: str) -> np.ndarray:
        array = np.asarray(value, dtype=float)
        if array.shape != (size,):
            raise ValueError(f"{what} must have shape ({size},), got {array.shape}")
        return array

    def joints_outside_limits(self, q) -> list[str]:
        """The names of the joints whose finite entry of q is outside the URDF limits (a
        non-finite entry is not counted: callers report those as such)."""
        q = np.asarray(q, dtype=float)
        outside = np.isfinite(q) & ((q < self.q_lower) | (q > self.q_upper))
        return [self.joint_names[i] for i in np.flatnonzero(outside)]

    @property
    def kp(self) -> np.ndarray:
        """N*m/rad per joint: the impedance stiffness (impedance-controlled arms)."""
        return self._actuation_value("kp")

    @property
    def kd(self) -> np.ndarray:
        """N*m*s/rad per joint: the damping of the actuation model."""
        return self._actuation_value("kd")

    def _actuation_value(self, key: str) -> np.ndarray:
        if key not in self.actuation.values:
            raise AttributeError(f"the {self.actuation.name} model of {self.name} has no {key}; it has "
                                 f"{', '.join(self.actuation.values)}")
        return self.actuation.values[key].copy()

    def goal_problems(self, q_goal) -> list[str]:
        """Why a goal is refused, one phrase per joint beyond its limit by more than
        GOAL_TOLERANCE_RAD (empty: the goal is usable, after ``clamp_goal``)."""
        q = np.asarray(q_goal, dtype=float)
        problems = []
        for j in np.flatnonzero(np.isfinite(q) & ((q < self.q_lower - GOAL_TOLERANCE_RAD)
                                                  | (q > self.q_upper + GOAL_TOLERANCE_RAD))):
            side, limit = ("below its lower", self.q_lower[j]) if q[j] < self.q_lower[j] \
                else ("above its upper", self.q_upper[j])
            problems.append(f"q_goal[{j}] ({self.joint_names[j]}) = {q[j]:.6g} rad is {side} limit "
                            f"{limit:.6g} rad")
        return problems

    def clamp_goal(self, q_goal) -> np.ndarray:
        """The goal on the joint limits where it is outside them (within the tolerance)."""
        return np.clip(np.asarray(q_goal, dtype=float), self.q_lower, self.q_upper)

    def state_entry_name(self, i: int) -> str:
        """What entry i of the state is, e.g. 'qd of right_s1', 'p_plus of joint_2'."""
        n = self.n_joints
        kinds = ["qd", "q", *self.actuation.extra_state_names]
        return f"{kinds[i // n]} of {self.joint_names[i % n]}"

    def split_state(self, x):
        """(qd, q, z) views of a state vector."""
        x = self._vector(x, self.n_states, "state x")
        n = self.n_joints
        return x[:n], x[n:2 * n], x[2 * n:]

    def mass_matrix(self, q, data: RobotData | None = None) -> np.ndarray:
        q = self._vector(q, self.n_joints, "q")
        mass = pin.crba(self.pinocchio_model, (data or self.create_data()).model, q)
        return np.triu(mass) + np.triu(mass, 1).T

    def coriolis_matrix(self, q, qd, data: RobotData | None = None) -> np.ndarray:
        q = self._vector(q, self.n_joints, "q")
        qd = self._vector(qd, self.n_joints, "qd")
        return np.array(pin.computeCoriolisMatrix(self.pinocchio_model, (data or self.create_data()).model,
                                                  q, qd))

    def gravity(self, q, data: RobotData | None = None) -> np.ndarray:
        q = self._vector(q, self.n_joints, "q")
        return np.array(pin.computeGeneralizedGravity(self.pinocchio_model, (data or self.create_data()).model, q))

    def dynamics(self, x, u, torque_limit=None, added_torque=None,
                 data: RobotData | None = None) -> np.ndarray:
        """xdot = f(x, u), the continuous nonlinear model (Eq. 4 or Eq. 13). What the model leaves
        out of a real arm, for a plant: the actuator torque clamped at ``torque_limit`` (N*m per
        joint), and an ``added_torque`` (N*m per joint: damping, friction, a chamber stiffness).
        ``data``: the caller's workspace (a loop over steps passes one)."""
        qd, q, z = self.split_state(x)
        u = self._vector(u, self.n_inputs, "input u")
        tau = self.actuation.joint_torque(q, qd, z, u)
        if torque_limit is not None:
            tau = np.clip(tau, -torque_limit, torque_limit)
        tau = tau + self.body_parameters["external_torque"]
        if added_torque is not None:
            tau = tau + added_torque
        qdd = pin.aba(self._dynamics_model, (data or self.create_data()).dynamics, q, qd, tau)
        return np.concatenate([qdd, qd, self.actuation.actuator_rate(z, u)])

    def equilibrium(self, q=None) -> tuple[np.ndarray, np.ndarray]:
        """A state at rest at q (default: the start configuration) and the input that holds it."""
        q = self.q_start if q is None else self._vector(q, self.n_joints, "q")
        gravity = np.zeros(self.n_joints) if self.actuation.gravity_compensated else self.gravity(q)
        z, u = self.actuation.equilibrium(q, gravity)
        return np.concatenate([np.zeros(self.n_joints), q, z]), u

    def stiffest_rate(self, x=None, u=None) -> float:
        """Largest |eigenvalue| of the dynamics' Jacobian (central differences) at a state
        (default: the equilibrium at the start pose)."""
        if x is None:
            x, u = self.equilibrium()
        step = 1e-6 * np.maximum(1.0, np.abs(x))
        jac = np.empty((self.n_states, self.n_states))
        data = self.create_data()
        for k in range(self.n_states):
            dx = np.zeros(self.n_states)
            dx[k] = step[k]
            jac[:, k] = (self.dynamics(x + dx, u, data=data) - self.dynamics(x - dx, u, data=data)) / (2 * step[k])
        return float(np.max(np.abs(np.linalg.eigvals(jac))))

    def rk4_substeps(self) -> int:
        """RK4 steps per control period that simulate this robot accurately (the plant's, and the
        generated C example's)."""
        return max(4, math.ceil(self.dt * self.stiffest_rate() / RK4_STABILITY_MARGIN))

    @cached_property
    def symbolic(self):
        """The same model as CasADi Functions (see linmpc.codegen.symbolic.SymbolicModel)."""
        from .symbolic import SymbolicModel
        return SymbolicModel(self)

    def __repr__(self):
        return (f"Robot({self.name!r}, {self.actuation.name}, joints={self.joint_names}, "
                f"dt={self.dt:.6g} s)")


def load_robot(name_or_path: str | os.PathLike) -> Robot:
    """Load a robot by folder name under robots/, by folder path, or by robot.toml path."""
    return Robot(resolve_robot_file(name_or_path))
