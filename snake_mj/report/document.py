"""A tiny document model rendered to both Markdown and self-contained HTML (images and videos inlined).

The report is built once as a list of blocks; report.md links the files next to it, index.html
embeds them as base64 data URIs so it opens offline as a single file.

Both writers show the same text: a table cell is formatted once (:func:`cell_text`: None as "-", floats to four
significant digits, no negative zero) and then escaped for its writer (Markdown: "|" as "\\|", line breaks as
spaces, so that any text keeps its table's shape; HTML: entities). A number that rounds to zero is printed
without a sign anywhere in the text ("0.000", never "-0.000"). Images carry their caption as alt text.
"""

from __future__ import annotations

import base64
import html
import math
import numbers
import re
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Document:
    title: str
    blocks: list[tuple] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(("h", level, text))

    def para(self, text: str) -> None:
        self.blocks.append(("p", text))

    def bullets(self, items: list[str]) -> None:
        self.blocks.append(("ul", items))

    def table(self, header: list[str], rows: list[list]) -> None:
        self.blocks.append(("table", header, rows))

    def image(self, path: Path, caption: str) -> None:
        self.blocks.append(("img", Path(path), caption))

    def video(self, path: Path, caption: str) -> None:
        self.blocks.append(("video", Path(path), caption))

    def markdown(self, base: Path) -> str:
        out = [f"# {self.title}", ""]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out += ["#" * b[1] + " " + _line(b[2]), ""]
            elif kind == "p":
                out += [_prose(b[1]), ""]
            elif kind == "ul":
                out += [f"- {_line(x)}" for x in b[1]] + [""]
            elif kind == "table":
                out.append(_md_row(b[1]))
                out.append("|" + "---|" * len(b[1]))
                out += [_md_row(r) for r in b[2]]
                out.append("")
            elif kind == "img":
                cap = _line(b[2])
                out += [f"![{_md_alt(cap)}]({_md_url(_rel(b[1], base))})", "", f"*{cap}*", ""]
            elif kind == "video":
                out += [f"[video: {_md_alt(_line(b[2]))}]({_md_url(_rel(b[1], base))})", ""]
        return "\n".join(out)

    def html(self) -> str:
        parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}</title>",
                 "<style>body{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em;line-height:1.4}"
                 "table{border-collapse:collapse;font-size:0.85em}td,th{border:1px solid #bbb;padding:3px 6px}"
                 "th{background:#eee}img,video{max-width:100%}figcaption{font-style:italic;color:#444}</style>"
                 "</head><body>", f"<h1>{html.escape(self.title)}</h1>"]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                parts.append(f"<h{b[1]}>{_inline(_line(b[2]))}</h{b[1]}>")
            elif kind == "p":
                parts.append(f"<p>{_inline(_prose(b[1]))}</p>")
            elif kind == "ul":
                parts.append("<ul>" + "".join(f"<li>{_inline(_line(x))}</li>" for x in b[1]) + "</ul>")
            elif kind == "table":
                head = "".join(f"<th>{_inline(cell_text(h))}</th>" for h in b[1])
                body = "".join("<tr>" + "".join(f"<td>{_inline(cell_text(c))}</td>" for c in r) + "</tr>"
                               for r in b[2])
                parts.append(f"<table><tr>{head}</tr>{body}</table>")
            elif kind == "img":
                data = base64.b64encode(b[1].read_bytes()).decode()
                cap = _line(b[2])
                parts.append(f"<figure><img src='data:image/png;base64,{data}' alt='{html.escape(_plain(cap))}'>"
                             f"<figcaption>{_inline(cap)}</figcaption></figure>")
            elif kind == "video":
                data = base64.b64encode(b[1].read_bytes()).decode()
                cap = _line(b[2])
                parts.append(f"<figure><video controls loop muted src='data:video/mp4;base64,{data}' "
                             f"aria-label='{html.escape(_plain(cap))}'></video>"
                             f"<figcaption>{_inline(cap)}</figcaption></figure>")
        parts.append("</body></html>")
        return "\n".join(parts)


def cell_text(c) -> str:
    """A table cell's text, the same in report.md and index.html (before escaping for either): None as "-",
    bools and integers as they are, other numbers by :func:`number_text`, text on one line with no negative zero."""
    if c is None:
        return "-"
    if isinstance(c, (bool, numbers.Integral)):
        return str(c)
    if isinstance(c, numbers.Real):
        return number_text(float(c))
    return _line(str(c))


def number_text(x: float) -> str:
    """Four significant digits for every float: fixed point from 1e-3 to 1e4, scientific outside (1.23e-05, not
    1.23e-5 beside 0.0123); trailing zeros dropped; a zero is "0" whatever its sign; nan and +-inf by name."""
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if x == 0:
        return "0"
    s = f"{x:.4g}"
    if "e" in s or abs(float(s)) < 1e-3:  # .4g keeps 1e-4 <= |x| < 1e-3 fixed: make it scientific like the rest
        s = f"{x:.3e}"
    mant, _, exp = s.partition("e")
    if "." in mant:
        mant = mant.rstrip("0").rstrip(".")
    return mant + ("e" + exp if exp else "")


#: A printed number that is zero but signed ("-0", "-0.000", "-0.0e+00"), not inside a word or a longer number.
_NEGATIVE_ZERO = re.compile(r"(?<![\w.)\]])-(?=0(?:\.0*)?(?:[eE][-+]?\d+)?(?![\w.]))")


def _prose(text: str) -> str:
    """Prose as printed: a number that rounds to zero loses its minus sign (-0.000 -> 0.000)."""
    return _NEGATIVE_ZERO.sub("", str(text))


def _line(text: str) -> str:
    """Prose that must stay on one line (a heading, list item, caption or table cell): line breaks as spaces."""
    return re.sub(r"[ \t]*(?:\r\n|\r|\n)[ \t]*", " ", _prose(text))


def _md_cell(text: str) -> str:
    """Escape a cell for a Markdown table: each "|" as "\\|" (backslashes right before it doubled, so they stay
    text), so that a cell's text never splits it."""
    return re.sub(r"(\\*)\|", lambda m: m.group(1) * 2 + "\\|", text)


def _md_row(cells) -> str:
    return "| " + " | ".join(_md_cell(cell_text(c)) for c in cells) + " |"


def _md_alt(text: str) -> str:
    """Alt or link text in Markdown: brackets and backslashes escaped so that a caption cannot end the link early."""
    return re.sub(r"([\\\[\]])", r"\\\1", text)


def _md_url(url: str) -> str:
    """A link destination: in angle brackets when it holds spaces or parentheses."""
    return f"<{url}>" if re.search(r"[\s()<>]", url) else url


def _plain(text: str) -> str:
    """Text without the inline markup of :func:`_inline`, for alt text."""
    t = re.sub(r"\*\*(.+?)\*\*", r"\1", text)
    t = re.sub(r"`(.+?)`", r"\1", t)
    return re.sub(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])", r"\1", t).strip()


def _rel(p: Path, base: Path) -> str:
    try:
        return str(p.resolve().relative_to(base.resolve()))
    except ValueError:
        return str(p)


def _inline(text: str) -> str:
    """Escape, then the Markdown inline subset we use: **bold**, *italic*, `code`."""
    t = html.escape(text)
    t = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)
    t = re.sub(r"`(.+?)`", r"<code>\1</code>", t)
    t = re.sub(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])", r"<i>\1</i>", t)
    return t
