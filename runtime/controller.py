"""The MPC controller: measured state and goal in, input out, one QP solve (or n, for CT) a step.

It needs only the measured state, so it drives any plant: linmpc's simulator, a user's own, or a
robot driver. The step is the generated C (``CompiledBackend``), generated and built when the
robot's folder is missing or does not fit; ``PythonBackend`` (the same CasADi Function evaluated,
solved by OSQP's Python interface) is the test oracle and a benchmark peer.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sp

from linmpc.codegen.mpc import build_problem
from linmpc.codegen.mpc_settings import MpcSettings
from linmpc.codegen.qp_problem import QpProblem
from linmpc.codegen.robot import GOAL_TOLERANCE_RAD

# OSQP statuses whose solution is used; anything else holds the last safe input.
USABLE_STATUSES = ("solved", "solved inaccurate")
INFEASIBLE_BOUNDS = "primal infeasible (lower bound above upper bound)"


@dataclass(frozen=True)
class StepResult:
    u: np.ndarray          # the input to apply
    status: str            # the worst solver status over the step's QPs
    ok: bool               # False: a QP failed and the last safe input is held
    iterations: int        # total solver iterations over the step's QPs
    time_s: float          # wall time of the whole step, from Python
    compute_s: float       # the controller's own computation: the C step's time by the library's
                           # clock (compiled), the QP data and solves (Python oracle)


class PythonQpSolver:
    """One OSQP instance per block, through OSQP's Python interface, each warm-started from its
    last solution shifted one stage on (``QpProblem.stages``) and cold after a failure, as the
    generated C does. (C stops at the first block that fails, a failed step either way; here the
    later blocks are still solved, so their next warm start is one step fresher.)"""

    def __init__(self, problem: QpProblem):
        self.problem = problem
        self.solvers: list[osqp.OSQP | None] = [None] * problem.n_blocks
        self._warm: list[tuple[np.ndarray, np.ndarray] | None] = [None] * problem.n_blocks
        p, a = problem.P_sparsity, problem.A_sparsity
        self._p_index = (np.array(p.row()), np.array(p.colind()))
        self._a_index = (np.array(a.row()), np.array(a.colind()))
        self.last_solutions: list[np.ndarray] = []   # z of each block at the last solve

    def _csc(self, values, index, shape):
        rows, colind = index
        return sp.csc_matrix((values, rows, colind), shape=shape)

    def solve(self, data) -> list[tuple[np.ndarray, str, int]]:
        """Solve every block; (solution, status, iterations) each."""
        pr = self.problem
        nv, nc = pr.n_variables, pr.n_constraints
        # a failed block's next solve starts cold (a zero warm start), as in C
        cold = (np.zeros(nv), np.zeros(nc))
        warm_starting = pr.osqp_settings.get("warm_starting", True)
        results = []
        for b, (px, q, ax, lo, hi) in enumerate(pr.split(data)):
            # OSQP raises on l > u at setup and silently keeps the old bounds at update, so
            # crossed bounds are reported here as the infeasible QP they are.
            if np.any(lo > hi):
                results.append((np.full(nv, np.nan), INFEASIBLE_BOUNDS, 0))
                self._warm[b] = cold
                continue
            solver = self.solvers[b]
            try:
                if solver is None:
                    solver = osqp.OSQP()
                    solver.setup(self._csc(px, self._p_index, (nv, nv)), q,
                                 self._csc(ax, self._a_index, (nc, nv)), lo, hi,
                                 **pr.osqp_settings)
                    self.solvers[b] = solver
                elif pr.matrices_change:
                    solver.update(Px=px, Ax=ax, q=q, l=lo, u=hi)
                else:
                    solver.update(q=q, l=lo, u=hi)
            except osqp.OSQPException as err:   # data OSQP rejects (e.g. non-finite): a failed step
                self.solvers[b] = None
                self._warm[b] = cold
                results.append((np.full(nv, np.nan), f"osqp rejected the data (error {err})", 0))
                continue
            if warm_starting and self._warm[b] is not None:
                solver.warm_start(x=self._warm[b][0], y=self._warm[b][1])
            res = solver.solve(raise_error=False)
            solved = res.info.status in USABLE_STATUSES
            self._warm[b] = (pr.shift_stages(res.x), pr.shift_stages(res.y)) if solved else cold
            results.append((np.array(res.x), res.info.status, int(res.info.iter)))
        self.last_solutions = [z for z, _, _ in results]
        return results

    def reset(self):
        self.solvers = [None] * self.problem.n_blocks
        self._warm = [None] * self.problem.n_blocks
        self.last_solutions = []


class PythonBackend:
    """The QP data from the CasADi Function, solved by OSQP's Python interface."""

    name = "python"
    solver_name = "osqp"

    def __init__(self, robot, problem: QpProblem):
        self.robot, self.problem = robot, problem
        self.solver = PythonQpSolver(problem)
        self.u_applied: np.ndarray | None = None

    def reset(self):
        self.u_applied = None
        self.solver.reset()

    def step(self, x, q_goal) -> tuple[np.ndarray, str, bool, int, float]:
        start = time.perf_counter()
        n = self.robot.n_joints
        if self.u_applied is None:
            self.u_applied = self.robot.equilibrium(x[n:2 * n])[1]
        results = self.solver.solve(self.problem.data(x, q_goal, self.u_applied))
        u = self.u_applied.copy()
        statuses = [status for _, status, _ in results]
        ok = all(s in USABLE_STATUSES for s in statuses) and all(np.all(np.isfinite(z)) for z, _, _ in results)
        if ok:
            for (z, _, _), inputs in zip(results, self.problem.input_map):
                u[inputs] = z[:len(inputs)]
            self.u_applied = u
        failed = [s for s in statuses if s not in USABLE_STATUSES]
        status = failed[0] if failed else max(statuses, key=USABLE_STATUSES.index)
        return u, status, ok, sum(i for _, _, i in results), time.perf_counter() - start


