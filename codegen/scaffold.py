"""``linmpc new``: a robot folder written from a URDF by stated rules, so that a new arm loads,
generates and reaches its step goals with every method before anyone tunes it.

The rules (each value the file gets names its rule in its ``source``, "scaffold: ..."):

- joints: the chain from the base to the tip link (``default_tip``: the tree's longest arm),
  its revolute and continuous joints free; fingers, grippers and mimic joints locked, at 0 where
  0 is inside their limits, else mid-range. A continuous joint turns over [-pi, pi].
- start pose: 0 where 0 leaves room for a step test inside the limits, else the middle of the
  range; moved by a seeded search where the tip's Jacobian is near singular there
  (``MAX_CONDITION``: the condition number of the Jacobian, its translation rows divided by the
  arm's reach so both halves are dimensionless).
- gains: every joint the same natural frequency and damping ratio on its own inertia at the start
  (the mass matrix's diagonal): kp = m w^2, kd = 2 zeta m w, kp capped so that an error of
  EFFORT_ERROR_RAD asks no more than the joint's effort limit. With one w for all joints, each
  joint's response to its desired angle is alike, light wrist or heavy shoulder, so one set of
  MPC weights suits them all.
- dt: STEPS_PER_RAD control periods per radian of the fastest joint's motion (w dt), rounded
  down to 0.5 ms.
- MPC weights: linmpc's shared set for TS and FS; CT, whose per-joint models hold the other
  joints' torque over the horizon, the gentler set with ten times the input-rate weight (what
  CT needed on the hand-tuned 7-joint arms).
- step tests: STEP_DEG (at most a quarter of a joint's range) out from the start with alternating
  signs, back, and the other way.

Nothing here imports the runtime: validation (accuracy, step tests) is the command's
(runtime/new_command.py).
"""
from __future__ import annotations

import math
import os
import shutil
import tempfile
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import jinja2
import numpy as np
import pinocchio as pin

from .paths import TEMPLATES_DIR
from .robot_file import ROBOT_FILE, RobotFileError, example_robot_data_dir
from .robot_reading import MAX_DT, NAME_PATTERN, read_robot
from .urdf_tree import (CONTINUOUS_RANGE_RAD, UrdfError, UrdfJoint, UrdfTree, read_urdf_tree,
                        resolve_packages)

NATURAL_FREQUENCY_RAD_S = 10.0
DAMPING_RATIO = 0.5
EFFORT_ERROR_RAD = 0.5
STEPS_PER_RAD = 20.0
DT_QUANTUM_S = 0.0005
DERIVED_DT_CAP_S = 0.01      # the longest period the bandwidth rule gives
STEP_DEG = 20.0
LIMIT_MARGIN_DEG = 5.0
MAX_CONDITION = 50.0
START_SEARCH = 200            # candidate start poses the singularity search tries
START_SEARCH_RAD = 0.8        # each joint moved up to this far from the first choice
HORIZON = 20
WEIGHTS = {"tracking": 1000.0, "velocity": 1.0, "input_rate": 10.0}
CT_WEIGHTS = {"tracking": 300.0, "velocity": 3.0, "input_rate": 30.0}
STEP_DURATION_S = 1.5
EXAMPLE_ROBOT_DATA = "example-robot-data"


class ScaffoldError(ValueError):
    """A URDF or a choice ``linmpc new`` cannot make a robot folder of; one line naming it."""


