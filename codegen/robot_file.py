"""The robot file's schema, the bottom of the pipeline: where robot folders are, reading a
robot.toml and checking its top-level keys, typed access to its entries. No model here: each
later stage checks the tables it reads ([parameters]: the actuation model, [mpc]:
codegen/mpc_settings.py, a solver's table: its backend, [tune]: the tuning study, [studies]:
runtime/studies/study_settings.py).
"""
from __future__ import annotations

import importlib.metadata
import os
import sys
from pathlib import Path

import numpy as np

from .solvers.base import close_match

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO_ROOT = Path(__file__).resolve().parent.parent
ROBOTS_DIR = Path(os.environ.get("LINMPC_ROBOTS", REPO_ROOT / "robots"))
ROBOT_FILE = "robot.toml"


class RobotFileError(ValueError):
    """A robot folder or parameter file that cannot be used; the message names the problem."""


def available_robots() -> list[str]:
    return sorted(p.name for p in ROBOTS_DIR.iterdir() if (p / ROBOT_FILE).is_file())


def resolve_robot_file(name_or_path: str | os.PathLike) -> Path:
    path = Path(name_or_path)
    if path.is_dir():
        path = path / ROBOT_FILE
    if path.suffix == ".toml":
        if not path.is_file():
            raise RobotFileError(f"robot file not found: {path}")
        return path
    candidate = ROBOTS_DIR / str(name_or_path) / ROBOT_FILE
    if not candidate.is_file():
        raise RobotFileError(
            f"unknown robot '{name_or_path}': no {ROBOT_FILE} in {ROBOTS_DIR / str(name_or_path)}; "
            f"available: {', '.join(available_robots())}")
    return candidate


def example_robot_data_dir() -> Path:
    """Where the example-robot-data distribution put its robots (found from its file list)."""
    dist = importlib.metadata.distribution("example-robot-data")
    for f in dist.files or []:
        parts = Path(str(f)).parts
        if "robots" in parts and parts[-1].endswith(".urdf"):
            index = parts.index("robots")
            return Path(dist.locate_file(Path(*parts[: index + 1])))
    raise RobotFileError("example-robot-data is installed but ships no robots folder")


# The keys a robot file may hold, by table ("": the top level); a table's own keys are checked
# where it is read ([parameters]: by the actuation model; [mpc]: by codegen/mpc_settings.py; [tune]: by
# the tuning study; [studies]: by the studies).
FILE_KEYS = {"": ("name", "description", "model", "urdf", "joints", "parameters", "start", "mpc",
                 "tune", "studies"),
             "urdf": ("package", "path"), "joints": ("free", "locked", "continuous"), "start": ("q",)}

def unknown_keys(path: Path, section: str, table: dict, known) -> None:
    """One line naming the file, the section and a key it does not take, with the close match."""
    for key in table:
        if key not in known:
            where = f"[{section}]" if section else "the top level"
            raise RobotFileError(f"{path}: {where} has no key {key!r}{close_match(key, known)}; "
                                 f"it takes {', '.join(known)}")




def read_robot_file(path: Path) -> dict:
    """The parsed TOML, its top-level keys and those of [urdf], [joints] and [start] checked."""
    try:
        table = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise RobotFileError(f"{path}: not valid TOML: {err}") from None
    unknown_keys(path, "", table, FILE_KEYS[""])
    for section, known in FILE_KEYS.items():
        if section and isinstance(table.get(section), dict):
            unknown_keys(path, section, table[section], known)
    return table


class FileReader:
    """Typed access to the parsed TOML with errors that say which file and key is wrong."""

    def __init__(self, path: Path, table: dict):
        self.path, self.table = path, table

    def fail(self, key: str, problem: str):
        raise RobotFileError(f"{self.path}: '{key}' {problem}")

    def get(self, key: str, kind, default=None, required=True):
        node = self.table
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                if required:
                    self.fail(key, "is missing")
                return default
            node = node[part]
        if kind is float and isinstance(node, int) and not isinstance(node, bool):
            node = float(node)
        if not isinstance(node, kind):
            self.fail(key, f"must be {getattr(kind, '__name__', kind)}, not {type(node).__name__}")
        return node

    def quantity(self, key: str, unit: str, shape: int | None, allow_zero: bool,
                 allow_negative: bool = False) -> np.ndarray:
        """A {value, unit, source} entry, checked for unit, shape, finiteness and sign."""
        entry = self.get(key, dict)
        for field in ("value", "unit", "source"):
            if field not in entry:
                self.fail(key, f"has no '{field}' (every parameter gives value, unit and source)")
        if entry["unit"] != unit:
            self.fail(key, f"is in '{entry['unit']}', expected '{unit}'")
        raw = entry["value"]
        values = raw if isinstance(raw, list) else [raw]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            self.fail(key, f"value must be a number or a list of numbers, got {raw!r}")
        array = np.array(values, dtype=float)
        if shape is None and array.size != 1:
            self.fail(key, f"must be a single number, got {raw!r}")
        if shape is not None:
            if not isinstance(raw, list) and array.size == 1:
                array = np.full(shape, array[0])
            if array.shape != (shape,):
                self.fail(key, f"needs {shape} values (one per joint), got {array.size}")
        if not np.all(np.isfinite(array)):
            self.fail(key, f"must be finite, got {raw!r}")
        if not allow_negative:
            if allow_zero and np.any(array < 0):
                self.fail(key, f"must be non-negative, got {raw!r}")
            if not allow_zero and np.any(array <= 0):
                self.fail(key, f"must be positive, got {raw!r}")
        return array
