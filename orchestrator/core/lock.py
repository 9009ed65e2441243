"""One writer per output folder: an exclusive, advisory lock on a run's or a study's folder.

:func:`output_lock` takes an exclusive lock (``fcntl.flock``; ``msvcrt.locking`` on Windows)
on ``FOLDER/.auv-cosim.lock`` for as long as its ``with`` block runs, and writes who holds it
(process id, command, start time) into that file. A second writer into the same folder (a
second ``auv-cosim run``, a study, anything using this module) is refused at once with an
:class:`OutputLockedError` that names the holder: two runs never interleave their rows in one
``results.csv``, and two studies never replace each other's ``kpis.csv`` (issue #18, S3/S4).

The operating system drops the lock when the holder's process ends, however it ends (also by
SIGKILL), so a stale lock file never blocks the next run: the file stays, the lock does not.
The lock is advisory: it keeps out writers that take it, which are all of this project's.

Standard library only.
"""

from __future__ import annotations

import errno
import json
import os
import stat
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from orchestrator.core.output import LOCK_NAME, OutputDirError

__all__ = ["LOCK_NAME", "OutputLockedError", "output_lock"]


class OutputLockedError(OutputDirError):
    """Another process writes into this output folder (names the folder and the holder)."""


def _try_lock(fd: int) -> bool:
    """Take the exclusive lock on ``fd`` without waiting; False if another process holds it."""
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _holder(folder: Path) -> str:
    """Who holds the lock, from the lock file ("another process" if it cannot be read)."""
    info = lock_holder_info(folder)
    try:
        return (f"process {int(info['pid'])} ({str(info['command'])[:200]}, since "
                f"{str(info['since'])})")
    except (ValueError, KeyError, TypeError):
        return "another process"


@contextmanager
def output_lock(folder: Path, what: str = "") -> Iterator[Path]:
    """Hold the exclusive lock of the output folder ``folder`` (which must exist).

    Parameters
    ----------
    folder : Path
        The run's or the study's output folder.
    what : str
        What writes there (``"auv-cosim run paper"``), recorded for a refused second writer;
        default: this process's command line.

    Yields
    ------
    Path
        The lock file.

    Raises
    ------
    OutputLockedError
        Another process holds the lock: one line naming the folder and the holder.
    OutputDirError
        The lock file cannot be created (a read-only folder, ...).
    """
    path = Path(folder) / LOCK_NAME
    try:  # issue #31 row 3: never through a link (a planted one truncated its target)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
                     | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0), 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise OutputDirError(f"{folder}: the lock file {LOCK_NAME} is a symbolic link; "
                                 "the lock never follows a link: remove it, or choose "
                                 "another --out") from None
        raise OutputDirError(f"{folder}: cannot create the lock file {LOCK_NAME}: "
                             f"{exc.strerror or exc}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OutputDirError(f"{folder}: the lock file {LOCK_NAME} is not a regular file; "
                             "remove it, or choose another --out")
    try:
        if not _try_lock(fd):
            raise OutputLockedError(
                f"{folder}: another writer is using this output folder: {_holder(folder)}; "
                "wait for it to finish or choose another --out")
        info = {"pid": os.getpid(), "command": what or " ".join(sys.argv),
                "since": time.strftime("%Y-%m-%d %H:%M:%S")}
        data = json.dumps(info).encode("utf-8")
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0) if hasattr(os, "pwrite") else os.write(fd, data)
        except OSError:  # who holds it is only information: the lock itself holds
            pass
        yield path
    finally:
        os.close(fd)  # releases the lock (the file stays: see the module notes)


def lock_holder_info(folder: Path) -> Any:
    """The recorded holder of ``folder``'s lock file (a dict), or None (for messages, tests)."""
    from orchestrator.core.reading import json_or_none

    return json_or_none(Path(folder) / LOCK_NAME, limit=64 * 1024)
