"""Output folders written safely: created and probed before a run, files written atomically.

:func:`prepare_output_dir` creates a folder and proves a file can be written in it before
anything runs (:class:`OutputDirError`, one line naming the folder and the reason);
:func:`remove_created` takes back what it created when nothing was written after all;
:func:`write_text_atomic` and :func:`write_json_atomic` write beside, then rename;
:class:`OutputWriteError` is a failed write (a full disk) naming the file and what was kept.
:data:`LOCK_NAME` is the file of the folder's one-writer lock (:mod:`orchestrator.core.lock`).
Generic: nothing here knows what is written.

No write follows a link (issue #31 row 3: a symlink planted at a fixed name truncated its
target): every file is created new (:func:`create_new`: ``O_CREAT | O_EXCL | O_NOFOLLOW``,
so neither a planted file nor a link is ever opened); the temporary file of an atomic write
has a name unique to the process (``<name>.<pid>-<random>.tmp``); a fixed name that is a
symbolic link (the final file, the run's ``results.csv.part``) is refused
(:func:`refuse_link`), never written through, never replaced.
"""

from __future__ import annotations

import errno
import json
import os
import secrets
from pathlib import Path
from typing import Any, List, Optional, Sequence

from orchestrator.core.errors import AuvCosimError

__all__ = ["LOCK_NAME", "OutputDirError", "OutputWriteError", "check_no_links", "create_new",
           "fresh",
           "prepare_output_dir", "refuse_link", "remove_created", "temporary",
           "write_json_atomic", "write_text_atomic"]

LOCK_NAME = ".auv-cosim.lock"   # the one-writer lock file of an output folder


class OutputDirError(AuvCosimError, ValueError):
    """An output folder cannot be created or written (names the folder and the reason)."""


class OutputWriteError(AuvCosimError, OSError):
    """Writing an output file failed (a full disk, ...); names the file and what was kept.

    ``str()`` is one line: ``cannot write <file>: <reason>[; <kept>]``; :attr:`kept` says
    what is on disk (set by the writer when it knows); :attr:`summary_written` whether the
    run's ``summary.json`` could still be written after it (None: not attempted).
    """

    def __init__(self, path: Path, cause: OSError, kept: str = "") -> None:
        super().__init__(cause.errno, cause.strerror or str(cause), str(path))
        self.path, self.kept = Path(path), kept
        self.summary_written: Optional[bool] = None

    def __str__(self) -> str:
        text = f"cannot write {self.path}: {self.strerror}"
        return f"{text}; {self.kept}" if self.kept else text


_NEW = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(
    os, "O_CLOEXEC", 0)


def create_new(path: Path, mode: int = 0o644) -> int:
    """A file descriptor of the new file ``path``, opened for writing.

    ``O_CREAT | O_EXCL | O_NOFOLLOW``: an existing file or a symbolic link at ``path`` is an
    error (``FileExistsError``), never opened or followed.
    """
    return os.open(path, _NEW, mode)


def _link_target(path: Path) -> str:
    """Where the symbolic link ``path`` points (``?`` if it cannot be read)."""
    try:
        return os.readlink(path)
    except OSError:
        return "?"


def refuse_link(path: Path) -> None:
    """Refuse to write at ``path`` if it is a symbolic link.

    Raises
    ------
    OutputWriteError
        ``cannot write <path>: is a symbolic link (to <target>); ...``.
    """
    path = Path(path)
    if path.is_symlink():
        target = _link_target(path)
        raise OutputWriteError(path, OSError(errno.ELOOP, (
            f"is a symbolic link (to {target}); output files are never written through "
            "a link: remove it, or choose another folder")))


def check_no_links(folder: Path, names: Sequence[str]) -> None:
    """Refuse a folder where one of the fixed ``names`` a writer will use is a symbolic link.

    Called before anything runs (issue #31 row 3), so that nothing computed is lost to it.

    Raises
    ------
    OutputDirError
        ``<folder>: <name> is a symbolic link (to <target>); ...``.
    """
    for name in names:
        path = Path(folder) / name
        if path.is_symlink():
            raise OutputDirError(f"{folder}: {name} is a symbolic link (to "
                                 f"{_link_target(path)}); output "
                                 "files are never written through a link: remove it, or "
                                 "choose another folder")