class CompiledBackend:
    """The generated C step of the robot's generated folder (one foreign call a step), with the
    robot's run-time parameters (a ``Robot.with_changes`` copy runs the file's code)."""

    name = "compiled"

    def __init__(self, robot, method: str, folder=None, generate: bool = True,
                 max_step_s: float = math.inf):
        from .compiled import CompiledMpc, GeneratedCodeError, check_manifest, default_folder
        self.robot = robot
        folder = Path(folder) if folder is not None else default_folder(robot)
        try:
            check_manifest(robot, folder)
        except GeneratedCodeError as err:
            if not generate:
                raise
            print(f"linmpc: {err}; generating {folder} ...", file=sys.stderr, flush=True)
            generate_folder(robot, folder)
        self.mpc = CompiledMpc(robot, method, folder, max_step_s)
        self.solver_name = self.mpc.solver
        self.started = False

    def set_params(self, **changes):
        self.mpc.set_params(**changes)

    def reset(self):
        self.mpc.reset()
        self.started = False

    def step(self, x, q_goal) -> tuple[np.ndarray, str, bool, int, float]:
        from .compiled import Status
        if not self.started:     # as the Python path: start from the input holding the arm at x
            n = self.robot.n_joints
            self.mpc.set_last_input(self.robot.equilibrium(x[n:2 * n])[1])
            self.started = True
        u, status, iterations = self.mpc.call(x, q_goal)     # checked by Controller
        ok = status == Status.OK
        text = "solved" if ok else f"{status.name.lower()} ({self.mpc.solver_status_text()})"
        return u, text, ok, iterations, self.mpc.info.step_s


def generate_folder(robot, folder: Path) -> Path:
    """Generates and builds every method of the robot file into ``folder``, unless another process
    has just done so (it holds the folder's lock while it generates)."""
    from linmpc.codegen.generate import generate
    from linmpc.codegen.mpc import build_problems
    folder = Path(folder)
    return generate(robot, build_problems(robot), folder.parent, folder_name=folder.name,
                    reuse=True)


BACKENDS = ("compiled", "python")


def checked_step_arguments(robot, x, q_goal) -> tuple[np.ndarray, np.ndarray]:
    """(x, q_goal) as arrays, the goal clamped onto the joint limits it is within tolerance of;
    a ValueError names the entry that is misshapen, not finite, or a goal outside the limits."""
    r = robot
    x = np.asarray(x, dtype=float)
    q_goal = np.asarray(q_goal, dtype=float)
    if x.shape != (r.n_states,):
        raise ValueError(f"state x must have shape ({r.n_states},), got {x.shape}")
    if q_goal.shape != (r.n_joints,):
        raise ValueError(f"q_goal must have shape ({r.n_joints},), got {q_goal.shape}")
    for i in np.flatnonzero(~np.isfinite(x)):
        raise ValueError(f"state x[{i}] ({r.state_entry_name(i)}) is {x[i]}")
    for j in np.flatnonzero(~np.isfinite(q_goal)):
        raise ValueError(f"q_goal[{j}] ({r.joint_names[j]}) is {q_goal[j]}")
    problems = r.goal_problems(q_goal)
    if problems:
        raise ValueError(f"{'; '.join(problems)} (goals within {GOAL_TOLERANCE_RAD:g} rad of a "
                         "limit are taken as on it)")
    return x, r.clamp_goal(q_goal)


