"""What a QP solver backend of the generated controllers is: one small declarative class each.

A backend says which ``QpProblem`` it can solve (``unsupported``), which of its QP data it reads
(``reads``), which settings it takes and
their defaults, its status table (emitted as the header's enum of it), what the header says
about its time and budget, and which template renders its part of the method's C
(setup, reset, the solve of every block). ``emit`` writes its sources into the generated folder
and returns what the template and the builds need beyond the common solver spec, among it
``sources``, ``include_dirs``, ``defines`` and ``shared_libraries``: what the method's object is
compiled from and what the library links. Nothing downstream
switches on its name.
"""
from __future__ import annotations

import difflib
from pathlib import Path

import numpy as np

from typing import TYPE_CHECKING

from ..c_api import StatusCode

if TYPE_CHECKING:
    from ..qp_problem import QpProblem


class SolverError(ValueError):
    """A solver that cannot serve a problem, or settings it does not take; the message says which."""


def close_match(key: str, known) -> str:
    """' (did you mean 'x'?)' for a misspelt key, else ''."""
    found = difflib.get_close_matches(key, list(known), n=1)
    return f" (did you mean {found[0]!r}?)" if found else ""


def identity_rows(problem: QpProblem, data, count: int) -> bool:
    """Whether the first ``count`` constraint rows are the identity on the first ``count``
    variables at every step: one nonzero each, on the diagonal, a 1.0 that depends on none of
    qp_data's arguments (simple bounds on those variables). ``data``: qp_data at a point."""
    rows, cols = (np.array(v) for v in problem.A_sparsity.get_triplet())
    leading = rows < count
    nnz = problem.A_sparsity.nnz()
    return (problem.n_constraints >= count and np.count_nonzero(leading) == count
            and np.array_equal(rows[leading], cols[leading])
            and bool(np.all(np.asarray(data[2])[:nnz][leading] == 1.0))
            and bool(np.all(constant_nonzeros(problem, 2)[leading])))


def constant_nonzeros(problem: QpProblem, output: int) -> np.ndarray:
    """Which nonzeros of ``qp_data``'s output ``output`` (0: P, 2: A) depend on none of its
    arguments (the same at every step and every run-time parameter), one block's."""
    nnz = (problem.P_sparsity if output == 0 else problem.A_sparsity).nnz()
    varying = np.zeros(nnz, dtype=bool)
    for i in range(problem.qp_data.n_in()):
        jac = problem.qp_data.sparsity_jac(i, output)
        varying[np.unique(np.array(jac.get_triplet()[0], dtype=int)) % nnz] = True
    return ~varying


class SolverBackend:
    """The interface every backend module implements (class attributes are data, not state)."""

    name: str = ""
    description: str = ""              # one line, for the header and the manifest
    license: str = ""                  # the solver's license, stated in the generated folder
    template: str = ""                 # the C partial the method template includes
    defaults: dict = {}                # every setting it takes, with its default
    minimums: dict = {}                # the least value a numeric setting may take
    # Its status codes (info->solver_status), emitted as the header's enum
    # linmpc_<robot>_<name>_status and linmpc_<robot>_<name>_status_string
    status_table: tuple[StatusCode, ...] = ()
    status_source: str = ""            # whose codes they are, for the header
    update_doc: str = ""               # what info->update_s measures for it, for the header
    time_budget_doc: str = ""          # where it checks the step's clock, for the header
    formulations: tuple[str, ...] = ("condensed", "sparse")   # the QP forms it can solve

    @property
    def only_formulation(self) -> str | None:
        """The one form it solves (DAQP: condensed, Riccati: sparse), or None if it solves both."""
        return self.formulations[0] if len(self.formulations) == 1 else None

    @property
    def statuses(self) -> dict[int, str]:
        """Its status codes as text."""
        return {status.code: status.message for status in self.status_table}

    @property
    def usable_statuses(self) -> tuple[int, ...]:
        """The codes whose solution a step applies."""
        return tuple(status.code for status in self.status_table if status.usable)

    def unsupported(self, problem: QpProblem, data) -> str | None:
        """Why this backend cannot solve ``problem`` (data: qp_data at the reference point), or None."""
        raise NotImplementedError

    def reads(self, problem: QpProblem, data) -> dict | None:
        """The nonzeros of one block's P and A it reads, {"P": indices, "A": indices} (increasing),
        or None for every one: the step's QP data hold those alone (QpProblem.restricted), and
        ``emit``'s template indexes them in that order (data: qp_data at the reference point, of
        a problem it supports)."""
        return None

    def state_bytes(self, problem: QpProblem, spec: dict) -> int:
        """An upper bound on the size of the template's solver_state for one controller (spec:
        the common spec with ``emit``'s part)."""
        raise NotImplementedError

    def settings(self, table: dict, where: str) -> dict:
        """The defaults overridden by a robot file's table; unknown keys and wrong types refused."""
        merged = dict(self.defaults)
        for key, value in table.items():
            if key not in self.defaults:
                raise SolverError(f"{where}: unknown {self.name} setting {key!r}"
                                  f"{close_match(key, self.defaults)}; it takes "
                                  f"{', '.join(sorted(self.defaults))}")
            default = self.defaults[key]
            kind = type(default)
            ok = isinstance(value, bool) if kind is bool else (
                isinstance(value, (int, float)) and not isinstance(value, bool)
                and (kind is float or float(value).is_integer()))
            if not ok or (kind is not bool and not np.isfinite(float(value))):
                raise SolverError(f"{where}: {self.name} setting {key!r} must be "
                                  f"{'true or false' if kind is bool else 'a finite ' + kind.__name__}"
                                  f", got {value!r}")
            if key in self.minimums and value < self.minimums[key]:
                raise SolverError(f"{where}: {self.name} setting {key!r} must be at least "
                                  f"{self.minimums[key]}, got {value!r}")
            merged[key] = kind(value)
        return merged

    def effective_settings(self, problem: QpProblem) -> dict:
        """The settings the generated solver runs with: the problem's over the defaults."""
        return {**self.defaults, **problem.solver_settings}

    def emit(self, problem: QpProblem, spec: dict, data, folder: Path, scratch: Path) -> dict:
        """Write the solver's sources for ``spec['method']`` into ``folder``; returns the extra
        template context (merged into ``spec['solver']``), with ``sources`` (the C files, relative
        to the folder, compiled into the method's object besides its glue), ``include_dirs``,
        ``defines`` (preprocessor macros for those files and the glue) and ``shared_libraries``
        (prebuilt libraries in the folder the library links and installs beside itself)."""
        raise NotImplementedError
