"""Symbolic rigid-body dynamics against Pinocchio's numeric algorithms."""
import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from linmpc.codegen.kinematic_tree import RigidBodyTree
from linmpc.codegen.rigid_body import aba, coriolis_matrix, crba, gravity_torque, rnea

from conftest import random_states

RTOL = 1e-9


def flat(v):
    return np.array(v, dtype=float).ravel()


def rel_err(a, b):
    a, b = np.array(a, dtype=float), np.array(b, dtype=float)
    return np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b)))


def test_mass_coriolis_gravity_dynamics_match_pinocchio(any_robot):
    rob = any_robot
    sym = rob.symbolic
    xs, us = random_states(rob, 100, seed=1)
    model, data = rob.pinocchio_model, rob.pinocchio_model.createData()
    n = rob.n_joints
    for x, u in zip(xs, us):
        qd, q = x[:n], x[n:2 * n]
        assert rel_err(sym.mass_matrix(q), rob.mass_matrix(q)) < RTOL
        assert rel_err(sym.coriolis_matrix(q, qd), pin.computeCoriolisMatrix(model, data, q, qd)) < RTOL
        assert rel_err(flat(sym.gravity(q)), pin.computeGeneralizedGravity(model, data, q)) < RTOL
        assert rel_err(flat(sym.dynamics(x, u)), rob.dynamics(x, u)) < RTOL


def test_dynamics_against_pinocchio_aba_directly(any_robot):
    """f's acceleration rows equal pin.aba on the actuation torque (gravity per the model)."""
    rob = any_robot
    xs, us = random_states(rob, 20, seed=2)
    model = rob.pinocchio_model.copy()
    if rob.actuation.gravity_compensated:
        model.gravity = pin.Motion.Zero()
    data = model.createData()
    n = rob.n_joints
    for x, u in zip(xs, us):
        qd, q, z = x[:n], x[n:2 * n], x[2 * n:]
        tau = rob.actuation.joint_torque(q, qd, z, u)
        expected = pin.aba(model, data, q, qd, tau)
        assert rel_err(flat(rob.symbolic.dynamics(x, u))[:n], expected) < RTOL


def test_mass_matrix_spd_and_skew_property(any_robot):
    rob = any_robot
    q = ca.SX.sym("q", rob.n_joints)
    qd = ca.SX.sym("qd", rob.n_joints)
    sym = rob.symbolic
    mass = sym.mass_matrix(q)
    mdot = ca.Function("mdot", [q, qd], [ca.jtimes(mass, q, qd)])
    xs, _ = random_states(rob, 100, seed=3)
    n = rob.n_joints
    for x in xs:
        qdv, qv = x[:n], x[n:2 * n]
        m = np.array(sym.mass_matrix(qv))
        assert np.allclose(m, m.T, atol=1e-12)
        assert np.min(np.linalg.eigvalsh(m)) > 0
        skew = np.array(mdot(qv, qdv)) - 2 * np.array(sym.coriolis_matrix(qv, qdv))
        assert np.max(np.abs(skew + skew.T)) < 1e-9 * max(1.0, np.max(np.abs(skew)))


def test_state_space_form_reproduces_dynamics(any_robot):
    """A(x) x + B(x) u + w(x) = f(x, u): the fixed-state form is exact at the state itself."""
    rob = any_robot
    xs, us = random_states(rob, 50, seed=4)
    for x, u in zip(xs, us):
        a, b, w = (np.array(v) for v in rob.symbolic.state_space(x))
        assert rel_err(a @ x + b @ u + w.ravel(), rob.dynamics(x, u)) < RTOL


def _random_axis_chain(n_joints, seed):
    """A serial chain with random revolute axes, placements and inertias (not only z)."""
    rng = np.random.default_rng(seed)
    model = pin.Model()
    parent = 0
    for i in range(n_joints):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.3)
        parent = model.addJoint(parent, pin.JointModelRevoluteUnaligned(axis), placement, f"j{i}")
        inertia = pin.Inertia.Random()
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
    return model


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_any_revolute_axis(seed):
    model = _random_axis_chain(5, seed)
    data = model.createData()
    tree = RigidBodyTree.from_pinocchio(model)
    n = tree.n
    q, qd, v = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("v", n)
    f_m = ca.Function("m", [q], [crba(tree, q)])
    f_c = ca.Function("c", [q, qd], [coriolis_matrix(tree, q, qd)])
    f_g = ca.Function("g", [q], [gravity_torque(tree, q)])
    f_id = ca.Function("id", [q, qd, v], [rnea(tree, q, qd, v)])
    f_fd = ca.Function("fd", [q, qd, v], [aba(tree, q, qd, v)])
    rng = np.random.default_rng(seed + 10)
    for _ in range(100):
        qv, qdv, vv = rng.normal(size=(3, n))
        assert rel_err(f_m(qv), pin.crba(model, data, qv)) < RTOL
        assert rel_err(f_c(qv, qdv), pin.computeCoriolisMatrix(model, data, qv, qdv)) < RTOL
        assert rel_err(flat(f_g(qv)), pin.computeGeneralizedGravity(model, data, qv)) < RTOL
        assert rel_err(flat(f_id(qv, qdv, vv)), pin.rnea(model, data, qv, qdv, vv)) < RTOL
        assert rel_err(flat(f_fd(qv, qdv, vv)), pin.aba(model, data, qv, qdv, vv)) < RTOL


def test_against_pinocchio_casadi_when_available(any_robot):
    cpin = pytest.importorskip("pinocchio.casadi")
    rob = any_robot
    cmodel = cpin.Model(rob.pinocchio_model)
    cdata = cmodel.createData()
    q = ca.SX.sym("q", rob.n_joints)
    reference = ca.Function("g", [q], [cpin.computeGeneralizedGravity(cmodel, cdata, q)])
    xs, _ = random_states(rob, 10)
    for x in xs:
        qv = x[rob.n_joints:2 * rob.n_joints]
        assert rel_err(rob.symbolic.gravity(qv), reference(qv)) < RTOL


def test_unsupported_joint_is_named():
    model = pin.Model()
    model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slider")
    with pytest.raises(ValueError, match="slider"):
        RigidBodyTree.from_pinocchio(model)
