"""The Cartesian-position MPC (codegen/linearization/cartesian_position.py): the symbolic forward
kinematics it tracks against Pinocchio's, generated only for robots that opt in, its QP the same
condensed and sparse, and in closed loop it brings the gripper's position, not its orientation,
to the goal."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from linmpc.codegen.kinematic_tree import RigidBodyTree
from linmpc.codegen.linearization import make_linearization
from linmpc.codegen.methods import methods_for
from linmpc.codegen.mpc import build_problem
from linmpc.codegen.rigid_body import point_position
from linmpc.codegen.robot_file import RobotFileError
from linmpc.runtime.controller import Controller
from linmpc.runtime.peers import high_accuracy_inputs
from linmpc.runtime.plant import Plant
from linmpc.runtime.studies import poses
from linmpc.runtime.studies.style import METHOD_LABELS
from conftest import ALL_ROBOTS, random_states, robot


@pytest.fixture(scope="module")
def cartesian():
    return make_linearization(robot("baxter7"), "cartesian")


def test_symbolic_forward_kinematics_matches_pinocchio(cartesian):
    """Every frame of every robot at random configurations, and the gripper's position
    Jacobian against Pinocchio's (world-aligned, linear rows)."""
    for name in ALL_ROBOTS:
        rob = robot(name)
        model = rob.base_model
        data = model.createData()
        tree = RigidBodyTree.from_pinocchio(model)
        q_sym = ca.SX.sym("q", rob.n_joints)
        frames = [f for f in model.frames if f.parentJoint > 0]
        fk = ca.Function("fk", [q_sym], [ca.horzcat(*[
            point_position(tree, q_sym, f.parentJoint - 1, np.array(f.placement.translation)) for f in frames])])
        x, _ = random_states(rob, 5, seed=1)
        for q in x[:, rob.n_joints:2 * rob.n_joints]:
            pin.framesForwardKinematics(model, data, q)
            expected = np.stack([data.oMf[model.getFrameId(f.name)].translation for f in frames], axis=1)
            np.testing.assert_allclose(np.array(fk(q)), expected, atol=1e-12)
    rob = robot("baxter7")
    model, data = rob.base_model, rob.base_model.createData()
    fid = model.getFrameId("right_gripper")
    for q in random_states(rob, 5, seed=2)[0][:, 7:14]:
        pin.computeJointJacobians(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        jacobian = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        np.testing.assert_allclose(np.array(cartesian.position_jacobian(q)), jacobian, atol=1e-12)
        np.testing.assert_allclose(np.array(cartesian.position(q)).ravel(), data.oMf[fid].translation,
                                   atol=1e-12)


def test_only_robots_that_opt_in_generate_it():
    assert methods_for(robot("baxter7")) == ["ts", "fs", "ct", "cartesian"]
    for name in ("baxter", "nightcrawler", "ur5", "panda"):
        assert methods_for(robot(name)) == ["ts", "fs", "ct"]
    assert METHOD_LABELS["cartesian"] == "Cartesian-MPC"


def test_a_missing_end_effector_is_a_named_error():
    rob = robot("baxter7")
    other = rob.with_mpc()
    other.table["mpc"]["cartesian"] = {"end_effector": "nosuch"}
    with pytest.raises(RobotFileError, match=r"\[mpc.cartesian\] end_effector must name a frame"):
        make_linearization(other, "cartesian")


def test_condensed_and_sparse_qps_give_the_same_first_input():
    """The tracked output enters both formulations (the condensed Hessian and gradient, the
    sparse objective): the same minimizer, to the 1e-10 solves' accuracy."""
    rob = robot("baxter7")
    x, u = random_states(rob, 1, seed=4)
    goal = np.clip(x[0, 7:14] + 0.2, rob.q_lower, rob.q_upper)
    inputs = []
    for formulation in ("condensed", "sparse"):
        problem = build_problem(rob, "cartesian", formulation)
        inputs.append(high_accuracy_inputs(problem, problem.data(x[0], goal, u[0])))
    np.testing.assert_allclose(inputs[0], inputs[1], atol=1e-6)


def test_it_brings_the_position_to_the_goal_and_leaves_the_orientation():
    """Pose 1 -> pose 2 (runtime/studies/poses.py): within 1 mm of the goal position after 1.5 s,
    while the orientation, which its cost does not see, stays more than 10 deg off."""
    rob = robot("baxter7")
    frame, goals = poses.joint_goals(rob)
    q1, q2 = (np.array(g["q_goal_rad"]) for g in goals)
    goal = poses.placement(poses.pose_settings(rob)[1][1])
    controller = Controller(rob, "cartesian", backend="python")
    plant, (x, _) = Plant(rob), rob.equilibrium(q1)
    for _ in range(int(round(1.5 / rob.dt))):
        step = controller.step(x, q2)
        assert step.ok, step.status
        x = plant.step(x, step.u)
    position, orientation = poses.pose_errors(poses.frame_placement(rob, frame, x[7:14]), goal)
    assert position < 1e-3 and orientation > np.deg2rad(10)


def test_a_method_the_robot_does_not_generate_is_a_usage_error():
    from click.testing import CliRunner
    from linmpc.runtime.cli import cli
    result = CliRunner().invoke(cli, ["steps", "baxter", "--methods", "cartesian"])
    assert result.exit_code == 2
    assert "baxter does not generate cartesian" in result.output and "[mpc.<method>]" in result.output
