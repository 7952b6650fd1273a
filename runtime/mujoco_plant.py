"""MuJoCo as the plant: the robot's URDF compiled by MuJoCo, its locked joints welded at the file's
angles, the impedance law as MuJoCo actuators and gravity compensated as the arm's own
controller does it (every body's ``gravcomp``), integrated by MuJoCo's RK4 at the substep linmpc's
plant takes. So a closed loop runs against another engine's reading of the same URDF, not
against the model the controller was built from.

What the URDF carries and the model leaves out: ``real_limits``, as linmpc's plant takes it (the
actuator torque clamped at the URDF effort, the URDF's joint damping), and the plant's OPTIONS:
the URDF's joint friction, its joint limits and contacts between the links' collision geometry
(primitives and the meshes MuJoCo reads, STL and OBJ; Collada meshes are left out and counted).

MuJoCo resets a simulation that goes unstable (a NaN or huge acceleration, velocity or position)
and says so in a warning; the plant's step returns a state of NaN then, which a closed loop
reports as diverged, and MuJoCo's warnings go to Python's ``warnings`` instead of a
MUJOCO_LOG.TXT in the working folder.

Only impedance-actuated robots: the pneumatic model's chamber pressures are states with their own
dynamics (Eq. 10-17) that MuJoCo's actuators do not express; Nightcrawler stays on linmpc's plant.
"""
from __future__ import annotations

import warnings
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pinocchio as pin

from linmpc.codegen.robot import Robot
from linmpc.codegen.robot_file import example_robot_data_dir
from linmpc.codegen.urdf_tree import make_revolute

from .plant import SimulatedPlant

MOVABLE = ("revolute", "continuous", "prismatic")
MESH_SUFFIXES = (".stl", ".obj")            # the mesh files MuJoCo reads
# MuJoCo's URDF import, told to keep the URDF's inertias as they are and fuse what no joint moves
# (as Pinocchio's reduced model does).
COMPILER = ('<mujoco><compiler angle="radian" discardvisual="true" fusestatic="true" '
            'balanceinertia="false" inertiafromgeom="false" strippath="false"/></mujoco>')


class MujocoPlantError(ValueError):
    """A robot MuJoCo cannot be the plant of; the message says why."""


def _vector(text: str | None, default: str) -> np.ndarray:
    return np.array([float(v) for v in (text or default).split()])


