"""The tools people would otherwise use to solve linmpc's MPC problems, for the benchmark.

Each peer solves the QPs of a ``QpProblem`` (the same blocks, weights and bounds; HPIPM the
condensed form of the same MPC, see ``CasadiConic``) and is timed on its solve call only: the QP
data (or, for CVXPY, the linear model) is handed to it for free, so the ratios against linmpc's
full step are, if anything, flattering to the peers.
"""
from __future__ import annotations

import contextlib
import io
import itertools
import os
import re
import shutil
from pathlib import Path

import casadi as ca
import numpy as np

from linmpc.codegen.mpc import torque_state_rows
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.codegen.qp_problem import OSQP_INFTY, QpProblem

from .controller import USABLE_STATUSES, PythonQpSolver


def first_inputs(problem: QpProblem, solutions) -> np.ndarray:
    u = np.empty(problem.n_inputs)
    for z, inputs in zip(solutions, problem.input_map):
        u[inputs] = z[:len(inputs)]
    return u


class OsqpPython:
    """OSQP's Python interface, one warm-started instance per block (update + solve timed)."""

    name = "osqp-python"
    solver_name = "osqp"

    def __init__(self, problem: QpProblem, settings: dict | None = None):
        if settings:
            problem = type(problem)(**{**problem.__dict__,
                                       "osqp_settings": {**problem.osqp_settings, **settings}})
        self.problem = problem
        self.solver = PythonQpSolver(problem)

    def data_for(self, x, goal, u_prev, data):
        return data

    def solve(self, data):
        results = self.solver.solve(data)
        ok = all(status in USABLE_STATUSES for _, status, _ in results)
        return first_inputs(self.problem, [z for z, _, _ in results]), sum(i for *_, i in results), ok


class CasadiConic:
    """CasADi's ``conic`` interface with a QP plugin (osqp, daqp or hpipm), warm-started per block.

    ``own_problem``: the same MPC in another formulation that suits the plugin better, whose QP
    data ``data_for`` evaluates (untimed) at each step. HPIPM's dense IPM gets the condensed
    form: CasADi hands it one stage, and the sparse form as one stage is a dense 420-variable
    KKT system at 7 DoF. ``hpipm_tolerance``, ``hpipm_iterations`` and
    ``hpipm_mode``: its residual tolerances, iteration cap and mode (the benchmark's: 1e-6, 100,
    "speed").
    """

    def __init__(self, problem: QpProblem, plugin: str, own_problem: QpProblem | None = None,
                 hpipm_tolerance: float = 1e-6, hpipm_iterations: int = 100, hpipm_mode: str = "speed"):
        self.name = f"casadi-{plugin}"
        self.solver_name = plugin
        self.own_problem = own_problem
        problem = own_problem or problem
        self.problem = problem
        upper = problem.P_sparsity
        full = upper + upper.T
        self.h_sparsity, self.a_sparsity = full, problem.A_sparsity
        # where each nonzero of the full H comes from in the upper-triangular P
        index = ca.DM(upper, ca.DM(np.arange(upper.nnz(), dtype=float)).nz[:])
        symmetric = ca.triu(index) + ca.triu(index, False).T
        self.h_from_p = np.array(ca.project(symmetric, full).nz[:], dtype=float).astype(int).ravel()
        options = {"osqp": {"osqp": {"verbose": False, "eps_abs": problem.osqp_settings["eps_abs"],
                                     "eps_rel": problem.osqp_settings["eps_rel"],
                                     "max_iter": problem.osqp_settings["max_iter"],
                                     "polishing": False},
                           "warm_start_primal": True, "warm_start_dual": True},
                   "daqp": {},     # DAQP's defaults, as linmpc's daqp backend
                   # HPIPM through CasADi needs a stage structure: one stage of inputs only
                   "hpipm": {"N": 1, "nx": [0, 0], "nu": [problem.n_variables, 0],
                             "ng": [problem.n_constraints, 0],
                             "hpipm": {"mode": hpipm_mode, "iter_max": hpipm_iterations,
                                       **{f"res_{r}_max": hpipm_tolerance for r in "gbdm"}}}}[plugin]
        options.update({"error_on_fail": False, "print_time": False})
        self.solver = ca.conic(self.name.replace("-", "_"), plugin,
                               {"h": full, "a": problem.A_sparsity}, options)
        self.warm = [None] * problem.n_blocks

    def data_for(self, x, goal, u_prev, data):
        """The QP data this peer solves at a step: linmpc's, or its own formulation's."""
        if self.own_problem is None:
            return data
        return self.own_problem.data(x, goal, u_prev)

    def solve(self, data):
        solutions, iterations, ok = [], 0, True
        for b, (px, q, ax, lo, hi) in enumerate(self.problem.split(data)):
            args = {"h": ca.DM(self.h_sparsity, px[self.h_from_p]), "g": q,
                    "a": ca.DM(self.a_sparsity, ax),
                    "lba": np.where(lo <= -OSQP_INFTY, -np.inf, lo),
                    "uba": np.where(hi >= OSQP_INFTY, np.inf, hi)}
            if self.warm[b] is not None:
                args["x0"], args["lam_a0"] = self.warm[b]
            result = self.solver(**args)
            stats = self.solver.stats()
            ok = ok and bool(stats.get("success", False))
            iterations += max(0, int(stats.get("iter_count", 0)))
            z = np.array(result["x"], dtype=float).ravel()
            # shifted one stage on, and cold after a failure, as linmpc warm-starts
            self.warm[b] = (self.problem.shift_stages(z),
                            self.problem.shift_stages(np.array(result["lam_a"]).ravel())) \
                if stats.get("success", False) else None
            solutions.append(z)
        return first_inputs(self.problem, solutions), iterations, ok


