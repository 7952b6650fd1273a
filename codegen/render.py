"""Rendering: the context the templates of codegen/templates/ get, and C text from user data."""
from __future__ import annotations

import importlib.metadata
import re
from collections import Counter
from pathlib import Path

import jinja2
import numpy as np

from . import solvers
from .build import library_name
from .c_api import INFO_FIELDS, ISA_VARIABLE, STEP_STATUSES, instruction_sets, status_enumerator
from .parameters import INPUT_DELAY, MAX_INPUT_DELAY, OBSERVER_GAIN, ParameterVector
from .qp_problem import QpProblem, reference_point
from .robot import GOAL_TOLERANCE_RAD
from .paths import TEMPLATES_DIR

# Each method's functions in the C API (linmpc_<robot>_<method>_<function>), all exported.
METHOD_API = ("init", "release", "step", "reset", "set_last_input", "set_params", "get_params",
              "set_max_step_s")

# The C example: a step of every joint from the start configuration, held for a while.
EXAMPLE_STEP_RAD = float(np.deg2rad(20.0))
EXAMPLE_DURATION_S = 2.0
EXAMPLE_TOLERANCE_RAD = 0.01


def comment_text(text: str) -> str:
    """Text from a user's file made safe inside a C block comment: one line, and no ``*/`` that
    would end the comment (or ``/*`` that would nest one)."""
    return re.sub(r"[\x00-\x1f\x7f]", " ", text).replace("*/", "* /").replace("/*", "/ *")


