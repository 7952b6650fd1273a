"""Pose to pose (runtime/studies/poses.py): the poses' joint goals from inverse kinematics,
checked by forward kinematics; the time-to-1-cm measure; the command's output."""
from __future__ import annotations

import json

import click
import numpy as np
import pinocchio as pin
import pytest
from click.testing import CliRunner

from linmpc.runtime.cli import cli
from linmpc.runtime.studies import poses
from conftest import robot


def gripper(rob, q) -> pin.SE3:
    """Forward kinematics of baxter7's gripper frame, straight from Pinocchio."""
    model = rob.pinocchio_model
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    return data.oMf[model.getFrameId("right_gripper")]


def test_joint_goals_put_the_gripper_at_each_pose():
    rob = robot("baxter7")
    frame, goals = poses.joint_goals(rob)
    assert frame == "right_gripper" and [g["name"] for g in goals] == ["pose 1", "pose 2"]
    for goal, pose in zip(goals, poses.pose_settings(rob)[1]):
        q = np.array(goal["q_goal_rad"])
        reached = gripper(rob, q)
        assert np.linalg.norm(reached.translation - np.array(pose.position_m)) < 1e-6
        wanted = pin.rpy.rpyToMatrix(*np.deg2rad(pose.rpy_deg))
        assert np.linalg.norm(pin.log3(reached.rotation.T @ wanted)) < 1e-6
        assert np.all(q > rob.q_lower + 0.5) and np.all(q < rob.q_upper - 0.5)
        assert goal["ik_position_residual_m"] < 1e-6
    positions = [np.array(p.position_m) for p in poses.pose_settings(rob)[1]]
    assert np.linalg.norm(positions[0] - positions[1]) > 0.5      # well apart
    q1, q2 = (np.array(g["q_goal_rad"]) for g in goals)
    assert np.max(np.abs(q1 - q2)) > 0.5                           # a real move of the arm


def test_inverse_kinematics_recovers_reachable_poses():
    """From the start pose, damped least squares reaches the gripper's pose at configurations
    around it (position and orientation), to 1e-9 m."""
    rob = robot("baxter7")
    rng = np.random.default_rng(3)
    for _ in range(5):
        q_true = rob.q_start + rng.uniform(-0.5, 0.5, rob.n_joints)
        goal = gripper(rob, q_true).copy()
        q, _ = poses.inverse_kinematics(rob, "right_gripper", goal, rob.q_start)
        position, orientation = poses.pose_errors(gripper(rob, q), goal)
        assert position < 1e-9 and orientation < 1e-9


def test_unreachable_pose_and_unknown_robot_are_named_errors():
    rob = robot("baxter7")
    far = pin.SE3(np.eye(3), np.array([3.0, 0.0, 0.0]))       # 3 m away: beyond the arm's reach
    with pytest.raises(poses.InverseKinematicsError, match="did not converge"):
        poses.inverse_kinematics(rob, "right_gripper", far, rob.q_start)
    with pytest.raises(click.UsageError, match=r"baxter's robot file defines no poses \(\[studies.poses\]\); robots with poses: baxter7"):
        poses.joint_goals(robot("baxter"))
    with pytest.raises(ValueError, match="no frame 'nosuch'"):
        poses.frame_placement(rob, "nosuch", rob.q_start)


def test_time_within_is_when_the_distance_stays_below():
    t = np.arange(6) * 0.1
    assert poses.time_within(t, [0.05, 0.02, 0.005, 0.02, 0.004, 0.003], 0.01) == pytest.approx(0.4)
    assert poses.time_within(t, [0.005] * 6, 0.01) == 0.0
    assert np.isnan(poses.time_within(t, [0.05, 0.0, 0.0, 0.0, 0.0, 0.02], 0.01))


@pytest.mark.builds_c
def test_poses_command_writes_json_and_figure(tmp_path):
    result = CliRunner().invoke(cli, ["poses", "baxter7", "--methods", "ct", "--duration", "0.3",
                                      "--json", str(tmp_path / "p.json"), "--plot", str(tmp_path / "p.png")])
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith("Frame `right_gripper`")
    assert "| pose 1 -> pose 2 | CT-MPC | compiled (riccati) |" in result.stdout   # baxter7's file's solver
    assert f"wrote {tmp_path / 'p.json'}" in result.stderr and "wrote" not in result.stdout
    data = json.loads((tmp_path / "p.json").read_text())
    assert [m["from"] for m in data["moves"]] == ["pose 1", "pose 2"]
    ct = data["moves"][0]["methods"]["ct"]
    assert ct["backend"] == "compiled" and len(ct["t_s"]) == len(ct["position_error_m"]) == 61
    # it starts at rest at pose 1: as far from pose 2 as the poses are apart
    apart = np.linalg.norm(np.subtract(*(p["position_m"] for p in data["poses"])))
    assert ct["position_error_m"][0] == pytest.approx(apart, abs=1e-6)
    assert ct["position_error_m"][-1] < ct["position_error_m"][0]
    assert (tmp_path / "p.png").stat().st_size > 20_000
