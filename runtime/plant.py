"""The nonlinear plant: the robot's true continuous dynamics, integrated between control steps.

Fixed-step RK4 on Pinocchio's compiled ABA, with the input held over the control period (what a
zero-order-hold controller applies). The plant takes its own Robot, so a study can control a
plant whose parameters differ from the controller's model; ``real_limits`` adds what the model
leaves out of a real arm: the actuator torque clamped at the URDF's effort limits and the URDF's
joint damping; the option ``friction`` a smooth Stribeck friction in every joint (``Friction``),
``chamber-stiffness`` a stiffness that grows with a pneumatic arm's pressures (``ChamberStiffness``).
"""
from __future__ import annotations

import math

import numpy as np

from linmpc.codegen.robot import RK4_STABILITY_MARGIN, Robot


class PlantOptionError(ValueError):
    """A plant asked for an option it does not have; the message names those it has."""


class SimulatedPlant:
    """What a closed loop steps: ``robot``, ``substeps`` per control period, and ``step``."""

    robot: Robot
    # what the plant can add to the robot's model, by option name: what it adds
    OPTIONS: dict[str, str] = {}
    name: str

    # the options that take a magnitude (``name=value``), by name: its unit
    MAGNITUDES: dict[str, str] = {}

    @staticmethod
    def _parts(option: str) -> tuple[str, str | None]:
        """(name, the magnitude's text or None) of ``name`` or ``name=magnitude``."""
        name, given, value = option.partition("=")
        return name, value if given else None

    @classmethod
    def checked_options(cls, options) -> tuple[str, ...]:
        """``options`` without repeats, each one of OPTIONS, ``name=value`` for those with a
        magnitude (a number >= 0), else PlantOptionError."""
        options = tuple(dict.fromkeys(options))
        unknown = [option for option in options if cls._parts(option)[0] not in cls.OPTIONS]
        if unknown:
            raise PlantOptionError(f"the {cls.name} plant has no option {', '.join(map(repr, unknown))}; "
                                   f"its options: {', '.join(cls.OPTIONS) or 'none'}")
        for option in options:
            name, value = cls._parts(option)
            if value is None:
                continue
            if name not in cls.MAGNITUDES:
                raise PlantOptionError(f"the {cls.name} plant's option {name!r} takes no magnitude, got {option!r}")
            try:
                magnitude = float(value)
            except ValueError:
                magnitude = float("nan")
            if not (np.isfinite(magnitude) and magnitude >= 0):
                raise PlantOptionError(f"{option!r}: the magnitude of {name} ({cls.MAGNITUDES[name]}) "
                                       "must be a number >= 0")
        return options

    def option_magnitude(self, name: str) -> float | None:
        """The magnitude given with option ``name`` (1 if it has none), None if it is off."""
        for option in self.options:
            key, value = self._parts(option)
            if key == name:
                return 1.0 if value is None else float(value)
        return None

    def step(self, x, u) -> np.ndarray:
        raise NotImplementedError

    def simulate(self, x0, inputs) -> np.ndarray:
        """States x_0 .. x_N under the inputs u_0 .. u_{N-1} (one row each)."""
        inputs = np.atleast_2d(np.asarray(inputs, dtype=float))
        states = np.empty((inputs.shape[0] + 1, self.robot.n_states))
        states[0] = x0
        for k, u in enumerate(inputs):
            states[k + 1] = self.step(states[k], u)
        return states


class Friction:
    """Joint friction, smooth Stribeck (N*m per joint):

        tau_f(qd) = -(F_c + (F_s - F_c) exp(-(qd / v_s)^2)) tanh(qd / v_e)

    F_c, the Coulomb level: the URDF's <dynamics friction> where it gives one, else
    COULOMB_FRACTION of the joint's effort limit (our figure: no source gives Baxter's or
    Nightcrawler's; harmonic-drive joints lose a few per cent of their rated torque to it);
    F_s = STATIC_RATIO F_c the breakaway level, v_s the Stribeck velocity, v_e the smoothing
    velocity that makes the law continuous (a plant's RK4 needs that; it also sets how stiff the
    law is near rest, so the plant takes more substeps with it)."""

    COULOMB_FRACTION = 0.02
    STATIC_RATIO = 1.5
    STRIBECK_VELOCITY = 0.05     # rad/s
    SMOOTHING_VELOCITY = 0.02    # rad/s

    def __init__(self, robot: Robot, scale: float = 1.0):
        urdf = np.asarray(robot.pinocchio_model.friction, dtype=float)
        self.coulomb = scale * np.where(urdf > 0, urdf, self.COULOMB_FRACTION * robot.effort_limit)
        self.static = self.STATIC_RATIO * self.coulomb

    def torque(self, qd) -> np.ndarray:
        level = self.coulomb + (self.static - self.coulomb) * np.exp(-(qd / self.STRIBECK_VELOCITY) ** 2)
        return -level * np.tanh(qd / self.SMOOTHING_VELOCITY)

    def stiffest_rate(self, robot: Robot) -> float:
        """The law's steepest slope (at rest, F_s / v_e) over the arm's smallest inertia at the
        start pose, 1/s: what RK4's step must resolve."""
        inertia = float(np.min(np.linalg.eigvalsh(robot.mass_matrix(robot.q_start))))
        return float(np.max(self.static)) / self.SMOOTHING_VELOCITY / inertia


