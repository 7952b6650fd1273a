"""Kernels: Functions of dense matrix loops, each compiled at -O3 in a C file of its own.

The QP data are up to ~10^6 lines of scalar code (the linearization's SX) that only -O1 compiles
in reasonable time (-O3 takes over ten times as long). The loops of matrix products around them,
compiled in the same file, would then run at -O1 speed, well behind -O3's vectorized loops. So
those loops are kernels: the
QP data call each as a CasADi ``external``, CasADi emits a call to its symbol, and the generated
folder compiles the kernel's own file (CasADi's code of the same Function) at -O3
(KERNEL_OPTFLAGS). The kernels are the hold (``linearization.base``) and, for condensed blocks
larger than ``mpc.KERNEL_BLOCK_INSTRUCTIONS``, the condensing (``mpc``).

To build the graph, CasADi needs the compiled function: each kernel is compiled once into the
user cache, at -O1 (it serves CasADi's evaluation, the graph and the test oracle; without
fast-math, -O1 and -O3 compute the same operations in the same order, so the same numbers, and
-O1 compiles a large condensing many times faster). Its symbol carries the robot's library
prefix, like every other symbol of the library, its name and a digest of its C, so two kernels
never share a symbol.

CasADi cannot differentiate through an external; nothing does (methods differentiate the
continuous model, before the hold, and the QP's matrices are placed, not differentiated).

Inside a kernel, CasADi emits an MX matrix product as a generic loop through memory whose output
may alias its operands, so every multiply-add waits on the store of the one before. The small
products therefore go through ``straight_line``: a call of a scalar (SX) Function of the
operands' sparsity, which CasADi emits once as straight-line code with its operands in registers.
The large dense ones go through a product in register tiles (templates/kernel_dense_product.c.j2)
that replaces CasADi's in each kernel's C and adds the same terms in the same order.
"""
from __future__ import annotations

import functools
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import jinja2

from .build import BuildError, compiler
from .c_api import instruction_sets
from .paths import user_cache_dir
from .paths import TEMPLATES_DIR

CACHE_FLAGS = ("-O1", "-fno-thread-jumps", "-fPIC", "-shared")   # -fno-thread-jumps: see Makefile.j2
_DIGEST = 12


_STRAIGHT_LINE: dict[tuple, ca.Function] = {}


def straight_line(name: str, build, *operands):
    """``build(*operands)``; for MX operands as a call of an SX Function of their sparsity (one
    Function per name and sparsity, shared by every call), so the kernel's C computes it in
    straight-line scalar code, its operands in registers."""
    if not all(isinstance(operand, ca.MX) for operand in operands):
        return build(*operands)
    key = (name,) + tuple(operand.sparsity().serialize() for operand in operands)
    if key not in _STRAIGHT_LINE:
        symbols = [ca.SX.sym(f"x{i}", operand.sparsity()) for i, operand in enumerate(operands)]
        digest = hashlib.sha256(repr(key).encode()).hexdigest()[:_DIGEST]
        _STRAIGHT_LINE[key] = ca.Function(f"{name}_{digest}", symbols, [build(*symbols)])
    return _STRAIGHT_LINE[key](*operands)


def times(x, y):
    """x @ y, in straight-line code for MX operands."""
    return straight_line("times", lambda p, q: p @ q, x, y)


# CasADi's dense product, as its code generator defines it; the tiled product takes its name and
# calls it, renamed, for the operands it does not tile.
CASADI_DENSE_PRODUCT = ("void casadi_mtimes_dense(const casadi_real* x, casadi_int nrow_x, casadi_int ncol_x,\n"
                        "    const casadi_real* y, casadi_int ncol_y, casadi_real* z, casadi_int tr) {\n")
# Tiles of z of 4 columns beat 2 to 8 columns on the 40-state hold (measured with scalar tiles).
# Since the columns left over take a narrower tile (not CasADi's loop), tiling from 8 rows beats
# CasADi's loop that the compiler unrolls (from 17 rows before): Nightcrawler's 12-state hold
# 2-3 us faster a step in the AVX2 build, 1-3 us in the portable one; baxter7's 14-state one
# about 1 us in both. The rows left below the vectors take a vector overlapping the rows above,
# so a tiled x has at least a vector of rows (the widest, 4).
TILE_COLUMNS, TILED_MIN_ROWS = 4, 8


