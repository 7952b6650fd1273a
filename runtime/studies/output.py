"""Writing study results: JSON with numpy arrays as lists and non-finite numbers as null.

Key convention of every study's JSON: a quantity with a unit carries it in its name (``dt_s``,
``q_rad``, ``rise_s``, ``overshoot_pct``, ``step_time_ms``); counts and names have none
(``horizon_steps`` counts steps); ``joint_names`` lists the joints.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def jsonable(value):
    """numpy to lists, non-finite floats to null (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [jsonable(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_json(path: Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(jsonable(data), indent=1))


def input_key(robot) -> str:
    """The JSON key of a robot's inputs, with their unit: ``input_rad`` (qdes) or ``input_kPa``."""
    units = sorted(set(robot.actuation.input_units))
    if len(units) != 1:
        raise ValueError(f"{robot.name}'s inputs have units {units}; expected one unit")
    return f"input_{units[0]}"
