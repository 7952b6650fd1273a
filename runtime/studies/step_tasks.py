"""One closed-loop step test as a task: a pure function of (robot, method, run-time parameters,
test) that returns its metrics, so tuning trials, Monte Carlo sweeps and step-test batches can run
anywhere joblib sends them (runtime/parallel.py) and give the same numbers.

A task names its robot by the robot file's path; each process (or thread) loads the robot and
builds each method's Controller once, over the already generated library (``generate=False``:
``ensure_generated`` is called in the parent before dispatching, so workers never race to
generate), and sets the task's parameters, the robot file's values with the task's changes, at
every task. The plant (a PlantChoice) simulates the robot as its file has it, or with the task's
``plant_changes`` (a mismatch in the plant only), through the task's loop effects.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from linmpc.codegen.robot import Robot, load_robot

from ..compiled import default_folder, folder_fits
from ..controller import Controller
from ..loop_effects import LoopEffects
from ..plant import SimulatedPlant
from ..plants import PlantChoice
from .closed_loop import run_closed_loop
from .metrics import step_score
from .study_settings import StepTest


@dataclass(frozen=True)
class StepTask:
    robot_file: str                 # the robot file's path
    method: str
    start_rad: tuple[float, ...]
    goal_rad: tuple[float, ...]
    duration_s: float
    # the controller's run-time parameters that differ from the robot file's, by name
    # (weight_tracking, mass_scale, kd, payload_mass, ...; codegen/parameters.py)
    params: dict = field(default_factory=dict)
    plant: PlantChoice = PlantChoice()
    # the plant robot's run-time parameters that differ from the file's ((name, values) pairs)
    plant_changes: tuple = ()
    effects: LoopEffects = LoopEffects()


def step_tasks(robot: Robot, method: str, tests: list[StepTest], duration_s: float,
               params: dict | None = None, plant: PlantChoice = PlantChoice(),
               plant_changes: dict | None = None, effects: LoopEffects = LoopEffects()) -> list[StepTask]:
    """One task per test, every one with the same parameters. A task names its robot by its file,
    so ``robot`` must be the robot as its file has it (not a ``with_mpc`` or ``with_changes``
    copy: put a copy's run-time parameters in ``params``)."""
    if robot.shape_variant:
        raise ValueError(f"{robot.name}: a copy with other MPC settings or dt cannot be sent as a task "
                         "(a task loads the robot file); change the file instead")
    params = {name: np.asarray(value, dtype=float).tolist() for name, value in (params or {}).items()}
    return [StepTask(str(robot.path), method, tuple(test.start.tolist()), tuple(test.goal.tolist()),
                     float(duration_s), params, plant,
                     tuple((name, tuple(np.atleast_1d(np.asarray(value, dtype=float)).tolist()))
                           for name, value in sorted((plant_changes or {}).items())), effects)
            for test in tests]


def ensure_generated(robot: Robot) -> None:
    """Generate and build the robot's folder here, once, if it does not fit the robot file."""
    if not folder_fits(robot, default_folder(robot)):
        Controller(robot, "ct")     # generates every method's library (a line on stderr says so)


_local = threading.local()


def _worker_state(robot_file: str, method: str, plant: PlantChoice,
                  plant_changes: tuple) -> tuple[Controller, SimulatedPlant]:
    """This thread's Controller and plant for (robot file, method, plant, its changes), built once."""
    cache = _local.__dict__.setdefault("cache", {})
    key = (robot_file, method, plant, plant_changes)
    if key not in cache:
        robot = load_robot(robot_file)
        plant_robot = robot.with_changes(**{name: np.array(value) for name, value in plant_changes})
        cache[key] = (Controller(robot, method, generate=False), plant.make(plant_robot))
    return cache[key]


def run_step_task(task: StepTask) -> dict:
    """The task's closed loop and its metrics: the tuning score (s), Table I's metrics per joint,
    the largest error over the run's last 0.2 s, whether it diverged, the held steps."""
    controller, plant = _worker_state(task.robot_file, task.method, task.plant, task.plant_changes)
    controller.set_params(**task.params)
    run = run_closed_loop(controller, plant, np.array(task.start_rad), np.array(task.goal_rad),
                          task.duration_s, effects=task.effects)
    held = run.failures()
    metrics = run.metrics().as_dict()
    return {"score_s": step_score(run.t, run.q, run.q_start, run.q_goal, task.duration_s, held,
                                  run.diverged),
            **{name: value.tolist() for name, value in metrics.items()},
            "end_error_deg": run.end_error_deg(), "reached": run.reached(),
            "final_error_deg": float(np.max(run.final_error_deg())),
            "diverged": run.diverged, "held_steps": held, "control_steps": len(run.status)}
