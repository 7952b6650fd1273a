"""Rigid-body algorithms over CasADi symbols, read from a Pinocchio model.

The PyPI build of Pinocchio has no ``pinocchio.casadi``, so the algorithms are written here once,
for any CasADi type (SX, MX, DM), from the joint placements, axes and inertias Pinocchio parsed.
Pinocchio remains the one URDF parser and the numeric oracle the tests compare against.

Spatial vectors are ordered [linear; angular] as in Pinocchio. ``X_i`` is the motion transform from
joint i's parent frame to its own frame; its transpose carries forces back to the parent.
Supported: fixed-base kinematic trees of 1-DoF revolute joints about any axis.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .kinematic_tree import RigidBodyTree


def _point_mass_inertia(mass, position):
    """Spatial inertia [[m I, -m [c]x], [m [c]x, -m [c]x [c]x]] of a point mass m at c."""
    c = _skew(position)
    return mass * ca.vertcat(ca.horzcat(ca.DM.eye(3), -c), ca.horzcat(c, -c @ c))


def _rotational_block(rotational: np.ndarray):
    block = np.zeros((6, 6))
    block[3:, 3:] = rotational
    return ca.DM(block)


def with_body_parameters(tree: RigidBodyTree, mass_scale, inertia_scale, payload_mass,
                         payload_com) -> RigidBodyTree:
    """The tree whose inertias are CasADi expressions of these (symbols or numbers): link i's
    mass times mass_scale[i], its rotational inertia about its centre of mass times
    inertia_scale[i], and a point mass payload_mass at payload_com on the last link."""
    inertias = []
    for i, (mass, com, rotational) in enumerate(tree.bodies):
        point = _point_mass_inertia(1.0, ca.DM(com))
        inertia = mass_scale[i] * mass * point + inertia_scale[i] * _rotational_block(rotational)
        if i == tree.n - 1:
            inertia = inertia + _point_mass_inertia(payload_mass, payload_com)
        inertias.append(inertia)
    return RigidBodyTree(tree.parents, tree.placements, tree.axes, tuple(inertias), tree.gravity,
                         tree.bodies)


def _inertia(tree: RigidBodyTree, i: int):
    inertia = tree.inertias[i]
    return inertia if isinstance(inertia, (ca.SX, ca.MX, ca.DM)) else ca.DM(inertia)


def _skew(v):
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]),
                      ca.horzcat(v[2], 0, -v[0]),
                      ca.horzcat(-v[1], v[0], 0))


def _rotation(axis: np.ndarray, angle):
    """Rodrigues' formula for a rotation of ``angle`` about the unit ``axis``."""
    k = ca.DM(np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]))
    return ca.DM.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


def _motion_transform(tree: RigidBodyTree, i: int, qi):
    """6x6 motion transform from the parent frame of joint i to joint i's frame at angle qi."""
    placement = tree.placements[i]
    rot = ca.DM(placement[:3, :3]) @ _rotation(tree.axes[i], qi)
    pos = ca.DM(placement[:3, 3])
    rot_t = rot.T
    return ca.vertcat(ca.horzcat(rot_t, -rot_t @ _skew(pos)),
                      ca.horzcat(ca.DM.zeros(3, 3), rot_t))


def _cross_motion(v):
    return ca.vertcat(ca.horzcat(_skew(v[3:]), _skew(v[:3])),
                      ca.horzcat(ca.DM.zeros(3, 3), _skew(v[3:])))


def _cross_force(v):
    return -_cross_motion(v).T


def _subspace(tree: RigidBodyTree, i: int):
    return ca.DM(np.concatenate([np.zeros(3), tree.axes[i]]))


def _base_acceleration(tree: RigidBodyTree, gravity: bool):
    """Gravity enters as an upward acceleration of the base (Featherstone's trick)."""
    g = -tree.gravity if gravity else np.zeros(3)
    return ca.DM(np.concatenate([g, np.zeros(3)]))


def rnea(tree: RigidBodyTree, q, qd, qdd, gravity: bool = True):
    """Inverse dynamics: tau = M(q) qdd + C(q, qd) qd + G(q)."""
    n = tree.n
    transforms = [_motion_transform(tree, i, q[i]) for i in range(n)]
    vel, acc, force = [None] * n, [None] * n, [None] * n
    for i in range(n):
        p = tree.parents[i] - 1
        s = _subspace(tree, i)
        v_parent = ca.DM.zeros(6) if p < 0 else vel[p]
        a_parent = _base_acceleration(tree, gravity) if p < 0 else acc[p]
        vel[i] = transforms[i] @ v_parent + s * qd[i]
        acc[i] = transforms[i] @ a_parent + s * qdd[i] + _cross_motion(vel[i]) @ (s * qd[i])
        inertia = _inertia(tree, i)
        force[i] = inertia @ acc[i] + _cross_force(vel[i]) @ (inertia @ vel[i])
    tau = [None] * n
    for i in reversed(range(n)):
        tau[i] = _subspace(tree, i).T @ force[i]
        p = tree.parents[i] - 1
        if p >= 0:
            force[p] = force[p] + transforms[i].T @ force[i]
    return ca.vertcat(*tau)


