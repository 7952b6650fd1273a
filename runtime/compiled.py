"""Generated controllers from Python: the compiled library of ``generated/<robot>/`` through ctypes.

``CompiledMpc(robot, method)`` runs one method's C step (one foreign call per control step,
arguments passed as pointers to preallocated arrays). ``CompiledLibrary(robot).function(name)``
calls an emitted CasADi function, to compare the C with the Python path. A folder whose
manifest records another code shape (codegen/shape.py: structure, MPC settings, generator) than
the robot's, or parameter ranges the robot's values fall outside, is refused with the fields that
differ and the command that regenerates it.
"""
from __future__ import annotations

import ctypes
import enum
import json
import math
import os
from pathlib import Path

import numpy as np

from linmpc.codegen.build import built_files, functions_library, library_name
from linmpc.codegen.c_api import (INFO_FIELDS, INSTRUCTION_SETS, ISA_VARIABLE, STEP_STATUSES,
                                  instruction_set_name)
from linmpc.codegen.methods import method_names
from linmpc.codegen.paths import MANIFEST, MANIFEST_FORMAT, generated_dir
from linmpc.codegen.parameters import ParameterError, ParameterVector
from linmpc.codegen.shape import code_shape, shape_differences, shape_digest, sources_digest

from linmpc.codegen.mpc_settings import mpc_weights
from linmpc.codegen.robot_file import ROBOTS_DIR

_int = ctypes.c_int
_casadi_int = ctypes.c_longlong      # CasADi's default casadi_int
_double_p = ctypes.POINTER(ctypes.c_double)


class GeneratedCodeError(RuntimeError):
    """Generated code that is missing, stale or does not fit; the message says how to regenerate."""


# A step's outcome: enum linmpc_status of the generated header, from the same table
# (codegen/c_api.py STEP_STATUSES, where each code's meaning is).
Status = enum.IntEnum("Status", [(s.name, s.code) for s in STEP_STATUSES])
Status.__doc__ = "A step's outcome (enum linmpc_status in the generated header)."

_C_TYPES = {"int": _int, "double": ctypes.c_double}


class StepInfo(ctypes.Structure):
    """linmpc_<robot>_info: what the last step did (its fields: codegen/c_api.py INFO_FIELDS, as
    the header's struct is rendered; CompiledLibrary checks the size the library reports)."""

    _fields_ = [(field.name, _C_TYPES[field.c_type]) for field in INFO_FIELDS]


def default_folder(robot) -> Path:
    """``generated/<robot>/`` for the robot as its file has it; a copy of another code shape
    (``Robot.with_mpc``, another dt) gets a folder of its own, so the two never replace each other."""
    if not robot.shape_variant:
        return generated_dir() / robot.name
    from linmpc.codegen.methods import methods_for
    return generated_dir() / f"{robot.name}.{shape_digest(code_shape(robot, methods_for(robot)))[:12]}"


def regenerate_command(robot, folder: Path) -> str:
    """The command that (re)generates ``folder`` for this robot."""
    in_robots_dir = robot.folder.resolve().parent == ROBOTS_DIR.resolve()
    target = robot.name if in_robots_dir else str(robot.folder)
    if Path(folder).resolve() == default_folder(robot).resolve():
        return f"`make generate ROBOT={target}` or `linmpc generate {target}`"
    return f"`linmpc generate {target} --generated-dir {Path(folder).parent}`"