def c_string(text: str) -> str:
    """A C string literal of any text: printable ASCII as is (quote and backslash escaped), every
    other byte of its UTF-8, and '?' (trigraphs), as a three-digit octal escape."""
    out = []
    for byte in text.encode():
        char = chr(byte)
        out.append("\\" + char if char in '"\\' else char if 32 <= byte < 127 and char != "?"
                   else f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def c_double(value: float) -> str:
    value = float(value)
    if np.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"   # math.h
    return repr(value)  # shortest text that reads back to the same double


def solver_spec(robot, problem: QpProblem, qp_data: str, nonzeros: dict | None) -> dict:
    """What the templates need of one method, solver backend apart (``emit`` adds its part).
    ``qp_data``: the C name of the QP data the step calls, ``problem.restricted(nonzeros)``
    (nonzeros: of P and A, what the solver reads; None: all)."""
    name = library_name(robot.name)
    chosen = solvers.backend(problem.solver)
    held = {key: len(nonzeros[key]) if nonzeros else sparsity.nnz()
            for key, sparsity in (("P", problem.P_sparsity), ("A", problem.A_sparsity))}
    return {
        "library": name,
        "method": problem.method,
        "qp_data": qp_data,
        # the nonzeros of a block's P and A the step's QP data hold, in the QP's order
        "qp_data_nonzeros": {k: [int(i) for i in v] for k, v in nonzeros.items()} if nonzeros else None,
        "P_data_nnz": held["P"],
        "A_data_nnz": held["A"],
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
        "max_step_s": c_double(problem.max_step_s),
        "solver_settings": dict(sorted(chosen.effective_settings(problem).items())),
        "observer": observer_spec(robot, problem),
        "delay": delay_spec(robot, problem),
        "params_whole": [int(v) for v in problem.parameters.whole],
        "params": {key: [c_double(v) for v in values] for key, values in (
            ("default", problem.parameters.defaults), ("lower", problem.parameters.lower),
            ("upper", problem.parameters.upper))},
        "solver": {"name": chosen.name, "description": chosen.description,
                   "license": chosen.license, "template": chosen.template,
                   "statuses": chosen.statuses, "usable_statuses": list(chosen.usable_statuses),
                   **solver_status_context(robot, chosen)},
    }


def _reads_model_and(robot, problem: QpProblem, name: str) -> bool:
    """Whether the method's parameters start with the robot model's (which the model's Functions
    read as their p) and hold ``name``: not so for a problem made by hand."""
    model, names = robot.symbolic.parameters.names, problem.parameters.names
    return names[:len(model)] == model and name in names


def observer_spec(robot, problem: QpProblem) -> dict | None:
    """Offset-free MPC's disturbance observer, where the method's parameters start with the
    robot model's (its external_torque Function reads that prefix) and hold its gain: the
    offsets in p of external_torque and the gain, the Function and its C name; else None (a
    problem made by hand)."""
    if not _reads_model_and(robot, problem, OBSERVER_GAIN):
        return None
    offsets = problem.parameters.offsets
    return {"torque_offset": offsets["external_torque"], "size": problem.parameters["external_torque"].size,
            "gain_offset": offsets[OBSERVER_GAIN], "states": robot.n_states,
            "function": robot.symbolic.parametric["external_torque"],
            "c_name": f"{library_name(robot.name)}_external_torque"}


def delay_spec(robot, problem: QpProblem) -> dict | None:
    """The delay compensation, where the method's parameters start with the robot model's (its
    next_state Function reads that prefix) and hold the delay: the delay's offset in p, the most
    periods it takes, the Function and its C name; else None (a problem made by hand)."""
    if not _reads_model_and(robot, problem, INPUT_DELAY):
        return None
    return {"offset": problem.parameters.offsets[INPUT_DELAY], "max": MAX_INPUT_DELAY,
            "states": robot.n_states, "inputs": robot.n_inputs,
            "function": robot.symbolic.next_state, "c_name": f"{library_name(robot.name)}_next_state"}


def status_codes(prefix: str, table) -> list[dict]:
    """A status table as the templates write it: code, C enumerator, message (C-escaped), usable."""
    return [{"code": s.code, "enumerator": status_enumerator(prefix, s), "message": c_string(s.message),
             "comment": comment_text(s.message), "usable": s.usable} for s in table]


def solver_status_context(robot, backend) -> dict:
    """A backend's status enum (``linmpc_<robot>_<solver>_status``) and what the header says of it."""
    prefix = f"{library_name(robot.name)}_{backend.name}".upper() + "_"
    return {"status_enum": f"{library_name(robot.name)}_{backend.name}_status",
            "status_codes": status_codes(prefix, backend.status_table),
            "enumerator": {s.name: status_enumerator(prefix, s) for s in backend.status_table},
            "status_source": comment_text(backend.status_source),
            "update_doc": comment_text(backend.update_doc),
            "time_budget_doc": comment_text(backend.time_budget_doc)}


def backends_used(specs: list[dict]) -> list[dict]:
    """Each solver backend the methods use, once, with the ``methods`` it solves."""
    used: dict[str, dict] = {}
    for s in specs:
        used.setdefault(s["solver"]["name"], {**s["solver"], "methods": []})["methods"].append(s["method"])
    return list(used.values())


def example(robot) -> dict:
    x0, q0, _ = reference_point(robot)
    up = q0 + EXAMPLE_STEP_RAD
    goal = np.where(up <= robot.q_upper, up, q0 - EXAMPLE_STEP_RAD)
    return {"x_start": [c_double(v) for v in x0], "goal": [c_double(v) for v in goal],
            "substeps": robot.rk4_substeps(), "duration": c_double(EXAMPLE_DURATION_S),
            "tolerance": c_double(EXAMPLE_TOLERANCE_RAD)}


def robot_documentation(robot) -> dict:
    """What the header says of the robot: joints, state and input layout, units, the model."""
    n = robot.n_joints
    act = robot.actuation
    joints = [{"name": comment_text(name), "quoted": c_string(name), "lower": c_double(lo),
               "upper": c_double(hi), "effort": c_double(effort), "start": c_double(start)}
              for name, lo, hi, effort, start in zip(robot.joint_names, robot.q_lower, robot.q_upper,
                                                      robot.effort_limit, robot.q_start)]
    extra = [{"name": e, "unit": unit, "offset": 2 * n + k * n}
             for k, (e, unit) in enumerate(zip(act.extra_state_names, act.extra_state_units))]
    inputs = [{"name": i, "unit": unit, "offset": k * n}
              for k, (i, unit) in enumerate(zip(act.input_names, act.input_units))]
    parameters = [{"name": key, "unit": spec.unit, "description": spec.description,
                   "numbers": [c_double(v) for v in np.atleast_1d(act.values[key])]}
                  for key, spec in act.parameters.items()]
    _, u0 = robot.equilibrium()
    return {"joints": joints, "extra_states": extra, "inputs": inputs,
            "actuation": {"name": act.name, "law": act.law, "parameters": parameters},
            "u_equilibrium": [c_double(v) for v in u0]}


def templates() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES_DIR),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True)