def _friction_option() -> str:
    return ("smooth Stribeck joint friction (friction=SCALE: times this level): Coulomb the URDF's "
            f"<dynamics friction>, else {100 * Friction.COULOMB_FRACTION:g} % of the effort limit; "
            f"static {Friction.STATIC_RATIO:g} x Coulomb below {Friction.STRIBECK_VELOCITY:g} rad/s")


class ChamberStiffness:
    """A joint stiffness that grows with the chambers' pressures, N*m per joint:

        tau_k = -c q (gamma+ p+ + gamma- p-),

    a bellows' moment arm that shrinks as the chamber extends, gamma+(q) = gamma+ (1 - c q) and
    gamma-(q) = gamma- (1 + c q), where the model's gamma are constant (paper Eq. 10); the
    co-contraction of both chambers stiffens the joint, as on antagonistic pneumatic arms. c in
    1/rad (our figure: no source gives Nightcrawler's; 0.25 1/rad adds about half of joint 1's
    Ks at the centred pressures). Only an actuation with chambers (``chamber_torque_sum``) has it."""

    @staticmethod
    def applies(robot: Robot) -> bool:
        return robot.actuation.chambers

    def __init__(self, robot: Robot, per_rad: float):
        if not self.applies(robot):
            raise PlantOptionError(f"chamber-stiffness: {robot.name}'s {robot.actuation.name} actuation "
                                   "has no pressure chambers")
        self.robot, self.per_rad = robot, per_rad

    def torque(self, x) -> np.ndarray:
        n = self.robot.n_joints
        return -self.per_rad * x[n:2 * n] * self.robot.actuation.chamber_torque_sum(x[2 * n:])

    def stiffest_rate(self, robot: Robot) -> float:
        """sqrt(the largest stiffness it adds, both chambers at their highest pressure, over the
        arm's smallest inertia at the start pose), 1/s: the oscillation RK4's step must resolve."""
        highest = np.broadcast_to(robot.actuation.values[robot.actuation.input_limits[1]], (robot.n_joints,))
        pressures = np.tile(highest, robot.actuation.extra_states_per_joint)
        added = self.per_rad * robot.actuation.chamber_torque_sum(pressures)
        inertia = float(np.min(np.linalg.eigvalsh(robot.mass_matrix(robot.q_start))))
        return math.sqrt(float(np.max(added)) / inertia)


class Plant(SimulatedPlant):
    """Simulates ``robot`` one control period (``robot.dt``) at a time."""

    name = "linmpc"
    OPTIONS = {"friction": _friction_option(),
               "chamber-stiffness": "a pneumatic arm's stiffness growing with its pressures "
                                    "(chamber-stiffness=C, 1/rad: -C q (gamma+ p+ + gamma- p-))"}
    MAGNITUDES = {"friction": "x the default level", "chamber-stiffness": "1/rad"}

    def __init__(self, robot: Robot, substeps: int | None = None, real_limits: bool = False,
                 options: tuple[str, ...] = ()):
        self.options = self.checked_options(options)
        self.robot = robot
        self.data = robot.create_data()      # the plant's own workspace
        self.real_limits = real_limits
        self._limits = {"torque_limit": robot.effort_limit} if real_limits else {}
        self.joint_damping = np.array(robot.pinocchio_model.damping) if real_limits else None
        scale = self.option_magnitude("friction")
        self.friction = Friction(robot, scale) if scale else None
        per_rad = self.option_magnitude("chamber-stiffness")
        self.chamber_stiffness = ChamberStiffness(robot, per_rad) if per_rad else None
        if substeps is None:
            substeps = robot.rk4_substeps()
            for added in (self.friction, self.chamber_stiffness):
                if added is not None:
                    substeps = max(substeps, math.ceil(robot.dt * added.stiffest_rate(robot)
                                                       / RK4_STABILITY_MARGIN))
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        self.substeps = int(substeps)
        self.h = robot.dt / self.substeps

    def dynamics(self, x, u) -> np.ndarray:
        """xdot of the plant: the robot's dynamics, with the real limits (the effort clamp, the
        URDF's damping), friction and chamber stiffness if the plant has them."""
        qd = x[:self.robot.n_joints]
        added = [torque for torque in (
            None if self.joint_damping is None else -self.joint_damping * qd,
            None if self.friction is None else self.friction.torque(qd),
            None if self.chamber_stiffness is None else self.chamber_stiffness.torque(x))
            if torque is not None]
        return self.robot.dynamics(x, u, **self._limits, added_torque=sum(added) if added else None,
                                   data=self.data)

    def step(self, x, u) -> np.ndarray:
        """State after one control period with input u held."""
        f = self.dynamics
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        h = self.h
        for _ in range(self.substeps):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x
