"""MuJoCo as the plant: the robot's URDF compiled by MuJoCo, its locked joints welded at the file's
angles, the impedance law as MuJoCo actuators and gravity compensated as the arm's own
controller does it (every body's ``gravcomp``), integrated by MuJoCo's RK4 at the substep linmpc's
plant takes. So a closed loop runs against another engine's reading of the same URDF, not
against the model the controller was built from.

Options for what the URDF carries and the model leaves out: ``real_limits``, as linmpc's plant
takes it (the actuator torque clamped at the URDF effort, the URDF's joint damping).

Only impedance-actuated robots: the pneumatic model's chamber pressures are states with their own
dynamics (Eq. 10-17) that MuJoCo's actuators do not express; Nightcrawler stays on linmpc's plant.
"""
from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import numpy as np
import pinocchio as pin

from linmpc.codegen.robot import Robot
from linmpc.codegen.urdf_tree import make_revolute

from .plant import SimulatedPlant

MOVABLE = ("revolute", "continuous", "prismatic")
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


def mujoco_urdf(robot: Robot) -> str:
    """The robot's URDF as MuJoCo takes it: no visual or collision geometry (the plant needs no
    meshes), every joint but the free ones welded at its locked value, the free continuous ones
    revolute over the robot's range."""
    root = ElementTree.fromstring(robot.urdf_path.read_text())
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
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
    root.insert(0, ElementTree.fromstring(COMPILER))
    return ElementTree.tostring(root, encoding="unicode")


class MujocoPlant(SimulatedPlant):
    """Simulates ``robot`` one control period at a time in MuJoCo."""

    name = "mujoco"

    def __init__(self, robot: Robot, substeps: int | None = None, real_limits: bool = False):
        try:
            import mujoco
        except ImportError:
            raise MujocoPlantError("the MuJoCo plant needs the mujoco package (pip install "
                                   "'linmpc[mujoco]')") from None
        if robot.actuation.name != "impedance":
            raise MujocoPlantError(
                f"{robot.name}: the {robot.actuation.name} model's actuator states (Eq. 10-17) "
                "have no MuJoCo actuator; this robot runs on linmpc's plant")
        self._mujoco = mujoco
        self.robot = robot
        self.real_limits = real_limits
        substeps = robot.rk4_substeps() if substeps is None else substeps
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        self.substeps = int(substeps)
        self.model = self._compiled(mujoco)
        self.data = mujoco.MjData(self.model)

    def _compiled(self, mujoco):
        robot = self.robot
        spec = mujoco.MjSpec.from_string(mujoco_urdf(robot))
        joints = {joint.name: joint for joint in spec.joints}
        if [j.name for j in spec.joints] != list(robot.joint_names):
            raise MujocoPlantError(f"{robot.name}: MuJoCo's joints {[j.name for j in spec.joints]} "
                                   f"are not the robot's free joints {list(robot.joint_names)}")
        for body in spec.bodies:
            body.gravcomp = 1.0
        kp, kd = robot.actuation.values["kp"], robot.actuation.values["kd"]
        for i, name in enumerate(robot.joint_names):
            joint = joints[name]
            joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
            joint.armature = 0.0
            joint.frictionloss = 0.0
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
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        model = spec.compile()
        self._apply_body_parameters(model)
        return model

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

    def dynamics(self, x, u) -> np.ndarray:
        """xdot of the plant at (x, u): MuJoCo's accelerations."""
        x = np.asarray(x, dtype=float)
        self._load(x, np.asarray(u, dtype=float))
        self._mujoco.mj_forward(self.model, self.data)
        n = self.robot.n_joints
        return np.concatenate([self.data.qacc.copy(), x[:n]])

    def step(self, x, u) -> np.ndarray:
        """State after one control period with input u held."""
        self._load(np.asarray(x, dtype=float), np.asarray(u, dtype=float))
        for _ in range(self.substeps):
            self._mujoco.mj_step(self.model, self.data)
        return np.concatenate([self.data.qvel, self.data.qpos])
