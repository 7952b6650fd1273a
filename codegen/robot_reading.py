"""Reading a robot folder into what the model is built from: the robot file's entries (through
robot_file.py's FileReader), the URDF reduced to the free joints, the actuation model with its
parameters. Every problem is a RobotFileError naming the file and the key.
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .actuation import MODELS, ActuationModel
from .kinematic_tree import RigidBodyTree, UnsupportedModelError
from .robot_file import FileReader, RobotFileError, example_robot_data_dir, read_robot_file
from .urdf_tree import CONTINUOUS_RANGE_RAD, make_revolute

MAX_DT = 1.0   # s
NAME_PATTERN = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
PRISMATIC = re.compile(r"^JointModelP(X|Y|Z|rismatic)")   # Pinocchio's prismatic joints


@dataclass(frozen=True)
class RobotDescription:
    """A robot folder as read: constant, the model's ingredients."""
    path: Path
    name: str
    description: str
    urdf_path: Path
    joint_names: tuple[str, ...]          # the free joints, in kinematic order
    locked_joints: dict                   # joint -> rad, held fixed in the model
    base_model: pin.Model                 # the URDF reduced to the free joints
    dt: float                             # s
    actuation: ActuationModel
    q_start: np.ndarray                   # rad
    table: dict                           # the parsed file: the sections later stages read


def read_robot(path: Path) -> RobotDescription:
    path = Path(path)
    table = read_robot_file(path)
    r = FileReader(path, table)
    name = r.get("name", str)
    if not NAME_PATTERN.match(name):
        r.fail("name", f"'{name}' must match {NAME_PATTERN.pattern} (it names generated C)")
    description = r.get("description", str, default="", required=False)
    model_kind = r.get("model", str)
    if model_kind not in MODELS:
        r.fail("model", f"'{model_kind}' is not a known actuation model; known: {', '.join(MODELS)}")

    urdf_path = _urdf_path(r, path.parent)
    free = r.get("joints.free", list)
    if not free or not all(isinstance(j, str) for j in free):
        r.fail("joints.free", "must be a non-empty list of joint names")
    locked = r.get("joints.locked", dict, default={}, required=False)
    continuous = r.get("joints.continuous", dict, default={}, required=False)
    model = _reduced_model(r, urdf_path, free, locked, continuous)
    n = model.nv

    dt = float(r.quantity("parameters.dt", "s", None, allow_zero=False)[0])
    if dt > MAX_DT:
        r.fail("parameters.dt", f"is {dt} s; a control period above {MAX_DT} s is not a "
                                "real-time controller (and the plant would take forever)")
    cls = MODELS[model_kind]
    values = {key: r.quantity(f"parameters.{key}", spec.unit, n if spec.per_joint else None,
                              allow_zero=spec.allow_zero)
              for key, spec in cls.parameters.items()}
    known = ["dt", *cls.parameters]
    for key in r.get("parameters", dict):
        if key not in known:   # most likely a misspelt name, whose value would be ignored
            r.fail(f"parameters.{key}", f"is not a parameter of the {model_kind} model; "
                                        f"known: {', '.join(known)}")
    actuation = cls(values)
    if cls.input_limits and np.any(values[cls.input_limits[0]] >= values[cls.input_limits[1]]):
        low, high = cls.input_limits
        r.fail(f"parameters.{low}", f"must be below parameters.{high}")

    q_start = r.quantity("start.q", "rad", n, allow_zero=True, allow_negative=True)
    lower, upper = np.array(model.lowerPositionLimit), np.array(model.upperPositionLimit)
    outside = [free[i] for i in np.flatnonzero((q_start < lower) | (q_start > upper))]
    if outside:
        r.fail("start.q", f"is outside the URDF joint limits for {', '.join(outside)}")
    return RobotDescription(
        path=path, name=name, description=description, urdf_path=urdf_path,
        joint_names=tuple(free),
        locked_joints={joint: float(np.atleast_1d(entry["value"])[0]) for joint, entry in locked.items()},
        base_model=model, dt=dt, actuation=actuation, q_start=q_start, table=table)


def _urdf_path(r: FileReader, folder: Path) -> Path:
    package = r.get("urdf.package", str, default=None, required=False)
    rel = r.get("urdf.path", str)
    base = example_robot_data_dir() if package == "example-robot-data" else folder
    if package not in (None, "example-robot-data"):
        r.fail("urdf.package", f"'{package}' is not supported; use 'example-robot-data' or omit it "
                               "for a URDF inside the robot folder")
    path = (base / rel).resolve()
    if not path.is_file():
        r.fail("urdf.path", f"names a file that does not exist: {path}")
    return path


