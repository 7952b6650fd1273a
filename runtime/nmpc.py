"""The nonlinear MPC baseline: TS's problem (cost, horizon, hold, input bounds) on the nonlinear
model itself, solved by IPOPT through CasADi's nlpsol. The upper bound on control quality that
the linearizations are measured against, not a real-time controller: a step takes hundreds of
milliseconds (the demo's report gives its median), and it runs in Python, not in the generated C.

The prediction is multiple shooting: x_{k+1} = F(x_k, u_k), F the same zero-order-hold RK4 as the
plant (``Plant``: the input held over the control period, ``Robot.rk4_substeps`` steps), on the
robot's symbolic dynamics (the Functions the linearizations are built from). The cost, the
bounds and the move blocking are codegen/mpc.py's, with TS's settings from the robot file
(``[mpc]`` and ``[mpc.ts]``): the same weights per joint, the same per-step bounds on the inputs
and, with ``input_bounds = "torque"``, the same stage torque rows. Each solve starts from the
last solution shifted one stage on (the inputs, predicted states and multipliers, IPOPT's
barrier started small), the first, and the one after a failed solve, cold from the input that
holds the arm at rest and the measured state. The Hessian is Gauss-Newton's (the cost's), the
usual choice for multiple shooting: the same solution, in about half the time of the exact one.

Every output names it by its backend, ``casadi-ipopt``: it is a baseline beside the compiled
methods, never a stand-in for one.
"""
from __future__ import annotations

import os
import time
from types import SimpleNamespace

import casadi as ca
import numpy as np

from linmpc.codegen.mpc import _BlockCost, _blocked_inputs, _input_bounds, _torque_rows
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.codegen.parameters import mpc_parameters

from .controller import StepResult, checked_step_arguments

# The robot file's settings it takes: TS's, the method it is the nonlinear version of.
SETTINGS_OF = "ts"
IPOPT_OPTIONS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                 "ipopt.tol": 1e-8, "ipopt.max_iter": 200}
# The Lagrangian's Hessian: Gauss-Newton's (the default) or the exact one
HESSIANS = ("gauss-newton", "exact")
# Warm starts: the shifted primal and dual solution, the barrier started small and the guess
# kept where it is (on baxter's Fig. 4 step: 3 iterations a step instead of 6, the same inputs)
WARM_START_OPTIONS = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                      "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9}


def rk4_step(robot) -> ca.Function:
    """x(t + dt) from x(t) under u held over dt: ``Robot.rk4_substeps`` RK4 steps of the
    robot's symbolic dynamics, as the plant integrates them."""
    f = robot.symbolic.dynamics
    x = ca.SX.sym("x", robot.n_states)
    u = ca.SX.sym("u", robot.n_inputs)
    substeps = robot.rk4_substeps()
    h = robot.dt / substeps
    xk = x
    for _ in range(substeps):
        k1 = f(xk, u)
        k2 = f(xk + 0.5 * h * k1, u)
        k3 = f(xk + 0.5 * h * k2, u)
        k4 = f(xk + h * k3, u)
        xk = xk + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4_zoh", [x, u], [xk], ["x", "u"], ["x_next"])


