"""`linmpc new` (codegen/scaffold.py, runtime/new_command.py): a robot folder from a URDF that
loads and reaches its step goals with every method; each bad input gets a one-line error and
leaves nothing written."""
import re

import numpy as np
import pytest
from click.testing import CliRunner

import linmpc
from linmpc.runtime.cli import cli

LINK = """  <link name="{name}">
    <inertial><origin xyz="0 0 {com}"/><mass value="{mass}"/>
      <inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="package://arm3_description/meshes/{name}.stl"/></geometry></visual>
  </link>
"""


def joint(name, kind, parent, child, z=0.3, axis="0 1 0", limit='lower="-2" upper="2" effort="20" velocity="3"',
          extra=""):
    limit_tag = f"<limit {limit}/>" if limit else ""
    return (f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 {z}"/><axis xyz="{axis}"/>{limit_tag}{extra}</joint>\n')


def arm_urdf(joints_xml=None, links=("base", "link1", "link2", "link3", "hand", "left_finger", "right_finger")):
    """A 3-link arm: a revolute shoulder about z, a continuous elbow, a revolute wrist, and a hand
    with two prismatic fingers, the right one mimicking the left."""
    if joints_xml is None:
        joints_xml = (joint("shoulder", "revolute", "base", "link1", z=0.1, axis="0 0 1")
                      + joint("elbow", "continuous", "link1", "link2", limit='effort="15" velocity="3"')
                      + joint("wrist", "revolute", "link2", "link3")
                      + joint("hand_mount", "fixed", "link3", "hand", z=0.2, limit="")
                      + joint("left_finger_joint", "prismatic", "hand", "left_finger", z=0.05, axis="1 0 0",
                              limit='lower="0" upper="0.04" effort="10" velocity="0.1"')
                      + joint("right_finger_joint", "prismatic", "hand", "right_finger", z=0.05, axis="-1 0 0",
                              limit='lower="0" upper="0.04" effort="10" velocity="0.1"',
                              extra='<mimic joint="left_finger_joint"/>'))
    masses = {"base": 2.0, "link1": 1.5, "link2": 1.0, "link3": 0.5, "hand": 0.3,
              "left_finger": 0.02, "right_finger": 0.02, "massless": 0.0}
    body = "".join(LINK.format(name=name, mass=masses.get(name, 0.5), com=0.15,
                               i=0.01 * masses.get(name, 0.5)) for name in links)
    # a ROS transmission names the elbow too: the joints are the <robot>'s own <joint> elements
    transmission = ('  <transmission name="elbow_drive"><joint name="elbow"><hardwareInterface>'
                    'EffortJointInterface</hardwareInterface></joint></transmission>\n')
    return f'<?xml version="1.0"?>\n<robot name="arm3">\n{body}{joints_xml}{transmission}</robot>\n'


@pytest.fixture
def packages(tmp_path):
    """A ROS package folder holding arm3_description (its meshes' package)."""
    folder = tmp_path / "ros" / "arm3_description" / "meshes"
    folder.mkdir(parents=True)
    return tmp_path / "ros"


def new(*args):
    return CliRunner().invoke(cli, ["new", *map(str, args)])


@pytest.mark.builds_c
def test_new_writes_an_arm_that_loads_and_reaches_its_goals_with_every_method(tmp_path, packages):
    urdf = tmp_path / "arm3.urdf"
    urdf.write_text(arm_urdf())
    out = tmp_path / "arm3"
    result = new("arm3", "--urdf", urdf, "--out", out, "--package-dir", packages)
    assert result.exit_code == 0, result.output
    assert "arm3: every method reached every step goal" in result.output
    for method in ("TS", "FS", "CT"):
        assert f"arm3: {method} reached 3 of 3 step goals (compiled" in result.output
    text = (out / "robot.toml").read_text()
    assert (out / "arm3.urdf").read_text() == urdf.read_text()          # the user's URDF copied
    assert f"package://arm3_description/ (its meshes) found in {packages / 'arm3_description'}" in text
    rob = linmpc.load_robot(out)
    assert rob.joint_names == ["shoulder", "elbow", "wrist"]
    table = rob.table
    assert table["joints"]["continuous"]["elbow"]["value"] == pytest.approx([-np.pi, np.pi], abs=1e-6)
    locked = table["joints"]["locked"]
    assert set(locked) == {"left_finger_joint", "right_finger_joint"}
    assert all(entry["unit"] == "m" for entry in locked.values())
    assert "mimics left_finger_joint" in locked["right_finger_joint"]["source"]
    # every value the rules wrote says so
    for key in ("dt", "kp", "kd"):
        assert table["parameters"][key]["source"].startswith("scaffold: ")
    assert table["start"]["q"]["source"].startswith("scaffold: ")
    assert len(table["studies"]["steps"]["tests"]) == 3
    # kp = m w^2 (one natural frequency for every joint) up to effort / EFFORT_ERROR_RAD
    import pinocchio as pin
    from linmpc.codegen.scaffold import EFFORT_ERROR_RAD, NATURAL_FREQUENCY_RAD_S
    model = rob.pinocchio_model
    inertia = np.diag(pin.crba(model, model.createData(), rob.q_start))
    expected = np.minimum(inertia * NATURAL_FREQUENCY_RAD_S ** 2, rob.effort_limit / EFFORT_ERROR_RAD)
    np.testing.assert_allclose(rob.actuation.values["kp"], expected, rtol=1e-3)
    # written again only with --force
    again = new("arm3", "--urdf", urdf, "--out", out, "--package-dir", packages, "--no-check")
    assert again.exit_code != 0 and "exists" in again.output and "--force" in again.output


@pytest.mark.builds_c
def test_a_missed_goal_names_the_method_the_joint_and_what_to_change(tmp_path, packages, monkeypatch):
    """Step tests too short to settle (0.05 s): every method misses, each named with the joint
    furthest from its goal and a change to make; the command fails, the file stays for editing."""
    import linmpc.codegen.scaffold as scaffold_module
    monkeypatch.setattr(scaffold_module, "STEP_DURATION_S", 0.05)
    urdf = tmp_path / "arm3.urdf"
    urdf.write_text(arm_urdf())
    result = new("arm3", "--urdf", urdf, "--out", tmp_path / "arm3", "--package-dir", packages)
    assert result.exit_code == 1, result.output
    missed = re.findall(r"^  (TS|FS|CT) missed the goal of test '(out|back|the other way)': "
                        r"(shoulder|elbow|wrist) was up to [0-9.]+ deg from it over the last 0.2 s "
                        r".*; raise \[mpc\.(ts|fs|ct)\.weights\]",
                        result.output, re.M)
    assert {m[0] for m in missed} == {"TS", "FS", "CT"} and len(missed) == 9, result.output
    assert "arm3: 9 problems" in result.output
    assert (tmp_path / "arm3" / "robot.toml").is_file()


def bad_joints(kind):
    base = joint("shoulder", "revolute", "base", "link1")
    return {
        "floating": joint("free_base", "floating", "base", "link1", limit=""),
        "closed": base + joint("loop", "revolute", "base", "link1"),
        "fixed only": joint("weld", "fixed", "base", "link1", limit=""),
        "zero effort": joint("shoulder", "revolute", "base", "link1",
                             limit='lower="-1" upper="1" effort="0" velocity="1"'),
        "prismatic": joint("slide", "prismatic", "base", "link1",
                           limit='lower="0" upper="0.5" effort="10" velocity="1"'),
        "massless": joint("shoulder", "revolute", "base", "massless"),
        "missing link": base + joint("elbow", "revolute", "link1", "ghost"),
        "loop": base + joint("a", "revolute", "link2", "link3") + joint("b", "revolute", "link3", "link2"),
    }[kind]


@pytest.mark.parametrize("kind,message", [
    ("floating", "joint 'free_base' is floating: linmpc controls fixed-base arms"),
    ("closed", "link 'link1' is the child of joints 'shoulder' and 'loop': a closed chain"),
    ("fixed only", "no movable joint"),
    ("zero effort", "joint 'shoulder' has zero effort"),
    ("prismatic", "joint 'slide' is prismatic: linmpc's models take revolute joints"),
    ("massless", "joint 'shoulder' moves no inertia at the start"),
    ("missing link", "joint 'elbow' names the link 'ghost', which the URDF does not define"),
    ("loop", "links link2, link3 are not connected to the base link base"),
])
def test_bad_urdfs_get_one_line_naming_the_problem(tmp_path, packages, kind, message):
    urdf = tmp_path / "bad.urdf"
    links = {"massless": ("base", "massless"), "loop": ("base", "link1", "link2", "link3")}
    urdf.write_text(arm_urdf(bad_joints(kind), links=links.get(kind, ("base", "link1"))))
    result = new("bad", "--urdf", urdf, "--out", tmp_path / "bad", "--package-dir", packages)
    assert result.exit_code != 0
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0], result.output
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("case,message", [
    ("not xml", "not a URDF, the XML does not parse"),
    ("no tip", "no link 'nowhere'"),
    ("prismatic free", "joint 'left_finger_joint' is prismatic"),
    ("no package", "its meshes name package://arm3_description/, a ROS package found in none of the package folders"),
    ("bad lock", "'shoulder' is not JOINT=VALUE"),
    ("fixed lock", "--lock names 'hand_mount', a fixed joint, which does not move"),
    ("bad name", "robot name 'Arm-3' must match"),
])
def test_bad_choices_get_one_line_naming_the_problem(tmp_path, packages, monkeypatch, case, message):
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    urdf = tmp_path / "arm3.urdf"
    urdf.write_text("<robot name='x'><link name='a'></robot" if case == "not xml" else arm_urdf())
    extra = {"no tip": ["--tip", "nowhere"], "prismatic free": ["--free", "shoulder,left_finger_joint"],
             "bad lock": ["--lock", "shoulder"], "fixed lock": ["--lock", "hand_mount=0.3"]}.get(case, [])
    name = "Arm-3" if case == "bad name" else "arm3"
    dirs = [] if case == "no package" else ["--package-dir", packages]
    result = new(name, "--urdf", urdf, "--out", tmp_path / "out", *dirs, *extra)
    assert result.exit_code != 0
    lines = result.output.strip().splitlines()
    assert lines[-1].startswith("Error: ") and message in lines[-1], result.output
    assert not re.search(r"Traceback", result.output)
    assert not (tmp_path / "out" / "robot.toml").exists()


def test_package_dirs_come_from_ros_package_path_too(tmp_path, packages, monkeypatch):
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(packages))
    urdf = tmp_path / "arm3.urdf"
    urdf.write_text(arm_urdf())
    result = new("arm3", "--urdf", urdf, "--out", tmp_path / "arm3", "--no-check")
    assert result.exit_code == 0, result.output
    assert linmpc.load_robot(tmp_path / "arm3").n_joints == 3


def test_a_tree_of_two_arms_asks_for_a_tip(tmp_path):
    arms = (joint("left", "revolute", "base", "link1") + joint("right", "revolute", "base", "link2"))
    urdf = tmp_path / "two.urdf"
    urdf.write_text(arm_urdf(arms, links=("base", "link1", "link2")).replace("package://", "file://"))
    result = new("two", "--urdf", urdf, "--out", tmp_path / "two", "--no-check")
    assert result.exit_code != 0 and "choose one with --tip LINK" in result.output
    chosen = new("two", "--urdf", urdf, "--out", tmp_path / "two", "--no-check", "--tip", "link2")
    assert chosen.exit_code == 0, chosen.output
    rob = linmpc.load_robot(tmp_path / "two")
    assert rob.joint_names == ["right"] and "left" in rob.table["joints"]["locked"]
