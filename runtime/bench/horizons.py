"""The horizon scaling: a robot's step at longer horizons than its file's, each a copy of its
folder whose robot file says another horizon, and a straight-line fit of the step in N."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np

from linmpc.codegen.methods import method_names, methods_for
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.codegen.robot import Robot, load_robot

from .common import is_file_solver_row

# every `horizon = N` of the file: [mpc]'s and any method table's
HORIZON_LINE = re.compile(r"^(\s*horizon\s*=\s*)\d+", re.MULTILINE)
NAME_LINE = re.compile(r'^name\s*=\s*"[^"]*"', re.MULTILINE)


def horizon_name(robot: Robot, horizon: int) -> str:
    return f"{robot.name}_n{horizon}"


def horizon_problem(robot: Robot, horizon: int) -> str | None:
    """Why ``robot`` cannot take ``horizon`` (its held last inputs need more steps), or None."""
    held = max(MpcSettings.from_robot(robot, method).hold_last for method in methods_for(robot))
    if horizon <= held:
        return f"{robot.name} holds its last {held} inputs: a horizon of {horizon} steps is too short"
    return None


def horizon_robot(robot: Robot, horizon: int, parent: Path) -> Robot:
    """``robot`` at ``horizon`` steps: its folder copied (its URDF with it) into ``parent`` under
    ``horizon_name``, every horizon of its file set to ``horizon``."""
    problem = horizon_problem(robot, horizon)
    if problem:
        raise ValueError(problem)
    text = robot.path.read_text()
    text, count = HORIZON_LINE.subn(rf"\g<1>{horizon}", text)
    if count == 0:
        raise ValueError(f"{robot.path} names no horizon to change")
    text = NAME_LINE.sub(f'name = "{horizon_name(robot, horizon)}"', text, count=1)
    folder = parent / horizon_name(robot, horizon)
    shutil.copytree(robot.path.parent, folder, dirs_exist_ok=True)
    (folder / robot.path.name).write_text(text)
    return load_robot(folder)


def fit_horizons(rows: list[dict]) -> dict:
    """Per method, least squares of linmpc-c's median step (the file's solver) against the
    horizon N: t = a + slope N, with the largest residual."""
    fits = {}
    for method in method_names():
        points = sorted((r["horizon"], r["median_us"]) for r in rows
                        if r["method"] == method and is_file_solver_row(r))
        if len({n for n, _ in points}) < 2:
            continue
        n, t = np.array(points, dtype=float).T
        slope, intercept = np.polyfit(n, t, 1)
        fits[method] = {"slope_us_per_step": float(slope), "a_us": float(intercept),
                        "horizons": [int(h) for h in n], "median_us": [float(v) for v in t],
                        "max_residual_us": float(np.max(np.abs(t - (slope * n + intercept))))}
    return fits
