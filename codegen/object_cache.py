"""A compile cache for the generated folders' builds: make runs this file as its $(CC), and a
compile (``-c SOURCE -o OBJECT``) whose preprocessed source, flags and compiler are the same as an
earlier one's copies that object instead of compiling again. Every other call (a link, a
``-shared`` build) runs the compiler as it is.

Why: the libraries of one robot share most of their translation units. Their code shape differs
in a solver, a bound or a method, while the same kernel (7-DoF Baxter's condensing: 12-18 s at
-O3), the same solver sources and the same QP data recur in each; a clean `make test` compiled the
same condensing kernel six times. This is ccache's preprocessor mode, reduced to what linmpc's
Makefile calls; with ccache installed, CC="ccache cc" still works (it runs inside this).

build.py calls make with CC="<python> <this file>" and the real compiler in LINMPC_CC; the cache
folder is LINMPC_OBJECT_CACHE (build.py: the user cache's ``objects/``), kept under MAX_BYTES by
dropping the least recently used objects. A standalone script: it imports nothing of linmpc, so
it starts in milliseconds. The cache never fails a build: where it cannot be read or written, the
compile runs as it would without it.
"""
from __future__ import annotations

import hashlib
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

REAL_COMPILER = "LINMPC_CC"
CACHE_FOLDER = "LINMPC_OBJECT_CACHE"
# Bumped when what enters the key changes, so no object from an older key is reused.
KEY_VERSION = "2"
MAX_BYTES = 2 * 1024 ** 3


def _compile_arguments(args: list[str]) -> tuple[str, str, list[str]] | None:
    """(source, object, the other flags) of a plain ``-c SOURCE -o OBJECT`` compile, else None."""
    if "-c" not in args or args.count("-o") != 1:
        return None
    out = args[args.index("-o") + 1]
    sources = [a for a in args if a.endswith(".c") and not a.startswith("-")]
    if len(sources) != 1 or not out.endswith(".o"):
        return None
    flags = [a for i, a in enumerate(args) if a not in ("-c", sources[0]) and a != "-o"
             and not (i > 0 and args[i - 1] == "-o")]
    return sources[0], out, flags


def _key(compiler: list[str], source: str, flags: list[str]) -> str | None:
    """The cache key: the compiler and its version, the flags, the macros they predefine (which
    name the target's instruction set: -march=native differs from one CPU to another) and the
    preprocessed source (every header it includes, as this compile sees it); None if
    preprocessing fails (the compile then reports the error)."""
    version = subprocess.run([*compiler, "--version"], capture_output=True)
    target = subprocess.run([*compiler, *flags, "-dM", "-E", "-x", "c", os.devnull], capture_output=True)
    preprocessed = subprocess.run([*compiler, *flags, "-E", source], capture_output=True)
    if version.returncode or target.returncode or preprocessed.returncode:
        return None
    digest = hashlib.sha256()
    for part in (KEY_VERSION.encode(), version.stdout, shlex.join(compiler).encode(),
                 shlex.join(flags).encode(), target.stdout, preprocessed.stdout):
        digest.update(len(part).to_bytes(8, "little") + part)
    return digest.hexdigest()


def _copy_atomically(source: Path, target: Path) -> bool:
    """target becomes source's bytes in one rename, readable by all (a reader never sees half an
    object); False, and nothing left behind, where that cannot be done."""
    temporary = None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
        with os.fdopen(handle, "wb") as out:
            out.write(source.read_bytes())
        os.chmod(temporary, 0o644)
        os.replace(temporary, target)
        return True
    except OSError:
        if temporary is not None and os.path.exists(temporary):
            os.unlink(temporary)
        return False


def _prune(folder: Path) -> None:
    """The least recently used objects dropped until the folder holds at most MAX_BYTES."""
    try:
        entries = [(entry.stat().st_mtime, entry.stat().st_size, entry.path)
                   for sub in os.scandir(folder) if sub.is_dir()
                   for entry in os.scandir(sub.path) if entry.name.endswith(".o")]
        total = sum(size for _, size, _ in entries)
        for _, size, path in sorted(entries):
            if total <= MAX_BYTES:
                break
            os.unlink(path)
            total -= size
    except OSError:      # another process pruned it first, or the folder is not ours to change
        pass


def main(args: list[str]) -> int:
    compiler = shlex.split(os.environ.get(REAL_COMPILER, "cc")) or ["cc"]
    folder = os.environ.get(CACHE_FOLDER)
    parsed = _compile_arguments(args)
    key = _key(compiler, parsed[0], parsed[2]) if folder and parsed else None
    if key is None:
        return subprocess.run([*compiler, *args]).returncode
    cached = Path(folder) / key[:2] / f"{key}.o"
    if cached.is_file() and _copy_atomically(cached, Path(parsed[1])):
        try:
            os.utime(cached)          # recently used: kept longest by _prune
        except OSError:
            pass
        return 0
    status = subprocess.run([*compiler, *args]).returncode
    if status == 0 and _copy_atomically(Path(parsed[1]), cached):
        _prune(Path(folder))
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
