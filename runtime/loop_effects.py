"""What sits between the controller and the arm on a robot and a simulation leaves out: the
sensors (noise, encoder quantization) and the way to the actuators (a delay of whole control
periods, a first-order lag of the command). A closed loop (studies/closed_loop.py) runs its
controller through them; each run has its own ``EffectLoop``, so the effects' state (the delayed
inputs, the lagged command, the noise's generator) starts afresh.

The magnitudes are parameters with units; ``EFFECTS`` names each, with the magnitudes the
mismatch sweep (studies/mismatch.py) tries and where they come from.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np

from linmpc.codegen.robot import Robot

from .plant import ChamberStiffness


@dataclass(frozen=True)
class LoopEffects:
    """The effects of one closed loop (all zero: the ideal loop)."""

    delay_periods: int = 0          # control periods between a measurement and its input acting
    input_lag_s: float = 0.0        # time constant of a first-order lag on the applied command, s
    noise_q_deg: float = 0.0        # standard deviation of white noise on each measured joint angle, deg
    quantization_q_deg: float = 0.0  # the joint encoders' resolution, deg (0: none)
    noise_actuator: float = 0.0     # standard deviation of white noise on each measured actuator state
                                    # (Nightcrawler's chamber pressures, kPa)
    seed: int = 0                   # the noise's generator

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"loop effect {f.name} must be finite and >= 0, got {value}")
        if int(self.delay_periods) != self.delay_periods:
            raise ValueError(f"delay_periods must be a whole number of periods, got {self.delay_periods}")

    def loop(self, robot: Robot, u_start) -> "EffectLoop":
        return EffectLoop(self, robot, u_start)


class EffectLoop:
    """One run's effects: ``measure`` what the sensors report of the true state, ``actuate``
    what reaches the arm of the controller's input."""

    def __init__(self, effects: LoopEffects, robot: Robot, u_start):
        self.effects, self.robot = effects, robot
        self.rng = np.random.default_rng(effects.seed)
        u_start = np.asarray(u_start, dtype=float)
        self.pending = deque([u_start.copy() for _ in range(int(effects.delay_periods))])
        self.applied = u_start.copy()
        self.lag = 1.0 - np.exp(-robot.dt / effects.input_lag_s) if effects.input_lag_s > 0 else 1.0

    def measure(self, x) -> np.ndarray:
        e, n = self.effects, self.robot.n_joints
        if e.noise_q_deg == 0 and e.quantization_q_deg == 0 and e.noise_actuator == 0:
            return x
        x = np.array(x, dtype=float)
        q = x[n:2 * n] + np.deg2rad(e.noise_q_deg) * self.rng.standard_normal(n)
        if e.quantization_q_deg > 0:
            step = np.deg2rad(e.quantization_q_deg)
            q = step * np.round(q / step)
        x[n:2 * n] = q
        x[2 * n:] += e.noise_actuator * self.rng.standard_normal(x.size - 2 * n)
        return x

    def actuate(self, u) -> np.ndarray:
        """The input acting over this period: the one ``delay_periods`` steps ago, through the lag
        (held over the period: the lag's discrete step at the control rate)."""
        u = np.asarray(u, dtype=float)
        if self.pending:
            self.pending.append(u.copy())
            u = self.pending.popleft()
        self.applied = u.copy() if self.lag == 1.0 else self.applied + self.lag * (u - self.applied)
        return self.applied


# How an effect's magnitude enters a run: a LoopEffects field, an option of linmpc's plant
# (``name=magnitude``), a run-time parameter of the plant's robot only (Robot.with_changes), or
# a factor on the plant robot's actuation gains (its actuation's ``gains``: Kp and Kd, gamma).
LOOP, PLANT_OPTION, PLANT_CHANGE, ACTUATION_SCALE = "loop", "plant option", "plant change", "actuation scale"


@dataclass(frozen=True)
class Effect:
    """A mismatch the sweep varies: its name, unit, the magnitudes it tries (the first: none),
    where they come from, where a magnitude goes (``enters``: LOOP, PLANT_OPTION, PLANT_CHANGE
    or ACTUATION_SCALE; ``targets``: the fields, option or parameters it sets, default the name)
    and which robots it applies to."""

    name: str
    unit: str
    magnitudes: tuple[float, ...]
    source: str
    enters: str = LOOP
    targets: tuple[str, ...] = ()
    applies: Callable[[Robot], bool] = field(default=lambda robot: True, compare=False)

    @property
    def keys(self) -> tuple[str, ...]:
        return self.targets or (self.name,)


EFFECTS = (
    Effect("friction", "x the plant's default level", (0.0, 1.0, 2.0, 4.0),
           "linmpc's plant's Stribeck friction (runtime/plant.py: Coulomb the URDF's, else 2 % of "
           "the effort limit) scaled; our figures, no source gives Baxter's or Nightcrawler's",
           PLANT_OPTION),
    Effect("delay_periods", "control periods", (0, 1, 2, 3),
           "one period is the usual sense-compute-actuate pipeline of a driver; the paper does "
           "not state its lab's"),
    Effect("input_lag_s", "s", (0.0, 0.01, 0.03, 0.06),
           "a valve and hose's pressure lag (tens of ms for pneumatic muscles of this size) or an "
           "impedance controller's bandwidth (a 30 ms lag is about 5 Hz); our figures"),
    Effect("noise_q_deg", "deg", (0.0, 0.02, 0.05, 0.2),
           "encoder noise after filtering; our figures"),
    Effect("quantization_q_deg", "deg", (0.0, 0.022, 0.09, 0.35),
           "14-, 12- and 10-bit encoders (360 deg / 2^bits)"),
    Effect("noise_pressure_kpa", "kPa", (0.0, 0.5, 2.0, 5.0),
           "white noise on each measured chamber pressure: 0.1-1 % of a 400-700 kPa transducer's "
           "full scale; our figures", targets=("noise_actuator",), applies=ChamberStiffness.applies),
    Effect("chamber_stiffness", "1/rad", (0.0, 0.1, 0.25, 0.5),
           "a bellows' moment arm shrinking as it extends, so the chambers' pressures stiffen the "
           "joint (runtime/plant.py's ChamberStiffness); pneumatic arms only; our figures",
           PLANT_OPTION, ("chamber-stiffness",), applies=ChamberStiffness.applies),
    Effect("actuation_error", "x the model's actuation gains, the plant only", (1.0, 0.9, 0.75, 0.5),
           "the gains the input acts through as the arm has them: an impedance controller's Kp "
           "and Kd as delivered, a chamber's torque per pressure off its fit; our figures",
           ACTUATION_SCALE, applies=lambda robot: bool(robot.actuation.gains)),
    Effect("mass_error", "x the model's link masses and inertias, the plant only", (1.0, 1.3, 1.6, 2.0),
           "the paper's robustness study perturbs the model's masses and inertias by up to 2x "
           "(Sec. VII); here the plant's", PLANT_CHANGE, ("mass_scale", "inertia_scale")),
)
EFFECTS_BY_NAME = {effect.name: effect for effect in EFFECTS}
