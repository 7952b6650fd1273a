"""What docs/robots.md says of the URDF: joint damping is not read, continuous joints are
refused, and the documented fix (a revolute copy with limits) loads."""
import numpy as np
import pytest

import linmpc
from linmpc.codegen.robot_file import RobotFileError

ROBOT_TOML = """name = "arm"
model = "impedance"
[urdf]
path = "arm.urdf"
[joints]
free = ["j1", "j2"]
[parameters]
dt = { value = 0.005, unit = "s", source = "test" }
kp = { value = [10.0, 5.0], unit = "N*m/rad", source = "test" }
kd = { value = [1.0, 0.5], unit = "N*m*s/rad", source = "test" }
[start]
q = { value = [0.0, 0.3], unit = "rad", source = "test" }
"""
LINK = ('<link name="{name}"><inertial><mass value="1"/><origin xyz="0.2 0 0"/>'
        '<inertia ixx="0.01" iyy="0.02" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial></link>')
JOINT = ('<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
         '<origin xyz="{offset} 0 0"/><axis xyz="0 1 0"/>{limit}<dynamics damping="{damping}"/></joint>')
LIMIT = '<limit lower="-3.1" upper="3.1" effort="20" velocity="2"/>'
CONTINUOUS_LIMIT = '<limit effort="20" velocity="2"/>'


def arm(folder, second_joint="revolute", damping=0.0):
    """A two-link arm about y (gravity acts) in ``folder``; its second joint of ``second_joint``."""
    folder.mkdir()
    joints = [JOINT.format(name="j1", kind="revolute", parent="base", child="l1", offset=0,
                           limit=LIMIT, damping=damping),
              JOINT.format(name="j2", kind=second_joint, parent="l1", child="l2", offset=0.4,
                           limit=LIMIT if second_joint == "revolute" else CONTINUOUS_LIMIT,
                           damping=damping)]
    links = ['<link name="base"/>', LINK.format(name="l1"), LINK.format(name="l2")]
    (folder / "arm.urdf").write_text(f'<robot name="arm">{"".join(links + joints)}</robot>')
    (folder / "robot.toml").write_text(ROBOT_TOML)
    return folder


def test_urdf_joint_damping_changes_neither_model_nor_plant(tmp_path):
    undamped = linmpc.load_robot(arm(tmp_path / "undamped"))
    damped = linmpc.load_robot(arm(tmp_path / "damped", damping=5.0))
    x = np.array([2.0, -1.5, 0.4, 0.9])           # moving fast: damping would show
    u = np.array([0.1, 0.2])
    np.testing.assert_array_equal(damped.dynamics(x, u), undamped.dynamics(x, u))
    np.testing.assert_array_equal(np.array(damped.symbolic.dynamics(x, u)),
                                  np.array(undamped.symbolic.dynamics(x, u)))
    # kd is the damping: the joint torque's velocity term
    faster = x.copy()
    faster[0] += 1.0
    qdd_change = damped.dynamics(faster, u)[:2] - damped.dynamics(x, u)[:2]
    assert np.linalg.norm(qdd_change) > 0.1


def test_a_continuous_joint_turns_over_the_range_its_file_gives(tmp_path):
    """One angle per joint: a free continuous joint is revolute over [joints.continuous]'s range,
    which the file must give (else Pinocchio's two coordinates, cos and sin)."""
    with pytest.raises(RobotFileError, match=r"names 'j2', a continuous joint of arm.urdf: give its "
                                             r"range in \[joints.continuous\]"):
        linmpc.load_robot(arm(tmp_path / "continuous", second_joint="continuous"))
    ranged = arm(tmp_path / "ranged", second_joint="continuous")
    (ranged / "robot.toml").write_text(ROBOT_TOML + '[joints.continuous]\n'
                                       'j2 = { value = [-2.5, 2.5], unit = "rad", source = "test" }\n')
    turning = linmpc.load_robot(ranged)
    np.testing.assert_allclose(turning.q_lower, [-3.1, -2.5])
    np.testing.assert_allclose(turning.q_upper, [3.1, 2.5])
    np.testing.assert_allclose(turning.effort_limit, 20.0)
    fixed = linmpc.load_robot(arm(tmp_path / "revolute"))
    assert fixed.n_joints == 2
    np.testing.assert_allclose(fixed.q_lower, -3.1)
    np.testing.assert_allclose(fixed.q_upper, 3.1)
    np.testing.assert_allclose(fixed.effort_limit, 20.0)
