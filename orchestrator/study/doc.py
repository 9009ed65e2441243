"""One report, two renderings: Markdown (report.md) and self-contained HTML (report.html).

The report is built once as a list of blocks (:class:`Doc`: headings, paragraphs, tables,
figures, folded details) and rendered twice, so the two files say the same. Inline text is a
small subset of Markdown: ```code``` and ``**bold**``. In the HTML every figure is embedded as a
``data:image/png;base64`` URI (the file opens offline, on its own, in any browser); there is no
script and no external resource.
"""

from __future__ import annotations

import base64
import html
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Sequence, Union

__all__ = ["Doc", "Figure", "Heading", "Paragraph", "Table", "Details"]


@dataclass
class Heading:
    """A heading of ``level`` (1-4)."""

    level: int
    text: str


@dataclass
class Paragraph:
    """A paragraph of inline text."""

    text: str


@dataclass
class Table:
    """A table: header cells and rows of cells (inline text)."""

    head: Sequence[str]
    body: Sequence[Sequence[str]]


@dataclass
class Figure:
    """A PNG of the report's ``figures/`` folder and its caption."""

    path: Path
    caption: str


@dataclass
class Details:
    """Blocks folded under a summary line in HTML (shown as they are in Markdown)."""

    summary: str
    blocks: List[Block] = field(default_factory=list)


Block = Union[Heading, Paragraph, Table, Figure, Details]


def _inline_html(text: str) -> str:
    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)


def _cell_md(text: str) -> str:
    return str(text).replace("|", "/").replace("\n", " ")


_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:2em auto;
max-width:1200px;padding:0 1em;color:#222;line-height:1.45}
table{border-collapse:collapse;margin:0.6em 0 1.2em;font-size:0.88em}
th,td{border:1px solid #ccc;padding:0.25em 0.5em;text-align:left;vertical-align:top}
th{background:#f2f2f2}tr:nth-child(even) td{background:#fafafa}
code{background:#f4f4f4;padding:0 0.2em;border-radius:3px}
figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:0.85em;color:#555}details{margin:0.5em 0 1em}
summary{cursor:pointer;font-weight:600}
"""


class Doc:
    """A report as blocks (module notes)."""

    def __init__(self, title: str) -> None:
        self.title = title
        self.blocks: List[Block] = []

    def add(self, *blocks: Block) -> Doc:
        """Append blocks; returns the document."""
        self.blocks.extend(blocks)
        return self

    def figures(self) -> List[Path]:
        """The figures the document shows, in order."""
        out: List[Path] = []

        def walk(blocks: Sequence[Block]) -> None:
            for b in blocks:
                if isinstance(b, Figure):
                    out.append(b.path)
                elif isinstance(b, Details):
                    walk(b.blocks)

        walk(self.blocks)
        return out

    # -- Markdown ---------------------------------------------------------------------------
    def markdown(self, base: Path) -> str:
        """report.md: figures linked relative to ``base`` (the report's folder)."""
        lines = [f"# {self.title}", ""]
        self._md(self.blocks, lines, Path(base))
        return "\n".join(lines).rstrip() + "\n"

    def _md(self, blocks: Sequence[Block], lines: List[str], base: Path) -> None:
        for b in blocks:
            if isinstance(b, Heading):
                lines += ["#" * b.level + " " + b.text, ""]
            elif isinstance(b, Paragraph):
                lines += [b.text, ""]
            elif isinstance(b, Table):
                lines.append("| " + " | ".join(_cell_md(h) for h in b.head) + " |")
                lines.append("|" + "---|" * len(b.head))
                lines += ["| " + " | ".join(_cell_md(c) for c in row) + " |" for row in b.body]
                lines.append("")
            elif isinstance(b, Figure):  # relative to the report, whatever the cwd (#32 row 3)
                rel = Path(os.path.relpath(Path(b.path).absolute(), Path(base).absolute()))
                lines += [f"![{b.caption}]({rel.as_posix()})", ""]
            elif isinstance(b, Details):
                lines += [f"**{b.summary}**", ""]
                self._md(b.blocks, lines, base)

    # -- HTML -------------------------------------------------------------------------------
    def html(self) -> str:
        """report.html: one file, the figures embedded as data URIs, no script."""
        parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
                 '<meta name="viewport" content="width=device-width, initial-scale=1">',
                 f"<title>{html.escape(self.title)}</title><style>{_CSS}</style></head><body>",
                 f"<h1>{_inline_html(self.title)}</h1>"]
        self._html(self.blocks, parts)
        parts.append("</body></html>")
        return "\n".join(parts) + "\n"

    def _html(self, blocks: Sequence[Block], parts: List[str]) -> None:
        for b in blocks:
            if isinstance(b, Heading):
                lv = min(6, b.level)
                parts.append(f"<h{lv}>{_inline_html(b.text)}</h{lv}>")
            elif isinstance(b, Paragraph):
                parts.append(f"<p>{_inline_html(b.text)}</p>")
            elif isinstance(b, Table):
                parts.append("<table><thead><tr>" + "".join(
                    f"<th>{_inline_html(str(h))}</th>" for h in b.head) + "</tr></thead><tbody>")
                parts += ["<tr>" + "".join(f"<td>{_inline_html(str(c))}</td>" for c in row)
                          + "</tr>" for row in b.body]
                parts.append("</tbody></table>")
            elif isinstance(b, Figure):
                data = base64.b64encode(Path(b.path).read_bytes()).decode("ascii")
                alt = html.escape(b.caption)
                parts.append(f'<figure><img alt="{alt}" src="data:image/png;base64,{data}">'
                             f"<figcaption>{_inline_html(b.caption)}</figcaption></figure>")
            elif isinstance(b, Details):
                parts.append(f"<details><summary>{_inline_html(b.summary)}</summary>")
                self._html(b.blocks, parts)
                parts.append("</details>")

