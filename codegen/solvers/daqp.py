"""DAQP, the dual active-set solver for small dense QPs (Arnstrom et al.), for condensed problems.

Each block gets its own DAQP workspace, so its working set carries from one step to the next,
shifted one stage on as the QP's stages are (``QpProblem.stages``); when the last solve had no
active bound the update first tries the unconstrained optimum, which costs one Cholesky
factorization and two triangular solves. DAQP allocates only when it is set up (at init).

Its C sources come from the ``daqp`` source distribution on PyPI (MIT), fetched once through
pip into a user cache (``LINMPC_DAQP_SOURCE`` names a folder that already holds them) and copied
into every generated folder, which then builds without Python.
"""
from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

from ..paths import user_cache_dir
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..qp_problem import QpProblem
from ..c_api import StatusCode
from .base import SolverBackend, SolverError, identity_rows

log = logging.getLogger(__name__)

DAQP_VERSION = "0.11.0"
DAQP_SDIST = f"daqp-{DAQP_VERSION}.tar.gz"
DAQP_SDIST_SHA256 = "2f27baf18d2acca14186498e651b34e0bed455627e777d3fd8ba655e7e40f920"


def _cache_dir() -> Path:
    return user_cache_dir() / f"daqp-{DAQP_VERSION}"


def _has_sources(folder: Path) -> bool:
    return (folder / "include" / "api.h").is_file() and (folder / "src" / "api.c").is_file()


