"""One writer per run directory: an OS lock (``flock``) on the directory itself, held for the writer's life.

``hatrl train`` and ``hatrl transfer`` (and every sweep job, through :func:`hatrl.train.train`) hold it while they
write a run; ``hatrl pack`` holds it while it copies one. A second process asking for it gets a
:class:`~hatrl.errors.RunDirError` at once, naming the holder, before it reads or writes anything: two trainings
into one ``--out`` once let the loser's clean-up delete the winner's ``config.json``, or both wrote every row.

The kernel releases the lock when the holder exits, however it exits (SIGKILL, a crash), so there is no stale
lock to remove and no lock file in the run directory: every tool sees exactly the files it saw before. A file
system without ``flock`` on directories (some network mounts) runs unlocked, as hatrl did before.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from hatrl.errors import RunDirError, StorageError, os_error_message

_UNSUPPORTED = {errno.ENOLCK, errno.EOPNOTSUPP, errno.EBADF, errno.EINVAL}
"""``flock`` errors of a file system that does not lock directories: run unlocked."""


def _holder(st: os.stat_result) -> str:
    """``" (pid N: its command line)"`` of the process holding the flock on the inode of ``st``, from
    ``/proc/locks`` (Linux); ``""`` where that cannot be read."""
    key = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open("/proc/locks") as fh:
            pid = next(int(f[4]) for f in (line.split() for line in fh) if len(f) > 5 and f[1] == "FLOCK"
                       and f[5] == key)
    except (OSError, StopIteration, ValueError):
        return ""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        cmd = ""
    cmd = cmd if len(cmd) <= 120 else cmd[:117] + "..."
    return f" (pid {pid}: {cmd})" if cmd else f" (pid {pid})"


def _make_dirs(path: Path) -> list[Path]:
    """Create ``path`` and its missing parents; returns those created, deepest first."""
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        p = p.parent
    made: list[Path] = []
    for d in reversed(missing):  # shallowest first
        try:
            d.mkdir()
        except FileExistsError:  # another process made it meanwhile: not ours to remove
            continue
        except OSError as e:
            for m in reversed(made):
                with contextlib.suppress(OSError):
                    m.rmdir()
            raise StorageError(os_error_message(e, "creating", path)) from e
        made.append(d)
    return made[::-1]


TRAIN_HINT = "wait for it to end (then --resume continues the run), or choose another --out"


def _try_lock(path: Path, hint: str) -> int | None:
    """An fd of directory ``path`` holding its exclusive flock; ``None`` when the file system cannot lock it.
    Raises :class:`RunDirError` (ending in ``hint``: what to do) when another process holds it."""
    for _ in range(10):
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(os.fstat(fd))
            os.close(fd)
            raise RunDirError(f"{path} is in use by another hatrl process{holder}, and one process at a time "
                              f"writes a run directory: {hint}") from None
        except OSError as e:
            os.close(fd)
            if e.errno in _UNSUPPORTED:
                return None
            raise
        try:  # the directory we locked is still the one at ``path`` (its last holder may have removed it)
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                return fd
        except FileNotFoundError:
            _make_dirs(path)
        os.close(fd)
    raise RunDirError(f"{path} keeps being removed and recreated by another process; choose another --out")


@contextlib.contextmanager
def run_lock(path: str | Path, create: bool = True, hint: str = TRAIN_HINT) -> Iterator[None]:
    """Hold run directory ``path``'s lock for the block (see the module docstring); ``hint`` ends the error when
    another process holds it (what to do instead). With ``create``, a missing
    ``path`` (and its missing parents) is created for it, and removed again on the way out if still empty, so a
    run refused before it wrote anything leaves nothing behind. A ``path`` that is not a directory (or, without
    ``create``, does not exist) is not locked: the caller's own checks refuse it."""
    path = Path(path)
    made: list[Path] = []
    if create and not path.exists() and not path.is_symlink():
        made = _make_dirs(path)
    if not path.is_dir():
        yield
        return
    fd = _try_lock(path, hint)
    try:
        yield
    finally:
        for d in made:  # deepest first, while the lock is held (nobody else is between our check and rmdir)
            with contextlib.suppress(OSError):
                d.rmdir()  # only if empty
        if fd is not None:
            os.close(fd)  # releases the lock


def is_locked(path: str | Path) -> str | None:
    """The holder (``"pid N: command"``, or ``""`` if unknown) when another process holds ``path``'s lock now,
    else ``None``."""
    path = Path(path)
    if not path.is_dir():
        return None
    try:
        with run_lock(path, create=False):
            return None
    except RunDirError:
        return _holder(os.stat(path)).strip(" ()")