@dataclass(frozen=True)
class UrdfSource:
    """Where the URDF comes from: a file of the user's (copied into the folder) or a path inside
    example-robot-data (referenced, with its meshes)."""
    path: Path
    package_path: str | None = None        # the path inside example-robot-data

    @classmethod
    def parse(cls, urdf: str | None, from_spec: str | None) -> "UrdfSource":
        if (urdf is None) == (from_spec is None):
            raise ScaffoldError("give the URDF as --urdf FILE or --from example-robot-data:PATH (one of them)")
        if urdf is not None:
            path = Path(urdf)
            if not path.is_file():
                raise ScaffoldError(f"--urdf {urdf}: no such file")
            return cls(path.resolve())
        package, _, rel = from_spec.partition(":")
        if package != EXAMPLE_ROBOT_DATA or not rel:
            raise ScaffoldError(f"--from {from_spec}: expected {EXAMPLE_ROBOT_DATA}:PATH, a URDF's "
                                "path in its robots folder (<arm>_description/urdf/<arm>.urdf)")
        path = example_robot_data_dir() / rel
        if not path.is_file():
            raise ScaffoldError(f"--from {from_spec}: {EXAMPLE_ROBOT_DATA} has no {rel}")
        return cls(path, rel)


@dataclass
class Entry:
    """One value of the file: value(s), unit, the rule that wrote it."""
    value: object
    unit: str
    source: str


@dataclass
class Scaffold:
    """What the rules chose, before it is written."""
    name: str
    description: str
    urdf: UrdfSource
    free: list[str]
    tip: str
    locked: dict[str, Entry]
    locked_why: dict[str, str]
    continuous: dict[str, Entry]
    dt: Entry
    kp: Entry
    kd: Entry
    start: Entry
    start_condition: float
    ct_weights: dict
    tests: list[dict]
    packages: dict[str, Path] = field(default_factory=dict)
    capped: list[str] = field(default_factory=list)    # joints whose kp the effort limit caps


def _fail(tree: UrdfTree, problem: str):
    raise ScaffoldError(f"{tree.path}: {problem}")


def _free_joints(tree: UrdfTree, tip: str | None, free: list[str] | None) -> tuple[list[UrdfJoint], str]:
    """The free joints (base first) and the tip link (default: the tree's longest arm's, or the
    child of the last of the chosen free joints)."""
    names = {j.name for j in tree.joints}
    for name in free or ():
        if name not in names:
            _fail(tree, f"--free names '{name}', which is not a joint of the URDF")
    if tip is None:
        tip = (tree.default_tip() if free is None else
               max((tree.joint(name).child for name in free), key=lambda link: len(tree.path_to(link))))
    chain = tree.path_to(tip)
    if free is None:
        joints = tree.arm_joints(chain)
        if not joints:
            _fail(tree, f"no movable joint between the base and '{tip}'")
    else:
        on_chain = {j.name: j for j in chain}
        for name in free:
            if name not in on_chain:
                _fail(tree, f"--free names '{name}', which is not on the chain from the base to '{tip}'")
        joints = [j for j in chain if j.name in free]
    for joint in joints:
        if joint.type == "prismatic":
            _fail(tree, f"joint '{joint.name}' is prismatic: linmpc's models take revolute joints; "
                        "leave it out of --free (it is then locked; --lock NAME=METRES sets where)")
        if joint.type not in ("revolute", "continuous"):
            _fail(tree, f"joint '{joint.name}' is {joint.type}, not a movable joint")
        if not joint.effort:
            _fail(tree, f"joint '{joint.name}' has zero effort (<limit effort>): the MPC bounds "
                        "each joint's torque by it; give the joint its effort limit or lock it")
        if joint.type == "revolute" and (joint.lower is None or joint.upper is None
                                         or not joint.lower < joint.upper):
            _fail(tree, f"joint '{joint.name}' is revolute without a range (<limit lower upper>)")
    free_names = {j.name for j in joints}
    for joint in tree.joints:
        if joint.mimics in free_names:
            _fail(tree, f"joint '{joint.name}' mimics the free joint '{joint.mimics}': linmpc's "
                        "models move each joint on its own; leave the master out of --free")
    return joints, tip


def _range(joint: UrdfJoint) -> tuple[float | None, float | None]:
    return CONTINUOUS_RANGE_RAD if joint.type == "continuous" else (joint.lower, joint.upper)