class CvxpyOsqp:
    """The MPC written in CVXPY, as a user would (sparse form, parameters), solved by OSQP.

    DPP keeps the canonicalization cached: only the parameters change between steps. It is
    given each step's linear blocks, so it shares linmpc's linearization but not its QP; a
    method's tracked output (``Linearization.tracked_output``: the Cartesian MPC's end effector)
    is two more parameters, C and y of its ||C x_k - y||^2. It writes the inputs' bounds as a box
    (parameters lo, hi: the QP's, each step), or under the stage torque bound the torque rows
    |Kp u_k - Kp q_k - Kd qd_k| <= effort at every stage, with the problem's default Kp, Kd and
    effort (``solve``'s bounds then go unused).
    """

    name = "cvxpy"
    solver_name = "osqp"
    solved_statuses = ("optimal",)

    def __init__(self, problem: QpProblem, robot, linearization):
        import cvxpy as cp
        self.cp, self.problem, self.linearization = cp, problem, linearization
        settings = MpcSettings.from_robot(robot, problem.method)
        values = problem.parameters.split(problem.parameters.defaults)
        n = robot.n_joints
        x, goal = ca.SX.sym("x", robot.n_states), ca.SX.sym("goal", n)
        p = ca.SX.sym("p", linearization.parameters.size)
        output = linearization.tracked_output(x, goal, p)
        # (C, y) at a step; the model parameters' values are the problem's defaults
        self.tracked = None if output is None else (
            ca.Function("tracked_output", [x, goal, p], list(output)),
            problem.parameters.defaults[:linearization.parameters.size])
        self.instances = []
        eps = problem.osqp_settings
        self.solve_options = {"solver": cp.OSQP, "warm_start": True, "eps_abs": eps["eps_abs"],
                              "eps_rel": eps["eps_rel"], "max_iter": eps["max_iter"]}
        horizon, distinct = settings.horizon, settings.horizon - settings.hold_last
        w = settings.weights
        for block in linearization.blocks:
            ns, m = len(block.states), len(block.inputs)
            par = {"A": cp.Parameter((ns, ns)), "B": cp.Parameter((ns, m)), "c": cp.Parameter(ns),
                   "x0": cp.Parameter(ns), "goal": cp.Parameter(ns), "u_last": cp.Parameter(m)}
            if self.tracked is not None:
                rows = output[0].shape[0]
                par["C"], par["y"] = cp.Parameter((rows, ns)), cp.Parameter(rows)
            inputs = cp.Variable((m, distinct))
            states = cp.Variable((ns, horizon + 1))
            joint = block.states % n
            angle = (block.states >= n) & (block.states < 2 * n)
            velocity = block.states < n
            tracked_angle = angle & (self.tracked is None)     # else the output is tracked
            stage = np.where(tracked_angle, w["tracking"][joint],
                             np.where(velocity, w["velocity"][joint], 0))
            terminal = np.where(velocity, w["terminal_velocity"][joint], 0)
            rate = w["input_rate"][block.inputs % n]
            u_at = [inputs[:, min(k, distinct - 1)] for k in range(horizon)]
            cost, constraints = 0, [states[:, 0] == par["x0"]]
            for k in range(horizon):
                constraints.append(states[:, k + 1] == par["A"] @ states[:, k] + par["B"] @ u_at[k] + par["c"])
                err = cp.multiply(angle, states[:, k + 1] - par["goal"]) + cp.multiply(~angle, states[:, k + 1])
                weight = stage + (terminal if k == horizon - 1 else 0)
                cost += cp.sum(cp.multiply(weight, cp.square(err)))
                if self.tracked is not None:
                    cost += w["tracking"][0] * cp.sum_squares(par["C"] @ states[:, k + 1] - par["y"])
                step = u_at[k] - (par["u_last"] if k == 0 else u_at[k - 1])
                cost += cp.sum(cp.multiply(rate, cp.square(step)))
            if settings.input_bounds == "torque":
                joints = block.inputs % n
                kp = values["kp"][joints]
                select = np.array(torque_state_rows(block.states, joints, ca.DM(values["kp"]),
                                                    ca.DM(values["kd"]), n))
                limit = values["effort_limit"][joints]
                for k in range(horizon):
                    torque = cp.multiply(kp, u_at[k]) - select @ states[:, k]
                    constraints += [torque >= -limit, torque <= limit]
            else:
                par["lo"], par["hi"] = cp.Parameter(m), cp.Parameter(m)
                for j in range(distinct):
                    constraints += [inputs[:, j] >= par["lo"], inputs[:, j] <= par["hi"]]
            self.instances.append((cp.Problem(cp.Minimize(cost), constraints), par, inputs, block))

    def solve(self, model_blocks, x, goal, u_prev, bounds):
        """``model_blocks``: the linearization's numeric (Ad, Bd, c); ``bounds``: per block (lo, hi)."""
        n = len(goal)
        u = np.empty(self.problem.n_inputs)
        ok = True
        for index, ((prob, par, inputs, block), (a, b, c), (lo, hi)) in enumerate(
                zip(self.instances, model_blocks, bounds)):
            par["A"].value, par["B"].value, par["c"].value = a, b, c
            par["x0"].value = x[block.states]
            target = np.zeros(len(block.states))
            angle = (block.states >= n) & (block.states < 2 * n)
            target[angle] = goal[block.states[angle] - n]
            par["goal"].value = target
            par["u_last"].value = u_prev[block.inputs]
            if "lo" in par:
                par["lo"].value, par["hi"].value = lo, hi
            if self.tracked is not None:
                function, p = self.tracked
                c_mat, y = (np.array(v) for v in function(x, goal, p))
                par["C"].value, par["y"].value = c_mat[:, block.states], y.ravel()
            self._solve_block(index, prob)
            ok = ok and prob.status in self.solved_statuses
            u[block.inputs] = inputs.value[:, 0] if inputs.value is not None else np.nan
        return u, 0, ok

    def _solve_block(self, index: int, prob) -> None:
        prob.solve(**self.solve_options)


