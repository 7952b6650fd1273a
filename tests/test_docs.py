"""Every code block of README.md and docs/*.md runs, by its language (a doc test, not a grep):

- python: executed, in a temporary working folder;
- c: compiled against baxter's generated library and run (its exit status must be 0);
- sh: every command's program exists; a `linmpc` command parses as the CLI parses it (its
  command, options and arguments exist and take those values; it is not run); a `make` target
  exists (make -n, in the generated folder for `make -C generated/<robot>`);
- toml: a whole robot file (one with a `name`) loads as a robot from a temporary folder; a
  fragment's tables are checked by what reads them ([mpc]'s keys, [tune], [studies]);
- xml: parses.
"""
import re
import shlex
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import click
import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import linmpc
from linmpc.codegen.mpc_settings import check_mpc_keys
from linmpc.codegen.robot_file import FILE_KEYS, REPO_ROOT, ROBOTS_DIR, unknown_keys
from linmpc.runtime.cli import cli
from linmpc.runtime.compiled import default_folder
from linmpc.runtime.studies.study_settings import check_study_tables
from linmpc.runtime.studies.tune import tune_ranges

DOCUMENTS = [REPO_ROOT / "README.md", *sorted((REPO_ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", re.M | re.S)
LANGUAGES = ("python", "c", "sh", "toml", "xml")


def blocks(language: str) -> list:
    found = [pytest.param(text, id=f"{path.name}:{document.count(chr(10), 0, match.start()) + 1}")
             for path in DOCUMENTS for document in [path.read_text()]
             for match in BLOCK.finditer(document) if match.group(1) == language
             for text in [match.group(2)]]
    return found


def test_every_block_has_a_language_this_test_runs():
    for path in DOCUMENTS:
        languages = {match.group(1) for match in BLOCK.finditer(path.read_text())}
        assert languages <= set(LANGUAGES), (path.name, languages - set(LANGUAGES))
        assert "```\n" not in re.sub(BLOCK, "", path.read_text()), f"{path.name}: a block without a language"


def test_the_readme_is_short_and_points_at_every_document():
    readme = (REPO_ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    for path in DOCUMENTS[1:]:
        assert f"docs/{path.name}" in readme, path.name


@pytest.fixture(scope="module")
def baxter_library():
    """baxter's generated folder (the Controller's default one), built if it does not fit."""
    rob = linmpc.load_robot("baxter")
    linmpc.Controller(rob, "ct")
    return default_folder(rob)


@pytest.mark.builds_c
@pytest.mark.parametrize("text", blocks("python"))
def test_python_blocks_run(text, tmp_path, monkeypatch, baxter_library):
    monkeypatch.chdir(tmp_path)
    exec(compile(text, "<doc block>", "exec"), {"__name__": "__doc_block__"})


@pytest.mark.builds_c
@pytest.mark.parametrize("text", blocks("c"))
def test_c_blocks_compile_and_run(text, tmp_path, baxter_library):
    (tmp_path / "app.c").write_text(text)
    build = baxter_library / "build"
    subprocess.run(["cc", "-std=c11", "-Wall", "-Werror", "app.c", f"-I{baxter_library / 'include'}",
                    f"-L{build}", "-llinmpc_baxter", f"-Wl,-rpath,{build}", "-lm", "-o", "app"],
                   cwd=tmp_path, check=True, capture_output=True)
    result = subprocess.run(["./app"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr


def commands(text: str) -> list[list[str]]:
    """The block's commands, comments and continuation lines joined, split at && and ;."""
    joined = re.sub(r"\\\n", " ", text)
    out = []
    for line in joined.splitlines():
        words = shlex.split(line, comments=True)
        command = []
        for word in words + ["&&"]:
            if word in ("&&", ";", "||"):
                if command:
                    out.append(command)
                command = []
            else:
                command.append(word)
    return out


def check_linmpc(args: list[str]) -> None:
    """Click's parse of the command line (the docs give no options before the command's name)."""
    with click.Context(cli, info_name="linmpc") as context:
        command = cli.get_command(context, args[0])
        assert command is not None, f"linmpc has no command {args[0]!r}"
        command.make_context(args[0], args[1:], parent=context).close()


def check_make(args: list[str], baxter_folder: Path) -> None:
    folder = REPO_ROOT
    if "-C" in args:
        index = args.index("-C")
        folder = Path(args[index + 1])
        if folder.parts[:1] == ("generated",):
            folder = baxter_folder.parent / Path(*folder.parts[1:])
        args = args[:index] + args[index + 2:]
    result = subprocess.run(["make", "-n", *args], cwd=folder, capture_output=True, text=True)
    assert result.returncode == 0 and "No rule to make target" not in result.stderr, (args, result.stderr)


@pytest.mark.builds_c
@pytest.mark.parametrize("text", blocks("sh"))
def test_sh_blocks_name_commands_that_exist(text, baxter_library):
    for command in commands(text):
        program, args = command[0], command[1:]
        assert shutil.which(program) or program == "linmpc", f"no program {program!r}"
        if program == "linmpc":
            check_linmpc(args)
        elif program == "make":
            check_make(args, baxter_library)


@pytest.mark.parametrize("text", blocks("toml"))
def test_toml_blocks_are_robot_files_or_tables_their_reader_takes(text, tmp_path):
    table = tomllib.loads(text)
    if "name" in table:                            # a whole file: it loads, its MPC builds
        folder = tmp_path / table["name"]
        folder.mkdir()
        (folder / "robot.toml").write_text(text)
        rob = linmpc.load_robot(folder)
        assert rob.n_joints == len(table["joints"]["free"])
        return
    base = linmpc.load_robot(ROBOTS_DIR / "baxter")
    if "mpc" in table:
        check_mpc_keys(base.path, table["mpc"])
    if "tune" in table:
        for method in ("ts", "fs", "ct"):
            tune_ranges(base.with_file_table({**base.table, "tune": table["tune"]}), method)
    if "studies" in table:
        target = linmpc.load_robot(ROBOTS_DIR / "nightcrawler")   # the fragment's joint count
        check_study_tables(target.with_file_table({**target.table, "studies": table["studies"]}))
    if "joints" in table:          # a [joints] fragment: keys the reader takes
        unknown_keys(base.path, "joints", table["joints"], FILE_KEYS["joints"])
    assert set(table) <= {"mpc", "tune", "studies", "joints"}, set(table)


@pytest.mark.parametrize("text", blocks("xml"))
def test_xml_blocks_parse(text):
    ET.fromstring(text)