def _welded(joint: ElementTree.Element, value: float) -> None:
    """The joint made fixed with its child where ``value`` puts it (rad, or m if prismatic)."""
    origin = joint.find("origin")
    if origin is None:
        origin = ElementTree.SubElement(joint, "origin")
    rotation = pin.rpy.rpyToMatrix(*_vector(origin.get("rpy"), "0 0 0"))
    translation = _vector(origin.get("xyz"), "0 0 0")
    axis_element = joint.find("axis")
    axis = _vector(None if axis_element is None else axis_element.get("xyz"), "1 0 0")
    axis = axis / np.linalg.norm(axis)
    if joint.get("type") == "prismatic":
        translation = translation + rotation @ axis * value
    else:
        rotation = rotation @ pin.AngleAxis(value, axis).matrix()
    origin.set("xyz", " ".join(repr(float(v)) for v in translation))
    origin.set("rpy", " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(rotation)))
    joint.set("type", "fixed")
    for tag in ("axis", "limit", "mimic", "dynamics", "calibration", "safety_controller"):
        for child in joint.findall(tag):
            joint.remove(child)


def mesh_file(filename: str, urdf_path: Path) -> Path | None:
    """The file a URDF's mesh ``filename`` names, where MuJoCo can read it: a ``package://``
    path of example-robot-data, or a path relative to the URDF; None for another package, a
    missing file or a format MuJoCo does not read (Collada)."""
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        if package != "example-robot-data":
            return None
        path = example_robot_data_dir().parent / rest
    else:
        path = urdf_path.parent / filename.removeprefix("file://")
    return path.resolve() if path.suffix.lower() in MESH_SUFFIXES and path.is_file() else None


def _keep_geometry(link: ElementTree.Element, tag: str, urdf_path: Path) -> int:
    """Keeps ``link``'s <tag> elements MuJoCo reads, their meshes at absolute paths; removes the
    others and returns how many."""
    dropped = 0
    for element in link.findall(tag):
        mesh = element.find("geometry/mesh")
        path = None if mesh is None else mesh_file(mesh.get("filename", ""), urdf_path)
        if mesh is not None and path is None:
            link.remove(element)
            dropped += 1
        elif path is not None:
            mesh.set("filename", str(path))
    return dropped


def mujoco_urdf(robot: Robot, geometry: str | None = None) -> tuple[str, int]:
    """(the robot's URDF as MuJoCo takes it, how many of its geometries were left out): only the
    ``geometry`` ("visual" or "collision") MuJoCo reads, or none; every joint but the free ones
    welded at its locked value, the free continuous ones revolute over the robot's range."""
    root = ElementTree.fromstring(robot.urdf_path.read_text())
    dropped = 0
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            if tag == geometry:
                dropped += _keep_geometry(link, tag, robot.urdf_path)
            else:
                for child in link.findall(tag):
                    link.remove(child)
    free = dict(zip(robot.joint_names, zip(robot.q_lower, robot.q_upper)))
    for joint in root.findall("joint"):         # not a <transmission>'s
        name = joint.get("name")
        if name in free:
            if joint.get("type") == "continuous":
                make_revolute(joint, *free[name])
        elif joint.get("type") in MOVABLE:
            _welded(joint, robot.locked_joints.get(name, 0.0))
    compiler = ElementTree.fromstring(COMPILER)
    compiler.find("compiler").set("discardvisual", "false" if geometry == "visual" else "true")
    root.insert(0, compiler)
    return ElementTree.tostring(root, encoding="unicode"), dropped


class MujocoPlant(SimulatedPlant):
    """Simulates ``robot`` one control period at a time in MuJoCo."""

    name = "mujoco"
    OPTIONS = {
        "friction": "the URDF's joint friction (<dynamics friction>, N m) as MuJoCo's frictionloss",
        "joint-limits": "the URDF's joint position limits as MuJoCo's limit constraints",
        "contacts": "contacts between the links' collision geometry (primitives, STL and OBJ "
                    "meshes; not Collada), but for parent and child and the links that touch at "
                    "the start pose",
    }

    def __init__(self, robot: Robot, substeps: int | None = None, real_limits: bool = False,
                 options: tuple[str, ...] = ()):
        try:
            import mujoco
        except ImportError:
            raise MujocoPlantError("the MuJoCo plant needs the mujoco package (pip install "
                                   "'linmpc[mujoco]')") from None
        if robot.actuation.name != "impedance":
            raise MujocoPlantError(
                f"{robot.name}: the {robot.actuation.name} model's actuator states (Eq. 10-17) "
                "have no MuJoCo actuator; this robot runs on linmpc's plant")
        mujoco.set_mju_user_warning(lambda message: warnings.warn(f"MuJoCo: {message}", RuntimeWarning))
        self._unstable = [mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                          mujoco.mjtWarning.mjWARN_BADQACC]
        self._mujoco = mujoco
        self.robot = robot
        self.real_limits = real_limits
        self.options = self.checked_options(options)
        substeps = robot.rk4_substeps() if substeps is None else substeps
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        self.substeps = int(substeps)
        self.model = self._compiled(mujoco)
        self.data = mujoco.MjData(self.model)

    def _compiled(self, mujoco):
        robot = self.robot
        urdf, self.geometry_left_out = mujoco_urdf(robot, "collision" if "contacts" in self.options else None)
        spec = mujoco.MjSpec.from_string(urdf)
        joints = {joint.name: joint for joint in spec.joints}
        if [j.name for j in spec.joints] != list(robot.joint_names):
            raise MujocoPlantError(f"{robot.name}: MuJoCo's joints {[j.name for j in spec.joints]} "
                                   f"are not the robot's free joints {list(robot.joint_names)}")
        for body in spec.bodies:
            body.gravcomp = 1.0
        kp, kd = robot.actuation.values["kp"], robot.actuation.values["kd"]
        friction = np.asarray(robot.pinocchio_model.friction)
        for i, name in enumerate(robot.joint_names):
            joint = joints[name]
            if "joint-limits" not in self.options:     # else the URDF's range, as imported
                joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
            joint.armature = 0.0
            joint.frictionloss = float(friction[i]) if "friction" in self.options else 0.0
            if not self.real_limits:
                joint.damping = [0.0, 0.0, 0.0]   # MuJoCo 4: a damping polynomial
            joint.actfrclimited = (mujoco.mjtLimited.mjLIMITED_TRUE if self.real_limits
                                   else mujoco.mjtLimited.mjLIMITED_FALSE)
            joint.actfrcrange = [-robot.effort_limit[i], robot.effort_limit[i]]
            # tau = Kp (qdes - q) - Kd qd: gain Kp on ctrl = qdes, bias -Kp q - Kd qd
            spec.add_actuator(name=f"impedance_{name}", target=name,
                              trntype=mujoco.mjtTrn.mjTRN_JOINT,
                              gaintype=mujoco.mjtGain.mjGAIN_FIXED, biastype=mujoco.mjtBias.mjBIAS_AFFINE,
                              gainprm=[kp[i]] + [0.0] * 9, biasprm=[0.0, -kp[i], -kd[i]] + [0.0] * 7)
        spec.option.timestep = robot.dt / self.substeps
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
        if "contacts" not in self.options:
            spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        model = spec.compile()
        self.excluded_contacts = self._exclude_contacts_at_start(spec, model) if "contacts" in self.options else []
        if self.excluded_contacts:
            model = spec.compile()
        self._apply_body_parameters(model)
        return model

    def _exclude_contacts_at_start(self, spec, model) -> list[tuple[str, str]]:
        """The pairs of bodies in contact at the robot's start pose, excluded from contact in
        ``spec`` (the rule of MoveIt's setup assistant for links "in collision by default":
        collision meshes of neighbouring links overlap by construction)."""
        mujoco = self._mujoco
        data = mujoco.MjData(model)
        data.qpos[:] = self.robot.q_start
        mujoco.mj_forward(model, data)
        pairs = sorted({tuple(sorted((model.body(model.geom_bodyid[contact.geom1]).name,
                                      model.body(model.geom_bodyid[contact.geom2]).name)))
                        for contact in data.contact[:data.ncon]})
        for first, second in pairs:
            spec.add_exclude(bodyname1=first, bodyname2=second)
        return pairs

    def _apply_body_parameters(self, model) -> None:
        """The robot's mass and inertia factors and payload on MuJoCo's bodies (each the link of
        a free joint with what it carries fused in, as Pinocchio's are), as Robot applies them."""
        body = self.robot.body_parameters
        for i in range(self.robot.n_joints):
            b = model.jnt_bodyid[i]
            rotation = np.zeros(9)
            self._mujoco.mju_quat2Mat(rotation, model.body_iquat[b])
            rotation = rotation.reshape(3, 3)
            inertia = pin.Inertia(model.body_mass[b] * body["mass_scale"][i], model.body_ipos[b].copy(),
                                  rotation @ np.diag(model.body_inertia[b]) @ rotation.T
                                  * body["inertia_scale"][i])
            if i == self.robot.n_joints - 1:
                inertia = inertia + pin.Inertia(float(body["payload_mass"][0]),
                                                np.asarray(body["payload_com"], dtype=float), np.zeros((3, 3)))
            moments, axes = np.linalg.eigh(inertia.inertia)
            if np.linalg.det(axes) < 0:
                axes[:, 0] = -axes[:, 0]
            quaternion = np.zeros(4)
            self._mujoco.mju_mat2Quat(quaternion, axes.flatten())
            model.body_mass[b], model.body_ipos[b] = inertia.mass, inertia.lever
            model.body_inertia[b], model.body_iquat[b] = moments, quaternion
            # the compiler marked bodies whose inertial frame is their own, which then skip
            # body_ipos and body_iquat: these are set here
            model.body_sameframe[b] = 0

    def save(self, path) -> None:
        """MuJoCo's compiled model as it runs (body parameters applied) to ``path`` (.mjb), for
        MuJoCo's C library (mj_loadModel): the generated folder's rt_main."""
        self._mujoco.mj_saveModel(self.model, str(path), None)

    def _load(self, x, u) -> None:
        n = self.robot.n_joints
        self.data.qvel[:] = x[:n]
        self.data.qpos[:] = x[n:2 * n]
        self.data.ctrl[:] = u
        self.data.qfrc_applied[:] = self.robot.body_parameters["external_torque"]

    def dynamics(self, x, u) -> np.ndarray:
        """xdot of the plant at (x, u): MuJoCo's accelerations."""
        x = np.asarray(x, dtype=float)
        self._load(x, np.asarray(u, dtype=float))
        self._mujoco.mj_forward(self.model, self.data)
        n = self.robot.n_joints
        return np.concatenate([self.data.qacc.copy(), x[:n]])

    def step(self, x, u) -> np.ndarray:
        """State after one control period with input u held; NaN where MuJoCo found the
        simulation unstable (and reset it)."""
        self._load(np.asarray(x, dtype=float), np.asarray(u, dtype=float))
        before = [self.data.warning[w].number for w in self._unstable]
        for _ in range(self.substeps):
            self._mujoco.mj_step(self.model, self.data)
        if [self.data.warning[w].number for w in self._unstable] != before:
            return np.full(self.robot.n_states, np.nan)
        return np.concatenate([self.data.qvel, self.data.qpos])
