"""A small document: headings, paragraphs, tables, lists and images, rendered as Markdown or
as one self-contained HTML page (images embedded as base64 PNG). The tournament report writes
both from one ``Document``.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass
class _Block:
    kind: str  # "h", "p", "table", "img", "ul"
    content: Any
    level: int = 2


class Document:
    """Headings, paragraphs, tables, lists and images, rendered as Markdown or as HTML."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.blocks: list[_Block] = []

    def h(self, text: str, level: int = 2) -> None:
        self.blocks.append(_Block("h", text, level))

    def p(self, *lines: str) -> None:
        self.blocks.append(_Block("p", " ".join(lines)))

    def ul(self, items: Sequence[str]) -> None:
        self.blocks.append(_Block("ul", list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]], align: str) -> None:
        """``align``: one letter per column, ``l`` or ``r``."""
        self.blocks.append(_Block("table", (list(header), [list(r) for r in rows], align)))

    def img(self, name: str, alt: str) -> None:
        self.blocks.append(_Block("img", (name, alt)))

    def markdown(self) -> str:
        out: list[str] = []
        for b in self.blocks:
            if b.kind == "h":
                out.append(f"{'#' * b.level} {b.content}")
            elif b.kind == "p":
                out.append(b.content)
            elif b.kind == "ul":
                out.append("\n".join(f"- {item}" for item in b.content))
            elif b.kind == "table":
                header, rows, align = b.content
                rule = ["---:" if a == "r" else "---" for a in align]
                lines = [_md_row(header), _md_row(rule)] + [_md_row(r) for r in rows]
                out.append("\n".join(lines))
            elif b.kind == "img":
                name, alt = b.content
                out.append(f"![{alt}]({name})")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        body: list[str] = []
        for b in self.blocks:
            if b.kind == "h":
                body.append(f"<h{b.level}>{_inline(b.content)}</h{b.level}>")
            elif b.kind == "p":
                body.append(f"<p>{_inline(b.content)}</p>")
            elif b.kind == "ul":
                items = "".join(f"<li>{_inline(i)}</li>" for i in b.content)
                body.append(f"<ul>{items}</ul>")
            elif b.kind == "table":
                header, rows, align = b.content
                style = [' style="text-align:right"' if a == "r" else "" for a in align]
                head = "".join(
                    f"<th{s}>{_inline(c)}</th>" for c, s in zip(header, style, strict=True)
                )
                cells = "".join(
                    "<tr>"
                    + "".join(f"<td{s}>{_inline(c)}</td>" for c, s in zip(r, style, strict=True))
                    + "</tr>"
                    for r in rows
                )
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{cells}</tbody></table>")
            elif b.kind == "img":
                name, alt = b.content
                data = base64.b64encode((self.folder / name).read_bytes()).decode("ascii")
                body.append(
                    f'<p><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"></p>'
                )
        style = (
            "body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.45}"
            "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
            "padding:3px 8px}th{background:#f2f2f2}img{max-width:100%}"
            "code{background:#f4f4f4;padding:0 3px}"
        )
        return (
            '<!DOCTYPE html>\n<html><head><meta charset="utf-8">'
            f"<title>{html.escape(title)}</title><style>{style}</style></head><body>\n"
            + "\n".join(body)
            + "\n</body></html>\n"
        )


def _md_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _inline(text: str) -> str:
    """Markdown's **bold** and `code` as HTML, the rest escaped."""
    text = html.escape(text, quote=False)
    text = re.sub(r"`([^`]+)`", r"<code>\1</code>", text)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", text)
