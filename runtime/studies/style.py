"""How every figure and table names and draws a method: its label from its Linearization class
(or a run-time baseline's class, runtime/nmpc.py ``BASELINES``), its colour and line style from
``PLOT_STYLES`` here (a method it does not name: its class's own ``color`` and ``linestyle``, else
grey), read through these mappings by method name. Plot styles live here, not in codegen, so that
restyling a figure leaves every generated library valid."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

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


# method -> (matplotlib colour, line style on top of it for grey print), the same in every figure
PLOT_STYLES = {"ts": ("tab:blue", "-"), "fs": ("tab:orange", "--"), "ct": ("tab:green", "-."),
               "ctj": ("tab:olive", ":"), "cartesian": ("tab:red", (0, (3, 1, 1, 1)))}


def _plot_style(cls) -> tuple:
    return PLOT_STYLES.get(cls.name) or (getattr(cls, "color", "tab:gray"),
                                         getattr(cls, "linestyle", "-"))


METHOD_COLORS = _ByMethod(lambda cls: _plot_style(cls)[0])
METHOD_LINESTYLES = _ByMethod(lambda cls: _plot_style(cls)[1])
METHOD_NAMES = _ByMethod(lambda cls: cls.label)             # the linearization (accuracy)
# the controller (closed loop); a baseline that is no linearization names itself
METHOD_LABELS = _ByMethod(lambda cls: getattr(cls, "controller_label", f"{cls.label}-MPC"))


def pyplot():
    """matplotlib's pyplot on the Agg backend: figures go to files, no display is needed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path) -> None:
    """The figure laid out, written as a PNG at ``path`` (its folder made) and closed."""
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    pyplot().close(fig)
