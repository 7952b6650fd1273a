"""The robot file's [studies] tables (runtime/studies/study_settings.py): what each study takes
from the robot, read and checked with errors that name the file and key; robots without a table
get the generic settings; linmpc's code names no robot."""
import ast
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import linmpc
from linmpc.codegen.robot_file import REPO_ROOT, ROBOTS_DIR, RobotFileError, available_robots
from linmpc.runtime.studies.steps import duration_for, step_tests
from linmpc.runtime.studies.study_settings import (GENERIC_PAYLOAD, STUDIES, check_study_tables,
                                                   payload_settings, pose_settings, robots_for,
                                                   step_settings)


def _robot_with(tmp_path, text: str, name: str = "baxter"):
    folder = tmp_path / name
    shutil.copytree(ROBOTS_DIR / name, folder)
    path = folder / "robot.toml"
    original = path.read_text()
    # the tables replace the robot's own [studies] (the file's last tables)
    head = original[:original.index("\n[studies]")] if "\n[studies]" in original else original
    path.write_text(head + "\n" + text)
    return linmpc.load_robot(path)


def test_every_robot_files_study_tables_read():
    for name in available_robots():
        check_study_tables(linmpc.load_robot(name))


def test_the_step_tests_come_from_the_file_in_degrees():
    rob = linmpc.load_robot("baxter")
    tests = step_tests(rob)
    assert len(tests) == 4 and tests[0].note == "paper Fig. 4"
    np.testing.assert_allclose(tests[0].start, np.deg2rad([0.0, -50.0, 50.0]))
    np.testing.assert_allclose(tests[0].goal, np.deg2rad([20.0, -30.0, 70.0]))
    assert duration_for(rob) == 1.0
    # baxter7's first test starts at baxter's start with its locked angles (rad in baxter's file)
    b7 = linmpc.load_robot("baxter7")
    np.testing.assert_allclose(step_tests(b7)[0].start, b7.q_start, atol=1e-8)
    assert step_settings(b7).compare_with == "baxter"


def test_a_robot_without_tables_gets_the_generic_settings():
    rob = linmpc.load_robot("panda")
    tests = step_tests(rob)
    assert [t.note for t in tests] == ["out", "back", "mixed, the other way", "wider: 30 deg"]
    np.testing.assert_allclose(tests[0].start, rob.q_start)
    assert duration_for(rob) == 1.5
    assert payload_settings(rob) == GENERIC_PAYLOAD and pose_settings(rob) is None
    assert step_settings(rob).table_i == {} and step_settings(rob).claims == {}


def test_own_step_tests_and_payload_in_a_copied_file(tmp_path):
    rob = _robot_with(tmp_path, """
[studies]
default = ["steps"]
[studies.steps]
duration_s = 0.5
tests = [{ start_deg = [0.0, -50.0, 50.0], goal_deg = [5.0, -45.0, 55.0], note = "small" }]
[studies.payload]
mass_kg = 0.25
com_m = [0.0, 0.0, 0.02]
goal_a_deg = 5.0
goal_b_deg = -5.0
before_s = 0.5
after_s = 0.5
""")
    assert [t.note for t in step_tests(rob)] == ["small"] and duration_for(rob) == 0.5
    assert payload_settings(rob).mass_kg == 0.25 and payload_settings(rob).com_m == (0.0, 0.0, 0.02)


