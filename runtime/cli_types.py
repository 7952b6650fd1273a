"""Click parameter types and the progress stream shared by the ``linmpc`` commands (kept apart
from cli.py so that a command module can be imported on its own)."""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Callable

import click

from linmpc.codegen.methods import method_names
from linmpc.codegen.robot import load_robot
from linmpc.codegen.robot_file import RobotFileError

from .studies.output import write_json


class RobotType(click.ParamType):
    """A robot name (folder under robots/) or a path to a robot folder or robot.toml."""

    name = "ROBOT"

    def convert(self, value, param, ctx):
        if not isinstance(value, str):
            return value
        try:
            return load_robot(value)
        except RobotFileError as err:
            self.fail(str(err), param, ctx)


class FiniteFloat(click.ParamType):
    """A finite number (click's FloatRange lets nan and inf through), optionally > 0."""

    def __init__(self, positive: bool = False):
        self.positive = positive
        self.name = "POSITIVE_FLOAT" if positive else "FLOAT"

    def convert(self, value, param, ctx):
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not finite", param, ctx)
        if self.positive and number <= 0:
            self.fail(f"{value!r} must be positive", param, ctx)
        return number


def parse_methods(text: str, allowed, offered: str = "choose from") -> list[str]:
    """Comma-separated method names, each one of ``allowed``; a usage error lists them."""
    methods = [m.strip() for m in text.split(",") if m.strip()]
    unknown = [m for m in methods if m not in allowed]
    if unknown or not methods:
        raise click.BadParameter(f"unknown method(s) {', '.join(unknown) or '(none)'}; "
                                 f"{offered} {', '.join(allowed)}", param_hint="'--methods'")
    return methods


def methods_option(command):
    """--methods: the generated methods a study runs (default TS, FS and CT)."""
    return click.option("--methods", default="ts,fs,ct", show_default=True, help="Comma-separated methods.",
                        callback=lambda ctx, param, value: parse_methods(value, method_names()))(command)


def progress(line: str) -> None:
    """Progress, logs and "wrote FILE" go to stderr: stdout carries only results (tables), so
    `linmpc steps ROBOT > table.md` keeps the table alone."""
    click.echo(line, err=True)


class ProgressBar:
    """A count of done items on stderr: tqdm's bar on a terminal; in a log (stderr not a
    terminal), one line per update, so the file holds no redraws. ``enabled`` False: silent."""

    def __init__(self, total: int, description: str, unit: str, enabled: bool = True, leave: bool = True):
        self.total, self.description, self.unit, self.done = total, description, unit, 0
        self.enabled = enabled
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=description, unit=unit, leave=leave)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()

    def update(self, count: int = 1, **postfix) -> None:
        self.done += count
        if self.bar is not None:
            self.bar.update(count)
            if postfix:
                self.bar.set_postfix(**postfix)
        elif self.enabled:
            extra = "".join(f", {key} {value}" for key, value in postfix.items())
            progress(f"[{self.description}] {self.done}/{self.total} {self.unit}s{extra}")


OUTPUT_FILE = click.Path(dir_okay=False, path_type=Path)


def json_option(help: str):
    """``--json FILE`` (``json_file``): where a command writes its results as JSON."""
    return click.option("--json", "json_file", type=OUTPUT_FILE, help=help)


def plot_option(help: str):
    """``--plot FILE`` (``plot_file``): where a command draws its figure (PNG)."""
    return click.option("--plot", "plot_file", type=OUTPUT_FILE, help=help)


def write_outputs(result: dict, json_file: Path | None = None, plot_file: Path | None = None,
                  draw: Callable[[Path], object] | None = None) -> None:
    """The JSON and the figure a command was asked for, each file it wrote said on stderr.
    ``draw(path)`` draws the figure at path; a figure with others beside it returns their paths
    (one path or a list)."""
    if json_file:
        write_json(json_file, result)
        progress(f"wrote {json_file}")
    if plot_file:
        beside = draw(plot_file) or []
        beside = [beside] if isinstance(beside, (str, Path)) else list(beside)
        progress(f"wrote {', '.join(map(str, [plot_file, *beside]))}")


ROBOT = RobotType()
FINITE = FiniteFloat()
POSITIVE = FiniteFloat(positive=True)
