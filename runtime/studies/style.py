"""How every figure and table names and draws a method: what its Linearization class says
(label, colour, line style), or a run-time baseline's class (runtime/nmpc.py ``BASELINES``),
read through these mappings by method name."""
from __future__ import annotations

from collections.abc import Mapping

from linmpc.codegen.methods import method_class, method_names

from ..nmpc import BASELINES


class _ByMethod(Mapping):
    """method name -> a value derived from the method's class (registered methods included)."""

    def __init__(self, value):
        self._value = value

    def __getitem__(self, method: str):
        if method in BASELINES:
            return self._value(BASELINES[method])
        try:
            return self._value(method_class(method))
        except ValueError:
            raise KeyError(method) from None

    def __iter__(self):
        return iter(method_names() + list(BASELINES))

    def __len__(self):
        return len(method_names()) + len(BASELINES)


METHOD_COLORS = _ByMethod(lambda cls: cls.color)           # the same in every figure
METHOD_LINESTYLES = _ByMethod(lambda cls: cls.linestyle)
METHOD_NAMES = _ByMethod(lambda cls: cls.label)             # the linearization (accuracy)
# the controller (closed loop); a baseline that is no linearization names itself
METHOD_LABELS = _ByMethod(lambda cls: getattr(cls, "controller_label", f"{cls.label}-MPC"))