class NonlinearMpc:
    """``NonlinearMpc(robot).step(x, q_goal)`` -> StepResult, as ``Controller`` (which it is
    not: no generated code, no run-time parameters beyond the Robot it is built from);
    ``hessian``: one of HESSIANS."""

    name = "nmpc"
    description = "nonlinear MPC: TS's problem on the nonlinear model, multiple shooting, IPOPT"
    # what the figures and tables read (as a Linearization class's)
    label, color, linestyle = "NMPC", "black", (0, (1, 1))
    controller_label = "NMPC"
    backend_name, solver_name = "casadi-ipopt", "ipopt"

    def __init__(self, robot, hessian: str = "gauss-newton"):
        if hessian not in HESSIANS:
            raise ValueError(f"hessian must be one of {', '.join(HESSIANS)}, got {hessian!r}")
        self.robot = robot
        self.method = self.name
        settings = MpcSettings.from_robot(robot, SETTINGS_OF)
        self.horizon, self.hold_last = settings.horizon, settings.hold_last
        n, ns, m = robot.n_joints, robot.n_states, robot.n_inputs
        distinct = self.horizon - self.hold_last
        self.n_inputs_total, self.n_states_total = m * distinct, ns * self.horizon

        parameters = robot.symbolic.parameters + mpc_parameters(robot, settings.weights)
        params = parameters.symbols(ca.DM(parameters.defaults))
        states, inputs = np.arange(ns), np.arange(m)
        cost = _BlockCost(robot, states, inputs, params)

        x0 = ca.MX.sym("x0", ns)
        goal = ca.MX.sym("goal", n)
        u_last = ca.MX.sym("u_last", m)
        v = ca.MX.sym("v", self.n_inputs_total)
        xs = ca.MX.sym("xs", self.n_states_total)
        w = ca.vertcat(v, xs)
        us = _blocked_inputs(self.horizon, self.hold_last, v, m)
        predicted = [xs[ns * k: ns * (k + 1)] for k in range(self.horizon)]
        target = ca.MX.zeros(ns)
        target[list(cost.angle_rows)] = goal[list(cost.angle_joints)]

        # the stages in parallel threads, one per core this process may use: IPOPT's Hessian and
        # constraint Jacobian are evaluated stage by stage, most of a solve (the same numbers)
        threads = max(1, min(self.horizon, len(os.sched_getaffinity(0))))
        shoot = rk4_step(robot).map(self.horizon, "thread", threads)
        before = ca.horzcat(x0, *predicted[:-1])
        defects = ca.vec(ca.horzcat(*predicted) - shoot(before, ca.horzcat(*us)))
        objective = 0
        for k, xk in enumerate(predicted):        # mpc.py's sparse form, term by term
            weight = cost.stage + (cost.terminal if k == self.horizon - 1 else 0)
            err = xk - target
            objective += ca.dot(err, weight * err)
        for k in range(self.horizon):
            change = us[k] - (u_last if k == 0 else us[k - 1])
            objective += ca.dot(change, cost.rate * change)

        lower, upper = _input_bounds(robot, settings, x0, inputs, params)
        g, g_lower, g_upper = defects, ca.DM.zeros(defects.numel()), ca.DM.zeros(defects.numel())
        if settings.input_bounds == "torque":
            block = SimpleNamespace(states=states, inputs=inputs)
            rows, rows_lower, rows_upper = _torque_rows(robot, settings, block, x0, us, w, params,
                                                        predicted)
            g = ca.vertcat(g, rows @ w)
            g_lower, g_upper = ca.vertcat(g_lower, rows_lower), ca.vertcat(g_upper, rows_upper)
        unbounded = ca.DM.inf(self.n_states_total)
        # the bounds as a Function of the measured state (the effort bound moves with q0)
        self._bounds = ca.Function("nmpc_bounds", [x0], [
            ca.vertcat(ca.repmat(lower, distinct, 1), -unbounded),
            ca.vertcat(ca.repmat(upper, distinct, 1), unbounded), g_lower, g_upper])
        nlp = {"x": w, "p": ca.vertcat(x0, goal, u_last), "f": objective, "g": g}
        # the constraint rows stage by stage: the defects, then any torque rows
        self._row_blocks = [(0, ns)] + ([(defects.numel(), m)] if settings.input_bounds == "torque" else [])
        # Gauss-Newton: the Lagrangian's Hessian taken as the cost's (constant: the cost is
        # quadratic), the defects' curvature left out. IPOPT converges to the same KKT point in a
        # few more iterations; the exact Hessian of the RK4 stages was half of every solve (on
        # baxter's Fig. 4 step: the same inputs to 1e-10 rad, 0.56x the time)
        options = dict(IPOPT_OPTIONS)
        if hessian == "gauss-newton":
            lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
            options["hess_lag"] = ca.Function("nmpc_gauss_newton", [w, nlp["p"], lam_f, lam_g],
                                              [lam_f * ca.triu(ca.hessian(objective, w)[0])],
                                              ["x", "p", "lam:f", "lam:g"], ["triu:hess:gamma:x:x"])
        self.cold_solver = ca.nlpsol("nmpc_cold", "ipopt", nlp, options)
        self.warm_solver = ca.nlpsol("nmpc", "ipopt", nlp, {**options, **WARM_START_OPTIONS})
        self.reset()

    @property
    def implementation(self) -> dict:
        return {"backend": self.backend_name, "solver": self.solver_name}

    def reset(self):
        self.u_applied: np.ndarray | None = None
        self._guess: dict | None = None     # the next solve's warm start (x0, lam_x0, lam_g0)

    def _shifted(self, solution) -> dict:
        """The solution one stage on: each distinct input, predicted state and their multipliers
        take the next stage's value, the last repeats."""
        m, ns = self.robot.n_inputs, self.robot.n_states
        split = self.n_inputs_total

        def shift(values, width):
            stages = values.reshape(-1, width)
            return np.vstack([stages[1:], stages[-1:]]).ravel()

        def shift_variables(w):
            return np.concatenate([shift(w[:split], m), shift(w[split:], ns)])

        lam_g = np.array(solution["lam_g"], dtype=float).ravel()
        rows = [shift(lam_g[offset:offset + width * self.horizon], width) for offset, width in self._row_blocks]
        return {"x0": shift_variables(np.array(solution["x"], dtype=float).ravel()),
                "lam_x0": shift_variables(np.array(solution["lam_x"], dtype=float).ravel()),
                "lam_g0": np.concatenate(rows)}

    def step(self, x, q_goal) -> StepResult:
        start = time.perf_counter()
        r = self.robot
        x, q_goal = checked_step_arguments(r, x, q_goal)
        n = r.n_joints
        if self.u_applied is None:
            self.u_applied = r.equilibrium(x[n:2 * n])[1]
        if self._guess is None:             # cold: the rest input and the measured state throughout
            distinct = self.n_inputs_total // r.n_inputs
            solver, guess = self.cold_solver, {"x0": np.concatenate([np.tile(self.u_applied, distinct),
                                                                      np.tile(x, self.horizon)])}
        else:
            solver, guess = self.warm_solver, self._guess
        lbx, ubx, lbg, ubg = self._bounds(x)
        solve_start = time.perf_counter()
        solution = solver(**guess, p=np.concatenate([x, q_goal, self.u_applied]),
                          lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        compute = time.perf_counter() - solve_start
        stats = solver.stats()
        w = np.array(solution["x"], dtype=float).ravel()
        ok = bool(stats["success"]) and np.all(np.isfinite(w))
        if ok:
            self.u_applied = w[:r.n_inputs].copy()
            self._guess = self._shifted(solution)
        else:                                    # hold the last input; start the next solve cold
            self._guess = None
        status = "solved" if ok else f"ipopt: {stats['return_status']}"
        return StepResult(u=self.u_applied.copy(), status=status, ok=ok,
                          iterations=int(stats["iter_count"]), time_s=time.perf_counter() - start,
                          compute_s=compute)


# Controllers that run in Python beside the compiled methods, by name.
BASELINES = {NonlinearMpc.name: NonlinearMpc}


def controller_for(robot, method: str):
    """The controller of a method: a baseline's (``BASELINES``), or the generated C's."""
    from .controller import Controller
    return BASELINES[method](robot) if method in BASELINES else Controller(robot, method)