def _locked_joints(tree: UrdfTree, free: list[UrdfJoint], tip: str, locks: dict[str, float]):
    """Every other movable joint locked: (entries, why each is locked)."""
    free_names = {j.name for j in free}
    on_chain = {j.name for j in tree.path_to(tip)}
    for name in locks:
        if name not in {j.name for j in tree.joints}:
            _fail(tree, f"--lock names '{name}', which is not a joint of the URDF")
        if not tree.joint(name).movable:
            _fail(tree, f"--lock names '{name}', a {tree.joint(name).type} joint, which does not move")
        if name in free_names:
            _fail(tree, f"--lock names '{name}', which is free (leave it out of --free to lock it)")
    entries, why = {}, {}
    for joint in tree.joints:
        if not joint.movable or joint.name in free_names:
            continue
        unit = "m" if joint.type == "prismatic" else "rad"
        lower, upper = _range(joint)
        if joint.name in locks:
            value, source = locks[joint.name], "linmpc new --lock"
        elif lower is not None and upper is not None and not lower <= 0.0 <= upper:
            value, source = 0.5 * (lower + upper), "scaffold: mid-range (0 is outside its limits)"
        else:
            value, source = 0.0, "scaffold: the URDF's zero"
        value = round(float(value), 6)
        if lower is not None and upper is not None and not lower <= value <= upper:
            _fail(tree, f"--lock {joint.name}={value} is outside its limits [{lower:.6f}, {upper:.6f}] {unit}")
        entries[joint.name] = Entry(value, unit, source)
        why[joint.name] = ("mimics " + joint.mimics if joint.mimics else
                           "a hand's or gripper's joint" if joint.gripper_like else
                           "prismatic" if joint.type == "prismatic" else
                           "on the arm's chain, not chosen free" if joint.name in on_chain else
                           "not on the arm's chain")
    return entries, why


def _condition(matrix: np.ndarray) -> float:
    singular = np.linalg.svd(matrix, compute_uv=False)[:min(matrix.shape)]
    return float(singular[0] / singular[-1]) if singular[-1] > 1e-12 * max(singular[0], 1.0) else math.inf


def _conditioning(model: pin.Model, data: pin.Data, frame: int, q: np.ndarray) -> float:
    """The worse condition number of the tip's Jacobian (its translation rows over the arm's
    reach, the sum of its links' lengths) and of its translation rows alone (an arm of fewer
    than six joints can lose a direction of motion while its rotation rows keep the whole
    Jacobian of full rank)."""
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    jacobian = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED).reshape(6, -1).copy()
    points = [data.oMi[i].translation for i in range(1, model.njoints)] + [data.oMf[frame].translation]
    reach = max(sum(np.linalg.norm(b - a) for a, b in zip(points, points[1:])), 1e-3)
    jacobian[:3] /= reach
    return max(_condition(jacobian), _condition(jacobian[:3]))


def _round(values, digits: int = 4) -> list[float]:
    return [float(f"{v:.{digits}g}") for v in np.atleast_1d(values)]


