"""Code generation: one robot's MPC methods as one C library.

``generate(robot, problems)`` writes ``generated/<robot>/``:

    manifest.json              what shapes the code (codegen/shape.py), the methods' parameter layouts
                               and ranges, tool versions; written last
    include/linmpc/linmpc_<robot>.h   the C API, documenting the robot (joints, limits, units)
    src/                       the C glue, rendered from codegen/templates/
    casadi/                    CasADi's C, one file per Function: each method's qp_data, dynamics, extras
    osqp/, daqp/               the solvers' sources (codegen/solvers/: each method's backend), with
                               their licenses; OSQP's generated workspace per method
    Makefile, CMakeLists.txt   two equivalent offline builds of build/liblinmpc_<robot>.{a,so},
                               with install (CMake package linmpc::<robot>, pkg-config)
    exports.map, <lib>.pc      the shared library's exported symbols; the pkg-config file
    example_main.c             a closed loop in C against an RK4 simulation of the generated dynamics
    fuzz_main.c                a fuzz driver of every step (`make fuzz`; `make sanitize`: ASan + UBSan)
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
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import casadi as ca
import jinja2
import numpy as np
import osqp

from . import solvers
from .build import BUILD_DIR, build, compiler_version, library_name
from .methods import METHOD_PATTERN
from .paths import MANIFEST, MANIFEST_FORMAT, generated_dir
from .qp_problem import QpProblem, reference_point
from .robot import GOAL_TOLERANCE_RAD
from .shape import TEMPLATES_DIR, code_shape, shape_digest

log = logging.getLogger(__name__)

# Each method's functions in the C API (linmpc_<robot>_<method>_<function>), all exported.
METHOD_API = ("init", "release", "step", "reset", "set_last_input", "set_params", "get_params")

# The C example: a step of every joint from the start configuration, held for a while.
EXAMPLE_STEP_RAD = float(np.deg2rad(20.0))
EXAMPLE_DURATION_S = 2.0
EXAMPLE_TOLERANCE_RAD = 0.01


class GenerationError(ValueError):
    """A problem or function that cannot be generated; the message names what is wrong."""


# --- checking the problems -----------------------------------------------------------------------

def _check_problem(robot, problem: QpProblem) -> None:
    where = f"QpProblem {problem.method!r} of {problem.robot!r}"

    def fail(message):
        raise GenerationError(f"{where}: {message}")

    if problem.robot != robot.name:
        fail(f"is for robot {problem.robot!r}, not {robot.name!r}")
    if not METHOD_PATTERN.match(problem.method):
        fail(f"method must match {METHOD_PATTERN.pattern} (it names C functions)")
    f = problem.qp_data
    if (f.n_in(), f.n_out()) != (4, 5):
        fail(f"qp_data must map (x, goal, u_prev, p) to (P, q, A, l, u); it has {f.n_in()} inputs "
             f"and {f.n_out()} outputs")
    expected_in = (robot.n_states, robot.n_joints, robot.n_inputs, problem.parameters.size)
    for i, (name, size) in enumerate(zip(("x", "goal", "u_prev", "p"), expected_in)):
        if f.sparsity_in(i).shape != (size, 1):
            fail(f"qp_data input {name} must be a ({size}, 1) vector, not {f.sparsity_in(i).shape}")
    P_sp, A_sp, blocks = problem.P_sparsity, problem.A_sparsity, problem.n_blocks
    if not isinstance(blocks, int) or blocks < 1:
        fail(f"n_blocks must be a positive integer, not {blocks!r}")
    if not (P_sp.is_square() and P_sp.is_triu()):
        fail("P_sparsity must be square and upper triangular")
    if A_sp.size2() != P_sp.size1():
        fail(f"A_sparsity has {A_sp.size2()} columns for {P_sp.size1()} variables")
    sizes = (P_sp.nnz(), problem.n_variables, A_sp.nnz(), problem.n_constraints,
             problem.n_constraints)
    for i, (name, size) in enumerate(zip(("P", "q", "A", "l", "u"), sizes)):
        sparsity = f.sparsity_out(i)
        if not sparsity.is_dense() or sparsity.shape != (blocks * size, 1):
            fail(f"qp_data output {name} must be a dense ({blocks * size}, 1) vector "
                 f"({blocks} blocks of {size}), not {sparsity.shape} with {sparsity.nnz()} nonzeros")
    input_map = np.asarray(problem.input_map)
    if (input_map.ndim != 2 or input_map.shape[0] != blocks
            or not 1 <= input_map.shape[1] <= problem.n_variables):
        fail(f"input_map must have shape ({blocks}, inputs per block), not {input_map.shape}")
    if sorted(input_map.ravel().tolist()) != list(range(robot.n_inputs)):
        fail(f"input_map must place every one of the {robot.n_inputs} inputs exactly once: "
             f"{input_map.tolist()}")
    if not problem.matrices_change:
        for i, name in ((0, "P"), (2, "A")):
            for j in range(3):
                if f.jac_sparsity(i, j).nnz():
                    fail(f"matrices_change is False but {name} depends on qp_data input "
                         f"{f.name_in(j)}")
    if not isinstance(problem.horizon, int) or problem.horizon < 1:
        fail(f"horizon must be a positive integer, not {problem.horizon!r}")


def _qp_data_at(problem: QpProblem, point) -> list[np.ndarray]:
    values = problem.data(*point)
    for name, v in zip(("P", "q", "A", "l", "u"), values):
        if not np.all(np.isfinite(v)):
            raise GenerationError(f"QpProblem {problem.method!r}: qp_data output {name} is not finite "
                                  "at the robot's equilibrium (infinite bounds must be +-OSQP_INFTY)")
    return values


# --- emitting C --------------------------------------------------------------------------------

def _renamed(function: ca.Function, name: str) -> ca.Function:
    """The same Function under a C name (SX is re-traced inline, MX wraps a call)."""
    if function.name() == name:
        return function
    symbols = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    return ca.Function(name, symbols, function.call(symbols),
                       function.name_in(), function.name_out())


def _emit_casadi(function: ca.Function, name: str, folder: Path) -> None:
    # The per-file prefix keeps CasADi's helper symbols (e.g. <prefix>_casadi_version) unique.
    generator = ca.CodeGenerator(f"{name}.c", {"prefix": name, "with_header": True})
    generator.add(_renamed(function, name))
    generator.generate(str(folder) + os.sep)


def _comment_text(text: str) -> str:
    """Text from a user's file made safe inside a C block comment: one line, and no ``*/`` that
    would end the comment (or ``/*`` that would nest one)."""
    return re.sub(r"[\x00-\x1f\x7f]", " ", text).replace("*/", "* /").replace("/*", "/ *")


def _c_string(text: str) -> str:
    """A C string literal of any text: printable ASCII as is (quote and backslash escaped), every
    other byte of its UTF-8, and '?' (trigraphs), as a three-digit octal escape."""
    out = []
    for byte in text.encode():
        char = chr(byte)
        out.append("\\" + char if char in '"\\' else char if 32 <= byte < 127 and char != "?"
                   else f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _c_double(value: float) -> str:
    value = float(value)
    if np.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"   # math.h
    return repr(value)  # shortest text that reads back to the same double


def _solver_spec(robot, problem: QpProblem) -> dict:
    """What the templates need of one method, solver backend apart (``emit`` adds its part)."""
    name = library_name(robot.name)
    chosen = solvers.backend(problem.solver)
    return {
        "library": name,
        "method": problem.method,
        "qp_data": f"{name}_{problem.method}_qp_data",
        "step": f"{name}_{problem.method}_step",
        "matrices_change": problem.matrices_change,
        "horizon": problem.horizon,
        "n_blocks": problem.n_blocks,
        "n_variables": problem.n_variables,
        "n_constraints": problem.n_constraints,
        "P_nnz": problem.P_sparsity.nnz(),
        "A_nnz": problem.A_sparsity.nnz(),
        "input_map": np.asarray(problem.input_map).astype(int).tolist(),
        "inputs_per_block": int(np.asarray(problem.input_map).shape[1]),
        "stages": [list(map(int, segment)) for segment in problem.stages],
        "solver_settings": dict(sorted(chosen.effective_settings(problem).items())),
        "params": {key: [_c_double(v) for v in values] for key, values in (
            ("default", problem.parameters.defaults), ("lower", problem.parameters.lower),
            ("upper", problem.parameters.upper))},
        "solver": {"name": chosen.name, "description": chosen.description,
                   "license": chosen.license, "template": chosen.template,
                   "statuses": chosen.statuses, "usable_statuses": list(chosen.usable_statuses)},
    }


def _example(robot) -> dict:
    x0, q0, _ = reference_point(robot)
    up = q0 + EXAMPLE_STEP_RAD
    goal = np.where(up <= robot.q_upper, up, q0 - EXAMPLE_STEP_RAD)
    return {"x_start": [_c_double(v) for v in x0], "goal": [_c_double(v) for v in goal],
            "substeps": robot.rk4_substeps(), "duration": _c_double(EXAMPLE_DURATION_S),
            "tolerance": _c_double(EXAMPLE_TOLERANCE_RAD)}


def _work_sizes(name: str, casadi_dir: Path) -> dict[str, int]:
    """CasADi's work array sizes of an emitted function (the _SZ_ macros of its header)."""
    text = (casadi_dir / f"{name}.h").read_text()
    return {key: int(re.search(rf"#define {name}_SZ_{key} (\d+)", text).group(1))
            for key in ("ARG", "RES", "IW", "W")}


def _state_bytes(problem: QpProblem, spec: dict, casadi_dir: Path) -> int:
    """An upper bound on the size of one controller's state (method.c.j2's state_t, which a
    static assertion checks against it): every array at 8 bytes an entry, plus the solver's part
    and slack for the structs' own fields, rounded up to 64 bytes."""
    sizes = _work_sizes(spec["qp_data"], casadi_dir)
    nb, nv, nc = problem.n_blocks, problem.n_variables, problem.n_constraints
    entries = (problem.parameters.size + 2 * problem.n_inputs
               + nb * (spec["P_nnz"] + nv + spec["A_nnz"] + 2 * nc)
               + sizes["ARG"] + sizes["RES"] + sizes["IW"] + sizes["W"] + 4)
    total = 8 * entries + solvers.backend(problem.solver).state_bytes(problem, spec) + 256
    return -(-total // 64) * 64


def _robot_documentation(robot) -> dict:
    """What the header says of the robot: joints, state and input layout, units, the model."""
    n = robot.n_joints
    act = robot.actuation
    joints = [{"name": _comment_text(name), "quoted": _c_string(name), "lower": _c_double(lo),
               "upper": _c_double(hi), "effort": _c_double(effort), "start": _c_double(start)}
              for name, lo, hi, effort, start in zip(robot.joint_names, robot.q_lower, robot.q_upper,
                                                      robot.effort_limit, robot.q_start)]
    extra = [{"name": e, "unit": unit, "offset": 2 * n + k * n}
             for k, (e, unit) in enumerate(zip(act.extra_state_names, act.extra_state_units))]
    inputs = [{"name": i, "unit": unit, "offset": k * n}
              for k, (i, unit) in enumerate(zip(act.input_names, act.input_units))]
    parameters = [{"name": key, "unit": spec.unit, "description": spec.description,
                   "numbers": [_c_double(v) for v in np.atleast_1d(act.values[key])]}
                  for key, spec in act.parameters.items()]
    _, u0 = robot.equilibrium()
    return {"joints": joints, "extra_states": extra, "inputs": inputs,
            "actuation": {"name": act.name, "law": act.law, "parameters": parameters},
            "u_equilibrium": [_c_double(v) for v in u0]}


def _templates() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES_DIR),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True)


def _function_names(robot, problems, extra_functions) -> dict[str, ca.Function]:
    """C name -> Function for everything CasADi emits; dynamics is always there (the example needs it)."""
    name = library_name(robot.name)
    functions = {f"{name}_{p.method}_qp_data": p.qp_data for p in problems}
    extras = {"dynamics": robot.symbolic.dynamics}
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


def write_sources(robot, problems: list[QpProblem], folder: Path, extra_functions=(),
                  cpu_flags: str = "") -> dict:
    """Every generated source file into an empty folder; returns the manifest (not yet written).
    ``cpu_flags``: compiler flags for one CPU (e.g. -march=native), an opt-in the builds default to."""
    problems = list(problems)
    if not problems:
        raise GenerationError("no QpProblems to generate")
    methods = [p.method for p in problems]
    if len(set(methods)) != len(methods):
        raise GenerationError(f"methods must be unique, got {methods}")
    for problem in problems:
        _check_problem(robot, problem)
    functions = _function_names(robot, problems, extra_functions)
    point = reference_point(robot)
    data = {p.method: _qp_data_at(p, point) for p in problems}
    specs = [_solver_spec(robot, p) for p in problems]

    casadi_dir = folder / "casadi"
    casadi_dir.mkdir(parents=True)
    for c_name, function in functions.items():
        _emit_casadi(function, c_name, casadi_dir)
    scratch = folder / ".solver_scratch"
    for problem, spec in zip(problems, specs):
        chosen = solvers.backend(problem.solver)
        reason = chosen.unsupported(problem, data[problem.method])
        if reason:
            raise GenerationError(f"QpProblem {problem.method!r}: solver {chosen.name!r} cannot "
                                  f"solve it: {reason}")
        try:
            spec["solver"].update(chosen.emit(problem, spec, data[problem.method], folder, scratch))
        except solvers.SolverError as err:
            raise GenerationError(str(err)) from None
    shutil.rmtree(scratch, ignore_errors=True)
    for problem, spec in zip(problems, specs):
        spec["state_bytes"] = _state_bytes(problem, spec, casadi_dir)
    layouts = {json.dumps([(q["name"], q["offset"], q["size"], q["unit"]) for q in p.parameters.describe()])
               for p in problems}
    if len(layouts) != 1:
        raise GenerationError("the methods' run-time parameters must have one layout (the header "
                              "documents one)")

    shape = code_shape(robot, methods)
    digest = shape_digest(shape)
    name = library_name(robot.name)
    context = {
        "robot": robot.name, "ROBOT": robot.name.upper(), "description": _comment_text(robot.description),
        "linmpc_version": importlib.metadata.version("linmpc"), "dt_repr": _c_double(robot.dt),
        "goal_tolerance": _c_double(GOAL_TOLERANCE_RAD),
        "n_states": robot.n_states, "n_goal": robot.n_joints, "n_inputs": robot.n_inputs,
        "n_joints": robot.n_joints, "has_actuator_states": robot.n_states > 2 * robot.n_joints,
        "solvers": specs, "functions": list(functions), "dynamics": f"{name}_dynamics",
        "licenses": sorted({s["solver"]["license"] for s in specs}),
        "shape_digest": digest, "example": _example(robot), **_robot_documentation(robot),
        "cpu_flags": cpu_flags, "method_api": METHOD_API, "n_params": problems[0].parameters.size,
        "parameters": [{k: q[k] for k in ("name", "unit", "description", "offset", "size")}
                       for q in problems[0].parameters.describe()],
    }
    env = _templates()
    outputs = [(f"include/linmpc/{name}.h", "linmpc.h.j2", {}), (f"src/{name}.c", "library.c.j2", {}),
               ("Makefile", "Makefile.j2", {}), ("CMakeLists.txt", "CMakeLists.txt.j2", {}),
               ("exports.map", "exports.map.j2", {}), (f"{name}.pc", "library.pc.j2", {}),
               ("example_main.c", "example_main.c.j2", {}), ("fuzz_main.c", "fuzz_main.c.j2", {})]
    outputs += [(f"src/{name}_{s['method']}.c", "method.c.j2", {"s": s}) for s in specs]
    for path, template, per_file in outputs:
        target = folder / path
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(env.get_template(template).render(**context, **per_file))

    return {
        "format": MANIFEST_FORMAT,
        "robot": robot.name,
        "library": name,
        "dt": robot.dt,
        "n_states": robot.n_states,
        "n_inputs": robot.n_inputs,
        "n_goal": robot.n_joints,
        "methods": {s["method"]: {**{k: s[k] for k in (
            "horizon", "n_blocks", "n_variables", "n_constraints", "P_nnz", "A_nnz",
            "matrices_change", "input_map", "step", "qp_data", "solver_settings", "state_bytes")},
            "parameters": problem.parameters.describe(), "pool": s["solver"].get("pool"),
            "solver": s["solver"]["name"], "solver_statuses": s["solver"]["statuses"],
            "solver_usable_statuses": s["solver"]["usable_statuses"]}
            for s, problem in zip(specs, problems)},
        "mpc": robot.table.get("mpc", {}),   # horizon, weights, ... as the robot file gives them
        "functions": list(functions),
        "example": {k: context["example"][k] for k in ("goal", "duration", "tolerance")},
        "shape": shape,
        "shape_digest": digest,
        "cpu_flags": cpu_flags,
        "tools": {"casadi": ca.__version__, "osqp": osqp.__version__,
                  "daqp": solvers.daqp.DAQP_VERSION,
                  "linmpc": importlib.metadata.version("linmpc"), "compiler": compiler_version()},
    }


def _replace(staging: Path, target: Path) -> None:
    """Put the finished staging folder at target; the old folder (if any) is removed only after."""
    if target.exists():
        retired = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
        os.rename(target, retired / target.name)
        os.rename(staging, target)
        shutil.rmtree(retired)
    else:
        os.rename(staging, target)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # someone else's process: alive
        return True
    return True


def remove_abandoned_stagings(out_dir: Path, robot_name: str) -> list[Path]:
    """Delete staging folders of ``robot_name`` left by generations whose process is gone
    (killed mid-way); those of running generations stay. Returns what was removed."""
    removed = []
    for path in Path(out_dir).glob(f".{robot_name}.*.partial"):
        owner = path.name[len(robot_name) + 2:].split(".")[0]
        if owner.isdigit() and not _process_alive(int(owner)):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def generate(robot, problems: list[QpProblem], out_dir: Path | None = None,
             extra_functions=(), cpu_flags: str = "", folder_name: str | None = None) -> Path:
    """Generate and build ``<out_dir>/<folder_name>/`` (default: ``paths.generated_dir()`` and the
    robot's name).

    ``problems``: one QpProblem per MPC method; ``extra_functions``: more CasADi Functions to
    emit as ``linmpc_<robot>_<name>`` (``dynamics`` is always emitted); ``cpu_flags``: see
    ``write_sources`` (the folder then builds code for this CPU only). Returns the folder.
    """
    out_dir = Path(out_dir) if out_dir is not None else generated_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    folder_name = folder_name or robot.name
    remove_abandoned_stagings(out_dir, folder_name)
    # A hidden sibling named after this process: the runtime never loads it, the final rename
    # stays on one filesystem, and a later run can tell when its owner died mid-generation.
    staging = Path(tempfile.mkdtemp(prefix=f".{folder_name}.{os.getpid()}.", suffix=".partial",
                                    dir=out_dir))
    try:
        start = time.perf_counter()
        manifest = write_sources(robot, problems, staging, extra_functions, cpu_flags)
        generated = time.perf_counter() - start
        result = build(staging, robot.name)
        log.info("%s: generated C in %.1f s, compiled in %.1f s", robot.name, generated,
                 result.seconds)
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        target = out_dir / folder_name
        _replace(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target