@pytest.mark.parametrize("tables,message", [
    ("[studies]\ndefualt = []", r"\[studies\] has no key 'defualt' \(did you mean 'default'\?\)"),
    ("[studies]\ndefault = [\"stepz\"]", r"\[studies\] default names no study 'stepz' \(did you mean 'steps'\?\)"),
    ("[studies.steps]\ntests = [{ start_deg = [0.0, 1.0], goal_deg = [1.0, 2.0, 3.0], note = \"x\" }]",
     r"\[studies.steps.tests\[0\]\] start_deg needs 3 values, got 2"),
    ("[studies.steps]\ntests = [{ start_deg = [0.0, 1.0, 2.0], goal_deg = [1.0, 2.0, 3.0] }]",
     r"\[studies.steps.tests\[0\]\] note must be a non-empty string"),
    ("[studies.steps]\nduration_s = -1.0", r"\[studies.steps\] duration_s must be positive, got -1.0"),
    ("[studies.steps]\ncompare_with = \"nosuch\"", r"compare_with names no robot folder: 'nosuch'"),
    ("[studies.steps.table_i]\nts = { rise_s = [0.1, 0.1] }", r"\[studies.steps.table_i.ts\] rise_s needs 3 values"),
    ("[studies.steps.table_i]\nxs = { rise_s = [0.1, 0.1, 0.1] }", r"\[studies.steps.table_i\] has no key 'xs'"),
    ("[studies.steps.table_i]\nts = { rise_s = [0.1, 0.1, 0.1], overshoot_pct = [0.0, 1.0, 2.0] }",
     r"\[studies.steps.table_i.ts\] settle_s is missing"),
    ("[studies.steps.table_i]\nts = { rise_s = [0.1, 0.0, 0.1], settle_s = [0.2, 0.2, 0.2], overshoot_pct = [0.0, 1.0, 2.0] }",
     r"\[studies.steps.table_i.ts\] rise_s must be > 0, got \[0.1, 0.0, 0.1\]"),
    ("[studies.steps.claims]\nfs = { final_error_deg = 30.0 }", r"\[studies.steps.claims.fs\] has no key 'final_error_deg'"),
    ("[studies.payload]\nmass_kg = 0.0", r"\[studies.payload\] mass_kg must be positive, got 0.0"),
    ("[studies.payload]\nmass_kg = 1.0", r"\[studies.payload\] com_m is missing"),
    ("[studies.payload]\nmass_kg = 1.0\ncom_m = [0.0, \"x\", 0.0]", r"\[studies.payload\] com_m must be a list of finite numbers"),
    ("[studies.poses]\nframe = \"right_hand\"\nposes = [{ name = \"a\", position_m = [0.5, 0.0, 0.3], rpy_deg = [0.0, 0.0, 0.0] }]",
     r"\[studies.poses\] poses needs at least two poses to move between, got 1"),
])
def test_bad_study_tables_are_refused_with_the_file_and_key(tmp_path, tables, message):
    rob = _robot_with(tmp_path, tables)        # the robot loads: no study table shapes the model
    with pytest.raises(RobotFileError, match=message) as err:
        check_study_tables(rob)
    assert str(rob.path) in str(err.value)


def test_the_studies_take_the_robots_whose_file_names_them():
    assert robots_for("steps") == ("baxter", "baxter7", "nightcrawler")
    assert robots_for("poses") == ("baxter7",) and robots_for("robustness") == ("baxter",)
    for study in STUDIES:
        for name in robots_for(study):
            assert study in linmpc.load_robot(name).table["studies"]["default"]
    with pytest.raises(ValueError, match="unknown study 'stepz'"):
        robots_for("stepz")


def _string_constants(path: Path):
    """Every string in a module's code (docstrings and f-string parts included), with its line."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.lineno, node.value


def test_no_robot_is_named_in_linmpcs_code():
    """A robot is entirely its folder: no string in codegen/ or runtime/ (docstrings included)
    names a robot folder, so a user's arm called "baxter" gets no other arm's studies."""
    names = re.compile(r"\b(" + "|".join(map(re.escape, available_robots())) + r")\b")
    found = [f"{path.relative_to(REPO_ROOT)}:{line}: {text[:60]!r}"
             for folder in ("codegen", "runtime") for path in sorted((REPO_ROOT / folder).rglob("*.py"))
             for line, text in _string_constants(path) if names.search(text)]
    assert not found, "\n".join(found)
