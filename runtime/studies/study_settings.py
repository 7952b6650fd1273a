"""The robot file's ``[studies]`` tables: what each study takes from the robot it runs on, read and
checked here, so that linmpc's code names no robot. A robot without a table gets the generic
settings (20 deg step tests around its start pose, a 1 kg payload, no poses). Nothing here enters
the generated code.

    [studies]
    default = ["accuracy", "steps", ...]    # the studies that take this robot when none is named
    [studies.steps]                         # the closed-loop step tests
    paper = "Sec. VI, Table I, Fig. 4"      # where the paper studies it (the report's heading)
    title = "..."                           # the step figure's title
    duration_s = 1.0                        # simulated time per test
    plot_inputs = false                     # the figure shows the inputs against their bounds too
    compare_with = "other robot"            # the report sets the step time beside that robot's
    paper_says = "..."                      # what the paper says of these tests (the report quotes it)
    tests = [{ start_deg = [...], goal_deg = [...], note = "..." }, ...]
    [studies.steps.table_i.<method>]        # the paper's Table I: per joint rise_s, settle_s, overshoot_pct
    [studies.steps.claims.<method>]         # the paper's statements: final_error_deg_at_least, control_rate_hz_at_most
    [studies.payload]                       # mass_kg, com_m, goal_a_deg, goal_b_deg, before_s, after_s
    [studies.poses]                         # frame, poses = [{ name, position_m, rpy_deg }, ...]
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from linmpc.codegen.robot_file import (RobotFileError, available_robots, read_robot_file,
                                       resolve_robot_file, unknown_keys)
from linmpc.codegen.solvers.base import close_match

# The studies a robot's `default` list may name: `make demo`'s sections (the effort-bounded and
# real-limits step tests are its extras), `linmpc tune-study` and `linmpc bench` (bench-horizons:
# its rows at longer horizons).
STUDIES = ("accuracy", "steps", "effort-bounds", "real-limits", "mujoco-plant", "nmpc", "robustness",
           "mismatch", "poses", "payload", "tune-study", "bench", "bench-horizons")
TABLES = ("default", "steps", "payload", "poses")
STEP_KEYS = ("paper", "title", "duration_s", "plot_inputs", "compare_with", "tests", "table_i", "claims",
             "paper_says")
TEST_KEYS = ("start_deg", "goal_deg", "note")
TABLE_I_METRICS = ("rise_s", "settle_s", "overshoot_pct")
CLAIMS = ("final_error_deg_at_least", "control_rate_hz_at_most")
PAYLOAD_KEYS = ("mass_kg", "com_m", "goal_a_deg", "goal_b_deg", "before_s", "after_s")
POSE_KEYS = ("name", "position_m", "rpy_deg")
DEFAULT_DURATION_S = 1.5


@dataclass(frozen=True)
class StepTest:
    start_deg: tuple[float, ...]
    goal_deg: tuple[float, ...]
    note: str

    @property
    def start(self) -> np.ndarray:
        return np.deg2rad(self.start_deg)

    @property
    def goal(self) -> np.ndarray:
        return np.deg2rad(self.goal_deg)


@dataclass(frozen=True)
class StepSettings:
    paper: str | None
    title: str | None
    duration_s: float
    plot_inputs: bool
    compare_with: str | None
    tests: tuple[StepTest, ...]     # empty: the generic tests
    table_i: dict                   # method -> {metric: per-joint values}
    claims: dict                    # method -> {claim: value}
    paper_says: str | None          # what the paper says of these tests, in its words


@dataclass(frozen=True)
class PayloadSettings:
    mass_kg: float
    com_m: tuple[float, float, float]   # in the last joint's frame
    goal_a_deg: float                   # goal A's offset from the start pose, every joint
    goal_b_deg: float                   # goal B's offset from goal A
    before_s: float                     # time at goal A before the pick-up
    after_s: float                      # time after it


@dataclass(frozen=True)
class Pose:
    name: str
    position_m: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]


# Robots without a [studies.payload]: a 1 kg object 5 cm along the last joint's z axis
GENERIC_PAYLOAD = PayloadSettings(1.0, (0.0, 0.0, 0.05), 15.0, -15.0, 1.0, 2.0)


class _Table:
    """A [studies...] table of one robot file with errors that name the file and the key."""

    def __init__(self, path, section: str, table, known):
        if not isinstance(table, dict):
            raise RobotFileError(f"{path}: '{section}' must be a table ([{section}])")
        unknown_keys(path, section, table, known)
        self.path, self.section, self.table = path, section, table

    def fail(self, key: str, problem: str):
        raise RobotFileError(f"{self.path}: [{self.section}] {key} {problem}")

    def number(self, key: str, positive: bool = False, default=None) -> float:
        value = self.table.get(key, default)
        if value is None:
            self.fail(key, "is missing")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(key, f"must be a finite number, got {value!r}")
        if positive and value <= 0:
            self.fail(key, f"must be positive, got {value!r}")
        return float(value)

    def numbers(self, key: str, length: int | None) -> tuple[float, ...]:
        value = self.table.get(key)
        if value is None:
            self.fail(key, "is missing")
        if not (isinstance(value, list) and value and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
            self.fail(key, f"must be a list of finite numbers, got {value!r}")
        if length is not None and len(value) != length:
            self.fail(key, f"needs {length} values, got {len(value)}")
        return tuple(float(v) for v in value)

    def text(self, key: str, required: bool = False) -> str | None:
        value = self.table.get(key)
        if value is None and not required:
            return None
        if not isinstance(value, str) or not value:
            self.fail(key, f"must be a non-empty string, got {value!r}")
        return value

    def tables(self, key: str) -> list[dict]:
        value = self.table.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.fail(key, "must be a list of tables ([{ ... }, ...])")
        return value

    def sub(self, key: str, known) -> "_Table":
        return _Table(self.path, f"{self.section}.{key}", self.table.get(key, {}), known)


def _studies(robot) -> _Table:
    return _Table(robot.path, "studies", robot.table.get("studies", {}), TABLES)


def default_studies(path, table: dict) -> tuple[str, ...]:
    """The file's [studies] default list, checked against STUDIES."""
    studies = _Table(path, "studies", table.get("studies", {}), TABLES)
    names = studies.table.get("default", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        studies.fail("default", f"must be a list of study names, got {names!r}")
    for name in names:
        if name not in STUDIES:
            studies.fail("default", f"names no study {name!r}{close_match(name, STUDIES)}; the studies "
                         f"are {', '.join(STUDIES)}")
    return tuple(names)


def _robot_files(names=None):
    """(name, path, parsed file) of each robot (default: every robot folder)."""
    for name in available_robots() if names is None else names:
        path = resolve_robot_file(name)
        yield name, path, read_robot_file(path)


def robots_for(study: str) -> tuple[str, ...]:
    """The robots whose file lists ``study`` in its [studies] default, by name."""
    if study not in STUDIES:
        raise ValueError(f"unknown study {study!r}; the studies are {', '.join(STUDIES)}")
    return tuple(name for name, path, table in _robot_files() if study in default_studies(path, table))


def robots_with(*keys: str, names=None) -> tuple[str, ...]:
    """Of ``names`` (default: every robot folder), the robots whose file has the table
    [studies.<keys>] (as parsed: the study that reads it checks it)."""
    def has(table: dict) -> bool:
        for key in ("studies", *keys):
            if not isinstance(table, dict) or key not in table:
                return False
            table = table[key]
        return bool(table)
    return tuple(name for name, _, table in _robot_files(names) if has(table))


def step_settings(robot) -> StepSettings:
    from linmpc.codegen.methods import method_names
    steps = _studies(robot).sub("steps", STEP_KEYS)
    n = robot.n_joints
    tests = []
    for i, entry in enumerate(steps.tables("tests")):
        test = _Table(robot.path, f"studies.steps.tests[{i}]", entry, TEST_KEYS)
        tests.append(StepTest(test.numbers("start_deg", n), test.numbers("goal_deg", n),
                              test.text("note", required=True)))
    table_i, claims = steps.sub("table_i", method_names()), steps.sub("claims", method_names())
    published = {}
    for method in table_i.table:       # every metric per joint: rise and settling > 0 s, overshoot >= 0 %
        metrics = table_i.sub(method, TABLE_I_METRICS)
        published[method] = {name: metrics.numbers(name, n) for name in TABLE_I_METRICS}
        for name, values in published[method].items():
            if min(values) < 0 or (name != "overshoot_pct" and min(values) == 0):
                metrics.fail(name, f"must be {'>= 0' if name == 'overshoot_pct' else '> 0'}, got {list(values)}")
    stated = {method: {name: claims.sub(method, CLAIMS).number(name)
                       for name in claims.sub(method, CLAIMS).table} for method in claims.table}
    plot_inputs = steps.table.get("plot_inputs", False)
    if not isinstance(plot_inputs, bool):
        steps.fail("plot_inputs", f"must be true or false, got {plot_inputs!r}")
    compare_with = steps.text("compare_with")
    if compare_with is not None and compare_with not in available_robots():
        steps.fail("compare_with", f"names no robot folder: {compare_with!r}")
    return StepSettings(steps.text("paper"), steps.text("title"),
                        steps.number("duration_s", positive=True, default=DEFAULT_DURATION_S),
                        plot_inputs, compare_with, tuple(tests), published, stated,
                        steps.text("paper_says"))


def payload_settings(robot) -> PayloadSettings:
    studies = _studies(robot)
    if "payload" not in studies.table:
        return GENERIC_PAYLOAD
    payload = studies.sub("payload", PAYLOAD_KEYS)
    return PayloadSettings(payload.number("mass_kg", positive=True), payload.numbers("com_m", 3),
                           payload.number("goal_a_deg"), payload.number("goal_b_deg"),
                           payload.number("before_s", positive=True),
                           payload.number("after_s", positive=True))


def pose_settings(robot) -> tuple[str, tuple[Pose, ...]] | None:
    """(end-effector frame, poses) of the file's [studies.poses]; None without one."""
    studies = _studies(robot)
    if "poses" not in studies.table:
        return None
    table = studies.sub("poses", ("frame", "poses"))
    poses = []
    for i, entry in enumerate(table.tables("poses")):
        pose = _Table(robot.path, f"studies.poses.poses[{i}]", entry, POSE_KEYS)
        poses.append(Pose(pose.text("name", required=True), pose.numbers("position_m", 3),
                          pose.numbers("rpy_deg", 3)))
    if len(poses) < 2:
        table.fail("poses", f"needs at least two poses to move between, got {len(poses)}")
    return table.text("frame", required=True), tuple(poses)


def check_study_tables(robot) -> None:
    """Every [studies] table of the robot's file, read once: the first problem is raised."""
    default_studies(robot.path, robot.table)
    step_settings(robot)
    payload_settings(robot)
    pose_settings(robot)
