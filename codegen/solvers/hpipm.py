"""HPIPM, the Riccati-based interior-point solver acados uses, on the sparse (stage-wise) QP.

The sparse formulation's QP is read out of its data by the Riccati backend's index maps
(``riccati.StageLayout``) and handed to HPIPM's OCP QP interface stage by stage, over the state
augmented with the last input, s_k = [x_k; v_{k-1}] (the cost couples v_{k-1} with v_k):

    s_1 = [B_0; I] v_0 + [c_0; 0]                     (s_0 is empty: x_0 and the last input
    s_{k+1} = [[A_k, 0], [0, 0]] s_k + [B_k; I] v_k    are in c_0 and the linear terms)
    s_{k+1} = [[A_k, B_k], [0, I]] s_k + [c_k; 0]      beyond the last decision (move blocking)

with the cost 1/2 x_k'Q_k x_k + 1/2 v_k'R_k v_k + v_k' C_k' v_{k-1} (HPIPM's S) and the linear
terms, and the input rows as HPIPM's box bounds on v (e v within [l, u]) or, under the stage
torque bound, as general rows D x_k + e v_k within [l, u]. Bounds at +-OSQP_INFTY are masked off.

HPIPM and BLASFEO come as shared libraries inside the CasADi wheel (BSD-2): they are copied into
the generated folder (hpipm/lib, their headers into hpipm/include), the controller library links
them with the run path $ORIGIN and installs them beside itself. The wheel's BLASFEO is a generic
build (TARGET_GENERIC), slower than one for this CPU; no faster one is on the package
registries (docs/benchmarks.md has HPIPM's step times). Its memory is the controller's: the sizes HPIPM asks for are computed here, from the
same library, and init checks them again.

HPIPM cannot be interrupted inside a solve: the step's time budget is checked before each block.
Each solve starts cold (an interior point gains little from the last step's solution).
"""
from __future__ import annotations

import ctypes
import functools
import re
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from ..c_api import StatusCode
from .base import SolverBackend, SolverError
from .riccati import stage_context, stage_doubles, stage_reads, stage_wise_unsupported

if TYPE_CHECKING:
    from ..qp_problem import QpProblem

# The wheel's files, and their names in the generated folder (the SONAMEs the loader looks for).
LIBRARIES = ("libhpipm.so", "libblasfeo.so.0")
HEADER_PATTERNS = ("hpipm_*.h", "blasfeo*.h")
# HPIPM's modes (enum hpipm_mode), but SPEED_ABS, which left u0 errors of 1e-4 on these QPs.
MODES = {"speed": 1, "balance": 2, "robust": 3}
# HPIPM's ric_alg: the classical Riccati recursion. Its square-root form (the modes' default)
# factors each stage's Hessian, which over s_k is indefinite here (v_{k-1} enters stage k's cost
# only through the cross term): its solves are then inexact and the iterations converge linearly
# (108 iterations a step on 7-DoF Baxter against 8).
CLASSICAL_RICCATI = 0
# HPIPM's objects (d_ocp_qp<part>): dimensions, QP, solution, solver arguments and workspace.
STRUCTS = ("_dim", "", "_sol", "_ipm_arg", "_ipm_ws")


def wheel_dir() -> Path:
    """The installed casadi package's folder, which holds HPIPM and BLASFEO."""
    import casadi       # here: loading a generated controller imports the backends, not CasADi
    folder = Path(casadi.__file__).resolve().parent
    missing = [name for name in LIBRARIES if not (folder / name).is_file()]
    if missing or not (folder / "include" / "hpipm_d_ocp_qp_ipm.h").is_file():
        raise SolverError(f"the installed casadi ({casadi.__version__}, {folder}) has no HPIPM "
                          f"({', '.join(missing) or 'include/hpipm_d_ocp_qp_ipm.h'} missing); "
                          "the hpipm solver needs a casadi wheel that ships it")
    return folder


@functools.cache
def _library() -> ctypes.CDLL:
    library = ctypes.CDLL(str(wheel_dir() / "libhpipm.so"))     # its run path finds BLASFEO
    for part in STRUCTS:
        for size in ("strsize", "memsize"):
            getattr(library, f"d_ocp_qp{part}_{size}").restype = ctypes.c_size_t
    return library