def source_dir() -> Path:
    """A folder with DAQP's ``include/``, ``src/`` and ``LICENSE``, fetched on first use."""
    given = os.environ.get("LINMPC_DAQP_SOURCE")
    if given:
        if not _has_sources(Path(given)):
            raise SolverError(f"LINMPC_DAQP_SOURCE={given} holds no DAQP sources "
                              "(include/api.h and src/api.c)")
        return Path(given)
    cached = _cache_dir() / "csrc"
    if _has_sources(cached):
        return cached
    log.warning("fetching DAQP %s's C sources from PyPI (once, into %s)", DAQP_VERSION, cached.parent)
    cached.parent.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cached.parent.parent) as tmp:
        # the source distribution of DAQP alone: ":all:" would build pip's build requirements
        # from source too, which takes minutes
        result = subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--no-binary",
                                 "daqp", "--no-deps", f"daqp=={DAQP_VERSION}", "-d", tmp],
                                capture_output=True, text=True)
        sdist = Path(tmp) / DAQP_SDIST
        if result.returncode != 0 or not sdist.is_file():
            raise SolverError(f"could not fetch DAQP {DAQP_VERSION}'s sources with pip "
                              f"({result.stderr.strip()[-400:]}); download {DAQP_SDIST} from PyPI "
                              "and set LINMPC_DAQP_SOURCE to its csrc/ folder")
        digest = hashlib.sha256(sdist.read_bytes()).hexdigest()
        if digest != DAQP_SDIST_SHA256:
            raise SolverError(f"{DAQP_SDIST} from PyPI has sha256 {digest}, not {DAQP_SDIST_SHA256}")
        staging = Path(tmp) / "unpacked"
        with tarfile.open(sdist) as archive:
            # the "data" filter (no links out, no devices) where this Python has it
            archive.extractall(staging, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
        root = staging / f"daqp-{DAQP_VERSION}"
        shutil.copy(root / "LICENSE", root / "csrc" / "LICENSE")
        target = _cache_dir()
        target.mkdir(exist_ok=True)
        try:
            os.rename(root / "csrc", cached)     # atomic: a concurrent fetch may have won
        except OSError:
            if not _has_sources(cached):
                raise
    return cached


class DaqpBackend(SolverBackend):
    name = "daqp"
    description = f"DAQP {DAQP_VERSION} (dual active-set, dense)"
    license = "DAQP: MIT (daqp/LICENSE)"
    template = "solver_daqp.c.j2"
    # DAQP's own defaults (daqp_default_settings), and linmpc's warm start of the working set.
    defaults = {"primal_tol": 1e-6, "dual_tol": 1e-12, "zero_tol": 1e-11, "pivot_tol": 1e-8,
                "progress_tol": 1e-14, "cycle_tol": 10, "iter_limit": 10000, "sing_tol": 3.7e-11,
                "refactor_tol": 1e-9, "warm_start": True}
    status_table = (StatusCode(1, "OPTIMAL", "optimal", usable=True),
                    StatusCode(2, "SOFT_OPTIMAL", "soft optimal"),
                    StatusCode(3, "CONSTRAINED_POINT", "constrained point"),
                    StatusCode(4, "OPTIMAL_INEXACT", "optimal inexact", usable=True),
                    StatusCode(5, "FEASIBLE", "feasible"),
                    StatusCode(-1, "INFEASIBLE", "infeasible"),
                    StatusCode(-2, "CYCLE", "cycling"),
                    StatusCode(-3, "UNBOUNDED", "unbounded"),
                    StatusCode(-4, "ITERLIMIT", "iteration limit"),
                    StatusCode(-5, "NONCONVEX", "non-convex"),
                    StatusCode(-6, "OVERDETERMINED_INITIAL", "overdetermined initial working set"),
                    StatusCode(-7, "TIMELIMIT", "time limit"),
                    StatusCode(-8, "UNSUPPORTED", "unsupported"))
    status_source = "DAQP's exitflag (DAQP_EXIT_<name> in daqp/include/constants.h)"
    update_doc = "the Cholesky factorization of the Hessian and the check of the unconstrained optimum"
    time_budget_doc = ("DAQP, built with its profiling, reads the clock every 32 iterations, so a step "
                       "can overrun its budget by that many; with warm starts, a step it stops hands the "
                       "working set it reached to the next step")
    formulations = ("condensed",)

    def unsupported(self, problem: QpProblem, data) -> str | None:
        _, _, _, lower, upper = data
        if np.any(lower == upper):
            return ("it has equality rows (the sparse formulation's dynamics); DAQP solves dense "
                    "QPs: use the condensed formulation")
        return None

    def state_bytes(self, problem: QpProblem, spec: dict) -> int:
        n, m = problem.n_variables, problem.n_constraints
        d = spec["solver"]
        general = m - d["simple_rows"]
        per_block = (7 * (n + 1) + (n + 1) * (n + 2) // 2 + (n + 1) * n // 2 + 6 * n + 5 * m
                     + n * general + general + 2 + n * n + d["general_rows"] * n)
        # DAQPWorkspace and DAQPProblem: under 1 KiB of fields each; DAQPSettings under 512 bytes
        return problem.n_blocks * (8 * per_block + 2048) + 512

    def emit(self, problem: QpProblem, spec: dict, data, folder: Path, scratch: Path) -> dict:
        target = folder / "daqp"
        if not target.exists():
            source = source_dir()
            shutil.copytree(source / "include", target / "include")
            shutil.copytree(source / "src", target / "src", ignore=shutil.ignore_patterns("CMakeLists.txt"))
            shutil.copy(source / "LICENSE", target / "LICENSE")
        settings = self.effective_settings(problem)
        n = problem.n_variables
        rows, cols = (np.array(v) for v in problem.P_sparsity.get_triplet())
        # the leading rows as DAQP's simple bounds (no matrix): all n or none
        simple = n if identity_rows(problem, data, n) else 0
        a_rows, a_cols = (np.array(v) for v in problem.A_sparsity.get_triplet())
        general = np.flatnonzero(a_rows >= simple)     # the nonzeros of the general rows
        return {"simple_rows": simple, "general_rows": problem.n_constraints - simple,
                "h_upper": (rows * n + cols).tolist(), "h_lower": (cols * n + rows).tolist(),
                "a_nonzero": general.tolist(),
                "a_index": ((a_rows[general] - simple) * n + a_cols[general]).tolist(),
                "warm_start": settings["warm_start"],
                "settings": {k: repr(v) if isinstance(v, float) else int(v)
                             for k, v in settings.items() if k != "warm_start"},
                "sources": sorted(f"daqp/src/{p.name}" for p in (target / "src").glob("*.c")),
                "include_dirs": ["daqp/include"], "shared_libraries": [],
                # DAQP's time limit, which the step's time budget sets, exists only with its timer
                "defines": ["PROFILING"]}


DAQP = DaqpBackend()