def _urdf_model(r: FileReader, urdf_path: Path, free: list[str], continuous: dict) -> pin.Model:
    """The URDF's model, its continuous joints revolute over the range [joints.continuous] gives
    (a free one must have one; a locked one turns over [-pi, pi]): linmpc's models take one angle
    per joint, where Pinocchio would give a continuous joint two coordinates (cos, sin)."""
    try:
        root = ElementTree.fromstring(urdf_path.read_text())
    except ElementTree.ParseError as err:
        raise RobotFileError(f"{r.path}: URDF {urdf_path} does not parse: {err}") from None
    joints = {j.get("name"): j for j in root.findall("joint")}   # not a <transmission>'s
    for joint in continuous:
        if joint not in joints or joints[joint].get("type") != "continuous":
            r.fail(f"joints.continuous.{joint}", f"is not a continuous joint of {urdf_path.name}")
    for name, element in joints.items():
        if element.get("type") != "continuous":
            continue
        lower, upper = CONTINUOUS_RANGE_RAD
        if name in free and name not in continuous:
            r.fail("joints.free", f"names '{name}', a continuous joint of {urdf_path.name}: give "
                                  f"its range in [joints.continuous] ({name} = {{ value = [{lower:.6f}, "
                                  f'{upper:.6f}], unit = "rad", source = "..." }})')
        if name in continuous:
            key = f"joints.continuous.{name}"
            lower, upper = r.quantity(key, "rad", 2, allow_zero=True, allow_negative=True)
            if not lower < upper:
                r.fail(key, f"must be a range [lower, upper] with lower < upper, got [{lower:g}, {upper:g}]")
        make_revolute(element, lower, upper)
    try:
        return pin.buildModelFromXML(ElementTree.tostring(root, encoding="unicode"))
    except Exception as err:  # Pinocchio raises plain RuntimeError/ValueError on bad XML
        raise RobotFileError(f"{r.path}: URDF {urdf_path} does not parse: {err}") from None


def _reduced_model(r: FileReader, urdf_path: Path, free: list[str], locked: dict,
                   continuous: dict) -> pin.Model:
    """The URDF's model with every joint but the free ones locked (at the file's angle, else 0)."""
    full = _urdf_model(r, urdf_path, free, continuous)
    names = list(full.names)
    for joint in free:
        if joint not in names:
            r.fail("joints.free", f"names '{joint}', which is not a joint of {urdf_path.name}")
    for joint in continuous:
        if joint not in free:
            r.fail(f"joints.continuous.{joint}", "gives the range of a joint that is not free")
    if len(set(free)) != len(free):
        r.fail("joints.free", "lists a joint twice")
    q_ref = pin.neutral(full)
    for joint, entry in locked.items():
        if joint not in names:
            r.fail(f"joints.locked.{joint}", f"is not a joint of {urdf_path.name}")
        if joint in free:
            r.fail(f"joints.locked.{joint}", "is also listed as free")
        jmodel = full.joints[full.getJointId(joint)]
        unit = "m" if PRISMATIC.search(jmodel.shortname()) else "rad"
        value = r.quantity(f"joints.locked.{joint}", unit, None, allow_zero=True, allow_negative=True)
        if jmodel.nq != 1:
            r.fail(f"joints.locked.{joint}", "locks a joint with more than one coordinate")
        lower, upper = full.lowerPositionLimit[jmodel.idx_q], full.upperPositionLimit[jmodel.idx_q]
        if not lower <= value[0] <= upper:
            r.fail(f"joints.locked.{joint}",
                   f"is {value[0]:g} {unit}, outside the URDF joint limits [{lower:g}, {upper:g}]")
        q_ref[jmodel.idx_q] = value[0]
    lock_ids = [full.getJointId(nm) for nm in names[1:] if nm not in free]
    reduced = pin.buildReducedModel(full, lock_ids, q_ref)
    order = [reduced.names[i] for i in range(1, reduced.njoints)]
    if order != list(free):
        r.fail("joints.free", f"must list the joints in kinematic order: {', '.join(order)}")
    try:
        RigidBodyTree.from_pinocchio(reduced)
    except UnsupportedModelError as err:
        raise RobotFileError(f"{r.path}: {err}") from None
    return reduced