class Controller:
    """``Controller(robot, method).step(x, q_goal)`` -> StepResult.

    method: "ts", "fs" or "ct". backend: "compiled" (default) runs the generated C library of the
    robot's folder (``folder``, default ``generated/<robot>/``), generating and building it first
    (a line on stderr says so) when it is missing or was generated for another code shape, unless
    ``generate=False``; the robot's run-time parameters (its masses, inertias, payload, Kp, Kd,
    weights: ``Robot.with_changes``) are set in it, and ``set_params`` changes them. "python" is
    the test oracle: the same QP data Function evaluated by CasADi, solved by OSQP's Python
    interface, in the form the file's ``python_formulation`` names (default: its formulation);
    ``formulation`` overrides both, there only.
    The first step's input-rate term starts from the input that holds the arm at rest at the
    measured configuration.
    ``max_step_s``: the C step's time budget (``set_max_step_s``), none by default: a simulated
    plant waits for its controller. ``robot_max_step_s`` is the library's own default, the robot
    file's ``[mpc] max_step_s`` (0.8 dt unless it says otherwise), to run as on the robot.
    """

    def __init__(self, robot, method: str, formulation: str | None = None, backend: str = "compiled",
                 folder=None, generate: bool = True, max_step_s: float = math.inf):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.robot = robot
        self.method = method
        if backend == "compiled":
            if formulation is not None:
                raise ValueError("the compiled backend uses the robot file's formulation; "
                                 "drop formulation= or use backend='python'")
            self.backend = CompiledBackend(robot, method, folder, generate, max_step_s)
        else:
            # the QP data Function is only built where Python evaluates it; in the form the file
            # gives OSQP's Python interface (python_formulation), unless told otherwise
            formulation = formulation or MpcSettings.from_robot(robot, method).python_formulation
            self.backend = PythonBackend(robot, build_problem(robot, method, formulation))

    @property
    def joint_names(self) -> list[str]:
        """The joints in the order of q, qd, the goal and the inputs."""
        return list(self.robot.joint_names)

    def parameters(self) -> dict[str, np.ndarray]:
        """The run-time parameters in use, by name (read back from the C)."""
        if not hasattr(self.backend, "set_params"):
            raise ValueError("the Python oracle has no run-time parameters: it is built from its Robot")
        p = self.backend.mpc.params()
        return {e["name"]: p[e["offset"]:e["offset"] + e["size"]].copy()
                for e in self.backend.mpc.spec["parameters"]}

    def set_params(self, **changes) -> None:
        """Changes run-time parameters by name (the generated header lists them: mass_scale,
        inertia_scale, payload_mass, payload_com, kp, kd, weight_tracking, ...) from the next step
        on; the others keep the robot's values."""
        if not hasattr(self.backend, "set_params"):
            raise ValueError("set_params needs the compiled backend; the Python oracle takes the "
                             "parameters of the Robot it was built from (Robot.with_changes)")
        self.backend.set_params(**changes)

    def set_max_step_s(self, seconds: float) -> None:
        """The C step's time budget, s: a step that spends it holds the last input, with status
        "time_limit"."""
        self._compiled("set_max_step_s").set_max_step_s(seconds)

    @property
    def robot_max_step_s(self) -> float:
        """The library's default time budget, s: the robot file's ``[mpc] max_step_s``."""
        return float(self._compiled("robot_max_step_s").spec["max_step_s"])

    def _compiled(self, what: str):
        if not hasattr(self.backend, "mpc"):
            raise ValueError(f"{what} needs the compiled backend; the Python oracle has no time budget")
        return self.backend.mpc

    @property
    def implementation(self) -> dict:
        """What runs the step: {"backend": "compiled" or "python", "solver": "daqp", "osqp", ...}."""
        return {"backend": self.backend.name, "solver": self.backend.solver_name}

    def reset(self):
        self.backend.reset()

    def step(self, x, q_goal) -> StepResult:
        start = time.perf_counter()
        x, q_goal = checked_step_arguments(self.robot, x, q_goal)
        u, status, ok, iterations, compute = self.backend.step(x, q_goal)
        return StepResult(u=u, status=status, ok=ok, iterations=iterations,
                          time_s=time.perf_counter() - start, compute_s=compute)


