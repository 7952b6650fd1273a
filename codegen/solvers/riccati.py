"""A Riccati recursion for the sparse (stage-wise) QP, with a primal-dual active set on the inputs' bounds.

The sparse formulation's QP (``mpc._block_qp``) is an optimal-control problem in OSQP's form:
z = [v_0 .. v_{D-1}, x_1 .. x_N], the dynamics x_{k+1} = A_k x_k + B_k v_{s(k)} + c_k as equality
rows (s(k) = min(k, D-1): move blocking), box rows on the v, and a cost whose Hessian couples v_j
only with v_{j-1} and v_{j+1} (the input rate) and each x_k only with itself. This backend reads
those stage matrices out of the QP data by index maps made here from the sparsity ([A B] once
where the problem has every stage's the same, as the sparse form's are by construction: checked
here on every block's data at the reference point), and solves by dynamic programming over the
state augmented with the last input, s_k = [x_k; v_{k-1}]: one
backward recursion and one forward pass, O(N (n + m)^2 m) work against O((N m)^3) for a dense
factorization of the condensed problem.

Bounds: one row per input and stage, e v_{j,i} + D x_j within [l, u] with e > 0: a box (e = 1,
D = 0: effort, pressure) or a bound that moves with the stage's state (the stage torque
Kp qdes - Kp q - Kd qd, input_bounds = "torque"). A primal-dual active set (semismooth Newton):
each iteration fixes the inputs of the active set on their bounds, u_i = (l - D x_j) / e, an
affine law in the stage's state, solves the rest exactly by the recursion, then frees the fixed
inputs whose multiplier has the wrong sign and fixes the free ones beyond a bound. The first
iteration starts from the last step's active set, shifted one stage on; with no bound active it
is the only one. A solve that has not settled within ``max_iterations`` returns "iteration
limit" and the step holds the last input.

An iteration after the first does not run the recursion again where few inputs changed status
(``max_updates``, default 12): it updates the last factorization's solution. Each such input gets
its response on the factorization: per unit of a force along its bound row if the factorization
had it free, per unit shift of its value if fixed. An iteration's new responses are computed
together, a column each in vectors of four: up to twelve in one backward pass from the latest of
their stages and one forward pass, linear terms only (at 14 states and 7 inputs a stage, a pass
of up to four columns costs about a sixth of the recursion, one alone as much as four; one
response alone, computed so before, a tenth). The solution for the new active set is the
factorization's plus the responses times the theta that puts every fixed one on its
bound and gives every freed one a zero multiplier, a dense solve of one row per changed input (the
Schur complement of the active set's change). A response is computed once per factorization and
input. Where more inputs changed (a step after a new goal: tens), where the new ones would take
the responses computed since the factorization past ``max_updates``, or where those rows are
singular, the recursion runs
again from the latest stage that changed: the later value functions stand.
``max_updates = 0`` always runs it (tests/test_riccati.py: the same inputs either way).

A problem of several blocks (CT: one a joint) is solved ``block_lanes`` blocks at once, each a
lane of a vector (templates/solver_riccati_lanes.c.j2): one block's recursion over stages of a
few states is a chain of small dependent operations that leaves the CPU mostly waiting, and the
blocks' chains are alike and independent. Each lane has its own active set: the free inputs'
Hessian is the whole input Hessian with the fixed inputs' rows and columns the identity's, which
solves to zero there, so every lane runs the same operations. Every iteration runs the recursion
again from the latest stage at which a lane's set changed (there are no updates: ``max_updates``
applies to one block), until no lane's changes; a lane whose set did not change is settled.

It is linmpc's own C (codegen/templates/solver_riccati.c.j2), checked against DAQP's exact
solution of the condensed form of the same MPC and HPIPM's (tests/test_riccati.py).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..c_api import INSTRUCTION_SETS, StatusCode
from .base import SolverBackend, constant_nonzeros

if TYPE_CHECKING:
    from ..qp_problem import QpProblem


def dynamics_stages(problem: QpProblem) -> int:
    """The stages of [A_k B_k] a stage-wise solver holds: one where every stage's is the same."""
    return 1 if problem.same_stage_dynamics else problem.stages[1][0]


def stage_doubles(problem: QpProblem) -> int:
    """The doubles of the stage fields templates/solver_stages.c.j2 declares (AB, c, Q; R, C, E,
    D), which every stage-wise solver's state holds."""
    (nd, m), (horizon, n) = problem.stages
    return (dynamics_stages(problem) * n * (n + m) + horizon * n + (horizon + 1) * n * n
            + nd * (2 * m * m + m + m * n))


