"""The one closed-loop runner of the studies: an MPC controller against the nonlinear plant.

The controller sees only the plant's measured state, as it would on a robot, through the loop's
effects (runtime/loop_effects.py: sensor noise and quantization, a delay, a lag of the command);
the plant may be a different Robot than the controller's model (the robustness study). The run
starts at rest at ``q_start`` and steps the goal to ``q_goal`` at t = 0.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..controller import Controller
from ..loop_effects import LoopEffects
from ..plant import Plant
from .metrics import REACHED_DEG, WINDOW_S, StepMetrics, max_error_over_last, step_metrics

# A run stops early once a joint is this far from its goal: the loop has diverged, and
# simulating a spinning arm further only costs time.
DIVERGED_RAD = np.pi
# Long runs report progress this often (wall time).
PROGRESS_EVERY_S = 5.0


@dataclass
class ClosedLoopRun:
    """What one closed-loop step test recorded; sample k is the state at t[k], input u[k]."""

    robot: str
    method: str
    dt: float
    q_start: np.ndarray
    q_goal: np.ndarray
    t: np.ndarray             # (K+1,) s
    q: np.ndarray             # (K+1, n) rad
    qd: np.ndarray            # (K+1, n) rad/s
    z: np.ndarray             # (K+1, actuator states) Nightcrawler's chamber pressures, kPa
    u: np.ndarray             # (K, inputs) the inputs applied
    status: list[str]         # (K,) solver status of each step
    ok: np.ndarray            # (K,) False where the controller held its last safe input
    iterations: np.ndarray    # (K,) solver iterations
    step_time_s: np.ndarray   # (K,) each step's computation (StepResult.compute_s: the C step itself)
    diverged: bool            # stopped early: a joint went DIVERGED_RAD from its goal
    implementation: dict      # what ran the controller: {"backend": ..., "solver": ...}

    def metrics(self) -> StepMetrics:
        return step_metrics(self.t, self.q, self.q_start, self.q_goal)

    def reached(self, tolerance_deg: float = REACHED_DEG, window_s: float = WINDOW_S) -> bool:
        """Came to rest at the goal: not diverged, every joint within tolerance_deg of it over
        the last window_s of the run."""
        return not self.diverged and self.end_error_deg(window_s) <= tolerance_deg

    def end_error_deg(self, window_s: float = WINDOW_S) -> float:
        """The largest |q - q_goal| (deg) over the joints and the last window_s of the run."""
        return max_error_over_last(self.t, self.q, self.q_goal, window_s)

    def final_error_deg(self) -> np.ndarray:
        return np.rad2deg(np.abs(self.q_goal - self.q[-1]))

    def failures(self) -> int:
        return int(np.count_nonzero(~self.ok))

    def time_limited(self) -> int:
        """Steps that spent the C step's time budget and held the last input (among failures)."""
        return sum(status.startswith("time_limit") for status in self.status)


def run_closed_loop(controller: Controller, plant: Plant, q_start, q_goal, duration: float,
                    progress: Callable[[str], None] | None = None,
                    effects: LoopEffects = LoopEffects()) -> ClosedLoopRun:
    """Run ``controller`` against ``plant`` for ``duration`` s, from rest at q_start to q_goal,
    through the loop's ``effects``. The run records the true state and the input applied."""
    robot = plant.robot
    if controller.robot.dt != robot.dt:
        raise ValueError(f"controller runs at dt={controller.robot.dt} s but the plant at {robot.dt} s")
    n = robot.n_joints
    q_goal = np.asarray(q_goal, dtype=float)
    x, u_start = robot.equilibrium(q_start)
    loop = effects.loop(robot, u_start)
    controller.reset()
    steps = int(round(duration / robot.dt))
    states = [x]
    inputs, statuses, oks, iterations, times = [], [], [], [], []
    diverged = False
    label = f"{robot.name} {controller.method}"
    last_report = time.perf_counter()
    for k in range(steps):
        result = controller.step(loop.measure(x), q_goal)
        applied = loop.actuate(result.u)
        x = plant.step(x, applied)
        states.append(x)
        inputs.append(applied)
        statuses.append(result.status)
        oks.append(result.ok)
        iterations.append(result.iterations)
        times.append(result.compute_s)
        if not np.all(np.isfinite(x)) or np.max(np.abs(x[n:2 * n] - q_goal)) > DIVERGED_RAD:
            diverged = True
            break
        if progress is not None and time.perf_counter() - last_report > PROGRESS_EVERY_S:
            progress(f"  {label}: {100 * (k + 1) / steps:.0f}% of {duration:g} s simulated")
            last_report = time.perf_counter()
    states = np.array(states)
    return ClosedLoopRun(
        robot=robot.name, method=controller.method, dt=robot.dt,
        q_start=np.asarray(q_start, dtype=float).copy(), q_goal=q_goal.copy(),
        t=np.arange(len(states)) * robot.dt, q=states[:, n:2 * n], qd=states[:, :n], z=states[:, 2 * n:],
        u=np.array(inputs), status=statuses, ok=np.array(oks, dtype=bool),
        iterations=np.array(iterations), step_time_s=np.array(times), diverged=diverged,
        implementation=dict(controller.implementation))
