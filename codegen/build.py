"""Compile a generated folder with its own Makefile, offline: the static and shared library and the
C example. No network and no pybind11: the Python side loads the shared library with ctypes.
"""
from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from . import object_cache
from .paths import user_cache_dir

BUILD_DIR = "build"
# Where build() keeps compiled objects for reuse (object_cache.py); set it empty to compile every
# object afresh.
OBJECT_CACHE_VARIABLE = "LINMPC_OBJECT_CACHE"


class BuildError(RuntimeError):
    """The C build of a generated folder failed; the message holds the compiler's complaint."""


@dataclass(frozen=True)
class BuildResult:
    shared_library: Path
    static_library: Path
    example: Path
    seconds: float


def library_name(robot_name: str) -> str:
    """The C prefix and library name of a robot: every exported symbol starts with it."""
    return f"linmpc_{robot_name}"


def built_files(folder: Path, robot_name: str) -> tuple[Path, Path, Path]:
    """(shared library, static library, example program) of a generated folder."""
    build = Path(folder) / BUILD_DIR
    lib = library_name(robot_name)
    return build / f"lib{lib}.so", build / f"lib{lib}.a", build / "example_main"


def functions_library(folder: Path, robot_name: str) -> Path:
    """The shared library of CasADi's emitted functions alone (QP data, dynamics), which the
    controller library does not export: for tests and the benchmark, not installed."""
    return Path(folder) / BUILD_DIR / f"lib{library_name(robot_name)}_functions.so"


def compiler() -> list[str]:
    """The C compiler (the environment's CC or cc), split as make's shell splits it, so a launcher
    works: CC="ccache cc". The generated Makefile's $(CC); build() runs it behind the compile cache."""
    return shlex.split(os.environ.get("CC", "cc")) or ["cc"]


def compiler_version() -> str:
    """The compiler's name and version (a launcher such as ccache left out: it compiles the same)."""
    command = compiler()
    try:
        result = subprocess.run([*command, "-dumpfullversion", "-dumpversion"],
                                capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError) as err:
        raise BuildError(f"no working C compiler '{shlex.join(command)}' (set CC): {err}") from None
    return f"{Path(command[-1]).name} {result.stdout.strip()}"


# The environment variables the generated Makefile reads (make's variables given from outside):
# what a build was made with, beside the sources.
BUILD_VARIABLES = ("CC", "LD", "OBJCOPY", "AR", "CFLAGS", "LDFLAGS", "CPU_FLAGS", "SOLVER_OPTFLAGS",
                   "CASADI_OPTFLAGS", "KERNEL_OPTFLAGS")


def build_environment() -> dict:
    """The compiler's version and the build variables set in the environment."""
    return {"compiler": compiler_version(),
            **{name: os.environ[name] for name in BUILD_VARIABLES if name in os.environ}}


def object_cache_dir() -> Path | None:
    """The compile cache's folder: $LINMPC_OBJECT_CACHE, else the user cache's objects/; None
    when the variable is set empty."""
    value = os.environ.get(OBJECT_CACHE_VARIABLE)
    if value is None:
        return user_cache_dir() / "objects"
    return Path(value) if value else None


def build(folder: Path, robot_name: str, jobs: int | None = None) -> BuildResult:
    """Run the folder's Makefile, its compiles through the compile cache (object_cache.py) unless
    that is off; raise BuildError with the end of the compiler's output on failure."""
    make = shutil.which("make")
    if make is None:
        raise BuildError("GNU make is not installed; it builds the generated C")
    jobs = jobs or os.cpu_count() or 1
    command, environment = [make, "-C", str(folder), f"-j{jobs}"], dict(os.environ)
    cache = object_cache_dir()
    if cache is not None:
        launcher = shlex.join([sys.executable, "-S", object_cache.__file__])   # -S: stdlib only
        command.append(f"CC={launcher}")
        environment.update({object_cache.REAL_COMPILER: shlex.join(compiler()),
                            object_cache.CACHE_FOLDER: str(cache)})
    start = time.perf_counter()
    result = subprocess.run([*command, "all"], capture_output=True, text=True, env=environment)
    seconds = time.perf_counter() - start
    if result.returncode != 0:
        tail = "\n".join((result.stdout + result.stderr).strip().splitlines()[-30:])
        raise BuildError(f"building {folder} failed (make exit status {result.returncode}):\n{tail}")
    shared, static, example = built_files(folder, robot_name)
    return BuildResult(shared, static, example, seconds)
