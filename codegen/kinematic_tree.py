"""The kinematic tree as the rigid-body algorithms read it from a Pinocchio model: constant data
only (no CasADi, so reading a robot file does not need it)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin


class UnsupportedModelError(ValueError):
    """The Pinocchio model holds a joint these algorithms do not cover."""


@dataclass(frozen=True)
class RigidBodyTree:
    """The constant description of a kinematic tree: what the algorithms read, nothing per-step."""

    parents: tuple[int, ...]          # parent joint index (0 = fixed base), per joint 1..n
    placements: tuple[np.ndarray, ...]  # 4x4 homogeneous placement of joint i in its parent
    axes: tuple[np.ndarray, ...]      # unit rotation axis in joint i's frame
    inertias: tuple  # 6x6 spatial inertia of body i in joint i's frame (numeric, or CasADi)
    gravity: np.ndarray               # linear gravity acceleration in the base frame (3,)
    bodies: tuple[tuple[float, np.ndarray, np.ndarray], ...] = ()  # (mass, com, inertia at com)

    @property
    def n(self) -> int:
        return len(self.parents)

    @classmethod
    def from_pinocchio(cls, model: pin.Model) -> "RigidBodyTree":
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        parents, placements, axes, inertias, bodies = [], [], [], [], []
        for i in range(1, model.njoints):
            joint = model.joints[i]
            name = model.names[i]
            if joint.nq != 1 or joint.nv != 1:
                raise UnsupportedModelError(
                    f"joint '{name}' ({joint.shortname()}) has nq={joint.nq}, nv={joint.nv}: "
                    "only 1-DoF revolute joints are supported")
            subspace = np.array(data.joints[i].S).reshape(6)
            if np.linalg.norm(subspace[:3]) > 1e-12 or abs(np.linalg.norm(subspace[3:]) - 1) > 1e-9:
                raise UnsupportedModelError(
                    f"joint '{name}' ({joint.shortname()}) is not a revolute joint")
            parents.append(int(model.parents[i]))
            placements.append(np.array(model.jointPlacements[i].homogeneous))
            axes.append(subspace[3:].copy())
            inertias.append(np.array(model.inertias[i].matrix()))
            body = model.inertias[i]
            bodies.append((float(body.mass), np.array(body.lever), np.array(body.inertia)))
        return cls(tuple(parents), tuple(placements), tuple(axes), tuple(inertias),
                   np.array(model.gravity.linear), tuple(bodies))
