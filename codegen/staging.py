"""Staging: a generated folder is written and built in a hidden sibling that replaces the old
folder only once everything has succeeded, and a killed generation's leftovers are removed;
processes that generate the same folder take turns."""
from __future__ import annotations

import fcntl
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def generation_lock(out_dir: Path, folder_name: str):
    """Held while ``out_dir/folder_name`` is generated: a second process that would generate it
    waits, then finds it up to date (``generate(reuse=True)``) instead of building it again.
    The lock is the kernel's (flock), so it is released when its holder dies."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / f".{folder_name}.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


@contextmanager
def staged_folder(out_dir: Path, folder_name: str):
    """A hidden, empty sibling of ``out_dir/folder_name`` to write into; it replaces that folder
    when the block succeeds and is deleted when it raises (or is interrupted)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_abandoned_stagings(out_dir, folder_name)
    # Named after this process: the runtime never loads it, the final rename stays on one
    # filesystem, and a later run can tell when its owner died mid-generation.
    staging = Path(tempfile.mkdtemp(prefix=f".{folder_name}.{os.getpid()}.", suffix=".partial",
                                    dir=out_dir))
    try:
        yield staging
        replace_folder(staging, out_dir / folder_name)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def replace_folder(staging: Path, target: Path) -> None:
    """Put the finished staging folder at target; the old folder (if any) is removed only after."""
    if target.exists():
        retired = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
        os.rename(target, retired / target.name)
        os.rename(staging, target)
        shutil.rmtree(retired)
    else:
        os.rename(staging, target)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # someone else's process: alive
        return True
    return True


def remove_abandoned_stagings(out_dir: Path, robot_name: str) -> list[Path]:
    """Delete staging folders of ``robot_name`` left by generations whose process is gone
    (killed mid-way); those of running generations stay. Returns what was removed."""
    removed = []
    for path in Path(out_dir).glob(f".{robot_name}.*.partial"):
        owner = path.name[len(robot_name) + 2:].split(".")[0]
        if owner.isdigit() and not _process_alive(int(owner)):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed
