"""The MPC settings of one method, read from the robot file's [mpc] tables and checked: the only
reader of [mpc] (its keys, its values; each solver backend checks its own table's). No CasADi
here: loading a robot checks them for every method (``check_mpc``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .methods import method_names
from .robot_file import RobotFileError, unknown_keys
from .solvers import BACKENDS, SolverError, backend

# [mpc] and its method tables: these settings, the weights table and a table per solver backend.
MPC_SETTINGS = ("horizon", "hold_last", "input_bounds", "formulation", "python_formulation", "solver",
                "instances", "max_step_s", "end_effector")
WEIGHT_NAMES = ("tracking", "velocity", "input_rate", "terminal_velocity")
FORMULATIONS = ("condensed", "sparse")
# the Python oracle's form where the robot file names neither formulation nor python_formulation
ORACLE_FORMULATION = "condensed"
INPUT_BOUNDS = ("effort", "torque", "pressure", "none")
# The step's time budget when the robot file names none, as a fraction of the control period:
# what is left is the robot driver's (sensing, sending the command).
MAX_STEP_FRACTION = 0.8


def check_mpc_keys(path: Path, mpc: dict) -> None:
    """Every key of [mpc], its method tables, weights and solver tables is one linmpc reads."""
    if not isinstance(mpc, dict):
        raise RobotFileError(f"{path}: 'mpc' must be a table ([mpc]), not {type(mpc).__name__}")
    methods, solvers = method_names(), list(BACKENDS)

    def check(section: str, table: dict, method_tables: bool):
        tables = ["weights", *solvers, *(methods if method_tables else [])]
        unknown_keys(path, section, table, [*MPC_SETTINGS, *tables])
        for key in tables:
            if key in table and not isinstance(table[key], dict):
                raise RobotFileError(f"{path}: [{section}] '{key}' must be a table ([{section}.{key}])")
        unknown_keys(path, f"{section}.weights", table.get("weights", {}), WEIGHT_NAMES)
        for method in methods if method_tables else ():
            if method in table:
                check(f"{section}.{method}", table[method], False)

    check("mpc", mpc, True)


def mpc_tables(path: Path, table: dict, method: str) -> tuple[dict, dict, dict]:
    """``[mpc]`` as one method sees it: (settings, weights, solver tables), ``[mpc.<method>]``
    overriding the common keys, and the weights and each solver's table key by key."""
    mpc = table.get("mpc")
    if not isinstance(mpc, dict):
        raise RobotFileError(f"{path}: has no [mpc] section (horizon, weights, ...)")
    override = mpc.get(method, {})
    settings = {k: v for k, v in mpc.items() if k in MPC_SETTINGS}
    settings.update({k: v for k, v in override.items() if k in MPC_SETTINGS})
    weights = {**mpc.get("weights", {}), **override.get("weights", {})}
    solver_tables = {name: {**mpc.get(name, {}), **override.get(name, {})} for name in BACKENDS}
    return settings, weights, solver_tables


def mpc_weights(robot, method: str) -> dict[str, np.ndarray]:
    """The method's MPC weights per joint (a number in the file applies to every joint)."""
    where = f"{robot.path}: [mpc]"
    _, table, _ = mpc_tables(robot.path, robot.table, method)
    weights = {}
    for name in WEIGHT_NAMES:
        value = table.get(name, 0.0)
        array = np.broadcast_to(np.asarray(value, dtype=float), (robot.n_joints,)).copy() \
            if np.ndim(value) == 0 else np.asarray(value, dtype=float)
        if array.shape != (robot.n_joints,) or not np.all(np.isfinite(array)) or np.any(array < 0):
            raise RobotFileError(f"{where} weights.{name} must be a non-negative number or "
                                 f"{robot.n_joints} of them, got {value!r}")
        weights[name] = array
    if not np.any(weights["tracking"] > 0):
        raise RobotFileError(f"{where} weights.tracking must be positive for some joint")
    return weights


@dataclass(frozen=True)
class MpcSettings:
    """The formulation of one method on one robot, read from the robot file."""

    horizon: int
    hold_last: int
    weights: dict[str, np.ndarray]        # per joint
    input_bounds: str
    formulation: str | None               # None: chosen where the QP is built (build_problem)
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
        # None: resolved where the QP is built (build_problem: a named solver's form, else the fastest)
        formulation = formulation or merged.get("formulation")
        if formulation is not None and formulation not in FORMULATIONS:
            raise RobotFileError(f"{where} formulation must be one of {', '.join(FORMULATIONS)}, "
                             f"got {formulation!r}")
        python_formulation = merged.get("python_formulation")
        if python_formulation is not None and python_formulation not in FORMULATIONS:
            raise RobotFileError(f"{where} python_formulation must be one of {', '.join(FORMULATIONS)}, "
                                 f"got {python_formulation!r}")
        if python_formulation is None and formulation is None:
            # the generated code's form is chosen where the QP is built (the fastest); the
            # oracle's is the one OSQP's Python interface converges on in a few iterations
            python_formulation = ORACLE_FORMULATION
        weights = mpc_weights(robot, method)
        # every backend's table is checked, whichever backend solves
        try:
            solver_settings = {name: BACKENDS[name].settings(values, f"{where} (method {method}) {name}")
                               for name, values in solver_tables.items()}
        except SolverError as err:
            raise RobotFileError(str(err)) from None
        return cls(horizon, hold_last, weights, bounds, formulation, solver_settings["osqp"],
                   solver, solver_settings, instances, float(max_step_s), python_formulation)


def check_mpc(robot) -> None:
    """The robot file's [mpc]: its keys, and every method's settings read from it."""
    if "mpc" in robot.table:
        check_mpc_keys(robot.path, robot.table["mpc"])
        for method in method_names():
            MpcSettings.from_robot(robot, method)
