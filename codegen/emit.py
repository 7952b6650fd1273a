"""Emitting C: CasADi's code of every Function a library holds, and what it needs at run time."""
from __future__ import annotations

import os
from pathlib import Path

import casadi as ca

from . import solvers
from .build import library_name
from .check import GenerationError
from .methods import METHOD_PATTERN
from .qp_problem import QpProblem, function_digest


def renamed(function: ca.Function, name: str) -> ca.Function:
    """The same Function under a C name (SX is re-traced inline, MX wraps a call)."""
    if function.name() == name:
        return function
    symbols = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    return ca.Function(name, symbols, function.call(symbols),
                       function.name_in(), function.name_out())


def emit_casadi(function: ca.Function, name: str, folder: Path) -> None:
    # The per-file prefix keeps CasADi's helper symbols (e.g. <prefix>_casadi_version) unique.
    generator = ca.CodeGenerator(f"{name}.c", {"prefix": name, "with_header": True})
    generator.add(renamed(function, name))
    generator.generate(str(folder) + os.sep)


def qp_data_c_name(library: str, qp_data: ca.Function) -> str:
    """A method's QP data's C name in ``library``, by their content: methods whose QP data are
    the same (the same problem for another solver that reads as much of it) share one file, one
    compile within a library and, through the compile cache, one across libraries."""
    return f"{library}_qp_data_{function_digest(qp_data)[:12]}"


def function_names(robot, qp_data: dict[str, ca.Function], extra_functions) -> dict[str, ca.Function]:
    """C name -> Function for everything CasADi emits: the methods' QP data as their steps read
    them (``qp_data``: by their ``qp_data_c_name``; ``QpProblem.restricted``); dynamics (the
    example needs it) and the disturbance observer's external_torque and the delay
    compensation's next_state (the steps call them) are always there."""
    name = library_name(robot.name)
    functions = dict(qp_data)
    extras = {"dynamics": robot.symbolic.dynamics,
              "external_torque": robot.symbolic.parametric["external_torque"],
              "next_state": robot.symbolic.next_state}
    for f in extra_functions:
        if f.name() in extras and f.name() != "dynamics":
            raise GenerationError(f"two extra functions are named {f.name()!r}")
        extras[f.name()] = f
    for short, f in extras.items():
        if not METHOD_PATTERN.match(short):
            raise GenerationError(f"extra function name {short!r} must match {METHOD_PATTERN.pattern}")
        if f"{name}_{short}" in functions:
            raise GenerationError(f"extra function {short!r} clashes with a method's qp_data")
        functions[f"{name}_{short}"] = f
    return functions


def state_bytes(problem: QpProblem, qp_data: ca.Function, spec: dict) -> int:
    """An upper bound on the size of one controller's state (method.c.j2's state_t, which a
    static assertion checks against it): every array at 8 bytes an entry, plus the solver's part
    and slack for the structs' own fields, rounded up to 64 bytes. The QP data's work arrays at
    the sizes of the Function the step calls (``qp_data``: sz_w() and the rest), which bound its
    emitted C's _SZ_ macros (CasADi's code generation can need less)."""
    f, observer, delay = qp_data, spec["observer"], spec["delay"]
    nb, nv, nc = problem.n_blocks, problem.n_variables, problem.n_constraints
    entries = (problem.parameters.size + 2 * problem.n_inputs
               + nb * (spec["P_data_nnz"] + nv + spec["A_data_nnz"] + 2 * nc)
               + f.sz_arg() + f.sz_res() + f.sz_iw() + f.sz_w() + 4)
    if observer:                  # the state before, the torque measured, CasADi's work arrays
        g = observer["function"]
        entries += 2 * observer["states"] + observer["size"] + g.sz_arg() + g.sz_res() + g.sz_iw() + g.sz_w() + 4
    if delay:                     # the inputs on their way, the predicted state, CasADi's work arrays
        g = delay["function"]
        entries += delay["max"] * delay["inputs"] + 2 * delay["states"] + g.sz_arg() + g.sz_res() + g.sz_iw() + g.sz_w() + 4
    total = 8 * entries + solvers.backend(problem.solver).state_bytes(problem, spec) + 256
    return -(-total // 64) * 64
