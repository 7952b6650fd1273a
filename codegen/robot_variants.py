"""Variants of a Robot: new Robots that differ from it in run-time parameters, in the control
period, in MPC settings or in the parsed file the later stages read. The original never changes.
"""
from __future__ import annotations

import copy
import math
from types import MappingProxyType

import numpy as np

from .mpc_settings import check_mpc_keys


def with_changes(robot, mass_scale=None, inertia_scale=None, payload_mass=None, payload_com=None,
                 dt: float | None = None, external_torque=None, **parameters):
    """A copy with its run-time parameters changed (codegen/parameters.py): link masses and
    rotational inertias scaled (a number or one per link), a payload on the last link (kg, at
    payload_com in its frame, m), a constant ``external_torque`` on each joint (N*m, from outside
    the model), and/or actuation parameters replaced; or another control period ``dt`` (that one
    changes the generated code).

    A generated controller takes such a copy's parameters at run time (``Controller``); the
    robustness study gives the controller a copy while the plant keeps the original.
    """
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive and finite, got {dt}")
    body = dict(robot.body_parameters)
    for key, value in (("mass_scale", mass_scale), ("inertia_scale", inertia_scale),
                       ("payload_mass", payload_mass), ("payload_com", payload_com),
                       ("external_torque", external_torque)):
        if value is None:
            continue
        array = np.broadcast_to(np.asarray(value, dtype=float), body[key].shape).copy()
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{key} must be finite, got {value}")
        if key in ("mass_scale", "inertia_scale") and np.any(array <= 0):
            raise ValueError(f"{key} must be positive, got {value}")
        if key == "payload_mass" and np.any(array < 0):
            raise ValueError(f"payload_mass must be non-negative, got {value}")
        array.setflags(write=False)
        body[key] = array
    values = dict(robot.actuation.values)
    for key, value in parameters.items():
        if key not in values:
            raise ValueError(f"'{key}' is not a parameter of the {robot.actuation.name} model; "
                             f"known: {', '.join(values)}")
        value = np.broadcast_to(np.asarray(value, dtype=float), values[key].shape).copy()
        if not np.all(np.isfinite(value)):
            raise ValueError(f"'{key}' must be finite, got {value}")
        values[key] = value
    new_dt = robot.dt if dt is None else float(dt)
    return robot._variant(True, dt=new_dt, body_parameters=MappingProxyType(body),
                          actuation=type(robot.actuation)(values),
                          shape_variant=robot.shape_variant or new_dt != robot.dt)


def with_mpc(robot, **settings):
    """A copy whose MPC takes these ``[mpc]`` settings (input_bounds, solver, ...) for every
    method: the method tables' own values for the same keys are dropped."""
    table = copy.deepcopy(robot.table)
    mpc = table.setdefault("mpc", {})
    mpc.update(settings)
    for method_table in mpc.values():
        if isinstance(method_table, dict):
            for key in settings:
                method_table.pop(key, None)
    check_mpc_keys(robot.path, mpc)
    return robot._variant(False, table=table, shape_variant=True)


def with_file_table(robot, table: dict):
    """A copy whose later stages read ``table`` as its parsed robot file (its [mpc], solver and
    [studies] tables; the model stays the robot's). Each stage checks what it reads of it, as it
    does of a file's (MpcSettings.from_robot a method's settings, a study its table)."""
    return robot._variant(False, table=copy.deepcopy(table), shape_variant=True)
