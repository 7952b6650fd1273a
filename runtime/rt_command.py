"""``linmpc rt ROBOT``: the generated C controller in a real-time loop against MuJoCo's C library,
as a driver runs it: the generated folder's rt_main.c (its template codegen/templates/rt_main.c.j2),
built by the folder's own ``make rt`` against the installed mujoco package's libmujoco: absolute
deadlines, locked memory, SCHED_FIFO where permitted; the figures (compute time, wake-up latency,
deadline misses, status counts) as JSON. ``--load`` keeps every other core busy meanwhile.
"""
from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import click

from linmpc.codegen.build import compiler
from linmpc.codegen.methods import method_names
from linmpc.codegen.staging import generation_lock

from .cli_types import POSITIVE, ROBOT, json_option, parse_methods, progress, write_outputs
from .compiled import Status, default_folder
from .mujoco_plant import MujocoPlant, MujocoPlantError

GOAL_OFFSET_DEG = 10.0
LOAD_PROGRAM = "while True:\n    pass\n"


class RealTimeError(RuntimeError):
    """The loop could not be built or run; the message says why."""


def build_loop(folder: Path) -> Path:
    """The folder's rt_main, built by its Makefile (``make rt``, which finds MuJoCo's C library
    in this interpreter's mujoco package and says when it cannot), while no other process
    regenerates the folder; returns the program."""
    make = shutil.which("make")
    if make is None:
        raise RealTimeError("GNU make is not installed; it builds the generated C")
    command = [make, "-C", str(folder), "rt", f"PYTHON={sys.executable}", f"CC={shlex.join(compiler())}"]
    with generation_lock(folder.parent, folder.name):
        result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RealTimeError(f"building {folder / 'rt_main.c'} failed (make rt):\n"
                            f"{(result.stdout + result.stderr)[-2000:]}")
    return folder / "build" / "rt_main"


def run_loop(robot, method: str, seconds: float, load: bool = False,
             model_file: Path | None = None) -> dict:
    """The loop's figures (its JSON), with ``load`` a busy process on each other core. The plant
    is MuJoCo's compiled model of the robot (mj_saveModel: the body parameters applied), kept at
    ``model_file`` if given."""
    from .studies.step_tasks import ensure_generated
    plant = MujocoPlant(robot)          # first: a robot MuJoCo cannot simulate is said before any build
    ensure_generated(robot)
    program = build_loop(default_folder(robot))
    cores = sorted(os.sched_getaffinity(0))
    stress = []
    with tempfile.TemporaryDirectory(prefix="linmpc-rt-") as tmp:
        model = Path(tmp) / f"{robot.name}.mjb"
        plant.save(model)
        if model_file is not None:
            shutil.copyfile(model, model_file)
        try:
            if load:
                for core in cores[1:] or cores:
                    stress.append(subprocess.Popen(
                        [sys.executable, "-c", LOAD_PROGRAM],
                        preexec_fn=lambda core=core: os.sched_setaffinity(0, {core})))
            result = subprocess.run([str(program), method, str(model), repr(seconds), repr(GOAL_OFFSET_DEG)],
                                    capture_output=True, text=True, timeout=seconds * 3 + 60,
                                    preexec_fn=lambda: os.sched_setaffinity(0, {cores[0]}))
        finally:
            for process in stress:
                process.kill()
                process.wait()
    if result.returncode != 0:
        raise RealTimeError(f"the loop failed (exit {result.returncode}): {result.stderr[-2000:]}")
    figures = json.loads(result.stdout)
    figures["status_counts"] = {Status(int(code)).name.lower(): count
                                for code, count in figures["status_counts"].items()}
    figures.update(plant="mujoco", load_cores=len(stress), loop_core=cores[0],
                   goal_offset_deg=GOAL_OFFSET_DEG, program=str(program))
    return figures


def describe(figures: dict) -> str:
    compute, latency = figures["compute_us"], figures["wakeup_latency_us"]
    rt = ("SCHED_FIFO" if figures["sched_fifo"] else
          f"the default scheduler (SCHED_FIFO refused: {figures['sched_fifo_error']})")
    memory = "locked" if figures["mlockall"] else f"not locked ({figures['mlockall_error']})"
    load = f", {figures['load_cores']} other core(s) kept busy" if figures["load_cores"] else ""
    return "\n".join([
        f"{figures['robot']} {figures['method']}: {figures['steps']} periods of {1e3 * figures['dt_s']:g} ms "
        f"on absolute deadlines against MuJoCo, {rt}, memory {memory}{load}",
        "",
        "| | median (us) | p99 (us) | max (us) |", "|---|---:|---:|---:|",
        f"| control computation | {compute['median']:.1f} | {compute['p99']:.1f} | {compute['max']:.1f} |",
        f"| wake-up latency | {latency['median']:.1f} | {latency['p99']:.1f} | {latency['max']:.1f} |",
        "",
        f"deadline misses: {figures['deadline_misses']} of {figures['steps']}; statuses: "
        + ", ".join(f"{name} {count}" for name, count in figures["status_counts"].items())
        + f"; final error {figures['final_error_deg']:.3f} deg from a {figures['goal_offset_deg']:g} deg step"])


@click.command("rt")
@click.argument("robot", type=ROBOT)
@click.option("--method", default="ct", show_default=True,
              callback=lambda ctx, param, value: parse_methods(value, method_names())[0],
              help="The method whose generated C controller runs.")
@click.option("--seconds", type=POSITIVE, default=60.0, show_default=True,
              help="Wall (and simulated) time of the loop.")
@click.option("--load", is_flag=True, help="Keep every other core busy while the loop runs.")
@click.option("--model", "model_file", type=click.Path(dir_okay=False, path_type=Path),
              help="Also keep MuJoCo's compiled model of the arm (.mjb) that the loop ran, for "
                   "running the folder's build/rt_main by hand.")
@json_option("Write the loop's figures here.")
def rt_command(robot, method, seconds, load, model_file, json_file):
    """The generated C controller in a real-time loop against MuJoCo's C library: compute time,
    wake-up latency and deadline misses on absolute deadlines."""
    if model_file is not None and model_file.suffix != ".mjb":
        raise click.BadParameter(f"{model_file}: the model is MuJoCo's compiled model; name it .mjb",
                                 param_hint="--model")
    progress(f"{robot.name}: building the real-time loop ({default_folder(robot) / 'rt_main.c'}, make rt)")
    try:
        figures = run_loop(robot, method, seconds, load, model_file)
    except (RealTimeError, MujocoPlantError) as err:
        raise click.ClickException(str(err)) from None
    click.echo(describe(figures))
    write_outputs(figures, json_file)
