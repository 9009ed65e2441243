"""Private folders of this user's and files read without following links (issue #31, #32).

One copy of the checks that a per-user cache of FMUs needs before anything is loaded from it:
the Dask workers' cache of shipped FMUs (:mod:`orchestrator.study.worker`) and the user's FMU
build cache (:mod:`orchestrator.fmu_cache`).

* :func:`check_private`: a real folder (``os.lstat``: a symbolic link is refused, never
  followed), owned by this user, that nobody else may read or write (mode 0700);
* :func:`private_folder`: made with mode 0700 if it does not exist, then checked;
* :func:`check_base`: the folder a private folder is made in is not writable by others
  without the sticky bit (another user could rename the private folder away and put theirs in
  its place);
* :func:`file_digest`: the SHA-256 of a regular file of this user's, read through one
  descriptor opened without following links.

Each check raises what its caller's ``refuse(path, fault)`` makes of the fault, so every cache
keeps its own error type and message. Standard library only.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path
from typing import Callable, Optional

__all__ = ["Refuse", "check_base", "check_private", "file_digest", "private_folder", "uid"]

#: ``refuse(path, fault)`` -> the exception to raise (``fault``: "is a symbolic link", ...)
Refuse = Callable[[Path, str], BaseException]
_CHUNK = 1 << 20


def uid() -> Optional[int]:
    """The effective user id of this process (None where the platform has none)."""
    return os.geteuid() if hasattr(os, "geteuid") else None


def check_private(path: Path, refuse: Refuse) -> None:
    """Refuse ``path`` unless it is a real folder of this user's that nobody else may write.

    Parameters
    ----------
    path : Path
        The folder.
    refuse : callable
        ``refuse(path, fault)`` gives the exception raised (one line naming the fault).
    """
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode):
        raise refuse(path, "is a symbolic link")
    if not stat.S_ISDIR(st.st_mode):
        raise refuse(path, "is not a folder")
    me = uid()
    if me is not None and st.st_uid != me:
        raise refuse(path, f"is owned by user id {st.st_uid}, not by this user ({me})")
    if me is not None and st.st_mode & 0o077:
        raise refuse(path, f"has mode {stat.S_IMODE(st.st_mode):04o}, not 0700 (other users "
                           "could read or replace the FMUs in it)")


def private_folder(path: Path, refuse: Refuse) -> Path:
    """``path`` made (mode 0700) if it does not exist, then checked (:func:`check_private`)."""
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    else:
        os.chmod(path, 0o700)  # whatever the umask
    check_private(path, refuse)
    return path


def check_base(base: Path, refuse: Refuse) -> None:
    """Refuse a folder ``base`` that others may write without the sticky bit (see the notes)."""
    st = os.stat(base)
    if uid() is not None and st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not (
            st.st_mode & stat.S_ISVTX):
        raise refuse(base, "is writable by other users and has no sticky bit")


def file_digest(path: Path) -> Optional[str]:
    """SHA-256 of the regular file ``path`` of this user's, read through one descriptor.

    None when there is no such file: missing, a symbolic link (``O_NOFOLLOW``: never
    followed), not a regular file (a FIFO is not waited for: ``O_NONBLOCK``), not this user's.
    """
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(path, flags)
    except OSError:  # missing; ELOOP: a symbolic link
        return None
    st = os.fstat(fd)
    me = uid()
    if not stat.S_ISREG(st.st_mode) or (me is not None and st.st_uid != me):
        os.close(fd)
        return None
    with os.fdopen(fd, "rb") as fh:
        digest = hashlib.sha256()
        for chunk in iter(lambda: fh.read(_CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()
