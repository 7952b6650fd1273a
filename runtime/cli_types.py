"""Click parameter types and the progress stream shared by the ``linmpc`` commands (kept apart
from cli.py so that a command module can be imported on its own)."""
from __future__ import annotations

import math

import click

from linmpc.codegen.robot import RobotFileError, load_robot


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


def progress(line: str) -> None:
    """Progress, logs and "wrote FILE" go to stderr: stdout carries only results (tables), so
    `linmpc steps ROBOT > table.md` keeps the table alone."""
    click.echo(line, err=True)


ROBOT = RobotType()
FINITE = FiniteFloat()
POSITIVE = FiniteFloat(positive=True)
