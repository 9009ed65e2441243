"""Output folders written safely: created and probed before a run, files written atomically.

:func:`prepare_output_dir` creates a folder and proves a file can be written in it before
anything runs (:class:`OutputDirError`, one line naming the folder and the reason);
:func:`remove_created` takes back what it created when nothing was written after all;
:func:`write_text_atomic` and :func:`write_json_atomic` write beside, then rename;
:class:`OutputWriteError` is a failed write (a full disk) naming the file and what was kept.
:data:`LOCK_NAME` is the file of the folder's one-writer lock (:mod:`orchestrator.core.lock`).
Generic: nothing here knows what is written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, List, Optional, Sequence

from orchestrator.core.errors import AuvCosimError

__all__ = ["LOCK_NAME", "OutputDirError", "OutputWriteError", "prepare_output_dir",
           "remove_created", "write_json_atomic", "write_text_atomic"]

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


def _open_text(path: Path) -> Any:
    """Open ``path`` for writing text (one place, so tests can simulate a full disk)."""
    return open(path, "w", newline="", encoding="utf-8")


def _replace_with_text(path: Path, tmp: Path, text: str) -> None:
    """Write ``text`` to ``tmp``, then rename it over ``path``; on failure remove ``tmp``.

    Raises
    ------
    OutputWriteError
        Naming ``path`` and the reason; ``path`` is unchanged.
    """
    try:
        with _open_text(tmp) as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise OutputWriteError(path, exc) from None


def write_text_atomic(path: Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` through a hidden temporary file (``.<name>.tmp``).

    Raises
    ------
    OutputWriteError
        The file could not be written (a full disk); no temporary file stays, ``path`` is
        unchanged.
    """
    path = Path(path)
    _replace_with_text(path, path.with_name(f".{path.name}.tmp"), text)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file (``<name>.tmp``) and an atomic rename.

    Raises
    ------
    OutputWriteError
        The file could not be written; the temporary file is removed, ``path`` is unchanged.
    """
    path = Path(path)
    _replace_with_text(path, path.with_name(path.name + ".tmp"),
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
    probe = out / f".auv-cosim-probe-{os.getpid()}"
    try:
        with open(probe, "w") as fh:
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
