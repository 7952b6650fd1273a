"""What the tests share: robots loaded once, random states, and one cache of generated libraries.

The libraries are built outside the checkout, under ``$LINMPC_TEST_CACHE`` (default: linmpc's
user cache, ``~/.cache/linmpc/test-cache``):
- ``generated/`` is the session's ``LINMPC_GENERATED_DIR``, where a ``Controller`` generates its
  robot's folder when the folder does not fit (the check every user's controller makes);
- ``libraries/`` holds the folders of the ``library`` fixture, one per key: the code shape of
  the robot's methods (the manifest's shape digest) and, for problems made in a test, the digest
  of those problems. A folder is reused across modules and runs while its key fits and its
  sources and build are intact, and generated again otherwise.
Folders unused for a week are removed at the end of a session.

Tiers: ``builds_c`` marks the tests that generate and compile a library (the ``library`` fixture
marks its users), ``slow`` the sanitizer and valgrind runs, the wheel's install, long runs and
tuning. `make test` runs every test; `make test-quick` (``LINMPC_TEST_QUICK=1``) runs those with
neither mark, and fails any of them that still builds a library, so the marks stay true.
"""
import dataclasses
import hashlib
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis.configuration import set_hypothesis_home_dir

import linmpc
from linmpc.codegen import generate as generate_module
from linmpc.codegen.generate import build_stale, generate
from linmpc.codegen.mpc import build_problem, build_problems
from linmpc.codegen.solvers import solver_override
from linmpc.codegen.paths import user_cache_dir
from linmpc.codegen.qp_problem import problems_digest
from linmpc.codegen.shape import code_shape, shape_digest
from linmpc.runtime.compiled import CompiledLibrary, GeneratedCodeError, check_manifest, default_folder

PAPER_ROBOTS = ("baxter", "baxter7", "nightcrawler")
ALL_ROBOTS = PAPER_ROBOTS + ("ur5", "panda", "baxter14")     # baxter14: a tree of two arms
TEST_CACHE = Path(os.environ.get("LINMPC_TEST_CACHE") or user_cache_dir() / "test-cache")
QUICK = os.environ.get("LINMPC_TEST_QUICK") == "1"
UNUSED_FOR_S = 7 * 24 * 3600

# hypothesis keeps its examples and caches beside the libraries, not in the checkout's .hypothesis/
set_hypothesis_home_dir(str(TEST_CACHE / "hypothesis"))

_robots = {}


def robot(name):
    """Robots are constant; load each once per session."""
    if name not in _robots:
        _robots[name] = linmpc.load_robot(name)
    return _robots[name]


def cpu_runs_avx2_fma() -> bool:
    """Whether this CPU has AVX2 and FMA (Linux's /proc/cpuinfo; elsewhere: not known, no)."""
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("flags")).split()
    except (OSError, StopIteration):
        return False
    return {"avx2", "fma"} <= set(flags)


def random_states(rob, count, seed=0):
    """Random states within the joint limits with moderate velocities and in-range pressures."""
    rng = np.random.default_rng(seed)
    n = rob.n_joints
    q = rng.uniform(np.maximum(rob.q_lower, -3), np.minimum(rob.q_upper, 3), (count, n))
    qd = rng.uniform(-2, 2, (count, n))
    z_size = rob.n_states - 2 * n
    if z_size:
        z = rng.uniform(0, 400, (count, z_size))
    else:
        z = np.zeros((count, 0))
    u = rng.uniform(-1, 1, (count, rob.n_inputs)) + np.tile(rob.equilibrium()[1], (count, 1))
    return np.hstack([qd, q, z]), u


@pytest.fixture(params=ALL_ROBOTS)
def any_robot(request):
    return robot(request.param)


# --- the library cache ------------------------------------------------------------------------

def _refuse(what):
    def refuse(*args, **kwargs):
        raise RuntimeError(f"make test-quick: this test {what}; mark it builds_c (or give it the "
                           "library fixture)")
    return refuse


