"""A URDF's joint tree as its XML states it, before any model is built: the joints with their type,
limits and mimic tag, the chain from the base to a tip link, and the ``package://`` paths its
meshes use. ``linmpc new`` (codegen/scaffold.py) chooses a robot's free joints from it; Pinocchio
builds the model (codegen/robot_reading.py).

Every problem is a UrdfError whose message is one line naming the file and what is wrong.
"""
from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from pathlib import Path

# Joint types a fixed-base arm's chain may hold; "floating" and "planar" joints move a base.
MOVABLE = ("revolute", "continuous", "prismatic")
BASE_MOVING = ("floating", "planar")
# Joints of a hand or gripper by their name: locked unless chosen free.
GRIPPER_NAME = re.compile(r"finger|gripper|jaw|thumb|knuckle|palm|hand", re.IGNORECASE)
PACKAGE_URL = re.compile(r"package://([^/]+)/")
# The range a continuous joint turns over where the robot file states none (a locked one's).
CONTINUOUS_RANGE_RAD = (-math.pi, math.pi)


class UrdfError(ValueError):
    """A URDF linmpc cannot make a robot of; the message names the file and the problem."""


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    parent: str                    # link
    child: str                     # link
    lower: float | None            # rad (m for a prismatic joint); None where the URDF gives none
    upper: float | None
    effort: float | None           # N*m (N)
    mimics: str | None             # the joint this one mimics

    @property
    def movable(self) -> bool:
        return self.type in MOVABLE

    @property
    def gripper_like(self) -> bool:
        return bool(GRIPPER_NAME.search(self.name))


@dataclass(frozen=True)
class UrdfTree:
    path: Path
    text: str
    links: tuple[str, ...]
    joints: tuple[UrdfJoint, ...]

    def joint(self, name: str) -> UrdfJoint:
        return next(j for j in self.joints if j.name == name)

    def path_to(self, link: str) -> list[UrdfJoint]:
        """The joints from the root to ``link``, base first."""
        if link not in self.links:
            raise UrdfError(f"{self.path}: no link '{link}'; its links: {', '.join(self.links)}")
        by_child = {j.child: j for j in self.joints}
        chain = []
        while link in by_child:
            chain.append(by_child[link])
            link = by_child[link].parent
        return chain[::-1]

    def leaves(self) -> list[str]:
        parents = {j.parent for j in self.joints}
        return [link for link in self.links if link not in parents]

    def arm_joints(self, chain: list[UrdfJoint]) -> list[UrdfJoint]:
        """The chain's joints an arm controller moves: movable, not mimicking another, not a
        hand's or gripper's."""
        return [j for j in chain if j.movable and j.mimics is None and not j.gripper_like]

    def default_tip(self) -> str:
        """The tip link of the longest arm in the tree: the child of the last arm joint on the
        paths with the most arm joints, which must all share those joints (a hand's fingers
        branch after them); else the tree holds several arms and a tip must be chosen."""
        arms = {}
        for leaf in self.leaves():
            joints = tuple(j.name for j in self.arm_joints(self.path_to(leaf)))
            arms.setdefault(joints, leaf)
        longest = max(len(joints) for joints in arms)
        if longest == 0:
            raise UrdfError(f"{self.path}: no movable joint (revolute or continuous, not a "
                            "gripper's or a mimic joint) on any chain from the base")
        candidates = [joints for joints in arms if len(joints) == longest]
        if len(candidates) > 1:
            tips = sorted(self.joint(joints[-1]).child for joints in candidates)
            raise UrdfError(f"{self.path}: the tree holds {len(candidates)} arms of {longest} "
                            f"joints (tips {', '.join(tips)}); choose one with --tip LINK")
        return self.rigid_tip(self.joint(candidates[0][-1]).child)

    def rigid_tip(self, link: str) -> str:
        """The deepest link fixed to ``link`` (a tool or hand frame past the last joint, whose
        motion the last joint's rotation moves, where the joint's own link sits on its axis)."""
        deepest, frontier = (0, link), [(0, link)]
        while frontier:
            depth, current = frontier.pop()
            deepest = max(deepest, (depth, current), key=lambda entry: entry[0])
            frontier += [(depth + 1, j.child) for j in self.joints if j.parent == current and j.type == "fixed"]
        return deepest[1]

    def packages(self) -> list[str]:
        """The ROS packages its ``package://`` paths name, in order of appearance."""
        return list(dict.fromkeys(PACKAGE_URL.findall(self.text)))


def _number(element, attribute: str) -> float | None:
    value = None if element is None else element.get(attribute)
    return None if value is None else float(value)


