"""Robots, the pipeline's first stage: a robot folder's parameter file (read by robot_file.py,
its [mpc] checked by mpc_settings.py) and the reduced Pinocchio model.

A robot folder ``robots/<name>/`` holds ``robot.toml`` (every parameter with its unit and source)
and, optionally, its own URDF. Adding a robot is adding a folder. See robots/README.md for the
file format.
"""
from __future__ import annotations

import copy
import math
import os
import re
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from .actuation import MODELS, ActuationModel
from .kinematic_tree import RigidBodyTree, UnsupportedModelError
from .mpc_settings import check_mpc, check_mpc_keys
from .robot_file import (FileReader, RobotFileError, example_robot_data_dir, read_robot_file,
                         resolve_robot_file)

MAX_DT = 1.0   # s
NAME_PATTERN = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
# A goal this close outside a joint limit is taken as on it (Python and the generated C alike):
# limits printed to a few digits, or rounded through another tool, must not make a goal invalid.
GOAL_TOLERANCE_RAD = 1e-5
# RK4 is stable for h*|lambda| < 2.78; staying at 0.5 keeps its error far below any MPC effect.
RK4_STABILITY_MARGIN = 0.5


class Robot:
    """A robot: its reduced Pinocchio model, actuation law and parameters (constant).

    Numeric quantities come from Pinocchio's compiled algorithms; ``symbolic`` holds the same
    quantities as CasADi Functions (built on first use).
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.folder = self.path.parent
        table = read_robot_file(self.path)
        r = FileReader(self.path, table)
        self.name = r.get("name", str)
        if not NAME_PATTERN.match(self.name):
            r.fail("name", f"'{self.name}' must match {NAME_PATTERN.pattern} (it names generated C)")
        self.description = r.get("description", str, default="", required=False)
        model_kind = r.get("model", str)
        if model_kind not in MODELS:
            r.fail("model", f"'{model_kind}' is not a known actuation model; known: {', '.join(MODELS)}")

        self.urdf_path = self._urdf_path(r)
        self.free_joints = r.get("joints.free", list)
        if not self.free_joints or not all(isinstance(j, str) for j in self.free_joints):
            r.fail("joints.free", "must be a non-empty list of joint names")
        locked = r.get("joints.locked", dict, default={}, required=False)
        self.pinocchio_model = self._reduced_model(r, locked)
        # rad: the joints the model holds fixed, at the file's angles
        self.locked_joints = {joint: float(np.atleast_1d(entry["value"])[0])
                              for joint, entry in locked.items()}
        self.n_joints = self.pinocchio_model.nv
        self.joint_names = list(self.free_joints)

        n = self.n_joints
        self.dt = float(r.quantity("parameters.dt", "s", None, allow_zero=False)[0])
        if self.dt > MAX_DT:
            r.fail("parameters.dt", f"is {self.dt} s; a control period above {MAX_DT} s is not a "
                                    "real-time controller (and the plant would take forever)")
        cls = MODELS[model_kind]
        values = {}
        for key, spec in cls.parameters.items():
            values[key] = r.quantity(f"parameters.{key}", spec.unit, n if spec.per_joint else None,
                                     allow_zero=spec.allow_zero)
        known = ["dt", *cls.parameters]
        for key in r.get("parameters", dict):
            if key not in known:   # most likely a misspelt name, whose value would be ignored
                r.fail(f"parameters.{key}", f"is not a parameter of the {model_kind} model; "
                                            f"known: {', '.join(known)}")
        self.actuation: ActuationModel = cls(values)
        if model_kind == "pneumatic" and np.any(values["p_min"] >= values["p_max"]):
            r.fail("parameters.p_min", "must be below parameters.p_max")
        self.n_states = n * (2 + cls.extra_states_per_joint)
        self.n_inputs = n * cls.inputs_per_joint

        self.q_lower = np.array(self.pinocchio_model.lowerPositionLimit)
        self.q_upper = np.array(self.pinocchio_model.upperPositionLimit)
        self.effort_limit = np.array(self.pinocchio_model.effortLimit)
        self.q_start = r.quantity("start.q", "rad", n, allow_zero=True, allow_negative=True)
        outside = self.joints_outside_limits(self.q_start)
        if outside:
            r.fail("start.q", f"is outside the URDF joint limits for {', '.join(outside)}")
        # Sections later stages read (MPC weights, study settings) are kept as parsed.
        self.table = table
        self._reader = r
        # The URDF's model; the run-time parameters (defaults: as the file has it) act on it.
        self.base_model = self.pinocchio_model
        self.body_parameters = {"mass_scale": np.ones(n), "inertia_scale": np.ones(n),
                                "payload_mass": np.zeros(1), "payload_com": np.zeros(3)}
        self._set_numeric_models()
        self.shape_variant = False   # True for a copy whose generated code differs from the file's
        check_mpc(self)               # every method's MPC settings, checked once, here

    # --- loading ---------------------------------------------------------------------------

    def _urdf_path(self, r: FileReader) -> Path:
        package = r.get("urdf.package", str, default=None, required=False)
        rel = r.get("urdf.path", str)
        base = example_robot_data_dir() if package == "example-robot-data" else self.folder
        if package not in (None, "example-robot-data"):
            r.fail("urdf.package", f"'{package}' is not supported; use 'example-robot-data' or omit it "
                                   "for a URDF inside the robot folder")
        path = (base / rel).resolve()
        if not path.is_file():
            r.fail("urdf.path", f"names a file that does not exist: {path}")
        return path

    def _reduced_model(self, r: FileReader, locked: dict) -> pin.Model:
        try:
            full = pin.buildModelFromUrdf(str(self.urdf_path))
        except Exception as err:  # Pinocchio raises plain RuntimeError/ValueError on bad XML
            raise RobotFileError(f"{self.path}: URDF {self.urdf_path} does not parse: {err}") from None
        names = list(full.names)
        for joint in self.free_joints:
            if joint not in names:
                r.fail("joints.free", f"names '{joint}', which is not a joint of {self.urdf_path.name}")
        if len(set(self.free_joints)) != len(self.free_joints):
            r.fail("joints.free", "lists a joint twice")
        q_ref = pin.neutral(full)
        for joint, entry in locked.items():
            if joint not in names:
                r.fail(f"joints.locked.{joint}", f"is not a joint of {self.urdf_path.name}")
            if joint in self.free_joints:
                r.fail(f"joints.locked.{joint}", "is also listed as free")
            value = r.quantity(f"joints.locked.{joint}", "rad", None, allow_zero=True, allow_negative=True)
            jmodel = full.joints[full.getJointId(joint)]
            if jmodel.nq != 1:
                r.fail(f"joints.locked.{joint}", "locks a joint with more than one coordinate")
            lower, upper = full.lowerPositionLimit[jmodel.idx_q], full.upperPositionLimit[jmodel.idx_q]
            if not lower <= value[0] <= upper:
                r.fail(f"joints.locked.{joint}",
                       f"is {value[0]:g} rad, outside the URDF joint limits [{lower:g}, {upper:g}]")
            q_ref[jmodel.idx_q] = value[0]
        lock_ids = [full.getJointId(nm) for nm in names[1:] if nm not in self.free_joints]
        reduced = pin.buildReducedModel(full, lock_ids, q_ref)
        order = [reduced.names[i] for i in range(1, reduced.njoints)]
        if order != list(self.free_joints):
            r.fail("joints.free", f"must list the joints in kinematic order: {', '.join(order)}")
        for i in range(1, reduced.njoints):
            if reduced.parents[i] != i - 1:
                r.fail("joints.free", "must form a serial chain (each joint the child of the previous)")
        try:
            RigidBodyTree.from_pinocchio(reduced)
        except UnsupportedModelError as err:
            raise RobotFileError(f"{self.path}: {err}") from None
        return reduced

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
        self.pinocchio_model = model
        self._data = model.createData()
        self._dynamics_model = model.copy()
        if self.actuation.gravity_compensated:
            self._dynamics_model.gravity = pin.Motion.Zero()
        self._dynamics_data = self._dynamics_model.createData()

    # --- variants ----------------------------------------------------------------------------

    def with_changes(self, mass_scale=None, inertia_scale=None, payload_mass=None, payload_com=None,
                     dt: float | None = None, **parameters) -> "Robot":
        """A copy with its run-time parameters changed (codegen/parameters.py): link masses and
        rotational inertias scaled (a number or one per link), a payload on the last link
        (kg, at payload_com in its frame, m), and/or actuation parameters replaced; or another
        control period ``dt`` (that one changes the generated code).

        A generated controller takes such a copy's parameters at run time (``Controller``);
        the robustness study gives the controller a copy while the plant keeps the original.
        """
        if dt is not None and not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive and finite, got {dt}")
        other = copy.copy(self)
        other.dt = self.dt if dt is None else float(dt)
        body = {key: value.copy() for key, value in self.body_parameters.items()}
        for key, value in (("mass_scale", mass_scale), ("inertia_scale", inertia_scale),
                           ("payload_mass", payload_mass), ("payload_com", payload_com)):
            if value is None:
                continue
            array = np.broadcast_to(np.asarray(value, dtype=float), body[key].shape).copy()
            if not np.all(np.isfinite(array)):
                raise ValueError(f"{key} must be finite, got {value}")
            if key in ("mass_scale", "inertia_scale") and np.any(array <= 0):
                raise ValueError(f"{key} must be positive, got {value}")
            if key == "payload_mass" and np.any(array < 0):
                raise ValueError(f"payload_mass must be non-negative, got {value}")
            body[key] = array
        other.body_parameters = body
        values = dict(self.actuation.values)
        for key, value in parameters.items():
            if key not in values:
                raise ValueError(f"'{key}' is not a parameter of the {self.actuation.name} model; "
                                 f"known: {', '.join(values)}")
            value = np.broadcast_to(np.asarray(value, dtype=float), values[key].shape).copy()
            if not np.all(np.isfinite(value)):
                raise ValueError(f"'{key}' must be finite, got {value}")
            values[key] = value
        other.actuation = type(self.actuation)(values)
        other.shape_variant = self.shape_variant or other.dt != self.dt
        other._set_numeric_models()
        other.__dict__.pop("symbolic", None)
        return other

    def with_mpc(self, **settings) -> "Robot":
        """A copy whose MPC takes these ``[mpc]`` settings (input_bounds, solver, ...) for every
        method: the method tables' own values for the same keys are dropped."""
        other = copy.copy(self)
        other.shape_variant = True
        other.table = copy.deepcopy(self.table)
        mpc = other.table.setdefault("mpc", {})
        mpc.update(settings)
        for table in mpc.values():
            if isinstance(table, dict):
                for key in settings:
                    table.pop(key, None)
        check_mpc_keys(self.path, mpc)
        return other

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

    def mass_matrix(self, q) -> np.ndarray:
        q = self._vector(q, self.n_joints, "q")
        mass = pin.crba(self.pinocchio_model, self._data, q)
        return np.triu(mass) + np.triu(mass, 1).T

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        q = self._vector(q, self.n_joints, "q")
        qd = self._vector(qd, self.n_joints, "qd")
        return np.array(pin.computeCoriolisMatrix(self.pinocchio_model, self._data, q, qd))

    def gravity(self, q) -> np.ndarray:
        q = self._vector(q, self.n_joints, "q")
        return np.array(pin.computeGeneralizedGravity(self.pinocchio_model, self._data, q))

    def dynamics(self, x, u, torque_limit=None, joint_damping=None) -> np.ndarray:
        """xdot = f(x, u), the continuous nonlinear model (Eq. 4 or Eq. 13). A real arm's limits,
        which the model leaves out, for a plant: the actuator torque clamped at ``torque_limit``
        (N*m per joint), and ``joint_damping`` (N*m*s/rad per joint) against the velocity."""
        qd, q, z = self.split_state(x)
        u = self._vector(u, self.n_inputs, "input u")
        tau = self.actuation.joint_torque(q, qd, z, u)
        if torque_limit is not None:
            tau = np.clip(tau, -torque_limit, torque_limit)
        if joint_damping is not None:
            tau = tau - joint_damping * qd
        qdd = pin.aba(self._dynamics_model, self._dynamics_data, q, qd, tau)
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
        for k in range(self.n_states):
            dx = np.zeros(self.n_states)
            dx[k] = step[k]
            jac[:, k] = (self.dynamics(x + dx, u) - self.dynamics(x - dx, u)) / (2 * step[k])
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
