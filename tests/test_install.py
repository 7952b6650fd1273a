"""The generated C library as an integrator gets it: built from a copy of the folder with only
cmake and a compiler (the Makefile's library, its example and real-time loop too), installed (CMake and the Makefile), found by find_package and by
pkg-config from a C and a C++ program that run a closed loop against the library's own model;
the same argument checks in C as in Python."""
import ctypes
import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from linmpc.codegen.mpc import build_problem, build_problems
from linmpc.codegen.solvers import solver_override
from linmpc.codegen.robot import GOAL_TOLERANCE_RAD
from linmpc.runtime.compiled import CompiledMpc, Status, check_manifest
from linmpc.runtime.controller import Controller

from conftest import robot

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("pkg-config") is None,
                                reason="cmake and pkg-config are needed")

# A driver's control loop, valid C and C++: every step's status is checked, the arm (the
# library's own model, RK4 over 4 substeps) must end within 0.01 rad of a goal 10 deg away.
CONSUMER = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <linmpc/linmpc_baxter.h>

#define NX LINMPC_BAXTER_N_STATES
#define NU LINMPC_BAXTER_N_INPUTS
#define NJ LINMPC_BAXTER_N_JOINTS

static void rk4(double *x, const double *u, double h)
{
    double k[4][NX], y[NX];
    for (int s = 0; s < 4; ++s) {
        for (int i = 0; i < NX; ++i)
            y[i] = x[i] + (s == 0 ? 0.0 : (s == 3 ? h : 0.5 * h) * k[s - 1][i]);
        if (linmpc_baxter_model_xdot(y, u, k[s]) != LINMPC_OK) { printf("model failed\n"); }
    }
    for (int i = 0; i < NX; ++i) x[i] += h / 6.0 * (k[0][i] + 2.0 * k[1][i] + 2.0 * k[2][i] + k[3][i]);
}

static linmpc_baxter_ct_t controller;   /* zero: not initialized */

