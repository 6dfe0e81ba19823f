"""Lock files: an exclusive flock held for as long as a process needs it.

The kernel releases a flock when its process dies (SIGKILL included), so a killed
run never leaves a lock held.  A lock file may be removed by its holder (the shard
folder of a finished sweep goes, lock and all); a process that opened the file
before it was removed would then lock a file that no longer has a name, so
:func:`hold` checks, once it holds the lock, that the file at the path is still
the one it locked, and starts again otherwise.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path


def _same_file(fd: int, path: Path) -> bool:
    try:
        named = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(fd)
    return (held.st_dev, held.st_ino) == (named.st_dev, named.st_ino)


def _alone(fd: int, locked: bool, shared: bool) -> bool:
    """Whether this holder is the lock's only one: an exclusive holder is; a
    shared one is if it can take the lock exclusively now (converting a flock is
    not atomic, so a failed try may lose the shared lock: asked on exit only)."""
    if not locked or not shared:
        return True
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    return True


@contextlib.contextmanager
def hold(
    path: str | os.PathLike,
    blocking: bool = True,
    busy: Callable[[], Exception] | None = None,
    remove_if: Callable[[], bool] | None = None,
    shared: bool = False,
    patience: float = 0.0,
) -> Iterator[bool]:
    """Hold a flock on the file `path`, exclusive (or `shared` with other shared
    holders), creating it (and its folder, whose parent must exist) if missing.

    blocking: wait for another holder to let go; if False, raise ``busy()``
    (default BlockingIOError) when another process holds it, after trying again
    for `patience` seconds.
    remove_if: asked on exit while the lock is still held, and only by its sole
    holder (a shared holder first tries to take it exclusively, without waiting);
    if it returns True the lock file is removed, and its folder if that leaves it
    empty.

    Yields True, or False where the filesystem has no flock (the caller then runs
    unlocked).
    """
    try:
        import fcntl
    except ImportError:  # Windows: no flock
        fcntl = None
    path = Path(path)
    deadline = time.monotonic() + patience
    while True:
        path.parent.mkdir(exist_ok=True)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except FileNotFoundError:  # the folder went between mkdir and open (a holder's clean-up)
            continue
        try:
            if fcntl is None:
                raise OSError("no flock")
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | (0 if blocking else fcntl.LOCK_NB))
            locked = True
        except BlockingIOError:
            os.close(fd)
            if time.monotonic() < deadline:
                time.sleep(0.05)
                continue
            if busy is None:
                raise
            raise busy() from None
        except OSError:  # no flock on this filesystem
            locked = False
        if locked and not _same_file(fd, path):
            os.close(fd)  # it was removed after we opened it: take the new one
            continue
        break
    try:
        yield locked
    finally:
        try:
            if remove_if is not None and _alone(fd, locked, shared) and remove_if():
                with contextlib.suppress(OSError):
                    path.unlink()
                with contextlib.suppress(OSError):
                    path.parent.rmdir()  # only if empty
        finally:
            os.close(fd)


def held_elsewhere(path: str | os.PathLike) -> bool:
    """Whether another open file description (another process) holds a flock on
    `path`; True too where this cannot be told (no flock), so that a caller never
    takes a live holder's file for an abandoned one.  False if the file is gone."""
    try:
        import fcntl
    except ImportError:
        return True
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return True
    finally:
        os.close(fd)  # releases the probe's lock, if it got one
    return False
