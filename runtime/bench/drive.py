"""The C driver: the generated step replayed on one core over the recorded data (bench_main.c.j2)."""
from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from linmpc.codegen.build import built_files, compiler, library_name
from linmpc.codegen.c_api import instruction_set_name
from linmpc.codegen.methods import method_class
from linmpc.codegen.paths import MANIFEST

from ..compiled import GeneratedCodeError
from .common import BenchSettings, Recording, bench_cpu


def build_driver(robot, folder: Path, methods: list[str]) -> Path:
    from linmpc.codegen.render import templates
    prefix = library_name(robot.name)
    kind = {m: method_class(m).timing_name for m in methods}
    hold = {m: method_class(m).hold_function_name() for m in methods}
    context = {"robot": robot.name, "ROBOT": robot.name.upper(), "n_states": robot.n_states,
               "n_goal": robot.n_joints, "n_inputs": robot.n_inputs,
               "functions": [f"{prefix}_{f}" for f in sorted(set(kind.values()) | set(hold.values()))],
               "methods": [{"method": m, "linearization": f"{prefix}_{kind[m]}",
                            "discretization": f"{prefix}_{hold[m]}"} for m in methods]}
    build = folder / "build"
    source = build / "bench_main.c"
    source.write_text(templates().get_template("bench_main.c.j2").render(**context))
    _, static, _ = built_files(folder, robot.name)
    driver = build / "bench_main"
    # the prebuilt libraries a solver calls, in build/<library>/ (Makefile.j2)
    shared = [str(build / prefix / name)
              for name in json.loads((folder / MANIFEST).read_text())["shared_libraries"]]
    rpath = [f"-Wl,-rpath,$ORIGIN/{prefix}"] if shared else []
    result = subprocess.run([*compiler(), "-O2", f"-I{folder / 'include'}", f"-I{folder / 'casadi'}",
                             "-o", str(driver), str(source), str(static), *shared, *rpath, "-lm"],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise GeneratedCodeError(f"bench driver did not compile:\n{result.stderr[-2000:]}")
    return driver


class StepRecord(NamedTuple):
    """The first timed pass of one method, per step."""
    u: np.ndarray              # the input the step returned (the held one where it did not solve)
    step_s: np.ndarray
    iterations: np.ndarray
    status: np.ndarray         # LINMPC_OK (0) where the step applied its own solution


def run_driver(robot, driver: Path, data: Recording, methods, settings: BenchSettings):
    """The driver's JSON, and per method the first pass's ``StepRecord``."""
    with tempfile.TemporaryDirectory() as scratch:
        data_file, u_file = Path(scratch) / "data.bin", Path(scratch) / "u.bin"
        records = np.hstack([data.x, data.goal, data.start[:, None].astype(float)])
        data_file.write_bytes(np.int64(len(records)).tobytes() + records.astype("<f8").tobytes())
        command = [str(driver), str(data_file), str(settings.repeats), str(u_file)]
        if shutil.which("taskset"):
            command = ["taskset", "-c", str(bench_cpu(settings))] + command
        result = subprocess.run(command, capture_output=True, text=True, check=True)
        per_step = np.fromfile(u_file, dtype="<f8").reshape(len(methods), len(records), -1)
    summary = json.loads(result.stdout)["methods"]
    for s in summary.values():
        s["isa"] = instruction_set_name(s["isa"]) if s["isa"] >= 0 else None   # -1: no step timed
    m = robot.n_inputs
    return summary, {method: StepRecord(per_step[i, :, :m], per_step[i, :, m], per_step[i, :, m + 1],
                                        per_step[i, :, m + 2].astype(int))
                     for i, method in enumerate(methods)}
