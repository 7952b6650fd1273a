"""What shapes a robot's generated code: the key a generated folder is reused on.

A folder stays usable while these fields are equal: the robot's structure (joints, limits, start
pose, dt, the URDF's bodies as the code embeds them), the actuation model and which of its
parameters are zero, each method's MPC settings that decide the code (horizon, hold, formulation,
bounds, solver and its settings, which weights are zero), the generator (its Python code without
comments or docstrings, its templates) and the tools. The values a controller takes at run time
(weights, Kp, Kd, scale factors, payload: codegen/parameters.py) are not part of it: the runtime
sets them, within the ranges the folder's manifest records. As acados does when it reuses
generated code, a mismatch lists the fields that differ.
"""
from __future__ import annotations

import ast
import functools
import hashlib
import importlib.metadata
import json
from pathlib import Path

import numpy as np

from .mpc_settings import mpc_tables, mpc_weights
from .paths import CODEGEN_DIR, MANIFEST, TEMPLATES_DIR
from .solvers import BACKENDS
from .solvers.daqp import DAQP_VERSION

# Templates of programs beside the library (example, fuzz driver, benchmark, real-time loop): a
# change to them does not change the controller.
PROGRAM_TEMPLATES = ("example_main.c.j2", "fuzz_main.c.j2", "bench_main.c.j2", "rt_main.c.j2")


def _digest(data) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def _code_without_comments(path: Path) -> str:
    """A Python file's syntax tree without docstrings: what it does, not what it says."""
    stat = path.stat()
    return _parsed_without_comments(path, stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=None)
def _parsed_without_comments(path: Path, mtime_ns: int, size: int) -> str:
    """``_code_without_comments`` once per version of the file (parsing all of codegen is slow
    next to a reuse check, and every folder checked or generated needs it)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                and isinstance(getattr(body[0], "value", None), ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def generator_digest() -> str:
    """The code generator: codegen's Python (comments and docstrings aside) and the library's
    templates."""
    parts = {}
    for path in sorted(CODEGEN_DIR.rglob("*.py")):
        if "__pycache__" not in path.parts:
            parts[path.relative_to(CODEGEN_DIR).as_posix()] = _code_without_comments(path)
    for path in sorted(TEMPLATES_DIR.glob("*.j2")):
        if path.name not in PROGRAM_TEMPLATES:
            parts[path.name] = path.read_text()
    return _digest(parts)


def _bodies(robot) -> str:
    """The URDF's bodies as the code embeds them: placements, axes, inertias of the base model."""
    model = robot.base_model
    values = [np.array(model.gravity.linear).tolist()]
    for i in range(1, model.njoints):
        inertia = model.inertias[i]
        values.append([np.array(model.jointPlacements[i].homogeneous).ravel().tolist(),
                       float(inertia.mass), np.array(inertia.lever).tolist(),
                       np.array(inertia.inertia).ravel().tolist()])
    return _digest(values)


def code_shape(robot, methods) -> dict:
    """The fields that decide the generated code of these methods on this robot."""
    act = robot.actuation
    method_fields = {}
    for method in methods if "mpc" in robot.table else ():   # problems made by hand need none
        # the file's settings as given (a default is the generator's, in its digest)
        settings, _, solver_tables = mpc_tables(robot.path, robot.table, method)
        method_fields[method] = {
            # python_formulation is the Python oracle's alone: it shapes no generated code
            **{key: value for key, value in settings.items() if key != "python_formulation"},
            "solver_settings": {name: BACKENDS[name].settings(values, f"{robot.path}: [mpc] {name}")
                                for name, values in solver_tables.items()},
            "weights_nonzero": {k: (v > 0).tolist() for k, v in mpc_weights(robot, method).items()},
        }
    return {
        "robot": robot.name,
        "joints": list(robot.joint_names),
        "dt": robot.dt,
        "limits": [robot.q_lower.tolist(), robot.q_upper.tolist()],
        "q_start": robot.q_start.tolist(),
        "bodies": _bodies(robot),
        "actuation": {"model": act.name,
                      "nonzero": {k: (np.atleast_1d(v) != 0).tolist() for k, v in act.values.items()}},
        "methods": method_fields,
        "generator": generator_digest(),
        "tools": {**{name: importlib.metadata.version(name) for name in ("casadi", "osqp", "linmpc")},
                  "daqp": DAQP_VERSION},
    }


def sources_digest(folder: Path) -> str:
    """The digest of a generated folder's own files (everything but build/ and the manifest): the
    emitted C as it was written, so a folder altered since is told apart."""
    folder = Path(folder)
    h = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        relative = path.relative_to(folder)
        if path.is_file() and relative.parts[0] != "build" and relative.as_posix() != MANIFEST:
            h.update(relative.as_posix().encode() + b"\0")
            h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def shape_digest(shape: dict) -> str:
    return _digest(shape)


def shape_differences(recorded: dict, current: dict, prefix: str = "") -> list[str]:
    """The fields (dotted paths) whose values differ; a method the folder lacks is one field."""
    differences = []
    for key in sorted(set(recorded) | set(current)):
        old, new = recorded.get(key), current.get(key)
        if isinstance(old, dict) and isinstance(new, dict):
            differences += shape_differences(old, new, f"{prefix}{key}.")
        elif old != new:
            differences.append(f"{prefix}{key}")
    return differences
