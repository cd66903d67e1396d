"""Small file helpers shared by every writer in the library: atomic writes, outputs checked
before any work, several outputs written together or not at all, a run directory's lock.

Imports nothing heavy (the command line checks its paths before loading any model).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from ..errors import PhmmError

__all__ = ["STALE_TMP_SECONDS", "OutputPathError", "atomic_write", "check_writable", "lock_run_dir",
           "write_together"]

STALE_TMP_SECONDS = 600.0
"""A temporary file of :func:`atomic_write` older than this is an orphan (its writer was
killed, e.g. by ``kill -9``): the next write of the same path removes it. A live write holds
its temporary file for the time of one write, far less."""


class OutputPathError(PhmmError):
    """An output path that cannot be written as asked: a directory, a missing or read-only
    parent, a read-only file, a run directory another training is writing into."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _target(path: Path) -> Path:
    """Where writing ``path`` lands: through a symbolic link to its target (the link itself is
    never replaced by a file)."""
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def _writable(p: Path) -> bool:
    """Writable by this process and not marked read-only (no write bit at all): root may
    write anywhere, but a file or directory the user made read-only is not overwritten."""
    return os.access(p, os.W_OK) and bool(p.stat().st_mode & 0o222)


def check_writable(path: str | os.PathLike, what: str = "output",
                   create_parent: bool = False) -> Path:
    """Refuse, before any work, an output that could not be written: a directory, a missing
    parent (unless ``create_parent``), a parent that is not a directory or not writable, an
    existing file that is read-only. A symbolic link is checked (and later written) through
    to its target. Returns the path written. Raises :class:`OutputPathError`."""
    path = Path(path)
    target = _target(path)
    if target.is_dir():
        raise OutputPathError(f"{what}={path} is a directory; give a file name")
    parent = target.parent
    if not parent.exists():
        if not create_parent:
            raise OutputPathError(f"{what}={path}: the directory {parent} does not exist")
        parent = next(p for p in parent.parents if p.exists())
    if not parent.is_dir():
        raise OutputPathError(f"{what}={path}: {parent} is not a directory")
    if not (_writable(parent) and os.access(parent, os.X_OK)):
        raise OutputPathError(f"{what}={path}: the directory {parent} is not writable")
    if target.exists() and not _writable(target):
        raise OutputPathError(f"{what}={path} exists and is read-only; refusing to replace "
                              "it")
    return target


def _remove_stale(target: Path) -> None:
    now = time.time()
    pattern = f".{target.name}.*.tmp"
    for p in [*target.parent.glob(pattern), *target.parent.glob(pattern + target.suffix)]:
        with contextlib.suppress(OSError):
            if now - p.stat().st_mtime > STALE_TMP_SECONDS:
                p.unlink()


def _tmp_beside(target: Path, suffix: str = ".tmp") -> str:
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=suffix)
    os.close(fd)
    # mkstemp creates 0600; a written result gets the mode open() would give it
    os.chmod(tmp, 0o666 & ~_umask())
    return tmp


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb"):
    """Open a temporary file beside ``path``; rename it over ``path`` only on success.

    A failure inside the ``with`` block removes the temporary file and leaves any existing
    ``path`` untouched, so nothing is ever half-written and nothing already saved is lost.
    A symbolic link is written through (its target replaced, the link kept); an existing
    read-only file is refused (:class:`OutputPathError`); orphaned temporary files of the
    same path older than :data:`STALE_TMP_SECONDS` are removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    target = check_writable(path, "output")
    _remove_stale(target)
    tmp = _tmp_beside(target)
    try:
        with open(tmp, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_together(writers: Sequence[tuple[str | os.PathLike, Callable[[str], object]]]
                   ) -> list[Path]:
    """Write several outputs all or none: each ``writer(tmp_path)`` writes a temporary file
    beside its path (with the same suffix, so a plotting library picks the same format);
    only when every one succeeded are they renamed over their paths. Any failure removes
    every temporary file and leaves the paths as they were."""
    done: list[tuple[str, Path]] = []
    try:
        for path, write in writers:
            target = check_writable(Path(path), "output")
            _remove_stale(target)
            tmp = _tmp_beside(target, suffix=".tmp" + target.suffix)
            done.append((tmp, target))
            write(tmp)
        for tmp, target in done:
            os.replace(tmp, target)
    except BaseException:
        for tmp, _ in done:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        raise
    return [target for _, target in done]


LOCK_NAME = ".phmm-train.lock"


@contextlib.contextmanager
def lock_run_dir(run_dir: str | os.PathLike):
    """Hold ``run_dir``'s lock (an ``fcntl`` lock on ``run_dir/.phmm-train.lock``) while a
    training writes into it: a second training into the same directory is refused with one
    :class:`OutputPathError` instead of mixing its model with the other's metrics. The lock
    file is removed at the end; a kill -9 leaves it behind unlocked (the kernel drops the
    lock with the process), and the next training takes it."""
    import fcntl

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = run_dir / LOCK_NAME
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            raise OutputPathError(f"run directory {run_dir} is in use by another training "
                                  f"(pid {other}); give another hydra.run.dir") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        try:
            yield run_dir
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(lock)
    finally:
        os.close(fd)
