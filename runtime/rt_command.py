"""``linmpc rt ROBOT``: the generated C controller in a real-time loop against MuJoCo's C library,
as a driver runs it (codegen/templates/rt_main.c.j2): absolute deadlines, locked memory,
SCHED_FIFO where permitted; the figures (compute time, wake-up latency, deadline misses, status
counts) as JSON. ``--load`` keeps every other core busy meanwhile.
"""
from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

import click
import jinja2

from linmpc.codegen.build import compiler
from linmpc.codegen.methods import method_names
from linmpc.codegen.paths import TEMPLATES_DIR

from .cli_types import POSITIVE, ROBOT, json_option, parse_methods, progress, write_outputs
from .compiled import Status, default_folder
from .mujoco_plant import MujocoPlant, MujocoPlantError

GOAL_OFFSET_DEG = 10.0
LOAD_PROGRAM = "while True:\n    pass\n"


class RealTimeError(RuntimeError):
    """The loop could not be built or run; the message says why."""


def mujoco_library() -> tuple[Path, Path]:
    """(the folder of libmujoco.so, its include folder) inside the installed mujoco package."""
    import mujoco
    folder = Path(mujoco.__file__).parent
    libraries = sorted(folder.glob("libmujoco.so*"))
    if not libraries or not (folder / "include" / "mujoco" / "mujoco.h").is_file():
        raise RealTimeError(f"the mujoco package in {folder} ships no libmujoco.so and headers")
    return libraries[0], folder / "include"


def build_loop(robot, method: str, folder: Path, plant: MujocoPlant, work: Path) -> Path:
    """The loop's C rendered for (robot, method) and compiled against the folder's shared library
    and MuJoCo's; returns the program."""
    source = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES_DIR),
                                undefined=jinja2.StrictUndefined).get_template("rt_main.c.j2").render(
        robot=robot.name, ROBOT=robot.name.upper(), method=method, dt=f"{robot.dt:g}",
        substeps=plant.substeps)
    (work / "rt_main.c").write_text(source)
    library, include = mujoco_library()
    build = folder / "build"
    command = [*compiler(), "-O2", "-Wall", "-o", "rt_main", "rt_main.c", f"-I{folder / 'include'}",
               f"-I{include}", str(build / f"liblinmpc_{robot.name}.so"), f"-Wl,-rpath,{build}",
               str(library), f"-Wl,-rpath,{library.parent}", "-lm"]
    result = subprocess.run(command, cwd=work, capture_output=True, text=True)
    if result.returncode != 0:
        raise RealTimeError(f"compiling the loop failed ({shlex.join(command)}):\n{result.stderr[-2000:]}")
    return work / "rt_main"


def run_loop(robot, method: str, seconds: float, load: bool = False) -> dict:
    """The loop's figures (its JSON), with ``load`` a busy process on each other core."""
    from .studies.step_tasks import ensure_generated
    plant = MujocoPlant(robot)          # first: a robot MuJoCo cannot simulate is said before any build
    ensure_generated(robot)
    folder = default_folder(robot)
    cores = sorted(os.sched_getaffinity(0))
    stress = []
    with tempfile.TemporaryDirectory(prefix="linmpc-rt-") as tmp:
        work = Path(tmp)
        (work / "model.xml").write_text(plant.spec.to_xml())
        program = build_loop(robot, method, folder, plant, work)
        try:
            if load:
                for core in cores[1:] or cores:
                    stress.append(subprocess.Popen(
                        [sys.executable, "-c", LOAD_PROGRAM],
                        preexec_fn=lambda core=core: os.sched_setaffinity(0, {core})))
            result = subprocess.run([str(program), "model.xml", repr(seconds), repr(GOAL_OFFSET_DEG)],
                                    cwd=work, capture_output=True, text=True, timeout=seconds * 3 + 60,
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
                   goal_offset_deg=GOAL_OFFSET_DEG)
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
@json_option("Write the loop's figures here.")
def rt_command(robot, method, seconds, load, json_file):
    """The generated C controller in a real-time loop against MuJoCo's C library: compute time,
    wake-up latency and deadline misses on absolute deadlines."""
    progress(f"{robot.name}: building the real-time loop of {method} (codegen/templates/rt_main.c.j2)")
    try:
        figures = run_loop(robot, method, seconds, load)
    except (RealTimeError, MujocoPlantError) as err:
        raise click.ClickException(str(err)) from None
    click.echo(describe(figures))
    write_outputs(figures, json_file)
