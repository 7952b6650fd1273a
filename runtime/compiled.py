"""Generated controllers from Python: the compiled library of ``generated/<robot>/`` through ctypes.

``CompiledMpc(robot, method)`` runs one method's C step (one foreign call per control step,
arguments passed as pointers to preallocated arrays). ``CompiledLibrary(robot).function(name)``
calls an emitted CasADi function, to compare the C with the Python path. A folder whose
manifest does not match the robot's current files and parameters and linmpc's codegen sources is
refused, with the command that regenerates it.
"""
from __future__ import annotations

import ctypes
import enum
import json
from pathlib import Path

import numpy as np

from linmpc.codegen.build import built_files, functions_library, library_name
from linmpc.codegen.generate import (GENERATED_DIR, MANIFEST, MANIFEST_FORMAT, generation_inputs,
                                     inputs_digest)

from .robot import ROBOTS_DIR

_int = ctypes.c_int
_casadi_int = ctypes.c_longlong      # CasADi's default casadi_int
_double_p = ctypes.POINTER(ctypes.c_double)


class GeneratedCodeError(RuntimeError):
    """Generated code that is missing, stale or does not fit; the message says how to regenerate."""


class Status(enum.IntEnum):
    """A step's outcome (enum linmpc_status in the generated header)."""

    OK = 0                 # every QP block solved: the input is new
    INVALID_ARGUMENT = 1   # a NULL pointer, a non-finite state or goal, a goal outside the joint
                           # limits: the last input is repeated
    QP_DATA_FAILED = 2     # the QP data did not evaluate or is not finite: last input repeated
    SOLVER_FAILED = 3      # the solver did not solve a block: last input repeated
    NOT_INITIALIZED = 4    # a step before init or reset (CompiledMpc resets on construction)


class StepInfo(ctypes.Structure):
    """linmpc_<robot>_info: what the last step did (see the generated header)."""

    _fields_ = [("status", _int), ("solver_status", _int), ("solver_error", _int),
                ("iterations", _int), ("failed_block", _int), ("qp_data_s", ctypes.c_double),
                ("update_s", ctypes.c_double), ("solve_s", ctypes.c_double),
                ("step_s", ctypes.c_double)]


def default_folder(robot) -> Path:
    return GENERATED_DIR / robot.name


def regenerate_command(robot, folder: Path) -> str:
    """The command that (re)generates ``folder`` for this robot."""
    in_robots_dir = robot.folder.resolve().parent == ROBOTS_DIR.resolve()
    target = robot.name if in_robots_dir else str(robot.folder)
    if Path(folder).resolve() == default_folder(robot).resolve():
        return f"`make generate ROBOT={target}` or `linmpc generate {target}`"
    return f"`linmpc generate {target} --out {Path(folder).parent}`"


def _changes(old: dict, new: dict, robot) -> list[str]:
    changed = []
    if old.get("robot.toml") != new["robot.toml"]:
        changed.append(str(robot.path))
    if old.get("urdf") != new["urdf"]:
        changed.append(f"the URDF {robot.urdf_path}")
    if old.get("model") != new["model"]:
        changed.append("the robot's parameters (masses, inertias, actuation, MPC settings)")
    old_code, new_code = old.get("codegen", {}), new["codegen"]
    changed += [f"codegen/{name}" for name in sorted(set(old_code) | set(new_code))
                if old_code.get(name) != new_code.get(name)]
    return changed


def check_manifest(robot, folder: Path) -> dict:
    """The folder's manifest, if it was generated from this robot as it is now; else an error."""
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
    changed = _changes(manifest.get("inputs", {}), generation_inputs(robot), robot)
    if changed:
        raise GeneratedCodeError(f"{folder} is stale: {', '.join(changed)} changed since it was "
                                 f"generated; regenerate it with {command}")
    return manifest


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
        generation_id = self.cdll[f"{self.prefix}_generation_id"]
        generation_id.restype = ctypes.c_char_p
        if generation_id().decode() != inputs_digest(self.manifest["inputs"]):
            raise GeneratedCodeError(
                f"the loaded {shared.name} was not built from the inputs {self.folder}/{MANIFEST} "
                "names: either this process already loaded an older build from the same path (the "
                f"dynamic loader keeps the first; restart the process) or the folder was altered "
                f"(regenerate it with {command})")

    def function(self, name: str) -> CompiledFunction:
        """An emitted CasADi function by its name without the prefix: 'dynamics', '<method>_qp_data'
        (from the folder's functions library: the controller library exports only its API)."""
        full = f"{self.prefix}_{name}"
        if full not in self.manifest["functions"]:
            known = ", ".join(f[len(self.prefix) + 1:] for f in self.manifest["functions"])
            raise KeyError(f"{self.folder} has no function {name!r}; it has {known}")
        if self._functions is None:
            self._functions = ctypes.CDLL(str(functions_library(self.folder, self.robot.name)))
        return CompiledFunction(self._functions, full)