def check_manifest(robot, folder: Path) -> dict:
    """The folder's manifest, if its code fits this robot as it is now: the same code shape, and
    the robot's parameter values within each method's ranges. Else an error naming what differs."""
    folder = Path(folder)
    command = regenerate_command(robot, folder)
    path = folder / MANIFEST
    if not path.is_file():
        raise GeneratedCodeError(f"no generated controller for {robot.name} in {folder} "
                                 f"({MANIFEST} is missing); generate it with {command}")
    manifest = json.loads(path.read_text())
    if manifest.get("format") != MANIFEST_FORMAT or manifest.get("robot") != robot.name:
        raise GeneratedCodeError(f"{folder} holds generated code of format {manifest.get('format')} "
                                 f"for robot {manifest.get('robot')!r}, not format {MANIFEST_FORMAT} "
                                 f"for {robot.name!r}; regenerate it with {command}")
    differences = shape_differences(manifest.get("shape", {}),
                                    code_shape(robot, list(manifest["methods"])))
    if differences:
        verb = "differs" if len(differences) == 1 else "differ"
        raise GeneratedCodeError(f"{folder} was generated for another code shape: "
                                 f"{', '.join(differences)} {verb}; regenerate it with {command}")
    if sources_digest(folder) != manifest.get("sources_digest"):
        raise GeneratedCodeError(f"{folder}'s sources were altered since they were generated (their "
                                 f"digest differs from {MANIFEST}'s); regenerate it with {command}")
    for method, spec in manifest["methods"].items():
        try:
            parameter_vector(robot, method, spec)
        except ParameterError as err:
            raise GeneratedCodeError(f"{folder}: method {method}'s {err} in {robot.path}; "
                                     f"regenerate it with {command}") from None
    return manifest


def folder_fits(robot, folder: Path | None = None) -> bool:
    """Whether the robot's generated folder (default: ``default_folder``) fits it as it is now."""
    try:
        check_manifest(robot, folder or default_folder(robot))
    except GeneratedCodeError:
        return False
    return True


def parameter_vector(robot, method: str, spec: dict, **changes) -> np.ndarray:
    """The run-time parameters of a method (``spec``: its manifest entry) at the robot's values
    (the generated defaults for a parameter the robot does not have: a method's own), with
    ``changes`` (by name) applied, checked against the ranges."""
    layout = ParameterVector.from_description(spec["parameters"])
    values = robot_parameter_values(robot, method)
    return layout.vector(**{**{name: values[name] for name in layout.names if name in values},
                            **changes})


def robot_parameter_values(robot, method: str) -> dict[str, np.ndarray]:
    """Every run-time parameter's value for a method on this robot, by name (the names of
    codegen/parameters.py). The weights are the file's for a method it can name ([mpc.<method>]
    over [mpc]); a method under another name (a problem generated by hand) keeps its own."""
    weights = mpc_weights(robot, method) if "mpc" in robot.table and method in method_names() else {}
    return {**robot.body_parameters, **robot.actuation.values, "effort_limit": robot.effort_limit,
            **{f"weight_{name}": value for name, value in weights.items()}}