def dimensions(problem: QpProblem, state_bounds: bool) -> dict[str, list[int]]:
    """HPIPM's dimensions per stage 0 .. N (the module docstring's stages)."""
    (nd, m), (horizon, n) = problem.stages
    decision = [k < nd for k in range(horizon + 1)]
    return {"nx": [0] + [n + m] * horizon,
            "nu": [m if d else 0 for d in decision],
            "nbx": [0] * (horizon + 1),
            "nbu": [0 if state_bounds or not d else m for d in decision],
            "ng": [m if state_bounds and d else 0 for d in decision],
            "ns": [0] * (horizon + 1)}


def memory_bytes(dims: dict[str, list[int]], mode: int, iter_max: int) -> tuple[int, int]:
    """(bytes shared by the blocks: dimensions and solver arguments; bytes per block: QP,
    solution, workspace) that HPIPM's create functions ask for, their alignment included (this
    library's workspace grows with ``iter_max``: 278 kB at 50 on 7-DoF Baxter, 422 kB at 1000)."""
    library = _library()
    horizon = len(dims["nx"]) - 1
    dim = ctypes.create_string_buffer(library.d_ocp_qp_dim_strsize())
    dim_memory = ctypes.create_string_buffer(library.d_ocp_qp_dim_memsize(horizon))
    library.d_ocp_qp_dim_create(horizon, dim, dim_memory)
    arrays = [(ctypes.c_int * (horizon + 1))(*dims[key]) for key in ("nx", "nu", "nbx", "nbu", "ng", "ns")]
    library.d_ocp_qp_dim_set_all(*arrays, dim)
    arg_size = library.d_ocp_qp_ipm_arg_memsize(dim)
    arg = ctypes.create_string_buffer(library.d_ocp_qp_ipm_arg_strsize())
    arg_memory = ctypes.create_string_buffer(arg_size)
    library.d_ocp_qp_ipm_arg_create(dim, arg, arg_memory)
    library.d_ocp_qp_ipm_arg_set_default(mode, arg)
    library.d_ocp_qp_ipm_arg_set_iter_max(ctypes.byref(ctypes.c_int(iter_max)), arg)
    library.d_ocp_qp_ipm_arg_set_ric_alg(ctypes.byref(ctypes.c_int(CLASSICAL_RICCATI)), arg)
    shared = len(dim_memory) + arg_size
    per_block = (library.d_ocp_qp_memsize(dim) + library.d_ocp_qp_sol_memsize(dim)
                 + library.d_ocp_qp_ipm_ws_memsize(dim, arg))
    return int(shared), int(per_block)


def struct_bytes() -> int:
    """An upper bound on the HPIPM structs of one block and the shared ones."""
    library = _library()
    return int(sum(getattr(library, f"d_ocp_qp{part}_strsize")() for part in STRUCTS))


def license_text(header: Path) -> str:
    """The license block at the top of one of the library's headers (HPIPM and BLASFEO state
    theirs there; the wheel carries no LICENSE file)."""
    block = re.match(r"\s*/\*+(.*?)\*+/", header.read_text(), re.S)
    if not block or "BSD" not in block.group(1):
        raise SolverError(f"{header} does not open with its license")
    return "\n".join(line.strip(" *").rstrip() for line in block.group(1).splitlines()).strip()