def scaffold(name: str, source: UrdfSource, tip: str | None = None, free: list[str] | None = None,
             locks: dict[str, float] | None = None, dt: float | None = None,
             package_dirs: list[Path] = ()) -> Scaffold:
    """The robot folder's contents by the module's rules (nothing written)."""
    if not NAME_PATTERN.match(name):
        raise ScaffoldError(f"robot name '{name}' must match {NAME_PATTERN.pattern} (it names generated C)")
    if dt is not None and not 0 < dt <= MAX_DT:
        raise ScaffoldError(f"--dt {dt:g}: a control period must be positive and at most {MAX_DT:g} s")
    try:
        tree = read_urdf_tree(source.path)
        packages = {} if source.package_path else resolve_packages(tree, list(package_dirs))
        joints, tip = _free_joints(tree, tip, free)
    except UrdfError as err:
        raise ScaffoldError(str(err)) from None
    locked, why = _locked_joints(tree, joints, tip, locks or {})
    n = len(joints)
    continuous = {j.name: Entry(list(CONTINUOUS_RANGE_RAD), "rad",
                                "scaffold: a continuous joint, half a turn either side of its zero")
                  for j in joints if j.type == "continuous"}
    lower, upper = (np.array(bound, dtype=float) for bound in zip(*map(_range, joints)))

    # the start: room for a step test on either side of each joint
    amplitude = np.minimum(np.deg2rad(STEP_DEG), 0.25 * (upper - lower))
    margin = amplitude + np.deg2rad(LIMIT_MARGIN_DEG)
    low, high = lower + margin, upper - margin
    start = np.where((low <= 0) & (0 <= high), 0.0, 0.5 * (lower + upper))
    first_choice = ("the URDF's zero" if np.all(start == 0) else
                    "the URDF's zero, mid-range where 0 leaves no room for a step test")

    # The model comes from the robot file as linmpc reads it: a first file, its gains and dt
    # placeholders, read by the robot reader (which also checks the chain and the joints).
    placeholder = Entry([1.0] * n, "", "")
    draft = Scaffold(name, "", source, [j.name for j in joints], tip, locked, why, continuous,
                     Entry(dt or DERIVED_DT_CAP_S, "s", ""), dataclasses.replace(placeholder, unit="N*m/rad"),
                     dataclasses.replace(placeholder, unit="N*m*s/rad"),
                     Entry([float(v) for v in start], "rad", ""), math.nan, CT_WEIGHTS, [], packages)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            model = read_robot(write_folder(draft, Path(tmp))).base_model
        except RobotFileError as err:      # named as the user knows them: no temporary folder
            message = str(err).replace(str(Path(tmp) / ROBOT_FILE), "the scaffolded robot file")
            raise ScaffoldError(message.replace(str(Path(tmp) / source.path.name), str(tree.path))) from None
    data = model.createData()
    frame = model.getFrameId(tip, pin.FrameType.BODY)
    condition = _conditioning(model, data, frame, start)
    start_source = f"scaffold: {first_choice}; the tip's Jacobian condition number there {condition:.3g}"
    if condition > MAX_CONDITION:
        rng = np.random.default_rng(0)
        best, best_condition = start, condition
        for _ in range(START_SEARCH):
            candidate = np.clip(start + rng.uniform(-START_SEARCH_RAD, START_SEARCH_RAD, n),
                                np.minimum(low, start), np.maximum(high, start))
            c = _conditioning(model, data, frame, candidate)
            if c < best_condition:
                best, best_condition = candidate, c
            if c <= MAX_CONDITION / 2:
                break
        found = (f"condition {best_condition:.3g}" if best_condition <= MAX_CONDITION else
                 f"the best it found, condition {best_condition:.3g}, is still near singular: "
                 "choose the start by hand")
        start_source = (f"scaffold: {first_choice} was near singular there (the tip's Jacobian "
                        f"condition number {condition:.3g}); a seeded search moved each joint up "
                        f"to {START_SEARCH_RAD:g} rad from it: {found}")
        start, condition = np.round(best, 3), best_condition

    # gains from the arm's own inertia at the start
    inertia = np.diag(pin.crba(model, data, start)).copy()
    for joint, m in zip(joints, inertia):
        if not m > 1e-9:
            _fail(tree, f"joint '{joint.name}' moves no inertia at the start ({m:.3g} kg*m^2 about "
                        "its axis): its links need their <inertial>, or leave it out of --free")
    effort = np.array([j.effort for j in joints])
    omega = np.full(n, NATURAL_FREQUENCY_RAD_S)
    kp = np.minimum(inertia * omega ** 2, effort / EFFORT_ERROR_RAD)
    omega = np.sqrt(kp / inertia)
    kd = 2 * DAMPING_RATIO * np.sqrt(kp * inertia)
    capped = [j.name for j, k, m in zip(joints, kp, inertia) if k < m * NATURAL_FREQUENCY_RAD_S ** 2 * (1 - 1e-9)]
    kp_source = (f"scaffold: kp = m w^2 with w = {NATURAL_FREQUENCY_RAD_S:g} rad/s on the mass "
                 f"matrix's diagonal m at the start ({', '.join(f'{v:.3g}' for v in inertia)} kg*m^2)"
                 + (f", capped at effort / {EFFORT_ERROR_RAD:g} rad for {', '.join(capped)}" if capped else ""))
    kd_source = f"scaffold: kd = 2 zeta sqrt(kp m), damping ratio zeta = {DAMPING_RATIO:g}"
    if dt is None:
        period = math.floor(1.0 / (STEPS_PER_RAD * float(np.max(omega))) / DT_QUANTUM_S) * DT_QUANTUM_S
        period = min(max(period, DT_QUANTUM_S), DERIVED_DT_CAP_S)
        dt_entry = Entry(round(period, 6), "s", f"scaffold: {STEPS_PER_RAD:g} periods per radian of "
                         f"the fastest joint's natural motion (w = {np.max(omega):.3g} rad/s), "
                         f"{1 / period:.4g} Hz")
    else:
        dt_entry = Entry(dt, "s", "linmpc new --dt")

    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    step = np.rad2deg(amplitude) * sign
    start = np.round(start, 6)
    start_deg = np.rad2deg(start)
    tests = [{"start_deg": _round(start_deg, 12), "goal_deg": _round(start_deg + step, 12), "note": "out"},
             {"start_deg": _round(start_deg + step, 12), "goal_deg": _round(start_deg, 12), "note": "back"},
             {"start_deg": _round(start_deg, 12), "goal_deg": _round(start_deg - step, 12),
              "note": "the other way"}]
    description = (f"{tree.path.stem}, {n} joints free (scaffolded from its URDF by linmpc new), "
                   f"impedance-controlled, {1 / dt_entry.value:.4g} Hz")
    return dataclasses.replace(
        draft, description=description, dt=dt_entry, kp=Entry(_round(kp), "N*m/rad", kp_source),
        kd=Entry(_round(kd), "N*m*s/rad", kd_source),
        start=Entry([float(v) for v in start], "rad", start_source),
        start_condition=condition, tests=tests, capped=capped)