def stage_wise_unsupported(problem: QpProblem, data) -> str | None:
    """Why a stage-wise solver cannot solve ``problem`` (not the sparse form, or not of its
    shape: ``StageLayout.maps``), or None."""
    if len(problem.stages) != 2:
        return "it is not the sparse formulation's stage-wise QP: use formulation = \"sparse\""
    return StageLayout(problem, data).maps()[1]


# the stage matrices each QP data output's nonzeros fill (templates/solver_stages.c.j2's maps)
_READ_BY = {"P": ("q", "r", "c"), "A": ("ab", "e", "d")}


def stage_reads(problem: QpProblem, data) -> dict:
    """The nonzeros of one block's P and A the stage matrices are read from (the rest, the
    dynamics' other copies and the identity on x_{k+1}, the step's QP data need not hold)."""
    maps, _ = StageLayout(problem, data).maps()       # the shape was checked (unsupported)
    return {output: sorted({i for name in names for i in maps[f"{name}_src"]})
            for output, names in _READ_BY.items()}


def stage_context(problem: QpProblem, data, nonzeros: dict) -> dict:
    """What templates/solver_stages.c.j2 takes: the index maps (into the QP data the step holds,
    ``nonzeros``: ``stage_reads``', as the spec's qp_data_nonzeros), the stages' dimensions and
    structure (whether A is read once, Q_k diagonal, bounds that move with the state)."""
    maps, _ = StageLayout(problem, data).maps()       # the shape was checked (unsupported)
    for output, kept in nonzeros.items():
        position = {nonzero: i for i, nonzero in enumerate(kept)}
        for name in _READ_BY[output]:
            maps[f"{name}_src"] = [position[i] for i in maps[f"{name}_src"]]
    (nd, m), (horizon, n) = problem.stages
    q_entries = np.array(maps["q_dst"], dtype=int) % (n * n)
    return {**maps, "n": n, "m": m, "horizon": horizon, "decisions": nd,
            "dynamics_stages": dynamics_stages(problem), "state_bounds": bool(maps["d_src"]),
            "q_diagonal": bool(np.all(q_entries // n == q_entries % n))}


def block_lanes(problem: QpProblem) -> int:
    """The blocks the Riccati solver runs at once, one a vector lane (templates/
    solver_riccati_lanes.c.j2): as many as the widest vector of the library's instruction sets
    holds doubles, in every instruction set's build (the controller's layout is the same in each);
    0 for a problem of one block, solved alone."""
    return 0 if problem.n_blocks == 1 else max(isa.vector_doubles for isa in INSTRUCTION_SETS)


class StageLayout:
    """Where the stage matrices sit in the sparse QP's data (one block; every block alike)."""

    def __init__(self, problem: QpProblem, data):
        (self.decisions, self.m), (self.horizon, self.n) = problem.stages
        self.inputs = self.decisions * self.m                 # z[:inputs] = v, then the states
        self.problem, self.data = problem, data

    def variable(self, index: int) -> tuple[str, int, int]:
        """('v', j, i) or ('x', k, i) (k = 1..N) of a variable."""
        if index < self.inputs:
            return "v", index // self.m, index % self.m
        k, i = divmod(index - self.inputs, self.n)
        return "x", k + 1, i

    def maps(self) -> tuple[dict, str | None]:
        """The index maps, or why the QP is not of this shape."""
        p, n, m, nd = self.problem, self.n, self.m, self.decisions
        if p.n_variables != self.inputs + self.horizon * n or p.n_constraints != p.n_variables:
            return {}, ("its rows are not one bound per input and the dynamics (extra constraint "
                        "rows)")
        P, _, A, lower, upper = (np.asarray(v)[:size] for v, size in zip(
            self.data, (p.P_sparsity.nnz(), p.n_variables, p.A_sparsity.nnz(), p.n_constraints,
                        p.n_constraints)))
        fixed_a = constant_nonzeros(p, 2)
        rows, cols = (np.array(v) for v in p.A_sparsity.get_triplet())
        # input row (j, i): e v_{j,i} + D x_j within [l, u], e > 0 (a box: e = 1, no D)
        e_src, e_dst, d_src, d_dst = [], [], [], []
        ab_src, ab_dst = [], []      # into [A_k B_k] row-major: row x holds A_k[x, :], B_k[x, :]
        for k_nz, (r, c) in enumerate(zip(rows, cols)):
            if r < self.inputs:
                j, i = divmod(int(r), m)
                kind, stage, index = self.variable(int(c))
                if (kind, stage, index) == ("v", j, i):
                    if not A[k_nz] > 0:
                        return {}, f"input row {r}'s coefficient on its input is not positive"
                    e_src.append(k_nz)
                    e_dst.append(int(r))
                elif kind == "x" and stage == j:
                    d_src.append(k_nz)
                    d_dst.append(int(r) * n + index)
                else:
                    return {}, (f"input row {r} is not a bound on input {i} of stage {j} and that "
                                f"stage's state")
                continue
            kind, stage, i = self.variable(int(c))
            k, row = divmod(int(r) - self.inputs, n)            # x_{k+1} = A x_k + B v + c
            if kind == "x" and stage == k + 1:
                if i != row or A[k_nz] != 1.0 or not fixed_a[k_nz]:
                    return {}, f"dynamics row {r} is not x_{k + 1} = ..."
            elif kind == "x" and stage == k:
                ab_src.append(k_nz)
                ab_dst.append((k * n + row) * (n + m) + i)
            elif kind == "v" and stage == min(k, nd - 1):
                ab_src.append(k_nz)
                ab_dst.append((k * n + row) * (n + m) + n + i)
            else:
                return {}, f"dynamics row {r} couples stage {k} with another stage's variable"
        if p.same_stage_dynamics:
            every_block = np.asarray(self.data[2]).reshape(p.n_blocks, p.A_sparsity.nnz())
            ab_src, ab_dst, why = self._dynamics_once(ab_src, ab_dst, every_block)
            if why:
                return {}, why
        if sorted(e_dst) != list(range(self.inputs)):
            return {}, "an input row does not bound its own input"
        if not np.array_equal(lower[self.inputs:], upper[self.inputs:]):
            return {}, "its dynamics rows are not equalities"
        q_src, q_dst, r_src, r_dst, c_src, c_dst = [], [], [], [], [], []
        rows, cols = (np.array(v) for v in p.P_sparsity.get_triplet())
        for k_nz, (r, c) in enumerate(zip(rows, cols)):
            (kind_r, stage_r, i), (kind_c, stage_c, j) = self.variable(int(r)), self.variable(int(c))
            if kind_r == kind_c == "x" and stage_r == stage_c:
                for a, b in {(i, j), (j, i)}:          # both halves; the diagonal once
                    q_src.append(k_nz)
                    q_dst.append((stage_r * n + a) * n + b)
            elif kind_r == kind_c == "v" and stage_r == stage_c:
                for a, b in {(i, j), (j, i)}:
                    r_src.append(k_nz)
                    r_dst.append((stage_r * m + a) * m + b)
            elif kind_r == kind_c == "v" and stage_c == stage_r + 1:   # v_{j-1}' C_j v_j
                c_src.append(k_nz)
                c_dst.append((stage_c * m + i) * m + j)
            else:
                return {}, "its cost couples states of different stages, or states with inputs"
        maps = {}
        for name, src, dst in (("ab", ab_src, ab_dst), ("e", e_src, e_dst), ("d", d_src, d_dst),
                               ("q", q_src, q_dst), ("r", r_src, r_dst), ("c", c_src, c_dst)):
            # in the order of the stage matrices: the reading's stores run in sequence (stores
            # that miss the cache stall the step; scattered loads the CPU overlaps)
            order = sorted(range(len(dst)), key=dst.__getitem__)
            maps[f"{name}_src"], maps[f"{name}_dst"] = [src[i] for i in order], [dst[i] for i in order]
        return maps, None

    def _dynamics_once(self, ab_src, ab_dst, blocks) -> tuple[list, list, str | None]:
        """The maps of one stage's [A B] (stage 1's, stage 0's for a horizon of one: stage 0
        holds no A, A x_0 being in c_0) for a problem whose stages have the same, checked on the
        data of every block at the reference point: every stage's nonzeros where stage 1's are
        (stage 0's in B), with the same values."""
        n, width = self.n, self.n + self.m
        by_stage: dict[int, dict[int, int]] = {}
        for src, dst in zip(ab_src, ab_dst):
            k, entry = divmod(dst, n * width)
            by_stage.setdefault(k, {})[entry] = src
        reference = min(1, self.horizon - 1)
        once = by_stage.get(reference, {})
        for k in range(self.horizon):
            entries = by_stage.get(k, {})
            expected = once if k > 0 else {e: src for e, src in once.items() if e % width >= n}
            if entries.keys() != expected.keys() or any(
                    np.any(blocks[:, entries[e]] != blocks[:, expected[e]]) for e in entries):
                return [], [], (f"its stage {k}'s dynamics differ from stage {reference}'s, though "
                                "it has every stage's the same (same_stage_dynamics)")
        return list(once.values()), list(once), None


class RiccatiBackend(SolverBackend):
    name = "riccati"
    description = "Riccati recursion with a primal-dual active set (stage-wise, exact)"
    license = "linmpc's own code, under the project's license"
    template = "solver_riccati.c.j2"
    defaults = {"max_iterations": 30, "max_updates": 12, "bound_tol": 1e-9, "multiplier_tol": 1e-9,
                "warm_start": True}
    minimums = {"max_iterations": 1, "max_updates": 0, "bound_tol": 0.0, "multiplier_tol": 0.0}
    status_table = (StatusCode(1, "SOLVED", "solved", usable=True),
                    StatusCode(2, "ITERATION_LIMIT", "iteration limit"),
                    StatusCode(3, "NOT_POSITIVE_DEFINITE", "not positive definite"),
                    StatusCode(4, "TIME_LIMIT", "time limit"),
                    StatusCode(5, "BAD_BOUND_ROW", "a bound row's input coefficient is not positive"))
    status_source = "linmpc's Riccati active-set solver (solver_riccati.c.j2)"
    update_doc = "reading the stage matrices out of the QP data"
    time_budget_doc = ("the clock is read before every active-set iteration, so a step can overrun its "
                       "budget by one iteration; a step it stops hands the active set it reached to the "
                       "next step as its warm start")
    formulations = ("sparse",)

    def unsupported(self, problem: QpProblem, data) -> str | None:
        return stage_wise_unsupported(problem, data)

    def reads(self, problem: QpProblem, data) -> dict:
        return stage_reads(problem, data)

    def state_bytes(self, problem: QpProblem, spec: dict) -> int:
        """solver_state's size: the stages (A, B, c, Q; R, C, E, D), the factorization (S, s, the
        Q-functions, Cholesky factors and laws), the solutions, the update slots' responses, and
        the active sets; in lanes, a group's stages, QP vectors, factorization, solution and
        active sets, each entry a lane, and every block's active set."""
        (nd, m), (horizon, n) = problem.stages
        na, inputs = n + m, nd * m
        lanes = block_lanes(problem)
        if lanes:
            entries = (stage_doubles(problem) + problem.n_variables + 2 * inputs
                       + (horizon + 1) * (na * na + na) + nd * (2 * m * m + 2 * m * na + 2 * m)
                       + problem.n_variables + 2 * inputs)
            return 8 * lanes * entries + 4 * problem.n_blocks * problem.n_variables + 64
        slots = max(self._max_updates(problem), 1)
        doubles = (stage_doubles(problem) + (horizon + 1) * (na * na + na)
                   + nd * (2 * m * m + 3 * m * na + 2 * m)
                   + 2 * problem.n_variables + inputs + slots * (problem.n_variables + inputs)
                   + slots * (slots + 1))
        ints = 2 * inputs + 1 + problem.n_blocks * problem.n_variables
        return 8 * doubles + 4 * ints + 64

    def _max_updates(self, problem: QpProblem) -> int:
        """The setting, at most one response per input (more could never be used)."""
        (nd, m), _ = problem.stages
        return min(int(self.effective_settings(problem)["max_updates"]), nd * m)

    def emit(self, problem: QpProblem, spec: dict, data, folder: Path, scratch: Path) -> dict:
        settings = self.effective_settings(problem)
        return {**stage_context(problem, data, spec["qp_data_nonzeros"]),
                "lanes": block_lanes(problem), "warm_start": settings["warm_start"],
                "max_iterations": int(settings["max_iterations"]),
                "max_updates": self._max_updates(problem),
                "bound_tol": repr(float(settings["bound_tol"])),
                "multiplier_tol": repr(float(settings["multiplier_tol"])),
                "sources": [], "include_dirs": [], "defines": [], "shared_libraries": []}


RICCATI = RiccatiBackend()