_CVXPYGEN_PACKAGES = itertools.count()


class Cvxpygen(CvxpyOsqp):
    """The same CVXPY MPC generated to C by cvxpygen with its OSQP backend, as a user of that tool
    would: one generated solver per block, compiled into ``folder`` when the peer is made (every
    bench run; a Python extension of its C code), the parameters handed over per step. Like the CVXPY peer it gets the robot file's
    tolerances and iteration cap, OSQP's defaults otherwise (the file's rho and scaling are tuned
    to linmpc's form of the QP, not CVXPY's; with the 7-DoF Baxter's CT settings, scaling = 0 and rho
    adapted every 10 iterations, cvxpygen's generated solver crashed in its first solve). Its time
    is its own clock around its C solve (parameter update and OSQP; ``own_clock``), not the Python
    wrapper's."""

    name = "cvxpygen"
    own_clock = True
    solved_statuses = ("solved",)        # OSQP's own status text, which cvxpygen passes on

    def __init__(self, problem: QpProblem, robot, linearization, folder: Path, progress=print):
        import importlib
        import sys
        import time

        import cvxpygen.cpg
        super().__init__(problem, robot, linearization)
        self.solve_options = {k: v for k, v in self.solve_options.items() if k != "solver"}
        self.methods = []       # each block's solve method: CVXPY keeps one registry for all problems
        folder.mkdir(parents=True, exist_ok=True)
        # cvxpygen imports its generated wrapper as the package named by code_dir, relative to
        # the working directory
        here, sys.path[:0] = os.getcwd(), [str(folder)]
        try:
            os.chdir(folder)
            for index, (prob, _, _, _) in enumerate(self.instances):
                start = time.perf_counter()
                # a name no module of this process had: an extension loads once per process
                package = re.sub(r"\W", "_", f"cpg{next(_CVXPYGEN_PACKAGES)}_{robot.name}_"
                                             f"{problem.method}_{index}")
                shutil.rmtree(package, ignore_errors=True)
                with contextlib.redirect_stdout(io.StringIO()):
                    cvxpygen.cpg.generate_code(prob, code_dir=package, solver="OSQP",
                                               prefix=f"{package}_")
                prob.register_solve(package, importlib.import_module(f"{package}.cpg_solver").cpg_solve)
                self.methods.append(package)
                progress(f"  {problem.method}: cvxpygen solver {index + 1} of {len(self.instances)} "
                         f"generated and compiled in {time.perf_counter() - start:.0f} s")
        finally:
            os.chdir(here)
            sys.path.remove(str(folder))
        self.seconds = 0.0

    def solve(self, model_blocks, x, goal, u_prev, bounds):
        self.seconds, self.iterations = 0.0, 0
        u, _, ok = super().solve(model_blocks, x, goal, u_prev, bounds)
        return u, self.iterations, ok

    def _solve_block(self, index: int, prob) -> None:
        prob.solve(method=self.methods[index], **self.solve_options)
        stats = prob.solution.attr["solver_specific_stats"]
        self.seconds += stats["time"]
        self.iterations += stats["iter"]


def high_accuracy_solutions(problem: QpProblem, data) -> list[np.ndarray]:
    """Every block's whole solution z of the QPs solved by OSQP to 1e-10, cold; NaN where OSQP
    does not report "solved" (no reference is better than a wrong one)."""
    reference = OsqpPython(problem, {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 100000,
                                     "warm_starting": False})
    return [z if status == "solved" else np.full_like(z, np.nan)
            for z, status, _ in reference.solver.solve(data)]


def high_accuracy_inputs(problem: QpProblem, data) -> np.ndarray:
    """The first inputs of ``high_accuracy_solutions``: the u0 accuracy reference."""
    return first_inputs(problem, high_accuracy_solutions(problem, data))
