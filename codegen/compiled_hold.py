"""The zero-order hold as its own C file, compiled at -O3 apart from the large scalar files.

The hold (``discretization.zoh_function``) is a few kilobytes of loops over dense products; the
QP data around it are up to ~10^6 lines of scalar code that only -O1 compiles in reasonable time
(-O3: 130-145 s per 7-DoF TS or FS file against 7-11 s). Compiled with them, the hold runs at -O1
speed: 34 us for 7-DoF Baxter against 14 us at -O3 (dense loops; measured in one run).

So the QP data call the hold as a CasADi ``external``: CasADi emits a call to its symbol, and the
generated folder compiles the hold's own file (CasADi's code of the same Function) at -O3. To
build the graph, CasADi needs the compiled function: it is compiled once per (size, dt,
squarings) into the user cache. The symbol carries the robot's library prefix, like every other
symbol of its library, and a digest of its C, so two holds never share a name.

CasADi cannot differentiate through an external; nothing does (methods differentiate the
continuous model, before the hold).
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from .build import BuildError, compiler
from .discretization import zoh_function
from .paths import user_cache_dir

HOLD_FLAGS = ("-O3", "-fPIC", "-shared")
_PLACEHOLDER = "linmpc_hold"


def _source(function: ca.Function, name: str) -> tuple[str, str]:
    """(C, header) of the Function under the C name ``name``."""
    renamed = ca.Function(name, function.mx_in(), function.call(function.mx_in()),
                          function.name_in(), function.name_out())
    generator = ca.CodeGenerator(f"{name}.c", {"prefix": name, "with_header": True})
    generator.add(renamed)
    with tempfile.TemporaryDirectory() as tmp:
        generator.generate(tmp + os.sep)
        return (Path(tmp, f"{name}.c").read_text(), Path(tmp, f"{name}.h").read_text())


def hold_name(prefix: str, function: ca.Function) -> str:
    """``<prefix>_hold_<digest of its C>``."""
    code, _ = _source(function, _PLACEHOLDER)
    return f"{prefix}_hold_{hashlib.sha256(code.encode()).hexdigest()[:12]}"


def hold_folder(name: str) -> Path:
    return user_cache_dir() / "holds" / name


def compiled_hold(prefix: str, n_states: int, n_columns: int, dt: float,
                  squarings: int) -> ca.Function:
    """The hold of ``zoh_function`` as an external of its compiled C (compiled once, cached)."""
    function = zoh_function(n_states, n_columns, dt, squarings)
    name = hold_name(prefix, function)
    folder = hold_folder(name)
    library = folder / f"lib{name}.so"
    if not library.is_file():
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{name}."))
        try:
            code, header = _source(function, name)
            (tmp / f"{name}.c").write_text(code)
            (tmp / f"{name}.h").write_text(header)
            result = subprocess.run([compiler(), *HOLD_FLAGS, f"{name}.c", "-o", library.name, "-lm"],
                                    cwd=tmp, capture_output=True, text=True)
            if result.returncode != 0:
                raise BuildError(f"compiling the hold {name} failed:\n{result.stderr[-2000:]}")
            try:
                os.rename(tmp, folder)        # atomic; another process may have got there first
            except OSError:
                if not library.is_file():
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return ca.external(name, str(library))


def holds_called(functions, prefix: str) -> list[str]:
    """The compiled holds these Functions call, by C name."""
    pattern = re.compile(rf"^{re.escape(prefix)}_hold_[0-9a-f]{{12}}$")
    names = {f.name() for function in functions for f in function.find_functions()
             if f.is_a("External") and pattern.match(f.name())}
    return sorted(names)


def copy_hold(name: str, folder: Path) -> None:
    """The hold's C and header into a generated folder's casadi/ directory."""
    source = hold_folder(name)
    for suffix in (".c", ".h"):
        path = source / f"{name}{suffix}"
        if not path.is_file():
            raise BuildError(f"the compiled hold {name} lost its source {path} (user cache "
                             "cleared while generating?); generate again")
        (Path(folder) / path.name).write_text(path.read_text())
