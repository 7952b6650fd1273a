"""Code generation: one robot's MPC methods as one C library.

``generate(robot, problems)`` writes ``generated/<robot>/``:

    manifest.json              what shapes the code (codegen/shape.py: the shape digest, and the
                               digest of the problems it was generated from), the methods'
                               parameter layouts and ranges and the nonzeros of P and A their QP
                               data hold (qp_data_nonzeros), tool versions; written last
    include/linmpc/linmpc_<robot>.h   the C API, documenting the robot (joints, limits, units)
    src/                       the C glue, rendered from codegen/templates/
    casadi/                    CasADi's C, one file per Function: each method's qp_data (the nonzeros of
                               P and A its solver reads: QpProblem.restricted), dynamics, extras,
                               and the kernels they call (codegen/compiled_kernel.py: -O3)
    osqp/, daqp/, hpipm/       the solvers' sources (codegen/solvers/: each method's backend), with
                               their licenses; OSQP's generated workspace per method; HPIPM's and
                               BLASFEO's shared libraries, which build/ holds beside the library
    Makefile, CMakeLists.txt   two equivalent offline builds of build/liblinmpc_<robot>.{a,so},
                               with install (CMake package linmpc::<robot>, pkg-config)
    exports.map, <lib>.pc      the shared library's exported symbols; the pkg-config file
    example_main.c             a closed loop in C against an RK4 simulation of the generated dynamics
    fuzz_main.c                a fuzz driver of every step (`make fuzz`; `make sanitize`: ASan + UBSan)
    rt_main.c                  a driver's real-time loop against MuJoCo's C library (`make rt`;
                               CMake -DLINMPC_BUILD_EXAMPLES=ON), the template for embedding it
    build/                     the compiled libraries and example (not part of the deterministic output)

The shared library exports only the documented API (``linmpc_<robot>_*`` and
``linmpc_status_string``, by exports.map); each method's solver is linked into one
object whose other symbols are made local, so methods and robots never collide. Generation
happens in a hidden sibling folder that replaces the old one only once everything, the build
included, has succeeded.
"""
from __future__ import annotations

import importlib.metadata
import json
import logging
import shutil
import time
from pathlib import Path

from . import solvers
from .build import build, build_environment, built_files, library_name
from .c_api import INSTRUCTION_SETS
from .check import GenerationError, check_problem, qp_data_at
from .compiled_kernel import copy_kernel, kernels_called
from .emit import emit_casadi, function_names, qp_data_c_name, state_bytes
from .paths import MANIFEST, MANIFEST_FORMAT, generated_dir
from .qp_problem import QpProblem, problems_digest, reference_point
from .render import render_library, shared_libraries, solver_spec
from .shape import code_shape, shape_digest, sources_digest
from .staging import generation_lock, remove_abandoned_stagings, staged_folder

log = logging.getLogger(__name__)


def write_sources(robot, problems: list[QpProblem], folder: Path, extra_functions=(),
                  cpu_flags: str = "") -> dict:
    """Every generated source file into an empty folder; returns the manifest (not yet written).
    ``cpu_flags``: compiler flags for one CPU (e.g. -march=native), an opt-in the builds default to.
    Stages: check the problems, emit CasADi's C and the solvers' sources, render the templates."""
    problems = list(problems)
    if not problems:
        raise GenerationError("no QpProblems to generate")
    methods = [p.method for p in problems]
    if len(set(methods)) != len(methods):
        raise GenerationError(f"methods must be unique, got {methods}")
    for problem in problems:
        check_problem(robot, problem)
    layouts = {json.dumps([(q["name"], q["offset"], q["size"], q["unit"]) for q in p.parameters.describe()])
               for p in problems}
    if len(layouts) != 1:
        raise GenerationError("the methods' run-time parameters must have one layout (the header "
                              "documents one)")
    point = reference_point(robot)
    data = {p.method: qp_data_at(p, point) for p in problems}
    backends = {p.method: solvers.backend(p.solver) for p in problems}
    nonzeros = {}
    for problem in problems:
        chosen = backends[problem.method]
        reason = chosen.unsupported(problem, data[problem.method])
        if reason:
            raise GenerationError(f"QpProblem {problem.method!r}: solver {chosen.name!r} cannot "
                                  f"solve it: {reason}")
        nonzeros[problem.method] = chosen.reads(problem, data[problem.method])
    qp_data = {p.method: p.restricted(nonzeros[p.method]) for p in problems}
    c_names = {method: qp_data_c_name(library_name(robot.name), f) for method, f in qp_data.items()}
    functions = function_names(robot, {c_names[m]: f for m, f in qp_data.items()}, extra_functions)
    specs = [solver_spec(robot, p, c_names[p.method], nonzeros[p.method]) for p in problems]

    casadi_dir = folder / "casadi"
    casadi_dir.mkdir(parents=True)
    for c_name, function in functions.items():
        emit_casadi(function, c_name, casadi_dir)
    kernels = kernels_called(functions.values(), library_name(robot.name))
    kernel_files = [c_name for kernel in kernels
                    for c_name in copy_kernel(kernel, casadi_dir, f"{library_name(robot.name)}_isa_now")]
    scratch = folder / ".solver_scratch"
    for problem, spec in zip(problems, specs):
        try:
            spec["solver"].update(backends[problem.method].emit(
                problem, spec, data[problem.method], folder, scratch))
        except solvers.SolverError as err:
            raise GenerationError(str(err)) from None
        spec["state_bytes"] = state_bytes(problem, qp_data[problem.method], spec)
    shutil.rmtree(scratch, ignore_errors=True)

    shape = code_shape(robot, methods)
    digest = shape_digest(shape)
    example = render_library(robot, specs, list(functions), kernel_files, problems[0].parameters, digest,
                             cpu_flags, folder)
    return {
        "format": MANIFEST_FORMAT,
        "robot": robot.name,
        "library": library_name(robot.name),
        "dt": robot.dt,
        "n_states": robot.n_states,
        "n_inputs": robot.n_inputs,
        "n_goal": robot.n_joints,
        "methods": {s["method"]: {**{k: s[k] for k in (
            "horizon", "n_blocks", "n_variables", "n_constraints", "P_nnz", "A_nnz",
            "matrices_change", "input_map", "step", "qp_data", "qp_data_nonzeros", "solver_settings",
            "state_bytes")},
            "max_step_s": problem.max_step_s,
            "parameters": problem.parameters.describe(), "pool": s["solver"].get("pool"),
            "block_lanes": s["solver"].get("lanes", 0),
            "solver": s["solver"]["name"], "solver_statuses": s["solver"]["statuses"],
            "solver_usable_statuses": s["solver"]["usable_statuses"]}
            for s, problem in zip(specs, problems)},
        "mpc": robot.table.get("mpc", {}),   # horizon, weights, ... as the robot file gives them
        "functions": list(functions),
        "kernels": kernels,
        # the builds of linmpc's own loops, by LINMPC_ISA name: where the compiler carries each
        "instruction_sets": {isa.request: isa.compiled_if for isa in INSTRUCTION_SETS},
        # prebuilt libraries in build/<library>/, which a program linking the static library
        # links too
        "shared_libraries": [Path(path).name for path in shared_libraries(specs)],
        "example": {k: example[k] for k in ("goal", "duration", "tolerance")},
        "shape": shape,
        "shape_digest": digest,
        "problems_digest": problems_digest(robot, problems, extra_functions),
        "sources_digest": sources_digest(folder),
        "cpu_flags": cpu_flags,
        "build_environment": build_environment(),      # the compiler's version among them
        "tools": {**{name: importlib.metadata.version(name) for name in ("casadi", "osqp", "linmpc")},
                  "daqp": solvers.daqp.DAQP_VERSION},
    }


