"""A compile cache for the generated folders' builds: make runs this file as its $(CC), and a
compile (``-c SOURCE -o OBJECT``) whose preprocessed source, flags and compiler are the same as an
earlier one's copies that object instead of compiling again. Every other call (a link, a
``-shared`` build) runs the compiler as it is.

Why: the libraries of one robot share most of their translation units. Their code shape differs
in a solver, a bound or a method, while the same kernels (the hold, the condensing), the same
solver sources and the same QP data recur in each: a clean `make test` takes 84 CPU-seconds
more without it. This is ccache's preprocessor mode, reduced to what linmpc's
Makefile calls; with ccache installed, CC="ccache cc" still works (it runs inside this).

build.py calls make with CC="<python> <this file>" and the real compiler in LINMPC_CC; the cache
folder is LINMPC_OBJECT_CACHE (build.py: the user cache's ``objects/``), kept under MAX_BYTES by
dropping the least recently used objects. A standalone script: it imports nothing of linmpc, so
it starts in milliseconds. The cache never fails a build: where it cannot be read or written, the
compile runs as it would without it.
"""
from __future__ import annotations

# Only os and sys at start-up: make starts this file once per compile, hundreds of times in a
# build, and subprocess, shlex, tempfile and pathlib would triple its start-up (48 ms -> 17 ms)
import os
import sys

REAL_COMPILER = "LINMPC_CC"
CACHE_FOLDER = "LINMPC_OBJECT_CACHE"
# Bumped when what enters the key changes, so no object from an older key is reused.
KEY_VERSION = "4"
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


def _run(command: list[str], output: str | None = None) -> int:
    """Exit status of ``command``, its standard output into the file ``output`` if given."""
    actions = [] if output is None else [(os.POSIX_SPAWN_OPEN, 1, output,
                                          os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)]
    try:
        pid = os.posix_spawnp(command[0], command, os.environ, file_actions=actions)
    except OSError as err:
        print(f"{command[0]}: {err}", file=sys.stderr)
        return 127
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


def _executable(word: str) -> str | None:
    """The file a word of the compiler's command runs (searched on PATH as the shell would), or
    None where it names no file (an argument such as ``-m64``)."""
    folders = [""] if os.sep in word else os.environ.get("PATH", os.defpath).split(os.pathsep)
    for folder in folders:
        path = os.path.join(folder, word)
        if os.path.isfile(path) and os.access(path, os.X_OK):
            return os.path.realpath(path)
    return None


def _compiler_identity(compiler: list[str]) -> bytes:
    """Each executable of the compiler's command by its real path, size and modification time:
    ccache's default check, one stat where ``cc --version`` would start a process per compile
    (an upgrade replaces the file, and a version string can outlive a patched compiler)."""
    parts = []
    for word in compiler:
        path = _executable(word)
        if path is not None:
            status = os.stat(path)
            parts.append(f"{path}\0{status.st_size}\0{status.st_mtime_ns}")
    return "\0\0".join(parts).encode()


def _key(compiler: list[str], source: str, flags: list[str], scratch: str) -> str | None:
    """The cache key: the compiler (its command and executables), the flags, for flags that
    name this CPU (-march=native and the like, which differ from one CPU to another) the macros
    they predefine, and the preprocessed source (every header it includes, as this compile sees
    it); None if preprocessing fails (the compile then reports the error). ``scratch``: a file
    name the compiler's outputs pass through."""
    import hashlib
    digest = hashlib.sha256()
    digest.update(KEY_VERSION.encode() + b"\0" + "\0".join([*compiler, "", *flags]).encode())
    digest.update(_compiler_identity(compiler) + b"\0")
    commands = [[*compiler, *flags, "-E", source]]
    if any(flag.endswith("=native") for flag in flags):
        commands.insert(0, [*compiler, *flags, "-dM", "-E", "-x", "c", os.devnull])
    for command in commands:
        try:
            if _run(command, scratch) != 0:
                return None
            with open(scratch, "rb") as output:
                part = output.read()
        except OSError:
            return None
        digest.update(len(part).to_bytes(8, "little") + part)
    return digest.hexdigest()


def _copy_atomically(source: str, target: str) -> bool:
    """target becomes source's bytes in one rename, readable by all (a reader never sees half an
    object); False, and nothing left behind, where that cannot be done."""
    folder = os.path.dirname(target) or "."
    temporary = os.path.join(folder, f".{os.path.basename(target)}.{os.getpid()}")
    try:
        os.makedirs(folder, exist_ok=True)
        with open(source, "rb") as data, open(temporary, "xb") as out:
            out.write(data.read())
        os.chmod(temporary, 0o644)
        os.replace(temporary, target)
        return True
    except OSError:
        if os.path.exists(temporary):
            os.unlink(temporary)
        return False


def _prune(folder: str) -> None:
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


def _compiler() -> list[str]:
    """LINMPC_CC, a command line as shlex.join writes it (shlex only where it quoted)."""
    value = os.environ.get(REAL_COMPILER, "cc")
    if any(quote in value for quote in "'\"\\"):
        import shlex
        return shlex.split(value) or ["cc"]
    return value.split() or ["cc"]


def main(args: list[str]) -> int:
    compiler = _compiler()
    folder = os.environ.get(CACHE_FOLDER)
    parsed = _compile_arguments(args) if folder else None
    if parsed is None:                       # a link or a -shared build: the compiler itself
        try:
            os.execvp(compiler[0], [*compiler, *args])
        except OSError as err:
            print(f"{compiler[0]}: {err}", file=sys.stderr)
            return 127
    source, target, flags = parsed
    scratch = f"{target}.{os.getpid()}.key"
    try:
        key = _key(compiler, source, flags, scratch)
    finally:
        if os.path.exists(scratch):
            os.unlink(scratch)
    if key is None:
        return _run([*compiler, *args])
    cached = os.path.join(folder, key[:2], f"{key}.o")
    if os.path.isfile(cached) and _copy_atomically(cached, target):
        try:
            os.utime(cached)          # recently used: kept longest by _prune
        except OSError:
            pass
        return 0
    status = _run([*compiler, *args])
    if status == 0 and _copy_atomically(target, cached):
        _prune(folder)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
