"""The Cartesian-position MPC of the paper's reference [2]: FS's model, a cost on the end
effector's position only.

[2] controlled the 7-DoF Baxter with an essentially fixed-state linearized MPC whose cost tracks
the end effector's position (not its orientation, not the joint angles), the arm's other
freedoms left to the velocity and input-rate weights. Here the stage cost's tracking term is

    ||p(q0) + Jp(q0) (q_k - q0) - p(q_goal)||^2 * weight_tracking[0]       (1/m^2)

with p the end effector's position by forward kinematics (codegen/rigid_body.py, over CasADi
symbols) and Jp its position Jacobian at the measured q0: the position linearized at the
current state, as the dynamics are. The goal stays a joint vector (the C API is every method's):
the goal position is p(q_goal), computed in the generated code. The robot file names the frame
(``[mpc.cartesian] end_effector``); a robot generates this method only when its file has that
table (``opt_in``).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..kinematic_tree import RigidBodyTree
from ..rigid_body import point_position
from ..mpc_settings import mpc_tables
from ..robot_file import RobotFileError
from .fixed_state import FixedState


class CartesianPosition(FixedState):
    name = "cartesian"
    description = "fixed state, the cost on the end effector's position only (the paper's ref. [2])"
    label = "Cartesian"
    opt_in = True
    prediction_model_of = "fs"

    def __init__(self, robot, squarings: int | None = None):
        settings, _, _ = mpc_tables(robot.path, robot.table, self.name)
        frame = settings.get("end_effector")
        model = robot.base_model
        if not isinstance(frame, str) or not model.existFrame(frame):
            raise RobotFileError(f"{robot.path}: [mpc.{self.name}] end_effector must name a frame of "
                                 f"the URDF (e.g. a gripper), got {frame!r}")
        placement = model.frames[model.getFrameId(frame)]
        self.end_effector = frame
        q = ca.SX.sym("q", robot.n_joints)
        position = point_position(RigidBodyTree.from_pinocchio(model), q, placement.parentJoint - 1,
                                  np.array(placement.placement.translation))
        self.position = ca.Function("end_effector_position", [q], [position], ["q"], ["p"])
        self.position_jacobian = ca.Function("end_effector_jacobian", [q], [ca.jacobian(position, q)],
                                             ["q"], ["Jp"])
        super().__init__(robot, squarings)

    def tracked_output(self, x, goal, p):
        r = self.robot
        n = r.n_joints
        q0 = x[n:2 * n]
        jacobian = self.position_jacobian(q0)
        kind = type(x)
        output = ca.horzcat(kind(3, n), jacobian, kind(3, r.n_states - 2 * n))   # C x = Jp q
        return output, self.position(goal) - self.position(q0) + jacobian @ q0