class CompiledFunction:
    """One emitted CasADi function called through CasADi's C API; returns dense numpy outputs."""

    def __init__(self, cdll: ctypes.CDLL, name: str):
        def c(suffix, restype, *argtypes):
            function = getattr(cdll, name + suffix)
            function.restype, function.argtypes = restype, list(argtypes)
            return function

        self.name = name
        sizes = [_casadi_int() for _ in range(4)]
        c("_work", _int, *[ctypes.POINTER(_casadi_int)] * 4)(*map(ctypes.byref, sizes))
        sz_arg, sz_res, sz_iw, sz_w = (s.value for s in sizes)
        sparsity_in = c("_sparsity_in", ctypes.POINTER(_casadi_int), _casadi_int)
        sparsity_out = c("_sparsity_out", ctypes.POINTER(_casadi_int), _casadi_int)
        self._in = [self._pattern(sparsity_in(i)) for i in range(c("_n_in", _casadi_int)())]
        self._out = [self._pattern(sparsity_out(i)) for i in range(c("_n_out", _casadi_int)())]
        self._in_nz = [np.zeros(len(rows)) for _, (rows, _) in self._in]
        self._out_nz = [np.zeros(len(rows)) for _, (rows, _) in self._out]
        self._arg = (_double_p * max(sz_arg, 1))(*[a.ctypes.data_as(_double_p) for a in self._in_nz])
        self._res = (_double_p * max(sz_res, 1))(*[r.ctypes.data_as(_double_p) for r in self._out_nz])
        self._iw = (_casadi_int * max(sz_iw, 1))()
        self._w = (ctypes.c_double * max(sz_w, 1))()
        self._eval = c("", _int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                       ctypes.c_void_p, _int)

    @staticmethod
    def _pattern(sp) -> tuple[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
        """CasADi's compressed sparsity: [nrow, ncol, 1] if dense, else [nrow, ncol, colind, row]
        (colind starts with 0, so a 1 there means dense)."""
        nrow, ncol = sp[0], sp[1]
        if sp[2] == 1:
            cols, rows = np.indices((ncol, nrow)).reshape(2, -1)
            return (nrow, ncol), (rows, cols)
        colind = np.array([sp[2 + j] for j in range(ncol + 1)])
        rows = np.array([sp[3 + ncol + k] for k in range(colind[-1])], dtype=int)
        cols = np.repeat(np.arange(ncol), np.diff(colind))
        return (nrow, ncol), (rows, cols)

    def __call__(self, *args) -> list[np.ndarray]:
        if len(args) != len(self._in):
            raise TypeError(f"{self.name} takes {len(self._in)} arguments, got {len(args)}")
        for (shape, (rows, cols)), nz, value in zip(self._in, self._in_nz, args):
            value = np.asarray(value, dtype=float).reshape(shape, order="F")
            nz[:] = value[rows, cols]
        flag = self._eval(self._arg, self._res, self._iw, self._w, 0)
        if flag:
            raise RuntimeError(f"{self.name} returned error {flag}")
        outputs = []
        for (shape, (rows, cols)), nz in zip(self._out, self._out_nz):
            dense = np.zeros(shape)
            dense[rows, cols] = nz
            outputs.append(dense)
        return outputs


class CompiledLibrary:
    """A robot's generated and compiled library, after its manifest was checked."""

    def __init__(self, robot, folder: Path | None = None):
        self.robot = robot
        self.folder = Path(folder) if folder is not None else default_folder(robot)
        self.manifest = check_manifest(robot, self.folder)
        shared, _, _ = built_files(self.folder, robot.name)
        command = regenerate_command(robot, self.folder)
        if not shared.is_file():
            raise GeneratedCodeError(f"{self.folder} has no compiled library {shared.name}; "
                                     f"regenerate it with {command}")
        self.prefix = library_name(robot.name)
        self.cdll = ctypes.CDLL(str(shared))
        self._functions = None
        self._status_strings = {}
        generation_id = self.cdll[f"{self.prefix}_generation_id"]
        generation_id.restype = ctypes.c_char_p
        if generation_id().decode() != self.manifest["shape_digest"]:
            raise GeneratedCodeError(
                f"the loaded {shared.name} was not built for the code shape {self.folder}/{MANIFEST} "
                "records: either this process already loaded an older build from the same path (the "
                f"dynamic loader keeps the first; restart the process) or the folder was altered "
                f"(regenerate it with {command})")
        info_size = self.cdll[f"{self.prefix}_info_size"]
        info_size.restype = ctypes.c_size_t
        if info_size() != ctypes.sizeof(StepInfo):
            raise GeneratedCodeError(f"{shared.name}'s {self.prefix}_info is {info_size()} bytes, the "
                                     f"Python runtime's {ctypes.sizeof(StepInfo)}: the library was "
                                     f"built by another linmpc; regenerate it with {command}")

    def status_string(self, solver: str, code: int) -> str:
        """A solver status as the library's text of it (``linmpc_<robot>_<solver>_status_string``)."""
        if solver not in self._status_strings:
            function = self.cdll[f"{self.prefix}_{solver}_status_string"]
            function.argtypes, function.restype = [_int], ctypes.c_char_p
            self._status_strings[solver] = function
        return self._status_strings[solver](code).decode()

    def function(self, name: str) -> CompiledFunction:
        """An emitted CasADi function by its name without the prefix: 'dynamics', or a method's
        QP data as '<method>_qp_data' (its C name is its content's: the manifest says which; P
        and A hold the nonzeros its solver reads, the manifest's qp_data_nonzeros, all where that
        is null) (from the folder's functions library: the controller library exports only its
        API)."""
        qp_data = {f"{method}_qp_data": spec["qp_data"] for method, spec in self.manifest["methods"].items()}
        full = qp_data.get(name, f"{self.prefix}_{name}")
        if full not in self.manifest["functions"]:
            others = [f[len(self.prefix) + 1:] for f in self.manifest["functions"] if f not in qp_data.values()]
            raise KeyError(f"{self.folder} has no function {name!r}; it has {', '.join([*qp_data, *others])}")
        if self._functions is None:
            self._functions = ctypes.CDLL(str(functions_library(self.folder, self.robot.name)))
        return CompiledFunction(self._functions, full)


class CompiledMpc:
    """One controller of a method of the generated library (a C instance of its own):
    ``step(x, goal) -> (u, status, iterations)``.

    ``max_step_s``: the step's time budget, none by default: a simulation waits for its
    controller, and its results must not depend on how loaded the machine is (the library's own
    default, for a robot driver, is the robot file's, ``spec["max_step_s"]``).

    ``info`` holds the last step's details (solver status, error code, failed block, the C step's
    own time); ``solver`` names the method's QP solver (the robot file's choice, as the manifest
    records it). Controllers share no state (an OSQP method's pool limits how many exist at once).
    Construction initializes it with the robot's run-time parameters (``set_params`` changes them).
    """

    def __init__(self, robot, method: str, folder: Path | None = None,
                 max_step_s: float = math.inf):
        self.library = CompiledLibrary(robot, folder)
        methods = self.library.manifest["methods"]
        if method not in methods:
            raise GeneratedCodeError(f"{self.library.folder} has no method {method!r}; it has "
                                     f"{', '.join(methods)}")
        self.robot, self.method = robot, method
        self.spec = methods[method]
        self.solver = self.spec["solver"]
        prefix = f"{self.library.prefix}_{method}"

        def c(name, restype, n_pointers):
            function = self.library.cdll[f"{prefix}_{name}"]
            function.argtypes, function.restype = [ctypes.c_void_p] * n_pointers, restype
            return function

        self._init, self._release, self._reset = c("init", _int, 1), c("release", _int, 1), c("reset", _int, 1)
        self._step = c("step", _int, 5)
        self._set_last_input, self._set_params = c("set_last_input", _int, 2), c("set_params", _int, 2)
        self._get_params = c("get_params", _int, 2)
        self._set_max_step_s = self.library.cdll[f"{prefix}_set_max_step_s"]
        self._set_max_step_s.argtypes = [ctypes.c_void_p, ctypes.c_double]
        self._set_max_step_s.restype = _int
        # malloc's alignment (16 bytes) is at least the controller type's (a double or pointer)
        self._state = ctypes.create_string_buffer(self.spec["state_bytes"])
        self._x = np.zeros(robot.n_states)
        self._goal = np.zeros(self.library.manifest["n_goal"])
        self._u = np.zeros(robot.n_inputs)
        self.info = StepInfo()
        status = self._init(self._state)
        request = os.environ.get(ISA_VARIABLE, "")
        if status == Status.INVALID_ARGUMENT and request:
            raise GeneratedCodeError(f"{prefix}_init refused {ISA_VARIABLE}={request!r}: it takes "
                                     f"{' or '.join(i.request for i in INSTRUCTION_SETS)} (or no value), "
                                     "of the instruction sets this CPU runs")
        if status != Status.OK:
            raise GeneratedCodeError(f"{prefix}_init failed: {Status(status).name} "
                                     f"({self.solver} method; its pool holds "
                                     f"{self.spec.get('pool', 'unlimited')} controllers)")
        self._pointers = (ctypes.addressof(self._state), self._x.ctypes.data, self._goal.ctypes.data,
                          self._u.ctypes.data, ctypes.addressof(self.info))
        self.set_params(**{})
        self.set_max_step_s(max_step_s)

    def __del__(self):
        release = getattr(self, "_release", None)
        if release is not None and getattr(self, "_pointers", None):
            release(self._state)

    @property
    def parameter_names(self) -> list[str]:
        return [entry["name"] for entry in self.spec["parameters"]]

    def set_params(self, **changes) -> np.ndarray:
        """Run-time parameters at the robot's values with ``changes`` (by name: weight_tracking,
        kd, mass_scale, payload_mass, ...; see the header) from the next step on. Returns p."""
        p = np.ascontiguousarray(parameter_vector(self.robot, self.method, self.spec, **changes))
        if self._set_params(self._state, p.ctypes.data) != Status.OK:
            raise ParameterError(f"the C library refused the parameters {p}")
        return p

    def params(self) -> np.ndarray:
        """The parameter vector in use (read back from the C)."""
        p = np.zeros(sum(entry["size"] for entry in self.spec["parameters"]))
        self._get_params(self._state, p.ctypes.data)
        return p

    def set_max_step_s(self, seconds: float) -> None:
        """The step's time budget, s (> 0; inf: none): past it the solver stops and the step
        holds the last input (Status.TIME_LIMIT)."""
        seconds = float(seconds)
        if not seconds > 0:
            raise ValueError(f"max_step_s must be > 0 s, got {seconds}")
        if self._set_max_step_s(self._state, seconds) != Status.OK:
            raise GeneratedCodeError(f"the C library refused the time budget {seconds} s")
        self.max_step_s = seconds

    @property
    def isa(self) -> str | None:
        """The instruction set the last step's own loops ran in (``portable``, ``avx2-fma``; see
        the header's enum linmpc_isa), chosen by init; None before the first step."""
        return instruction_set_name(self.info.isa) if self.info.step_s > 0 else None

    def solver_status_text(self) -> str:
        """The last step's solver status as text, with the solver's name and code."""
        code = self.info.solver_status
        if self.info.status in (Status.INVALID_ARGUMENT, Status.QP_DATA_FAILED, Status.NOT_INITIALIZED) \
                or (self.info.status == Status.TIME_LIMIT and self.info.iterations == 0):
            return f"{self.solver}: no solve ({Status(self.info.status).name.lower()})"
        return f"{self.solver} status {code}: {self.library.status_string(self.solver, code)}"

    def set_last_input(self, u) -> None:
        """Make u the last input, where the next step's input-rate term starts."""
        u = np.ascontiguousarray(u, dtype=float)
        if u.shape != self._u.shape:
            raise ValueError(f"u must have shape {self._u.shape}, got {u.shape}")
        if self._set_last_input(self._state, u.ctypes.data) != Status.OK:
            raise ValueError(f"u must be finite, got {u}")

    def reset(self) -> None:
        """Forget the warm start; the equilibrium input becomes the last input again."""
        status = self._reset(self._state)
        if status != Status.OK:
            raise GeneratedCodeError(f"the C library's reset returned {Status(status).name}")

    def step(self, x, goal) -> tuple[np.ndarray, Status, int]:
        """The input to apply now (always finite), the step's status and its solver iterations.

        A NaN or infinity in x or goal is the C step's to report (Status.INVALID_ARGUMENT, the
        last input held); a finite goal outside the joint limits is refused, as Controller does.
        """
        x, goal = np.asarray(x, dtype=float), np.asarray(goal, dtype=float)
        if x.shape != self._x.shape or goal.shape != self._goal.shape:
            raise ValueError(f"step needs x of shape {self._x.shape} and goal of shape "
                             f"{self._goal.shape}, got {x.shape} and {goal.shape}")
        problems = self.robot.goal_problems(goal)
        if problems:
            raise ValueError("; ".join(problems))
        return self.call(x, goal)

    def call(self, x, goal) -> tuple[np.ndarray, Status, int]:
        """``step`` on arguments already checked (Controller's own checks): the C step alone."""
        self._x[:] = x
        self._goal[:] = goal
        status = self._step(*self._pointers)
        return self._u.copy(), Status(status), self.info.iterations
