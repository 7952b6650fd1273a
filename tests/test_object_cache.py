"""The compile cache (codegen/object_cache.py) that make runs as $(CC) for build.py: a compile
whose preprocessed source, flags and compiler match an earlier one's reuses its object; any change
in an included header or a flag compiles again; a failed compile is reported and not kept; links
pass through."""
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from linmpc.codegen import object_cache
from linmpc.codegen.build import object_cache_dir

pytestmark = pytest.mark.builds_c

LAUNCHER = [sys.executable, object_cache.__file__]


def compile_in(folder: Path, cache: Path, *args, cc="cc"):
    env = {**os.environ, object_cache.REAL_COMPILER: cc, object_cache.CACHE_FOLDER: str(cache)}
    return subprocess.run([*LAUNCHER, *args], cwd=folder, env=env, capture_output=True, text=True)


def source_folder(root: Path, name: str, value: int) -> Path:
    folder = root / name
    folder.mkdir()
    (folder / "value.h").write_text(f"#define VALUE {value}\n")
    (folder / "f.c").write_text('#include "value.h"\nint f(void) { return VALUE; }\n')
    return folder


def cached_objects(cache: Path) -> list[Path]:
    return sorted(cache.rglob("*.o"))


def logging_compiler(folder: Path) -> tuple[str, Path]:
    """A compiler that writes each command line it runs to a log, then runs cc."""
    log, script = folder / "compiles.log", folder / "cc-logged"
    script.write_text(f'#!/bin/sh\necho "$*" >> {log}\nexec cc "$@"\n')
    script.chmod(0o755)
    return str(script), log


def test_an_equal_compile_reuses_the_object_and_a_changed_header_or_flag_compiles_again(tmp_path):
    cache = tmp_path / "cache"
    cc, log = logging_compiler(tmp_path)
    a, b = source_folder(tmp_path, "a", 1), source_folder(tmp_path, "b", 1)
    assert compile_in(a, cache, "-O1", "-c", "f.c", "-o", "f.o", cc=cc).returncode == 0
    assert len(cached_objects(cache)) == 1
    compiles = [line for line in log.read_text().splitlines() if " -c " in f" {line} "]
    assert len(compiles) == 1
    # the same source and flags in another folder: the cached object, byte for byte, no compile
    assert compile_in(b, cache, "-O1", "-c", "f.c", "-o", "f.o", cc=cc).returncode == 0
    assert len(cached_objects(cache)) == 1
    assert [line for line in log.read_text().splitlines() if " -c " in f" {line} "] == compiles
    assert (b / "f.o").read_bytes() == (a / "f.o").read_bytes() == cached_objects(cache)[0].read_bytes()
    # a header the source includes, then a flag: each a new object
    (b / "value.h").write_text("#define VALUE 2\n")
    assert compile_in(b, cache, "-O1", "-c", "f.c", "-o", "f.o").returncode == 0
    assert len(cached_objects(cache)) == 2 and (b / "f.o").read_bytes() != (a / "f.o").read_bytes()
    assert compile_in(b, cache, "-O2", "-c", "f.c", "-o", "f.o").returncode == 0
    assert len(cached_objects(cache)) == 3


def test_a_replaced_compiler_compiles_again(tmp_path):
    """The compiler's executable is in the key (its path, size and time, as ccache checks it):
    the same compile after an upgrade of the compiler is not served from the older one's object."""
    cache = tmp_path / "cache"
    cc, log = logging_compiler(tmp_path)
    folder = source_folder(tmp_path, "a", 1)
    for _ in range(2):
        assert compile_in(folder, cache, "-O1", "-c", "f.c", "-o", "f.o", cc=cc).returncode == 0
    assert len(cached_objects(cache)) == 1
    script = Path(cc)
    script.write_text(script.read_text().replace("exec cc", "exec  cc"))     # an upgrade
    assert compile_in(folder, cache, "-O1", "-c", "f.c", "-o", "f.o", cc=cc).returncode == 0
    assert len(cached_objects(cache)) == 2
    assert sum(" -c " in f" {line} " for line in log.read_text().splitlines()) == 2


def test_a_failed_compile_is_reported_and_not_kept_and_a_link_passes_through(tmp_path):
    cache = tmp_path / "cache"
    folder = source_folder(tmp_path, "a", 1)
    (folder / "bad.c").write_text("int g(void) { return missing; }\n")
    result = compile_in(folder, cache, "-c", "bad.c", "-o", "bad.o")
    assert result.returncode != 0 and "missing" in result.stderr
    assert not cached_objects(cache) and not (folder / "bad.o").exists()
    assert compile_in(folder, cache, "-c", "f.c", "-o", "f.o").returncode == 0
    link = compile_in(folder, cache, "-shared", "f.o", "-o", "libf.so")
    assert link.returncode == 0 and (folder / "libf.so").is_file()
    assert len(cached_objects(cache)) == 1                # the link is not cached


def test_the_cache_folder_is_the_users_unless_the_variable_moves_or_empties_it(monkeypatch, tmp_path):
    monkeypatch.delenv("LINMPC_OBJECT_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert object_cache_dir() == tmp_path / "linmpc" / "objects"
    monkeypatch.setenv("LINMPC_OBJECT_CACHE", str(tmp_path / "elsewhere"))
    assert object_cache_dir() == tmp_path / "elsewhere"
    monkeypatch.setenv("LINMPC_OBJECT_CACHE", "")
    assert object_cache_dir() is None


def test_a_cache_it_cannot_write_does_not_fail_the_compile(tmp_path):
    folder = source_folder(tmp_path, "a", 1)
    cache = tmp_path / "cache"
    cache.write_text("a file where the folder should be")      # nothing can be stored in it
    result = compile_in(folder, cache, "-c", "f.c", "-o", "f.o")
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
    assert (folder / "f.o").stat().st_size > 0 and cache.is_file()


def test_the_least_recently_used_objects_go_when_the_cache_is_full(tmp_path, monkeypatch):
    import os
    cache = tmp_path / "cache"
    for age, name in enumerate(["old", "middle", "new"]):
        path = cache / name[:2] / f"{name}.o"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"x" * 100)
        os.utime(path, (1000 + age, 1000 + age))
    monkeypatch.setattr(object_cache, "MAX_BYTES", 250)
    object_cache._prune(cache)
    assert sorted(p.stem for p in cached_objects(cache)) == ["middle", "new"]


def test_the_real_compiler_is_read_as_shlex_wrote_it(monkeypatch):
    for command in (["cc"], ["ccache", "cc", "-m64"], ["/opt/my tools/cc", "-DNAME=\"a b\""]):
        monkeypatch.setenv(object_cache.REAL_COMPILER, shlex.join(command))
        assert object_cache._compiler() == command
