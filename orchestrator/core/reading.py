"""Bounded reading of the files the project reads (issue #31): one reader, one set of limits.

Every file a user or another program hands us (a scenario, a study, a tuning file, a state
file, a results table) is read by :func:`read_bounded`:

* **regular files only**: the file is opened without blocking (``O_NONBLOCK``: a FIFO with
  no writer does not wait) and refused at once unless ``fstat`` says it is a regular file
  (a FIFO, a device such as ``/dev/zero``, a socket, a folder);
* **a size limit enforced while reading**: at most ``limit`` + 1 bytes are ever read, in
  chunks, whatever ``stat`` said before (a file that grows while it is read, ``/proc``
  files that report 0 bytes), so memory stays bounded;
* **bounded nesting** (:func:`check_depth`): a parsed tree deeper than :data:`MAX_DEPTH`
  (arrays nested 20,000 deep) is one line, and so is the parser's own ``RecursionError``.

Every refusal is one line naming the file, raised as the caller's error type (a
:class:`~orchestrator.core.scenario.ScenarioError` subclass for bad input: exit status 2).
Generic: nothing here knows what is read.
"""

from __future__ import annotations

import errno
import json
import os
import stat
from pathlib import Path
from typing import Any, List, Tuple

from orchestrator.core.errors import AuvCosimError

__all__ = ["MAX_DEPTH", "check_depth", "json_or_none", "read_bounded"]

MAX_DEPTH = 64      # nesting of tables and arrays in any file we read (ours need 6 at most)
_CHUNK = 1 << 16    # bytes read per call


def read_bounded(path: Path, limit: int, kind: str, error: type) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    Parameters
    ----------
    path : Path
        The file.
    limit : int
        The most bytes it may have [bytes].
    kind : str
        What it is, for the messages (``"scenario"``, ``"state"``).
    error : type
        The exception to raise.

    Returns
    -------
    bytes
        Its content.

    Raises
    ------
    error
        One line naming the file: it cannot be opened (with the reason), is not a regular
        file (saying what it is), or has more than ``limit`` bytes.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        if exc.errno == errno.EISDIR:
            raise error(f"{path}: is a folder, not a {kind} file") from None
        raise error(f"{path}: cannot read the {kind} file: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path}: is {_what(st.st_mode)}, not a {kind} file (only regular "
                        "files are read)")
        if st.st_size > limit:  # refused before a byte is read
            raise error(f"{path}: the {kind} file is {st.st_size} bytes, more than the "
                        f"{limit} a {kind} file may have")
        chunks: List[bytes] = []
        n = 0
        while True:
            try:
                chunk = os.read(fd, min(_CHUNK, limit + 1 - n))
            except OSError as exc:
                raise error(f"{path}: cannot read the {kind} file: "
                            f"{exc.strerror or exc}") from None
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
            if n > limit:  # it grew while read, or its size was not what stat said
                raise error(f"{path}: the {kind} file has more than the {limit} bytes a "
                            f"{kind} file may have")
        return b"".join(chunks)
    finally:
        os.close(fd)


def _what(mode: int) -> str:
    """What a file of ``mode`` is, in words."""
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def check_depth(tree: Any, where: str, error: type, limit: int = MAX_DEPTH) -> None:
    """Refuse a parsed tree (dicts and lists) nested deeper than ``limit``.

    Iterative (no recursion of its own): any depth is checked in bounded stack.

    Raises
    ------
    error
        ``<where>: nested more than <limit> deep``.
    """
    stack: List[Tuple[Any, int]] = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > limit:
            raise error(f"{where}: tables or arrays nested more than {limit} deep")
        if isinstance(node, dict):
            stack.extend((v, depth + 1) for v in node.values())
        elif isinstance(node, list):
            stack.extend((v, depth + 1) for v in node)


class _Unreadable(AuvCosimError):
    """Internal: a file :func:`json_or_none` cannot use (never leaves this module)."""


def json_or_none(path: Path, limit: int = 16 * 1024 ** 2) -> Any:
    """The JSON content of one of our own output files (summary.json, ...), or None.

    For files the project wrote itself and reads back to decide something (which run or
    study a folder holds, a lock's holder): read as :func:`read_bounded` reads (a regular
    file, at most ``limit`` bytes [bytes], bounded nesting); anything else (missing,
    unreadable, not a regular file, too large, not UTF-8 JSON, nested too deep) is None, which
    the callers treat as "not ours".
    """
    try:
        data = json.loads(read_bounded(path, limit, "JSON", _Unreadable).decode("utf-8"))
        check_depth(data, str(path), _Unreadable)
    except (_Unreadable, ValueError, RecursionError):
        return None
    return data
