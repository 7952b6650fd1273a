"""The symbolic model of a robot: its dynamics and state-space form as CasADi Functions.

Everything downstream (linearizations, discretization, QP data, generated C) is built from the
Functions here, so the Python reference path and the emitted code share one definition.
"""
from __future__ import annotations

from functools import cached_property

import casadi as ca

from .parameters import model_parameters
from .kinematic_tree import RigidBodyTree
from .rigid_body import aba, coriolis_matrix, crba, gravity_torque, rnea, with_body_parameters


class SymbolicModel:
    """CasADi Functions of one robot (constant; built once per robot).

    Each is built once as a function of the model's run-time parameters p (``parameters``:
    codegen/parameters.py; ``parametric[name]`` takes p as its last argument) and offered at the
    robot's own values (the Functions below):

    ``dynamics(x, u) -> xdot``: the continuous nonlinear model (Eq. 4 or Eq. 13).
    ``dynamics_jacobians(x, u) -> (xdot, df/dx, df/du)``: it with its exact Jacobians (TS's).
    ``state_space(x) -> (A, B, w)``: its fixed-state form xdot = A(x) x + B(x) u + w(x)
    (Eq. 5, 8-9 and 13, 16-17; w carries Nightcrawler's gravity term, zero for Baxter).
    ``mass_matrix(q)``, ``coriolis_matrix(q, qd)``, ``gravity(q)``: the rigid-body terms.
    ``external_torque(x_before, x_after, u_before)``: the joint torque from outside the model
    that the motion over one control period under u_before shows (offset-free MPC's measurement).
    ``next_state(x, u, p)``: the state one control period on with u held, by the plant's RK4
    (``robot.rk4_substeps()`` steps; parametric only): the delay compensation's prediction.
    """

    def __init__(self, robot):
        self.robot = robot
        self.parameters = model_parameters(robot)
        p = ca.SX.sym("p", self.parameters.size)
        parts = self.parameters.symbols(p)
        tree = with_body_parameters(RigidBodyTree.from_pinocchio(robot.base_model),
                                    parts["mass_scale"], parts["inertia_scale"],
                                    parts["payload_mass"], parts["payload_com"])
        act = type(robot.actuation)({key: parts[key] for key in robot.actuation.parameters})
        n = tree.n
        qd = ca.SX.sym("qd", n)
        q = ca.SX.sym("q", n)
        z = ca.SX.sym("z", n * act.extra_states_per_joint)
        u = ca.SX.sym("u", robot.n_inputs)
        x = ca.vertcat(qd, q, z)
        self.x, self.u = x, u

        gravity_in_plant = not robot.actuation.gravity_compensated
        actuator_torque = act.joint_torque(q, qd, z, u)
        tau = actuator_torque + parts["external_torque"]
        zdot = act.actuator_rate(z, u)
        xdot = ca.vertcat(aba(tree, q, qd, tau, gravity=gravity_in_plant), qd, zdot)

        mass = crba(tree, q)
        coriolis = coriolis_matrix(tree, q, qd)
        parametric = {
            "mass_matrix": ([q], [mass], ["q"], ["M"]),
            "coriolis_matrix": ([q, qd], [coriolis], ["q", "qd"], ["C"]),
            "gravity": ([q], [gravity_torque(tree, q)], ["q"], ["G"]),
            "dynamics": ([x, u], [xdot], ["x", "u"], ["xdot"]),
        }

        # Fixed-state form. The actuation laws are affine in (x, u) with constant coefficients,
        # so their Jacobians are exact. M^-1 is applied by M's symbolic Cholesky factor, M = R'R,
        # and two triangular solves with all right-hand sides at once (a fifth of the operations
        # of one ABA per column at 7 DoF; CasADi's general solve takes half as many again).
        torque_x, torque_u = ca.jacobian(tau, x), ca.jacobian(tau, u)
        rate_x, rate_u = ca.jacobian(zdot, x), ca.jacobian(zdot, u)
        for name, coeff in [("joint torque", torque_x), ("joint torque", torque_u),
                            ("actuator rate", rate_x), ("actuator rate", rate_u)]:
            if ca.depends_on(coeff, ca.vertcat(x, u)):
                raise ValueError(f"actuation model '{act.name}': its {name} is not affine in (x, u) "
                                 "with coefficients free of x and u")
        zero = ca.DM.zeros(n)
        torque_offset = ca.substitute(tau, ca.vertcat(x, u), ca.DM.zeros(x.numel() + u.numel()))
        if gravity_in_plant:
            torque_offset = torque_offset - gravity_torque(tree, q)
        rate_offset = ca.substitute(zdot, ca.vertcat(x, u), ca.DM.zeros(x.numel() + u.numel()))

        factor = ca.chol(mass)

        def solve_mass(rhs):
            return ca.solve(factor, ca.solve(factor.T, rhs))

        velocity_coupling = ca.horzcat(coriolis, ca.DM.zeros(n, x.numel() - n))
        solved = solve_mass(ca.horzcat(torque_x - velocity_coupling, torque_u, torque_offset))
        nx, nu = x.numel(), u.numel()
        identity_row = ca.horzcat(ca.DM.eye(n), ca.DM.zeros(n, n + z.numel()))  # dq/dt = qd
        a_mat = ca.vertcat(solved[:, :nx], identity_row, rate_x)
        b_mat = ca.vertcat(solved[:, nx:nx + nu], ca.DM.zeros(n, nu), rate_u)
        w_vec = ca.vertcat(solved[:, nx + nu], zero, rate_offset)
        parametric["state_space"] = ([x], [a_mat, b_mat, w_vec], ["x"], ["A", "B", "w"])

        # The exact Jacobians by the implicit function M(q) qdd + h(q, qd) = tau(x, u), as
        # Pinocchio's ABA derivatives: dqdd/dx = M^-1 (dtau/dx - dRNEA/dx at qdd), dqdd/du =
        # M^-1 dtau/du. AD through RNEA and one solve: a third fewer operations than AD through
        # ABA at 7 DoF.
        qdd_symbol = ca.SX.sym("qdd", n)
        rnea_x = ca.jacobian(rnea(tree, q, qd, qdd_symbol, gravity=gravity_in_plant), x)
        d_qdd = solve_mass(ca.horzcat(torque_x - ca.substitute(rnea_x, qdd_symbol, xdot[:n]), torque_u))
        jac_x = ca.vertcat(d_qdd[:, :nx], identity_row, rate_x)
        jac_u = ca.vertcat(d_qdd[:, nx:], ca.DM.zeros(n, nu), rate_u)
        parametric["dynamics_jacobians"] = ([x, u], [xdot, jac_x, jac_u], ["x", "u"],
                                            ["xdot", "df_dx", "df_du"])

        # Offset-free MPC's measurement of the external torque: what the last period's motion
        # needs beyond the actuators, M a + C qd (+ g) - tau_actuator by RNEA at the period's
        # midpoint, with a its mean acceleration (exact at rest; at speed, second order in dt).
        x_before, x_after = ca.SX.sym("x_before", x.numel()), ca.SX.sym("x_after", x.numel())
        u_before = ca.SX.sym("u_before", u.numel())
        middle = 0.5 * (x_before + x_after)
        acceleration = (x_after[:n] - x_before[:n]) / robot.dt
        balance = rnea(tree, q, qd, acceleration, gravity=gravity_in_plant) - actuator_torque
        residual = ca.substitute(balance, ca.vertcat(x, u), ca.vertcat(middle, u_before))
        parametric["external_torque"] = ([x_before, x_after, u_before], [residual],
                                         ["x_before", "x_after", "u_before"], ["external_torque"])
        self.parametric: dict[str, ca.Function] = {
            name: ca.Function(name, [*args, p], outs, [*names_in, "p"], names_out)
            for name, (args, outs, names_in, names_out) in parametric.items()}
        defaults = ca.DM(self.parameters.defaults)
        for name, (args, _, names_in, names_out) in parametric.items():
            # the robot's own values substituted: the constants fold, as in code built without p
            at_defaults = self.parametric[name].call([*args, defaults])
            setattr(self, name, ca.Function(name, args, at_defaults, names_in, names_out))

    @cached_property
    def next_state(self) -> ca.Function:
        # One RK4 substep in SX, called substeps times from MX: the emitted C loops over one
        # substep's code instead of unrolling every substep's.
        f, robot = self.parametric["dynamics"], self.robot
        substeps = robot.rk4_substeps()
        h = robot.dt / substeps
        x, u, p = (ca.SX.sym(name, size) for name, size in (("x", robot.n_states), ("u", robot.n_inputs),
                                                             ("p", self.parameters.size)))
        k1 = f(x, u, p)
        k2 = f(x + 0.5 * h * k1, u, p)
        k3 = f(x + 0.5 * h * k2, u, p)
        k4 = f(x + h * k3, u, p)
        substep = ca.Function("rk4_substep", [x, u, p], [x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)])
        xm, um, pm = (ca.MX.sym(name, size) for name, size in (("x", robot.n_states), ("u", robot.n_inputs),
                                                               ("p", self.parameters.size)))
        after = xm
        for _ in range(substeps):
            after = substep(after, um, pm)
        return ca.Function("next_state", [xm, um, pm], [after], ["x", "u", "p"], ["x_next"])

    mass_matrix: ca.Function
    coriolis_matrix: ca.Function
    gravity: ca.Function
    dynamics: ca.Function
    dynamics_jacobians: ca.Function
    state_space: ca.Function
    external_torque: ca.Function
