"""The registry of linearization methods, by name, read without building (or importing) them.

A method is one module of codegen/linearization/ with one ``Linearization`` class that carries
everything downstream needs (label, default formulation, what the benchmark times; how figures
draw it is runtime/studies/style.py's).
The built-in ones are named here; ``register`` adds another (a user's, or a test's toy method)
for this process.
"""
from __future__ import annotations

import importlib
import re

from .solvers.base import close_match

# Names a generated C function carries (linmpc_<robot>_<method>_step): C identifiers, short.
METHOD_PATTERN = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
# name -> "module of codegen.linearization:class"
BUILTIN = {"ts": "taylor_series:TaylorSeries", "fs": "fixed_state:FixedState",
           "ct": "coupling_torque:CouplingTorque"}
# Built-in methods a robot generates only when its file asks, with a table [mpc.<method>] (their
# classes' ``opt_in``; named apart so that reading which a robot generates imports no CasADi)
BUILTIN_OPT_IN = {"cartesian": "cartesian_position:CartesianPosition",
                  "ctj": "coupling_torque_joint:CouplingTorqueJointHold"}
_registered: dict[str, type] = {}


def method_names() -> list[str]:
    """Every known method's name: the paper's in its order, the opt-in built-in ones, then
    registered ones."""
    return list(BUILTIN) + list(BUILTIN_OPT_IN) + [name for name in _registered if name not in BUILTIN]


def methods_for(robot) -> list[str]:
    """The methods a robot generates: every known one, less the opt-in ones whose [mpc.<method>]
    table its file does not have."""
    tables = robot.table.get("mpc", {})

    def opt_in(name):
        return name in BUILTIN_OPT_IN or getattr(_registered.get(name), "opt_in", False)

    return [name for name in method_names() if not opt_in(name) or name in tables]


def method_class(name: str) -> type:
    if name in _registered:
        return _registered[name]
    builtin = {**BUILTIN, **BUILTIN_OPT_IN}
    if name not in builtin:
        raise ValueError(f"unknown linearization method {name!r}{close_match(name, method_names())}; "
                         f"known: {', '.join(method_names())}")
    module, cls = builtin[name].split(":")
    return getattr(importlib.import_module(f"{__package__}.linearization.{module}"), cls)


def register(cls: type) -> type:
    """Make a ``Linearization`` subclass known by its ``name`` (usable as a class decorator)."""
    if not METHOD_PATTERN.match(cls.name or ""):
        raise ValueError(f"method name {cls.name!r} must match {METHOD_PATTERN.pattern}")
    if cls.name in BUILTIN or cls.name in BUILTIN_OPT_IN:
        raise ValueError(f"method {cls.name!r} is built in")
    _registered[cls.name] = cls
    return cls
