"""Where linmpc writes: in a checkout, beside the code (generated/, build/); installed from a
wheel, under the user's cache (``$XDG_CACHE_HOME/linmpc``, default ``~/.cache/linmpc``), never
into site-packages. ``LINMPC_GENERATED_DIR`` names the generated folders' parent explicitly.
Nothing here imports CasADi or jinja2: the runtime reads generated folders through it."""
from __future__ import annotations

import os
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent.parent
CODEGEN_DIR = Path(__file__).resolve().parent
TEMPLATES_DIR = CODEGEN_DIR / "templates"      # the generated folder's jinja2 templates
# A checkout has the project file beside the codegen/ folder; an installed package does not.
CHECKOUT = PACKAGE_ROOT if (PACKAGE_ROOT / "pyproject.toml").is_file() else None


# What a generated folder records of itself (written last, by codegen/generate.py).
MANIFEST = "manifest.json"
MANIFEST_FORMAT = 2


def user_cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "linmpc"


def generated_dir() -> Path:
    """The parent of the generated robot folders."""
    given = os.environ.get("LINMPC_GENERATED_DIR")
    if given:
        return Path(given)
    return CHECKOUT / "generated" if CHECKOUT else user_cache_dir() / "generated"


def work_dir(name: str) -> Path:
    """A scratch folder that is kept between runs (the benchmark's libraries)."""
    return CHECKOUT / "build" / name if CHECKOUT else user_cache_dir() / name
