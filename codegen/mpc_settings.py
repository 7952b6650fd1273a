"""The MPC settings of one method, read from the robot file's [mpc] tables and checked (values;
codegen/robot.py checks the keys). No CasADi here: loading a robot checks them for every method."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .robot import RobotFileError, mpc_tables, mpc_weights
from .solvers import BACKENDS, SolverError, backend

FORMULATIONS = ("condensed", "sparse")
INPUT_BOUNDS = ("effort", "torque", "pressure", "none")
# The step's time budget when the robot file names none, as a fraction of the control period:
# what is left is the robot driver's (sensing, sending the command).
MAX_STEP_FRACTION = 0.8


@dataclass(frozen=True)
class MpcSettings:
    """The formulation of one method on one robot, read from the robot file."""

    horizon: int
    hold_last: int
    weights: dict[str, np.ndarray]        # per joint
    input_bounds: str
    formulation: str | None               # None: the method's default_formulation
    osqp_settings: dict = field(default_factory=dict)
    solver: str | None = None               # None: the first backend that can solve the QP
    # every backend's settings, [mpc.<solver>] (method's key by key) over its defaults, checked
    solver_settings: dict[str, dict] = field(default_factory=dict)
    instances: int = 2    # OSQP methods: the pool of static workspaces (controllers at once)
    max_step_s: float = float("inf")   # the step's time budget, s (from_robot: default 0.8 dt)
    # the form the Python oracle (OSQP's Python interface) solves; None: ``formulation``
    python_formulation: str | None = None

    @classmethod
    def from_robot(cls, robot, method: str, formulation: str | None = None) -> "MpcSettings":
        """``[mpc]`` of the robot file, with ``[mpc.<method>]`` overriding any key for one method."""
        where = f"{robot.path}: [mpc]"
        merged, _, solver_tables = mpc_tables(robot.path, robot.table, method)
        solver = merged.get("solver")
        if solver is not None:
            try:
                backend(solver)
            except SolverError as err:
                raise RobotFileError(f"{where} solver: {err}") from None
        horizon = merged.get("horizon")
        if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 2:
            raise RobotFileError(f"{where} horizon must be an integer >= 2, got {horizon!r}")
        hold_last = merged.get("hold_last", 0)
        if not isinstance(hold_last, int) or not 0 <= hold_last < horizon:
            raise RobotFileError(f"{where} hold_last must be an integer in [0, horizon), got {hold_last!r}")
        instances = merged.get("instances", 2)
        if not isinstance(instances, int) or isinstance(instances, bool) or not 1 <= instances <= 64:
            raise RobotFileError(f"{where} instances must be an integer in [1, 64], got {instances!r}")
        max_step_s = merged.get("max_step_s", MAX_STEP_FRACTION * robot.dt)
        if isinstance(max_step_s, bool) or not isinstance(max_step_s, (int, float)) or \
                not (np.isfinite(max_step_s) and max_step_s > 0):
            raise RobotFileError(f"{where} max_step_s must be a number of seconds > 0, got {max_step_s!r}")
        default_bounds = "pressure" if robot.actuation.name == "pneumatic" else "effort"
        bounds = merged.get("input_bounds", default_bounds)
        if bounds not in INPUT_BOUNDS:
            raise RobotFileError(f"{where} input_bounds must be one of {', '.join(INPUT_BOUNDS)}, got {bounds!r}")
        if bounds == "pressure" and robot.actuation.name != "pneumatic":
            raise RobotFileError(f"{where} input_bounds = 'pressure' needs a pneumatic robot")
        if bounds in ("effort", "torque") and robot.actuation.name != "impedance":
            raise RobotFileError(f"{where} input_bounds = {bounds!r} needs an impedance-controlled robot "
                             "(it bounds Kp (qdes - q) - Kd qd)")
        # None: the method's default (its Linearization class's), resolved where the QP is built
        formulation = formulation or merged.get("formulation")
        if formulation is not None and formulation not in FORMULATIONS:
            raise RobotFileError(f"{where} formulation must be one of {', '.join(FORMULATIONS)}, "
                             f"got {formulation!r}")
        python_formulation = merged.get("python_formulation")
        if python_formulation is not None and python_formulation not in FORMULATIONS:
            raise RobotFileError(f"{where} python_formulation must be one of {', '.join(FORMULATIONS)}, "
                                 f"got {python_formulation!r}")
        weights = mpc_weights(robot, method)
        # every backend's table is checked, whichever backend solves
        try:
            solver_settings = {name: BACKENDS[name].settings(values, f"{where} (method {method}) {name}")
                               for name, values in solver_tables.items()}
        except SolverError as err:
            raise RobotFileError(str(err)) from None
        return cls(horizon, hold_last, weights, bounds, formulation, solver_settings["osqp"],
                   solver, solver_settings, instances, float(max_step_s), python_formulation)
