"""Per robot: the benchmark's library (with the timing functions) and the recorded closed loop."""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from linmpc.codegen.build import library_name
from linmpc.codegen.methods import method_class, methods_for

from ..compiled import CompiledLibrary, CompiledMpc, GeneratedCodeError, Status
from ..controller import StepResult
from ..plant import Plant
from ..studies.style import METHOD_NAMES
from .common import BenchSettings, GENERATE_TIMEOUT_S, Recording


def ensure_library(robot, parent: Path, progress, methods=None, solver=None) -> Path:
    """build/bench/<robot>/ with ``methods`` and the timing functions, regenerated only when
    stale or short of a method. ``solver``: every method on that solver (``robot`` must then be
    the file's robot ``with_mpc(**solver_override(solver))``, whose library it is)."""
    folder = parent / robot.name
    methods = list(methods or methods_for(robot))
    try:
        manifest = CompiledLibrary(robot, folder).manifest
        holds = {method_class(m).hold_function_name() for m in methods}
        prefix = library_name(robot.name)
        if set(methods) <= set(manifest["methods"]) and \
                all(f"{prefix}_{hold}" in manifest["functions"] for hold in holds):
            progress(f"{robot.name}: library up to date in {folder}")
            return folder
    except GeneratedCodeError:
        pass
    progress(f"{robot.name}: generating and compiling (timing functions included) ...")
    start = time.perf_counter()
    # A subprocess: a robot that compiles too long is given up on, and the loader of this
    # process never sees an old build of the same path.
    command = [sys.executable, "-c", "from linmpc.runtime.cli import main; main()", "generate",
               str(robot.folder),
               "--generated-dir", str(parent), "--timing", "--methods", ",".join(methods)]
    command += ["--solver", solver] if solver else []
    # Its own process group, so a timeout stops make's compilers too, not only the generator.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    try:
        _, stderr = process.communicate(timeout=GENERATE_TIMEOUT_S)
    except BaseException as err:   # the timeout, Ctrl-C (the group no longer sees it) or any other
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        if isinstance(err, subprocess.TimeoutExpired):
            raise GeneratedCodeError(f"{robot.name}: generation took over {GENERATE_TIMEOUT_S} s") from None
        raise
    if process.returncode != 0:
        raise GeneratedCodeError(f"{robot.name}: generation failed:\n{stderr[-2000:]}")
    progress(f"{robot.name}: generated in {time.perf_counter() - start:.0f} s")
    return folder


class RecordingController:
    """CompiledMpc behind the Controller interface that run_closed_loop drives; it records
    every (x, goal) it is asked for, and where a run starts."""

    def __init__(self, robot, method: str, folder: Path):
        self.robot, self.method = robot, method
        self.mpc = CompiledMpc(robot, method, folder)
        self.implementation = {"backend": "compiled", "solver": self.mpc.solver}
        self.x, self.goal, self.start = [], [], []
        self._new_run = True

    def reset(self):
        self.mpc.reset()
        self._new_run = True

    def step(self, x, goal) -> StepResult:
        self.x.append(np.array(x, dtype=float))
        self.goal.append(np.array(goal, dtype=float))
        self.start.append(self._new_run)
        self._new_run = False
        t = time.perf_counter()
        u, status, iterations = self.mpc.step(x, goal)
        return StepResult(u=u, status=status.name, ok=status == Status.OK, iterations=iterations,
                          time_s=time.perf_counter() - t, compute_s=self.mpc.info.step_s)


def record(robot, folder: Path, settings: BenchSettings, progress, methods) -> Recording:
    """Closed-loop step tests under the first of ``methods`` (TS where timed): the states every
    method is then timed on."""
    from ..studies.closed_loop import run_closed_loop
    from ..studies.steps import duration_for, step_tests

    method = "ts" if "ts" in methods else methods[0]
    controller = RecordingController(robot, method, folder)
    plant = Plant(robot)
    duration = settings.duration or duration_for(robot)
    for test in step_tests(robot)[:settings.tests]:
        run_closed_loop(controller, plant, test.start, test.goal, duration)
    progress(f"{robot.name}: recorded {len(controller.x)} steps ({METHOD_NAMES[method]} in closed loop, "
             f"{settings.tests} step tests of {duration:g} s)")
    return Recording(np.array(controller.x), np.array(controller.goal), np.array(controller.start))