def pytest_configure(config):
    # Controllers generate into the cache, never into the checkout's generated/.
    config._linmpc_generated_dir = os.environ.get("LINMPC_GENERATED_DIR")
    os.environ["LINMPC_GENERATED_DIR"] = str(TEST_CACHE / "generated")
    if QUICK:     # a cached library would hide a missing mark: loading one is refused too
        generate_module.build = _refuse("builds a C library")
        CompiledLibrary.__init__ = _refuse("loads a compiled library")


def pytest_unconfigure(config):
    previous = getattr(config, "_linmpc_generated_dir", None)
    if previous is None:
        os.environ.pop("LINMPC_GENERATED_DIR", None)
    else:
        os.environ["LINMPC_GENERATED_DIR"] = previous


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "library" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.builds_c)


def _used_stamp(folder: Path) -> Path:
    """Beside the folder, not in it: the folder's files are its sources' digest."""
    return folder.parent / f".{folder.name}.used"


def pytest_sessionfinish(session):
    """Remove the cache's folders that no session has used for a week."""
    now = time.time()
    for folder in [*(TEST_CACHE / "libraries").glob("*/*"), *(TEST_CACHE / "generated").glob("*")]:
        if folder.name.startswith(".") or not folder.is_dir():
            continue
        stamp = _used_stamp(folder)
        if now - (stamp if stamp.exists() else folder).stat().st_mtime > UNUSED_FOR_S:
            shutil.rmtree(folder, ignore_errors=True)
            stamp.unlink(missing_ok=True)


def _digest(*parts: str) -> str:
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()


def _file_folder_fits(rob, folder: Path) -> bool:
    """The folder of the robot file's own methods fits: the runtime's own check, and its build is
    what building it now would give."""
    try:
        manifest = check_manifest(rob, folder)
    except GeneratedCodeError:
        return False
    return build_stale(folder, rob.name, manifest) is None


@pytest.fixture(scope="session")
def library():
    """``library(robot, problems=None)`` -> a built folder.

    Without ``problems``: the robot's own folder (``default_folder``, the one its ``Controller``
    uses, checked as the runtime checks it), every method its file generates; their problems are
    built only when the folder must be generated. With ``problems`` (QpProblems made in a test,
    any names): keyed by the code shape and the problems' digest."""
    def get(rob, problems=None) -> Path:
        if problems is None:
            folder = default_folder(rob)
            if not _file_folder_fits(rob, folder):
                generate(rob, build_problems(rob), out_dir=folder.parent, folder_name=folder.name,
                         reuse=True)
        else:
            key = _digest(shape_digest(code_shape(rob, [p.method for p in problems])),
                          problems_digest(rob, problems))
            folder = generate(rob, problems, out_dir=TEST_CACHE / "libraries" / f"{rob.name}-{key[:16]}",
                              reuse=True)
        _used_stamp(folder).touch()
        return folder

    return get


@pytest.fixture(scope="session")
def baxter_every_backend(library):
    """(folder, problems by method): one library of baxter that runs every solver backend: TS, FS
    and CT as its file configures them (DAQP on the condensed form), FS in the sparse form on
    OSQP (fs_osqp), TS on the Riccati solver (ts_riccati), CT's three blocks on it too, in vector
    lanes (ct_riccati), and FS on HPIPM (fs_hpipm)."""
    rob = robot("baxter")
    problems = build_problems(rob) + [
        dataclasses.replace(build_problem(rob.with_mpc(solver="osqp", formulation="sparse"), "fs"),
                            method="fs_osqp"),
        dataclasses.replace(build_problem(rob.with_mpc(**solver_override("riccati")), "ts"),
                            method="ts_riccati"),
        dataclasses.replace(build_problem(rob.with_mpc(**solver_override("riccati")), "ct"),
                            method="ct_riccati"),
        dataclasses.replace(build_problem(rob.with_mpc(**solver_override("hpipm")), "fs"),
                            method="fs_hpipm")]
    return library(rob, problems), {p.method: p for p in problems}
