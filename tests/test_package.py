"""The package as a user installs it: `pip wheel` builds, and a non-editable install of the wheel
into a fresh venv finds its robots and templates, generates into LINMPC_GENERATED_DIR (or the
user's cache, never site-packages) and runs the generated controller."""
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

from linmpc.codegen.build import OBJECT_CACHE_VARIABLE, object_cache_dir
from linmpc.codegen.paths import CHECKOUT
from linmpc.codegen.solvers.daqp import source_dir

pytestmark = [pytest.mark.skipif(CHECKOUT is None, reason="runs from a checkout"),
              pytest.mark.slow, pytest.mark.builds_c]

SOURCES = ("pyproject.toml", "README.md", "linmpc", "codegen", "runtime", "robots")

CHECK = """
import pathlib, sys
import numpy as np
import linmpc
from linmpc.codegen.mpc import build_problems
from linmpc.codegen.generate import generate
from linmpc.codegen.paths import generated_dir
from linmpc.runtime.controller import Controller
site = pathlib.Path(sys.argv[1]).resolve()
assert pathlib.Path(linmpc.__file__).resolve().is_relative_to(site), linmpc.__file__
assert "baxter" in linmpc.available_robots()
robot = linmpc.load_robot("baxter")
folder = generate(robot, build_problems(robot, ("ct",)))
assert folder == generated_dir() / "baxter" and not folder.resolve().is_relative_to(site), folder
controller = Controller(robot, "ct")
x, _ = robot.equilibrium()
step = controller.step(x, robot.q_start + 0.1)
assert controller.backend.name == "compiled" and step.ok, step
print("installed package ok:", folder)
"""


def run(command, **kwargs):
    result = subprocess.run([str(c) for c in command], capture_output=True, text=True, **kwargs)
    assert result.returncode == 0, (command, result.stdout[-3000:], result.stderr[-3000:])
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, site-packages) of a fresh venv with the wheel installed, its dependencies taken from
    this environment (its path and its .pth hooks but the editable linmpc's: no download)."""
    root = tmp_path_factory.mktemp("package")
    source = root / "source"
    source.mkdir()
    for name in SOURCES:
        (shutil.copytree if (CHECKOUT / name).is_dir() else shutil.copy)(
            CHECKOUT / name, source / name)
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", root / "dist", source])
    wheel, = (root / "dist").glob("linmpc-*.whl")
    venv.create(root / "venv", with_pip=False)
    python = root / "venv" / "bin" / "python"
    site = Path(run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    dependencies = Path(sysconfig.get_paths()["purelib"])
    (site / "00-dependencies.pth").write_text(f"{dependencies}\n")   # before the hooks that need it
    for hook in dependencies.glob("*.pth"):
        if not hook.name.startswith("__editable__"):
            shutil.copy(hook, site / hook.name)
    run([python, "-m", "pip", "install", "--no-deps", "--no-index", "-q", wheel])
    return root, python, site


def test_wheel_installs_with_robots_and_templates(installed):
    root, python, site = installed
    assert (site / "linmpc" / "robots" / "baxter" / "robot.toml").is_file()
    assert (site / "linmpc" / "codegen" / "templates" / "method.c.j2").is_file()
    result = run([root / "venv" / "bin" / "linmpc", "robots"])
    assert "baxter" in result.stdout and "nightcrawler" in result.stdout


@pytest.mark.parametrize("where", ["LINMPC_GENERATED_DIR", "user cache"])
def test_installed_package_generates_outside_site_packages_and_runs(installed, where, tmp_path):
    root, python, site = installed
    env = {k: v for k, v in os.environ.items() if k not in ("LINMPC_GENERATED_DIR", "PYTHONPATH")}
    env["LINMPC_DAQP_SOURCE"] = str(source_dir())    # no second fetch from PyPI
    # the session's compiled objects: a user cache of its own need not compile them again
    env[OBJECT_CACHE_VARIABLE] = str(object_cache_dir() or "")
    if where == "LINMPC_GENERATED_DIR":
        env["LINMPC_GENERATED_DIR"] = str(tmp_path / "generated")
        expected = tmp_path / "generated" / "baxter"
    else:
        env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
        expected = tmp_path / "cache" / "linmpc" / "generated" / "baxter"
    result = run([python, "-c", CHECK, site], env=env, cwd=tmp_path)
    assert "installed package ok" in result.stdout
    assert (expected / "manifest.json").is_file()
