"""Where a key is written in a study file: ``file:line`` for the messages.

TOML parsers give no positions for keys; like :func:`orchestrator.core.scenario.key_line` for
scenarios, the line is found in the text: table headers, dotted and quoted keys, and the keys
of one-line inline tables.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence

__all__ = ["Located", "key_path_line"]


def _split_key(text: str) -> List[str]:
    """The parts of a TOML key: ``a."b.c" . d`` -> ``['a', 'b.c', 'd']``."""
    parts: List[str] = []
    buf, quote, i = "", "", 0
    while i < len(text):
        ch = text[i]
        if quote:
            if ch == quote:
                quote = ""
            else:
                buf += ch
        elif ch in "\"'":
            quote = ch
        elif ch == ".":
            parts.append(buf.strip())
            buf = ""
        else:
            buf += ch
        i += 1
    parts.append(buf.strip())
    return parts


def key_path_line(text: str, path: Sequence[str]) -> int:
    """Line (1-based) where the key ``path`` (its parts) is written, 0 if not found.

    Handles table headers (``[a.b]``), dotted and quoted keys (``"simulation.step" = ...``,
    ``instances.plant.parameters.m = ...``) and the keys of a one-line inline table (the line
    of ``parameters = { mode = 1 }`` for ``parameters.mode``). A key that is the flattened form
    of a quoted dotted key matches too: ``grid`` + ``"simulation.step"`` is
    ``grid.simulation.step``.
    """
    want = [p for part in path for p in _split_key(part)]
    current: List[str] = []
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith("["):
            inner = s.lstrip("[")
            end = inner.find("]")
            if end < 0:
                continue
            current = [p for p in _split_key(inner[:end])]
            current = [q for p in current for q in p.split(".")] if current else []
            if current == want:
                return i
            continue
        if "=" not in s:
            continue
        key, value = s.split("=", 1)
        full = current + [q for p in _split_key(key) for q in p.split(".")]
        if full == want:
            return i
        if value.strip().startswith("{") and want[:len(full)] == full and len(want) > len(full):
            inner_keys = [_split_key(kv.split("=", 1)[0].strip(" {"))[0]
                          for kv in value.split(",") if "=" in kv]
            if want[len(full)] in inner_keys:
                return i
    return 0


@dataclass(frozen=True)
class Located:
    """A study file and its text, to name ``file:line`` of a key."""

    path: Optional[Path]
    text: str

    def line(self, *path: str) -> int:
        """Line of the key ``path``, else of its closest written ancestor (0: none)."""
        parts = list(path)
        while parts:
            n = key_path_line(self.text, parts)
            if n:
                return n
            parts.pop()
        return 0

    def at(self, *path: str) -> str:
        """``file:line`` of the key ``path`` (or of its closest ancestor, or just the file)."""
        name = str(self.path) if self.path else "<study>"
        n = self.line(*path) if path else 0
        return f"{name}:{n}" if n else name