def crba(tree: RigidBodyTree, q):
    """Joint-space mass matrix by the composite-rigid-body algorithm."""
    n = tree.n
    transforms = [_motion_transform(tree, i, q[i]) for i in range(n)]
    composite = [_inertia(tree, i) for i in range(n)]
    for i in reversed(range(n)):
        p = tree.parents[i] - 1
        if p >= 0:
            composite[p] = composite[p] + transforms[i].T @ composite[i] @ transforms[i]
    entries = [[None] * n for _ in range(n)]
    for i in range(n):
        f = composite[i] @ _subspace(tree, i)
        entries[i][i] = _subspace(tree, i).T @ f
        j = i
        while tree.parents[j] - 1 >= 0:
            f = transforms[j].T @ f
            j = tree.parents[j] - 1
            entries[i][j] = entries[j][i] = _subspace(tree, j).T @ f
    zero = ca.DM(0)
    return ca.vertcat(*[ca.horzcat(*[e if e is not None else zero for e in row]) for row in entries])


def aba(tree: RigidBodyTree, q, qd, tau, gravity: bool = True):
    """Forward dynamics by the articulated-body algorithm: qdd = M^-1 (tau - C qd - G).

    Differentiating this O(n) recursion gives far smaller expressions than differentiating
    a symbolic inverse of M.
    """
    n = tree.n
    transforms = [_motion_transform(tree, i, q[i]) for i in range(n)]
    subspaces = [_subspace(tree, i) for i in range(n)]
    vel, bias_acc = [None] * n, [None] * n
    art_inertia, art_bias = [None] * n, [None] * n
    for i in range(n):
        p = tree.parents[i] - 1
        v_parent = ca.DM.zeros(6) if p < 0 else vel[p]
        vel[i] = transforms[i] @ v_parent + subspaces[i] * qd[i]
        bias_acc[i] = _cross_motion(vel[i]) @ (subspaces[i] * qd[i])
        inertia = _inertia(tree, i)
        art_inertia[i] = inertia
        art_bias[i] = _cross_force(vel[i]) @ (inertia @ vel[i])
    u_vec, d_inv, u_scalar = [None] * n, [None] * n, [None] * n
    for i in reversed(range(n)):
        s = subspaces[i]
        u_vec[i] = art_inertia[i] @ s
        d_inv[i] = 1 / (s.T @ u_vec[i])
        u_scalar[i] = tau[i] - s.T @ art_bias[i]
        p = tree.parents[i] - 1
        if p >= 0:
            reduced = art_inertia[i] - u_vec[i] @ u_vec[i].T * d_inv[i]
            bias = art_bias[i] + reduced @ bias_acc[i] + u_vec[i] * (u_scalar[i] * d_inv[i])
            art_inertia[p] = art_inertia[p] + transforms[i].T @ reduced @ transforms[i]
            art_bias[p] = art_bias[p] + transforms[i].T @ bias
    acc, qdd = [None] * n, [None] * n
    for i in range(n):
        p = tree.parents[i] - 1
        a_parent = _base_acceleration(tree, gravity) if p < 0 else acc[p]
        a = transforms[i] @ a_parent + bias_acc[i]
        qdd[i] = (u_scalar[i] - u_vec[i].T @ a) * d_inv[i]
        acc[i] = a + subspaces[i] * qdd[i]
    return ca.vertcat(*qdd)


def gravity_torque(tree: RigidBodyTree, q):
    """Generalized gravity G(q): the torque that holds the arm still."""
    zero = ca.DM.zeros(tree.n)
    return rnea(tree, q, zero, zero, gravity=True)


def coriolis_matrix(tree: RigidBodyTree, q, qd):
    """Christoffel-consistent Coriolis matrix, so that Mdot - 2C is skew-symmetric.

    C(q, qd) qd is quadratic in qd with coefficients symmetric in the two velocity indices,
    so half its Jacobian in qd is exactly the Christoffel form, and far cheaper than
    differentiating M. ``qd`` must be a pure symbol for the Jacobian.
    """
    zero = ca.DM.zeros(tree.n)
    return 0.5 * ca.jacobian(rnea(tree, q, qd, zero, gravity=False), qd)


def point_position(tree: RigidBodyTree, q, joint: int, offset):
    """Base-frame position of a point fixed in joint ``joint``'s frame (0-based) at ``offset``:
    the placements and joint rotations composed along the chain from the base."""
    chain = []
    while joint >= 0:
        chain.append(joint)
        joint = tree.parents[joint] - 1
    rot, pos = ca.DM.eye(3), ca.DM.zeros(3)
    for i in reversed(chain):
        placement = tree.placements[i]
        pos = pos + rot @ ca.DM(placement[:3, 3])
        rot = rot @ ca.DM(placement[:3, :3]) @ _rotation(tree.axes[i], q[i])
    return pos + rot @ ca.DM(np.asarray(offset, dtype=float))