def render(s: Scaffold) -> str:
    """The robot file's text."""
    environment = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES_DIR),
                                     undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                                     trim_blocks=True, lstrip_blocks=True)
    environment.filters["toml"] = _toml
    return environment.get_template("robot.toml.j2").render(
        s=s, horizon=HORIZON, weights=WEIGHTS, duration_s=STEP_DURATION_S,
        urdf_package=EXAMPLE_ROBOT_DATA if s.urdf.package_path else None,
        urdf_path=s.urdf.package_path or s.urdf.path.name,
        rules=dict(omega=f"{NATURAL_FREQUENCY_RAD_S:g}", zeta=f"{DAMPING_RATIO:g}",
                   step_deg=f"{STEP_DEG:g}"))


def _toml(value) -> str:
    """A TOML value: a string, a number or a list of them."""
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(float(value)) if isinstance(value, float) else str(value)


def write_folder(s: Scaffold, folder: Path, force: bool = False) -> Path:
    """robot.toml (and the user's URDF) into ``folder``, all at once: written beside it and
    renamed into place, so a failure leaves nothing half-written. An existing robot file is kept
    unless ``force``."""
    folder = Path(folder)
    target = folder / ROBOT_FILE
    files = {ROBOT_FILE: render(s)}
    if s.urdf.package_path is None:
        files[s.urdf.path.name] = s.urdf.path.read_text()
    for file_name in files:
        if (folder / file_name).exists() and not force and (folder / file_name).resolve() != s.urdf.path:
            raise ScaffoldError(f"{folder / file_name} exists; choose another --out or pass --force to replace it")
    folder.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=folder, prefix=".new-"))
    try:
        for file_name, content in files.items():
            (staging / file_name).write_text(content)
        for file_name in files:
            os.replace(staging / file_name, folder / file_name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target