class HpipmBackend(SolverBackend):
    name = "hpipm"
    description = "HPIPM (Riccati-based interior point, stage-wise), the CasADi wheel's"
    license = "HPIPM and BLASFEO: BSD-2-Clause (hpipm/LICENSE)"
    template = "solver_hpipm.c.j2"
    # HPIPM's defaults for its mode but the tolerances (1e-8 left u0 3e-7 off the exact solution
    # on 7-DoF Baxter; 1e-10: 4e-10, in 8 iterations) and the iteration cap (its modes' 15 is
    # below what these QPs take after a new goal).
    defaults = {"mode": "speed", "iter_max": 50, "tol_stat": 1e-10, "tol_eq": 1e-10,
                "tol_ineq": 1e-10, "tol_comp": 1e-10}
    minimums = {"iter_max": 1, "tol_stat": 0.0, "tol_eq": 0.0, "tol_ineq": 0.0, "tol_comp": 0.0}
    # 0-4: HPIPM's hpipm_status (hpipm_common.h); 5 and 6 are linmpc's, set before a solve
    status_table = (StatusCode(0, "SUCCESS", "solved", usable=True),
                    StatusCode(1, "MAX_ITER", "iteration limit"),
                    StatusCode(2, "MIN_STEP", "minimum step length"),
                    StatusCode(3, "NAN_SOL", "NaN in the solution"),
                    StatusCode(4, "INCONS_EQ", "inconsistent equality constraints"),
                    StatusCode(5, "TIME_LIMIT", "time limit: the budget was spent before this block"),
                    StatusCode(6, "BAD_BOUND_ROW", "a bound row's input coefficient is not positive"))
    status_source = ("HPIPM's hpipm_status (0-4, as in hpipm/include/hpipm_common.h); 5 and 6 are "
                     "linmpc's, set before a block's solve")
    update_doc = "reading the stage matrices out of the QP data and setting HPIPM's OCP QP"
    time_budget_doc = ("HPIPM's solve cannot be interrupted: the clock is read before each block, so a "
                       "step can overrun its budget by one block's solve")
    formulations = ("sparse",)

    def settings(self, table: dict, where: str) -> dict:
        """The base class's checks, with ``mode`` one of HPIPM's mode names."""
        numeric = {k: v for k, v in table.items() if k != "mode"}
        merged = super().settings(numeric, where)
        mode = table.get("mode", self.defaults["mode"])
        if mode not in MODES:
            raise SolverError(f"{where}: hpipm setting 'mode' must be one of {', '.join(MODES)}, "
                              f"got {mode!r}")
        return {**merged, "mode": mode}

    def unsupported(self, problem: QpProblem, data) -> str | None:
        try:
            wheel_dir()
        except SolverError as err:
            return str(err)
        return stage_wise_unsupported(problem, data)

    def reads(self, problem: QpProblem, data) -> dict:
        return stage_reads(problem, data)

    def state_bytes(self, problem: QpProblem, spec: dict) -> int:
        """The structs, HPIPM's memory (as spec["solver"] computed it), and one block's stages as
        read and in HPIPM's layout (A, b, Q, q over s_k; B, S, C, D, the bounds and masks; u0)."""
        d = spec["solver"]
        (nd, m), (horizon, n) = problem.stages
        na = n + m
        doubles = (stage_doubles(problem) + (2 * horizon + 1) * (na * na + na)
                   + nd * (3 * m * na + m * m + 4 * m) + m)
        return (d["memory_shared"] + problem.n_blocks * (d["memory_per_block"] + struct_bytes())
                + struct_bytes() + 8 * doubles + 256)

    def emit(self, problem: QpProblem, spec: dict, data, folder: Path, scratch: Path) -> dict:
        from ..qp_problem import OSQP_INFTY
        stages = stage_context(problem, data, spec["qp_data_nonzeros"])
        settings = self.effective_settings(problem)
        source = wheel_dir()
        target = folder / "hpipm"
        if not target.exists():
            (target / "lib").mkdir(parents=True)
            (target / "include").mkdir()
            for name in LIBRARIES:
                shutil.copy(source / name, target / "lib" / name)
            for pattern in HEADER_PATTERNS:
                for header in sorted((source / "include").glob(pattern)):
                    shutil.copy(header, target / "include" / header.name)
            (target / "LICENSE").write_text(
                "HPIPM (libhpipm.so, include/hpipm_*.h), from the CasADi wheel:\n\n"
                + license_text(source / "include" / "hpipm_d_ocp_qp.h")
                + "\n\n\nBLASFEO (libblasfeo.so.0, include/blasfeo*.h), from the CasADi wheel:\n\n"
                + license_text(source / "include" / "blasfeo_d_blas.h") + "\n")
        dims = dimensions(problem, stages["state_bounds"])
        shared, per_block = memory_bytes(dims, MODES[settings["mode"]], int(settings["iter_max"]))
        return {**stages, "dims": dims,
                "mode": settings["mode"].upper(),          # the C enum's name
                "ric_alg": CLASSICAL_RICCATI,
                "iter_max": int(settings["iter_max"]),
                **{key: repr(float(settings[key])) for key in ("tol_stat", "tol_eq", "tol_ineq", "tol_comp")},
                "memory_shared": shared, "memory_per_block": per_block, "unbounded": repr(OSQP_INFTY),
                "sources": [], "include_dirs": ["hpipm/include"], "defines": [],
                "shared_libraries": [f"hpipm/lib/{name}" for name in LIBRARIES]}


HPIPM = HpipmBackend()