int main(void)
{
    double x[NX], goal[NJ], u[NU];
    linmpc_baxter_info info;
    linmpc_baxter_ct_t *c = &controller;
    memset(x, 0, sizeof x);
    for (int j = 0; j < NJ; ++j) {
        x[LINMPC_BAXTER_X_Q(j)] = linmpc_baxter_q_start[j];
        goal[j] = linmpc_baxter_q_start[j] + 10.0 * 3.14159265358979 / 180.0;
    }
    if (linmpc_baxter_ct_step(c, x, goal, u, &info) != LINMPC_NOT_INITIALIZED) return 10;
    if (linmpc_baxter_ct_reset(c) != LINMPC_NOT_INITIALIZED) return 20;
    if (linmpc_baxter_ct_release(c) != LINMPC_NOT_INITIALIZED) return 21;
    if (linmpc_baxter_ct_reset(NULL) != LINMPC_INVALID_ARGUMENT) return 22;
    if (linmpc_baxter_ct_init(c) != LINMPC_OK) return 11;
    if (linmpc_baxter_ct_reset(c) != LINMPC_OK) return 23;
    if (linmpc_baxter_info_size() != sizeof info) return 24;
    /* the solver's status text (CT on baxter: DAQP) */
    if (strcmp(linmpc_baxter_daqp_status_string(LINMPC_BAXTER_DAQP_OPTIMAL), "optimal") != 0) return 25;
    double outside[NJ];
    memcpy(outside, goal, sizeof goal);
    outside[0] = linmpc_baxter_q_upper[0] + 0.01;
    if (linmpc_baxter_ct_step(c, x, outside, u, &info) != LINMPC_INVALID_ARGUMENT) return 12;
    if (linmpc_baxter_ct_step(c, x, goal, NULL, &info) != LINMPC_INVALID_ARGUMENT) return 13;
    if (strlen(linmpc_status_string(LINMPC_NOT_INITIALIZED)) == 0) return 14;
    /* the run-time parameters: the defaults are in use; one out of its range is refused */
    double p[LINMPC_BAXTER_N_PARAMS];
    if (linmpc_baxter_ct_get_params(c, p) != LINMPC_OK) return 15;
    if (memcmp(p, linmpc_baxter_ct_default_params, sizeof p) != 0) return 16;
    p[LINMPC_BAXTER_P_MASS_SCALE] = -1.0;
    if (linmpc_baxter_ct_set_params(c, p) != LINMPC_INVALID_ARGUMENT) return 17;
    p[LINMPC_BAXTER_P_MASS_SCALE] = 1.2;   /* the model a little heavier than the arm */
    if (linmpc_baxter_ct_set_params(c, p) != LINMPC_OK) return 18;
    /* a simulation, not a real-time loop: no time budget (a loaded machine can stall a step past
     * 0.8 dt of wall time, which a real driver would rightly see as LINMPC_TIME_LIMIT) */
    if (linmpc_baxter_ct_set_max_step_s(c, INFINITY) != LINMPC_OK) return 19;
    for (int k = 0; k < 600; ++k) {
        int status = linmpc_baxter_ct_step(c, x, goal, u, &info);
        if (status != LINMPC_OK) {
            printf("step %d: %s\n", k, linmpc_status_string(status));
            return 1;
        }
        for (int s = 0; s < 4; ++s) rk4(x, u, LINMPC_BAXTER_DT / 4);
    }
    if (linmpc_baxter_ct_release(c) != LINMPC_OK || linmpc_baxter_ct_release(c) != LINMPC_NOT_INITIALIZED) return 26;
    double worst = 0.0;
    for (int j = 0; j < NJ; ++j) worst = fmax(worst, fabs(x[LINMPC_BAXTER_X_Q(j)] - goal[j]));
    printf("%s: 600 steps ok, final error %.2e rad\n", linmpc_baxter_joint_names[0], worst);
    return worst < 0.01 ? 0 : 2;
}
"""


def run(command, **kwargs):
    result = subprocess.run(command, capture_output=True, text=True, **kwargs)
    assert result.returncode == 0, (command, result.stdout[-3000:], result.stderr[-3000:])
    return result


@pytest.fixture(scope="module")
def folder(library):
    """baxter's CT, and FS on HPIPM: the library then links and installs HPIPM and BLASFEO, which
    every consumer below must find."""
    rob = robot("baxter")
    problems = build_problems(rob, ("ct",)) + [dataclasses.replace(
        build_problem(rob.with_mpc(**solver_override("hpipm")), "fs"), method="fs_hpipm")]
    return library(rob, problems)


@pytest.fixture(scope="module")
def cmake_build(folder, tmp_path_factory):
    """A copy of the generated folder (no build/, no Python needed) built by CMake, its examples
    too, and installed: (build folder, prefix)."""
    root = tmp_path_factory.mktemp("install")
    source = root / "source"
    shutil.copytree(folder, source, ignore=shutil.ignore_patterns("build"))
    build, prefix = root / "build", root / "prefix"
    # the interpreter whose mujoco package holds MuJoCo's C library, for rt_main
    run(["cmake", "-S", str(source), "-B", str(build), "-DLINMPC_BUILD_EXAMPLES=ON",
         f"-DPython3_EXECUTABLE={sys.executable}"])
    run(["cmake", "--build", str(build), "-j2"])
    run(["cmake", "--install", str(build), "--prefix", str(prefix)])
    return build, prefix


@pytest.fixture(scope="module")
def cmake_prefix(cmake_build):
    return cmake_build[1]


def test_cmake_builds_the_same_library(folder, cmake_build):
    """CMake's build is the Makefile's library: the same generation id, and its example runs."""
    build, _ = cmake_build
    assert (build / "liblinmpc_baxter.a").is_file()
    example = subprocess.run([str(build / "example_main")], capture_output=True, text=True)
    assert example.returncode == 0, example.stdout
    library = ctypes.CDLL(str(build / "liblinmpc_baxter.so"))
    library.linmpc_baxter_generation_id.restype = ctypes.c_char_p
    assert library.linmpc_baxter_generation_id().decode() == \
        check_manifest(robot("baxter"), folder)["shape_digest"]


def test_cmake_builds_the_real_time_loop_against_mujocos_c_library(cmake_build, tmp_path):
    """rt_main, found MuJoCo through the Python package, runs either method on deadlines and
    names a method the library does not have."""
    from linmpc.runtime.mujoco_plant import MujocoPlant
    build, _ = cmake_build
    model = tmp_path / "baxter.mjb"
    MujocoPlant(robot("baxter")).save(model)
    for method in ("ct", "fs_hpipm"):
        figures = json.loads(run([str(build / "rt_main"), method, str(model), "0.5", "5"]).stdout)
        assert figures["method"] == method and figures["steps"] == round(0.5 / figures["dt_s"])
        assert figures["status_counts"] == {"0": figures["steps"]}          # LINMPC_OK each period
        assert figures["compute_us"]["median"] > 0 and math.isfinite(figures["final_error_deg"])
    unknown = subprocess.run([str(build / "rt_main"), "ts", str(model), "1", "5"], capture_output=True, text=True)
    assert unknown.returncode == 2 and "no method 'ts' in linmpc_baxter; it has ct, fs_hpipm" in unknown.stderr


def test_cmake_install_layout(cmake_prefix):
    lib = cmake_prefix / "lib"
    assert (cmake_prefix / "include" / "linmpc" / "linmpc_baxter.h").is_file()
    assert (lib / "liblinmpc_baxter.a").is_file() and (lib / "liblinmpc_baxter.so.0.1.0").is_file()
    assert os.readlink(lib / "liblinmpc_baxter.so.0") == "liblinmpc_baxter.so.0.1.0"
    for name in ("linmpc_baxterConfig.cmake", "linmpc_baxterConfigVersion.cmake", "linmpc_baxterTargets.cmake"):
        assert (lib / "cmake" / "linmpc_baxter" / name).is_file()
    soname = run(["readelf", "-d", str(lib / "liblinmpc_baxter.so")]).stdout
    assert "Library soname: [liblinmpc_baxter.so.0]" in soname
    assert "[libhpipm.so]" in soname and "Library runpath: [$ORIGIN/linmpc_baxter]" in soname
    solvers = lib / "linmpc_baxter"      # HPIPM and BLASFEO in a folder of their own
    assert (solvers / "libhpipm.so").is_file() and (solvers / "libblasfeo.so.0").is_file()
    assert not list(cmake_prefix.rglob("example_main")) and not list(cmake_prefix.rglob("rt_main"))
    assert not list(cmake_prefix.rglob("*casadi*"))


def test_find_package_consumer_runs_a_closed_loop(cmake_prefix, tmp_path):
    (tmp_path / "main.c").write_text(CONSUMER)
    (tmp_path / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.16)\nproject(driver C)\n"
        "find_package(linmpc_baxter 0.1 REQUIRED)\n"
        "add_executable(driver main.c)\ntarget_link_libraries(driver PRIVATE linmpc::baxter m)\n"
        "add_executable(driver_static main.c)\n"
        "target_link_libraries(driver_static PRIVATE linmpc::baxter_static m)\n")
    run(["cmake", "-S", str(tmp_path), "-B", str(tmp_path / "build"), f"-DCMAKE_PREFIX_PATH={cmake_prefix}"])
    run(["cmake", "--build", str(tmp_path / "build")])
    for program in ("driver", "driver_static"):
        assert "600 steps ok" in run([str(tmp_path / "build" / program)]).stdout


def test_pkg_config_cxx_consumer_runs_a_closed_loop(cmake_prefix, tmp_path):
    (tmp_path / "main.cpp").write_text(CONSUMER)
    env = {**os.environ, "PKG_CONFIG_PATH": str(cmake_prefix / "lib" / "pkgconfig")}
    flags = run(["pkg-config", "--cflags", "--libs", "linmpc_baxter"], env=env).stdout.split()
    compiler = shutil.which("g++") or shutil.which("c++")
    run([compiler, "-std=c++11", "-Wall", "-Werror", str(tmp_path / "main.cpp"), "-o",
         str(tmp_path / "driver"), *flags])
    result = run([str(tmp_path / "driver")], env={**env, "LD_LIBRARY_PATH": str(cmake_prefix / "lib")})
    assert "600 steps ok" in result.stdout


def test_makefile_install_with_prefix_and_destdir(folder, tmp_path):
    stage = tmp_path / "stage"
    run(["make", "-C", str(folder), "install", "PREFIX=/opt/linmpc", f"DESTDIR={stage}"])
    root = stage / "opt" / "linmpc"
    assert (root / "include" / "linmpc" / "linmpc_baxter.h").is_file()
    assert (root / "lib" / "pkgconfig" / "linmpc_baxter.pc").is_file()
    assert os.path.realpath(root / "lib" / "liblinmpc_baxter.so").endswith("liblinmpc_baxter.so.0.1.0")
    solvers = root / "lib" / "linmpc_baxter"
    assert (solvers / "libhpipm.so").is_file() and (solvers / "libblasfeo.so.0").is_file()


def test_c_and_python_refuse_the_same_arguments(folder):
    """A goal outside the joint limits by more than the tolerance: INVALID_ARGUMENT from C (input
    held), ValueError from Python; a NaN state likewise. A goal on the limit, or within the
    tolerance past it, is accepted by both."""
    rob = robot("baxter")
    mpc = CompiledMpc(rob, "ct", folder)
    controller = Controller(rob, "ct", backend="compiled", folder=folder)
    x, u0 = rob.equilibrium()
    on_limit = rob.q_start.copy()
    on_limit[1] = rob.q_upper[1]
    within, outside = on_limit.copy(), on_limit.copy()
    within[1] = rob.q_upper[1] + GOAL_TOLERANCE_RAD
    outside[1] = np.nextafter(rob.q_upper[1] + GOAL_TOLERANCE_RAD, np.inf)
    nan_state = np.where(np.arange(x.size) == 0, np.nan, x)
    for goal, state, valid in ((on_limit, x, True), (within, x, True), (outside, x, False),
                               (on_limit, nan_state, False)):
        mpc._x[:], mpc._goal[:] = state, goal
        mpc.reset()
        mpc.set_last_input(u0)
        status = mpc._step(*mpc._pointers)       # the C check alone, past CompiledMpc's own
        assert (status == Status.OK) == valid, (goal, state, status)
        if not valid:
            assert status == Status.INVALID_ARGUMENT
            np.testing.assert_array_equal(mpc._u, u0)
            with pytest.raises(ValueError):
                controller.step(state, goal)
        else:
            assert controller.step(state, goal).ok
    library = ctypes.CDLL(str(folder / "build" / "liblinmpc_baxter.so"))
    library.linmpc_status_string.restype = ctypes.c_char_p
    texts = {library.linmpc_status_string(s).decode() for s in list(Status) + [99]}
    assert len(texts) == len(Status) + 1 and "unknown status" in texts


def test_running_a_generated_controller_needs_no_code_generator(folder):
    """Loading a robot and a generated folder and stepping its controller imports neither CasADi,
    jinja2 nor OSQP's Python package: the runtime reads the manifest and calls the C."""
    program = (
        "import sys, linmpc\n"
        "from linmpc.runtime.compiled import CompiledMpc\n"
        "rob = linmpc.load_robot('baxter')\n"
        f"mpc = CompiledMpc(rob, 'ct', {str(folder)!r})\n"
        "x, _ = rob.equilibrium()\n"
        "_, status, _ = mpc.step(x, rob.q_start)\n"
        "print(int(status), sorted(m for m in ('casadi', 'jinja2', 'osqp') if m in sys.modules))\n")
    result = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["0", "[]"]