def shared_libraries(specs: list[dict]) -> list[str]:
    """The prebuilt libraries the methods' solvers link (paths in the folder), once each, in the
    backends' order: a library before the ones it needs, as static linking reads them."""
    return list(dict.fromkeys(path for s in specs for path in s["solver"]["shared_libraries"]))


def solver_builds(specs: list[dict]) -> list[dict]:
    """The solvers' sources as compiled: one build per (solver, sources, include dirs, defines),
    so methods whose solver compiles the same files the same way share one compile of them (DAQP
    for the 3-DoF Baxter's three methods: 31 -> 10 CPU-s), linked into each method's object. Each build:
    its ``build`` name, those four, and the ``methods`` that link it."""
    groups: dict[tuple, list[dict]] = {}
    for s in specs:
        solver = s["solver"]
        if solver["sources"]:
            key = (solver["name"], tuple(solver["sources"]), tuple(solver["include_dirs"]),
                   tuple(solver["defines"]))
            groups.setdefault(key, []).append(s)
    per_solver = Counter(key[0] for key in groups)
    return [{"build": f"{name}_solver" + ("" if per_solver[name] == 1 else f"_{methods[0]['method']}"),
             "name": name, "sources": list(sources), "include_dirs": list(include_dirs),
             "defines": list(defines), "methods": [s["method"] for s in methods]}
            for (name, sources, include_dirs, defines), methods in groups.items()]


def render_library(robot, specs: list[dict], functions: list[str], kernel_files: list[str],
                   parameters: ParameterVector, digest: str, cpu_flags: str, folder: Path) -> dict:
    """Every template into ``folder``: the header, the C glue per method, the builds, the example,
    the fuzz driver and the real-time loop. Returns the example's context (the manifest records its goal)."""
    name = library_name(robot.name)
    shared = shared_libraries(specs)
    builds = solver_builds(specs)
    context = {
        "robot": robot.name, "ROBOT": robot.name.upper(), "description": comment_text(robot.description),
        "linmpc_version": importlib.metadata.version("linmpc"), "dt_repr": c_double(robot.dt),
        "goal_tolerance": c_double(GOAL_TOLERANCE_RAD),
        "n_states": robot.n_states, "n_goal": robot.n_joints, "n_inputs": robot.n_inputs,
        "n_joints": robot.n_joints, "has_actuator_states": robot.n_states > 2 * robot.n_joints,
        "solvers": specs, "solver_builds": builds, "backends": backends_used(specs),
        "step_statuses": status_codes("LINMPC_", STEP_STATUSES),
        "info_fields": [{"name": f.name, "c_type": f.c_type, "doc": comment_text(f.doc)} for f in INFO_FIELDS],
        "instruction_sets": instruction_sets(), "isa_variable": ISA_VARIABLE,
        "solver_build_of": {m: b["build"] for b in builds for m in b["methods"]},
        "functions": functions, "kernels": kernel_files, "dynamics": f"{name}_dynamics",
        "licenses": sorted({s["solver"]["license"] for s in specs}),
        "shared_libraries": [{"path": path, "name": Path(path).name} for path in shared],
        "shared_library_dirs": sorted({Path(path).parent.as_posix() for path in shared}),
        "shape_digest": digest, "example": example(robot), **robot_documentation(robot),
        "cpu_flags": cpu_flags, "method_api": METHOD_API, "n_params": parameters.size,
        "parameters": [{k: q[k] for k in ("name", "unit", "description", "offset", "size")}
                       for q in parameters.describe()],
    }
    env = templates()
    outputs = [(f"include/linmpc/{name}.h", "linmpc.h.j2", {}), (f"src/{name}.c", "library.c.j2", {}),
               ("Makefile", "Makefile.j2", {}), ("CMakeLists.txt", "CMakeLists.txt.j2", {}),
               ("exports.map", "exports.map.j2", {}), (f"{name}.pc", "library.pc.j2", {}),
               ("example_main.c", "example_main.c.j2", {}), ("fuzz_main.c", "fuzz_main.c.j2", {}),
               ("rt_main.c", "rt_main.c.j2", {})]
    outputs += [(f"src/{name}_{s['method']}.c", "method.c.j2", {"s": s}) for s in specs]
    for path, template, per_file in outputs:
        target = folder / path
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(env.get_template(template).render(**context, **per_file))
    return context["example"]