def read_urdf_tree(path: Path) -> UrdfTree:
    """The URDF's links and joints; UrdfError for XML that does not parse, a joint that moves the
    base, a closed chain (a link with two parent joints) or a joint without parent or child."""
    path = Path(path)
    try:
        text = path.read_text()
        root = ElementTree.fromstring(text)
    except OSError as err:
        raise UrdfError(f"{path}: cannot be read: {err.strerror}") from None
    except ElementTree.ParseError as err:
        raise UrdfError(f"{path}: not a URDF, the XML does not parse: {err}") from None
    if root.tag != "robot":
        raise UrdfError(f"{path}: not a URDF: its root element is <{root.tag}>, not <robot>")
    links = tuple(link.get("name") for link in root.findall("link"))
    joints, parent_of = [], {}
    for element in root.findall("joint"):
        name, kind = element.get("name"), element.get("type")
        parent, child = element.find("parent"), element.find("child")
        if parent is None or child is None:
            raise UrdfError(f"{path}: joint '{name}' has no parent or child link")
        parent, child = parent.get("link"), child.get("link")
        if kind in BASE_MOVING:
            raise UrdfError(f"{path}: joint '{name}' is {kind}: linmpc controls fixed-base arms "
                            "(a URDF whose base is fixed to the world)")
        if child in parent_of:
            raise UrdfError(f"{path}: link '{child}' is the child of joints '{parent_of[child]}' "
                            f"and '{name}': a closed chain, which linmpc cannot model")
        parent_of[child] = name
        limit, mimic = element.find("limit"), element.find("mimic")
        for link in (parent, child):
            if link not in links:
                raise UrdfError(f"{path}: joint '{name}' names the link '{link}', which the URDF "
                                "does not define")
        try:
            joints.append(UrdfJoint(name, kind, parent, child, _number(limit, "lower"),
                                    _number(limit, "upper"), _number(limit, "effort"),
                                    None if mimic is None else mimic.get("joint")))
        except ValueError as err:
            raise UrdfError(f"{path}: joint '{name}' has a limit that is not a number: {err}") from None
    roots = [link for link in links if link not in parent_of]
    if len(roots) != 1:
        raise UrdfError(f"{path}: the links form no single tree (links without a parent joint: "
                        f"{', '.join(roots) or 'none'})")
    reached, frontier = {roots[0]}, [roots[0]]
    while frontier:
        link = frontier.pop()
        for joint in joints:
            if joint.parent == link and joint.child not in reached:
                reached.add(joint.child)
                frontier.append(joint.child)
    if len(reached) != len(links):
        raise UrdfError(f"{path}: links {', '.join(l for l in links if l not in reached)} are not "
                        f"connected to the base link {roots[0]} (a loop of joints among them)")
    return UrdfTree(path, text, links, tuple(joints))


def make_revolute(joint: ElementTree.Element, lower: float, upper: float) -> None:
    """A URDF <joint> element (a continuous one) made revolute over [lower, upper] rad: linmpc's
    models take one angle per joint, where Pinocchio and MuJoCo would give a continuous joint two
    coordinates (cos, sin). Its effort and velocity limits stay."""
    limit = joint.find("limit")
    if limit is None:
        limit = ElementTree.SubElement(joint, "limit", effort="0", velocity="0")
    joint.set("type", "revolute")
    limit.set("lower", repr(float(lower)))
    limit.set("upper", repr(float(upper)))


def package_folders(package_dirs: list[Path]) -> list[Path]:
    """Where ROS packages are looked for: the given folders, then $ROS_PACKAGE_PATH's."""
    ros = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    return [Path(p) for p in package_dirs] + ros


def resolve_packages(tree: UrdfTree, package_dirs: list[Path]) -> dict[str, Path]:
    """Each package the URDF names, found as a folder of that name in (or being) one of the
    package folders; UrdfError naming the first one found nowhere."""
    folders = package_folders(package_dirs)
    found = {}
    for package in tree.packages():
        for folder in folders:
            for candidate in (folder / package, folder):
                if candidate.is_dir() and candidate.name == package:
                    found[package] = candidate.resolve()
                    break
            if package in found:
                break
        else:
            searched = ", ".join(str(f) for f in folders) or "nothing: no --package-dir, no $ROS_PACKAGE_PATH"
            raise UrdfError(f"{tree.path}: its meshes name package://{package}/, a ROS package "
                            f"found in none of the package folders (searched {searched}); "
                            "give its parent folder with --package-dir")
    return found

