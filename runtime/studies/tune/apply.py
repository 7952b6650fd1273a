"""Writing tuned weights into a robot file: the [mpc.<method>.weights] snippet and its note, the
method's table replaced in the file's text (comments and the rest of the file kept)."""
from __future__ import annotations

import datetime
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from linmpc.codegen.mpc_settings import WEIGHT_NAMES, mpc_weights
from linmpc.codegen.robot import Robot

from .search import OBJECTIVES, objective_of


def toml_array(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def weights_snippet(method: str, weights: dict[str, np.ndarray], note: str) -> str:
    """A ``[mpc.<method>.weights]`` table with every weight per joint, the note as a comment above."""
    lines = [f"# {line}" for line in note.splitlines()]
    lines.append(f"[mpc.{method}.weights]")
    lines += [f"{name} = {toml_array(weights[name])}" for name in WEIGHT_NAMES if name in weights]
    return "\n".join(lines)


def source_note(result: dict, command: str) -> str:
    label = OBJECTIVES[result["objective"]]
    unit = " s" if result["objective"] == "score" else ""
    before = (f"; the file's weights {objective_of(result, 'file'):.4g}{unit}" if objective_of(result, "file") is not None
              else "")
    return (f"Tuned by `{command}` on {datetime.date.today().isoformat()}: {label} "
            f"{objective_of(result, 'best'):.4g}{unit}{before};\n"
            f"best of {result['trials']} trials (Optuna TPE, seed {result['seed']}) of study "
            f"'{result['study_name']}' in {result['storage'] or 'memory'}.")


_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\s]+?)\s*\]\s*(#.*)?$")


def replace_method_weights(text: str, method: str, snippet: str) -> str:
    """The robot file's text with its ``[mpc.<method>.weights]`` table (and a comment right above
    it written by an earlier --apply) replaced by ``snippet``, or the snippet appended."""
    lines = text.splitlines()
    target = f"mpc.{method}.weights"
    start = next((i for i, line in enumerate(lines)
                  if (m := _HEADER.match(line)) and m.group(1).replace(" ", "") == target), None)
    if start is None:
        return text.rstrip("\n") + "\n\n" + snippet + "\n"
    end = next((i for i in range(start + 1, len(lines)) if _HEADER.match(lines[i])), len(lines))
    while end > start + 1 and (not lines[end - 1].strip() or lines[end - 1].lstrip().startswith("#")):
        end -= 1     # comments and blank lines at the table's end belong to what follows
    first = start
    if first > 0 and lines[first - 1].startswith("# Tuned by `linmpc tune"):
        first -= 1
    elif first > 1 and lines[first - 2].startswith("# Tuned by `linmpc tune"):
        first -= 2
    return "\n".join(lines[:first] + snippet.splitlines() + lines[end:]) + "\n"


def apply_weights(robot: Robot, method: str, weights: dict[str, np.ndarray], note: str) -> Path:
    """Writes the weights into the robot file as ``[mpc.<method>.weights]`` with the note, after
    checking that the new file loads and gives these weights; atomically (a temporary file renamed
    over the old), so the file is never half-written."""
    path = Path(robot.path)
    text = replace_method_weights(path.read_text(), method, weights_snippet(method, weights, note))
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=".robot.", suffix=".toml")
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
        written = Robot(Path(temporary))
        got = mpc_weights(written, method)
        if any(not np.array_equal(got[name], weights[name]) for name in weights):
            raise RuntimeError(f"{path}: the rewritten file gives other {method} weights than the tuned "
                               "ones; left unchanged")
        os.chmod(temporary, path.stat().st_mode & 0o777)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path
