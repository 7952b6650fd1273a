"""The contract between the MPC formulation and everything that solves it.

An MPC method (TS, FS or CT) at one robot becomes a ``QpProblem``: one CasADi Function that maps
the measured state, the goal, the previously applied input and the run-time parameters p
(codegen/parameters.py) to the data of ``n_blocks`` QPs of
identical sparsity (one coupled QP for TS and FS, one per joint for CT), each

    minimize 1/2 z'P z + q'z   subject to   l <= A z <= u,

in OSQP's form. The Python path evaluates ``qp_data`` and calls OSQP's Python interface; the
code generator emits it as C, cut to the nonzeros of P and A the problem's solver backend reads
(``restricted``; ``solver``: DAQP, OSQP's generated solver, HPIPM or the Riccati solver), and
pairs it with that backend. Nothing downstream knows which linearization produced the data.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, fields

import casadi as ca
import numpy as np

from .parameters import ParameterVector


@dataclass(frozen=True)
class QpProblem:
    """Everything needed to solve one MPC method's QPs at a control step.

    ``qp_data(x, goal, u_prev, p) -> (P, q, A, l, u)``, each output the blocks stacked one after
    another: P and A as the nonzeros of ``P_sparsity`` / ``A_sparsity`` in CSC order (P upper
    triangular), so output P has ``n_blocks * P_sparsity.nnz()`` entries, q has
    ``n_blocks * n_variables``, A has ``n_blocks * A_sparsity.nnz()``, l and u have
    ``n_blocks * n_constraints``. Infinite bounds are given as +-``OSQP_INFTY``.

    The first-step input of block b is z_b[0:len(input_map[b])]; it goes to the robot's input
    vector at indices ``input_map[b]``. Every robot input appears in exactly one block.
    ``matrices_change`` says whether P or A depend on (x, goal, u_prev) (OSQP 'matrices' mode)
    or only q, l and u do ('vectors' mode; a change of p then updates P and A once).
    ``parameters`` lays out p; ``data(x, goal, u_prev)`` evaluates at its defaults.

    ``solver`` names the backend (``codegen.solvers``) the generated controller solves the QPs
    with, and ``solver_settings`` its settings. ``max_step_s`` is the generated step's default time
    budget: the solver stops when it is spent and the step holds the last input.

    ``stages`` lays out z and, the same, the constraint rows: segments in turn, each ``count``
    stages of ``size`` entries, as (count, size) pairs (entries after them are stage-less). A
    solver warm-starts the next step from its last solution shifted one stage on, in both.
    ``same_stage_dynamics``: the sparse form's dynamics rows x_{k+1} = A x_k + B v + c_k hold the
    same A and B at every stage (its stage-wise solvers read them once; they check it on the
    data at the reference point, which a problem made otherwise must not merely happen to meet).
    """

    robot: str
    method: str
    qp_data: ca.Function
    P_sparsity: ca.Sparsity
    A_sparsity: ca.Sparsity
    n_blocks: int
    input_map: np.ndarray            # shape (n_blocks, inputs per block), int
    matrices_change: bool
    horizon: int
    osqp_settings: dict = field(default_factory=dict)   # the OSQP oracle's (and backend's)
    stages: tuple[tuple[int, int], ...] = ()
    solver: str = "osqp"                     # the backend of codegen.solvers that solves it in C
    solver_settings: dict = field(default_factory=dict)
    parameters: ParameterVector = field(default_factory=lambda: ParameterVector([]))
    instances: int = 2       # controllers a solver with static workspaces (OSQP) can serve at once
    max_step_s: float = float("inf")   # the C step's time budget, s (set_max_step_s changes it)
    formulation: str = ""    # "condensed" or "sparse" where codegen/mpc.py built it; "" by hand
    # every stage's dynamics [A_k B_k] the same (codegen/mpc.py's sparse form holds one
    # linearization over the horizon; A x_0 is in c_0): a stage-wise solver may read them once
    same_stage_dynamics: bool = False

    def __post_init__(self):
        laid_out = sum(count * size for count, size in self.stages)
        inputs_per_block = np.asarray(self.input_map).shape[1]
        if any(count < 1 or size < 1 for count, size in self.stages) or \
                laid_out > min(self.n_variables, self.n_constraints) or \
                (self.stages and self.stages[0][1] != inputs_per_block):
            raise ValueError(f"stages {self.stages} do not fit {self.n_variables} variables and "
                             f"{self.n_constraints} constraints with the inputs first "
                             f"({inputs_per_block} a stage)")

    def data(self, x, goal, u_prev, p=None) -> list[np.ndarray]:
        """qp_data's outputs as flat numpy arrays, at p (default: the parameters' defaults)."""
        p = self.parameters.defaults if p is None else p
        return [np.asarray(v, dtype=float).ravel() for v in self.qp_data(x, goal, u_prev, p)]

    def restricted(self, nonzeros: dict | None) -> ca.Function:
        """qp_data with its P and A cut to ``nonzeros`` ({"P": ..., "A": ...}: indices into one
        block's nonzeros, increasing, the same in every block), or qp_data itself for None: the
        QP data a solver that reads no other entry needs at a step. A stage-wise solver reads
        one stage's dynamics of the sparse form's 20 to 40 copies (codegen/solvers: reads), and
        writing the copies cost more than computing the rest of the QP build."""
        if nonzeros is None:
            return self.qp_data
        f = self.qp_data
        symbols = f.sx_in() if f.is_a("SXFunction") else f.mx_in()
        P, q, A, l, u = f.call(symbols)
        cut = []
        for v, name, nnz in ((P, "P", self.P_sparsity.nnz()), (A, "A", self.A_sparsity.nnz())):
            kept = np.asarray(nonzeros[name], dtype=int)
            if kept.ndim != 1 or np.any(np.diff(kept) <= 0) or (kept.size and (kept[0] < 0 or kept[-1] >= nnz)):
                raise ValueError(f"{name} nonzeros to keep must be increasing indices below {nnz}")
            cut.append(v[(np.arange(self.n_blocks)[:, None] * nnz + kept).ravel().tolist()])
        return ca.Function(f.name(), symbols, [cut[0], q, cut[1], l, u], f.name_in(), f.name_out())

    def shift_stages(self, v: np.ndarray) -> np.ndarray:
        """v (a block's z or constraint duals) moved one stage earlier in every segment, the
        last stage repeated."""
        shifted, offset = np.array(v, dtype=float), 0
        for count, size in self.stages:
            segment = shifted[offset:offset + count * size]
            segment[:-size] = segment[size:].copy()
            offset += count * size
        return shifted

    @property
    def n_variables(self) -> int:
        return self.P_sparsity.size1()

    @property
    def n_constraints(self) -> int:
        return self.A_sparsity.size1()

    @property
    def n_states(self) -> int:
        return self.qp_data.size1_in(0)

    @property
    def n_inputs(self) -> int:
        return self.qp_data.size1_in(2)

    def split(self, data) -> list[tuple[np.ndarray, ...]]:
        """``qp_data``'s outputs (the whole QP's, not ``restricted``'s) cut into blocks: (P
        nonzeros, q, A nonzeros, l, u) each."""
        p_all, q_all, a_all, l_all, u_all = (np.array(v, dtype=float).ravel() for v in data)
        nnz_p, nnz_a = self.P_sparsity.nnz(), self.A_sparsity.nnz()
        nv, nc = self.n_variables, self.n_constraints
        return [(p_all[b * nnz_p:(b + 1) * nnz_p], q_all[b * nv:(b + 1) * nv],
                 a_all[b * nnz_a:(b + 1) * nnz_a], l_all[b * nc:(b + 1) * nc],
                 u_all[b * nc:(b + 1) * nc]) for b in range(self.n_blocks)]


OSQP_INFTY = 1e30


def reference_point(robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, goal, u_prev) at which solvers are chosen and set up: at rest at the start, goal = start."""
    x0, u0 = robot.equilibrium()
    n = robot.n_joints
    return x0, x0[n:2 * n].copy(), u0


def function_digest(function: ca.Function) -> str:
    """A Function's content by its serialization (its name and its inputs' names included)."""
    return hashlib.sha256(function.serialize().encode()).hexdigest()


def _fingerprint(value):
    """A JSON-able fingerprint of a QpProblem field: CasADi objects by their serialization."""
    if isinstance(value, ca.Function):
        return function_digest(value)
    if isinstance(value, ca.Sparsity):
        return hashlib.sha256(value.serialize().encode()).hexdigest()
    if isinstance(value, ParameterVector):
        return value.describe()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {str(k): _fingerprint(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_fingerprint(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def problems_digest(robot, problems, extra_functions=()) -> str:
    """The digest of the QpProblems and extra Functions a folder was generated from, every field
    and the point the solvers are set up at included: two generations with the same digest (and
    code shape) write the same sources. A runtime checks a folder against the robot file by the
    shape digest alone (the problems need not be built); ``generate(reuse=True)`` checks this
    one too, for problems made any way (a variant's, a test's)."""
    data = {"point": [v.tolist() for v in reference_point(robot)],
            "problems": [{f.name: _fingerprint(getattr(p, f.name)) for f in fields(p)}
                         for p in problems],
            "extra_functions": [_fingerprint(f) for f in extra_functions]}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()