def with_tiled_products(code: str) -> str:
    """A kernel's C with its dense products in register tiles (the same numbers)."""
    if "casadi_mtimes_dense(" not in code:
        return code
    found = code.count(CASADI_DENSE_PRODUCT)
    end = code.find("\n}\n", code.find(CASADI_DENSE_PRODUCT))
    if found != 1 or end < 0:
        raise BuildError(f"CasADi {ca.__version__}'s code calls casadi_mtimes_dense but holds "
                         f"{found} definitions of it as linmpc's tiled product expects "
                         "(codegen/compiled_kernel.py, CASADI_DENSE_PRODUCT)")
    start, end = code.index(CASADI_DENSE_PRODUCT), end + 3
    loop = "static " + code[start:end].replace("casadi_mtimes_dense(", "casadi_mtimes_dense_loop(", 1)
    return code[:start] + loop + "\n" + _tiled_product() + code[end:]


@functools.cache
def _templates() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES_DIR), undefined=jinja2.StrictUndefined,
                              trim_blocks=True, lstrip_blocks=True)


@functools.cache
def _tiled_product() -> str:
    return _templates().get_template("kernel_dense_product.c.j2").render(columns=TILE_COLUMNS,
                                                                         min_rows=TILED_MIN_ROWS)


def _source(function: ca.Function, name: str) -> tuple[str, str]:
    """(C, header) of the Function under the C name ``name``, its dense products tiled."""
    symbols = function.mx_in()
    renamed = ca.Function(name, symbols, function.call(symbols), function.name_in(),
                          function.name_out())
    generator = ca.CodeGenerator(f"{name}.c", {"prefix": name, "with_header": True})
    generator.add(renamed)
    with tempfile.TemporaryDirectory() as tmp:
        generator.generate(tmp + os.sep)
        return (with_tiled_products(Path(tmp, f"{name}.c").read_text()),
                Path(tmp, f"{name}.h").read_text())


def kernel_name(prefix: str, function: ca.Function) -> str:
    """``<prefix>_kernel_<function name>_<digest of its C>``."""
    code, _ = _source(function, "kernel")
    return f"{prefix}_kernel_{function.name()}_{hashlib.sha256(code.encode()).hexdigest()[:_DIGEST]}"


def kernel_folder(name: str) -> Path:
    return user_cache_dir() / "kernels" / name


def compiled_kernel(prefix: str, function: ca.Function) -> ca.Function:
    """``function`` (an MX Function) as an external of its compiled C (compiled once, cached)."""
    name = kernel_name(prefix, function)
    folder = kernel_folder(name)
    library = folder / f"lib{name}.so"
    if not library.is_file():
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{name}."))
        try:
            code, header = _source(function, name)
            (tmp / f"{name}.c").write_text(code)
            (tmp / f"{name}.h").write_text(header)
            result = subprocess.run([*compiler(), *CACHE_FLAGS, f"{name}.c", "-o", library.name, "-lm"],
                                    cwd=tmp, capture_output=True, text=True)
            if result.returncode != 0:
                raise BuildError(f"compiling the kernel {name} failed:\n{result.stderr[-2000:]}")
            try:
                os.rename(tmp, folder)        # atomic; another process may have got there first
            except OSError:
                if not library.is_file():
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return ca.external(name, str(library))


def kernels_called(functions, prefix: str) -> list[str]:
    """The kernels these Functions call, by C name."""
    pattern = re.compile(rf"^{re.escape(prefix)}_kernel_\w+_[0-9a-f]{{{_DIGEST}}}$")
    return sorted({f.name() for function in functions for f in function.find_functions()
                   if f.is_a("External") and pattern.match(f.name())})


def copy_kernel(name: str, folder: Path, isa_now: str) -> list[str]:
    """The kernel into a generated folder's casadi/ directory, built once per instruction set
    (c_api.INSTRUCTION_SETS): ``<name>_<isa>.c``, the kernel's C under that name (compiled for
    that instruction set), and ``<name>.c``, the kernel the QP data call, which calls the build
    of the instruction set in ``isa_now`` (the library's thread-local one of the running step).
    Returns the C files' names, without ``.c``."""
    source = kernel_folder(name)
    code, header = (source / f"{name}{suffix}" for suffix in (".c", ".h"))
    for path in (code, header):
        if not path.is_file():
            raise BuildError(f"the compiled kernel {name} lost its source {path} (user cache "
                             "cleared while generating?); generate again")
    code, header = code.read_text(), header.read_text()
    folder = Path(folder)
    written = [name]
    (folder / f"{name}.h").write_text(header)
    for isa in instruction_sets():
        variant = f"{name}_{isa['suffix']}"
        # the name is a token of its own (a digest ends it), so this renames the kernel alone
        (folder / f"{variant}.h").write_text(header.replace(name, variant))
        (folder / f"{variant}.c").write_text(_templates().get_template("kernel_isa.c.j2").render(
            name=name, variant=variant, isa=isa, code=code.replace(name, variant)))
        written.append(variant)
    (folder / f"{name}.c").write_text(_templates().get_template("kernel_dispatch.c.j2").render(
        name=name, isa_now=isa_now, instruction_sets=instruction_sets()))
    return written