def fresh(path: Path) -> None:
    """Make way for a new file at the fixed name ``path``: refuse a link, remove a stale file.

    Raises
    ------
    OutputWriteError
        ``path`` is a symbolic link (:func:`refuse_link`), or a stale file cannot be removed.
    """
    refuse_link(path)
    try:
        Path(path).unlink(missing_ok=True)
    except IsADirectoryError as exc:
        raise OutputWriteError(path, OSError(exc.errno, "is a folder")) from None
    except OSError as exc:
        raise OutputWriteError(path, exc) from None


def temporary(path: Path, hidden: bool = False) -> Path:
    """A temporary name beside ``path``, unique to this process and call.

    ``<name>.<pid>-<6 hex>.tmp`` (``.<name>...`` when ``hidden``).
    """
    path = Path(path)
    tag = f"{os.getpid()}-{secrets.token_hex(3)}"
    return path.with_name(f"{'.' if hidden else ''}{path.name}.{tag}.tmp")


def _open_text(path: Path) -> Any:
    """Open the new file ``path`` for writing text (one place: tests simulate a full disk).

    Never an existing file, never through a link (:func:`create_new`).
    """
    return os.fdopen(create_new(path), "w", newline="", encoding="utf-8")


def _replace_with_text(path: Path, tmp: Path, text: str) -> None:
    """Write ``text`` to ``tmp``, then rename it over ``path``; on failure remove ``tmp``.

    Raises
    ------
    OutputWriteError
        Naming ``path`` and the reason (``path`` a symbolic link: refused); ``path`` is
        unchanged.
    """
    refuse_link(path)
    created = False
    try:
        with _open_text(tmp) as fh:
            created = True
            fh.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        if created:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
        raise OutputWriteError(path, exc) from None


def write_text_atomic(path: Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` through a hidden temporary file.

    The temporary file is ``.<name>.<pid>-<random>.tmp`` (:func:`temporary`), created new.

    Raises
    ------
    OutputWriteError
        The file could not be written (a full disk, ``path`` a symbolic link); no temporary
        file stays, ``path`` is unchanged.
    """
    path = Path(path)
    _replace_with_text(path, temporary(path, hidden=True), text)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file and an atomic rename.

    The temporary file is ``<name>.<pid>-<random>.tmp`` (:func:`temporary`), created new.

    Raises
    ------
    OutputWriteError
        The file could not be written; the temporary file is removed, ``path`` is unchanged.
    """
    path = Path(path)
    _replace_with_text(path, temporary(path),
                       json.dumps(data, indent=2, default=str) + "\n")


def prepare_output_dir(out: Path) -> List[Path]:
    """Create the folder ``out`` (and missing parents) and check that a file can be written.

    Returns the folders created, innermost first (for :func:`remove_created` if nothing is
    written after all).

    Raises
    ------
    OutputDirError
        ``out`` or a parent is a file, a folder cannot be created, or ``out`` is not writable
        (read-only, no permission); one line naming the folder and the reason. Folders created
        by the attempt are removed.
    """
    out = Path(out)
    missing: List[Path] = []
    p = out
    while not p.exists() and not p.is_symlink() and p != p.parent:
        missing.append(p)
        p = p.parent
    if p.exists() and not p.is_dir():
        raise OutputDirError(f"{out}: is a file, not a folder" if p == out else
                             f"{out}: cannot create the folder: {p} is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        remove_created(missing)
        raise OutputDirError(f"{out}: cannot create the folder: "
                             f"{exc.strerror or exc}") from None
    probe = temporary(out / ".auv-cosim-probe", hidden=False)
    try:
        with os.fdopen(create_new(probe), "w") as fh:
            fh.write("probe\n")
    except OSError as exc:
        remove_created(missing)
        raise OutputDirError(f"{out}: cannot write into the folder: "
                             f"{exc.strerror or exc}") from None
    finally:
        try:
            probe.unlink(missing_ok=True)
        except OSError:
            pass
    return missing


def remove_created(folders: Sequence[Path]) -> None:
    """Remove the folders :func:`prepare_output_dir` created, innermost first, if empty.

    A folder's own lock file (orchestrator/core/lock.py), left by a run that wrote nothing, does
    not count: it is removed with the folder.
    """
    for i, folder in enumerate(folders):
        if i == 0:
            try:
                (Path(folder) / LOCK_NAME).unlink(missing_ok=True)
            except OSError:
                pass
        try:
            folder.rmdir()
        except OSError:
            break