class CompiledMpc:
    """One MPC method of the generated library: ``step(x, goal) -> (u, status, iterations)``.

    ``info`` holds the last step's details (solver status, error code, failed block); ``solver``
    names the method's QP solver (the robot file's choice, as the manifest records it). The C
    workspace is static: every CompiledMpc of the same library and method in a process shares
    it, so use one per method at a time. Construction resets it.
    """

    def __init__(self, robot, method: str, folder: Path | None = None):
        self.library = CompiledLibrary(robot, folder)
        methods = self.library.manifest["methods"]
        if method not in methods:
            raise GeneratedCodeError(f"{self.library.folder} has no method {method!r}; it has "
                                     f"{', '.join(methods)}")
        self.robot, self.method = robot, method
        self.spec = methods[method]
        self.solver = self.spec["solver"]
        prefix = f"{self.library.prefix}_{method}"
        self._step = self.library.cdll[f"{prefix}_step"]
        self._step.argtypes = [ctypes.c_void_p] * 4
        self._step.restype = _int
        self._reset = self.library.cdll[f"{prefix}_reset"]
        self._reset.argtypes, self._reset.restype = [], None
        self._set_last_input = self.library.cdll[f"{prefix}_set_last_input"]
        self._set_last_input.argtypes, self._set_last_input.restype = [ctypes.c_void_p], _int
        self._x = np.zeros(robot.n_states)
        self._goal = np.zeros(self.library.manifest["n_goal"])
        self._u = np.zeros(robot.n_inputs)
        self.info = StepInfo()
        self._pointers = (self._x.ctypes.data, self._goal.ctypes.data, self._u.ctypes.data,
                          ctypes.addressof(self.info))
        self.reset()

    def solver_status_text(self) -> str:
        """The last step's solver status as text, with the solver's name and code."""
        code = self.info.solver_status
        text = self.spec["solver_statuses"].get(str(code), "no status")
        return f"{self.solver} status {code}: {text}"

    def set_last_input(self, u) -> None:
        """Make u the last input, where the next step's input-rate term starts."""
        u = np.ascontiguousarray(u, dtype=float)
        if u.shape != self._u.shape:
            raise ValueError(f"u must have shape {self._u.shape}, got {u.shape}")
        if self._set_last_input(u.ctypes.data) != Status.OK:
            raise ValueError(f"u must be finite, got {u}")

    def reset(self) -> None:
        """Forget the warm start; the equilibrium input becomes the last input again."""
        self._reset()

    def step(self, x, goal) -> tuple[np.ndarray, Status, int]:
        """The input to apply now (always finite), the step's status and its solver iterations.

        A NaN or infinity in x or goal is the C step's to report (Status.INVALID_ARGUMENT, the
        last input held); a finite goal outside the joint limits is refused, as Controller does.
        """
        x, goal = np.asarray(x, dtype=float), np.asarray(goal, dtype=float)
        if x.shape != self._x.shape or goal.shape != self._goal.shape:
            raise ValueError(f"step needs x of shape {self._x.shape} and goal of shape "
                             f"{self._goal.shape}, got {x.shape} and {goal.shape}")
        outside = self.robot.joints_outside_limits(goal)
        if outside:
            raise ValueError(f"goal is outside the joint limits for {', '.join(outside)}")
        self._x[:] = x
        self._goal[:] = goal
        status = self._step(*self._pointers)
        return self._u.copy(), Status(status), self.info.iterations