def up_to_date(folder: Path, robot, problems: list[QpProblem], extra_functions=(),
               cpu_flags: str = "") -> str | None:
    """Why ``folder`` must be generated again for these problems, or None when it holds them as
    they would be generated now: the same code shape, problems, CPU flags and build environment,
    its sources as written and its libraries built."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return f"{MANIFEST} is missing"
    manifest = json.loads(path.read_text())
    expected = {
        "format": MANIFEST_FORMAT,
        "shape_digest": shape_digest(code_shape(robot, [p.method for p in problems])),
        "problems_digest": problems_digest(robot, problems, extra_functions),
        "cpu_flags": cpu_flags}
    differing = [key for key, value in expected.items() if manifest.get(key) != value]
    if differing:
        return f"its {', '.join(differing)} differ{'s' if len(differing) == 1 else ''}"
    return build_stale(folder, robot.name, manifest)


def build_stale(folder: Path, robot_name: str, manifest: dict) -> str | None:
    """Why the folder's build is not what building its sources now would give, or None: the same
    build environment, its sources as written, its libraries built."""
    if manifest.get("build_environment") != build_environment():
        return "its build_environment differs"
    if sources_digest(folder) != manifest.get("sources_digest"):
        return "its sources were altered"
    missing = [f.name for f in built_files(folder, robot_name) if not f.is_file()]
    return f"{', '.join(missing)} not built" if missing else None


def generate(robot, problems: list[QpProblem], out_dir: Path | None = None,
             extra_functions=(), cpu_flags: str = "", folder_name: str | None = None,
             reuse: bool = False) -> Path:
    """Generate and build ``<out_dir>/<folder_name>/`` (default: ``paths.generated_dir()`` and the
    robot's name).

    ``problems``: one QpProblem per MPC method; ``extra_functions``: more CasADi Functions to
    emit as ``linmpc_<robot>_<name>`` (``dynamics`` is always emitted); ``cpu_flags``: see
    ``write_sources`` (the folder then builds code for this CPU only); ``reuse``: keep the
    folder as it is when it is ``up_to_date`` (said in the log). Returns the folder.
    """
    out_dir = Path(out_dir) if out_dir is not None else generated_dir()
    folder_name = folder_name or robot.name
    with generation_lock(out_dir, folder_name):
        if reuse:
            stale = up_to_date(out_dir / folder_name, robot, problems, extra_functions, cpu_flags)
            if stale is None:
                log.info("%s: %s is up to date, not rebuilt", robot.name, out_dir / folder_name)
                return out_dir / folder_name
            log.info("%s: generating %s (%s)", robot.name, out_dir / folder_name, stale)
        with staged_folder(out_dir, folder_name) as staging:
            start = time.perf_counter()
            manifest = write_sources(robot, problems, staging, extra_functions, cpu_flags)
            generated = time.perf_counter() - start
            result = build(staging, robot.name)
            log.info("%s: generated C in %.1f s, compiled in %.1f s", robot.name, generated,
                     result.seconds)
            (staging / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return out_dir / folder_name


__all__ = ["GenerationError", "generate", "remove_abandoned_stagings", "write_sources"]
