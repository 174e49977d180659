"""A tiny document model rendered to both Markdown and self-contained HTML (images and videos inlined).

The report is built once as a list of blocks; report.md links the files next to it, index.html
embeds them as base64 data URIs so it opens offline as a single file.

Text is written in one small markup, the same for both writers: Markdown's **bold**, *italic*, `code` and
backslash escapes (``\\X`` shows X as text). A string that comes from a result file (an error, a reason, a
name, a verdict) enters the document only through :func:`esc`, which escapes everything Markdown or HTML would
act on, so that a cache file's text shows as text in both documents and never as markup or HTML. Neither writer
passes raw HTML through from the text: "<" and "&" are always text.

Both writers show the same text: a table cell is formatted once (:func:`cell_text`: None as "-", floats to four
significant digits, no negative zero) and, unless it is :class:`Markup`, shown as plain text (escaped by
:func:`esc`); Markdown also escapes "|" in cells and keeps line breaks out, so that any text keeps its table's
shape. A number that rounds to zero is printed without a sign anywhere in the text ("0.000", never "-0.000").
Images carry their caption as alt text. Headings have anchors (GitHub's, in both documents) for the table of
contents (:meth:`Document.toc`); :meth:`Document.details` folds blocks behind a summary line.
"""

from __future__ import annotations

import base64
import contextlib
import html
import math
import numbers
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path


class Markup(str):
    """A table cell written in the document's markup (bold, code...), shown as such; any other string cell is
    plain text."""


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

    def table(self, header: list, rows: list[list]) -> None:
        self.blocks.append(("table", header, rows))

    def image(self, path: Path, caption: str) -> None:
        self.blocks.append(("img", Path(path), caption))

    def video(self, path: Path, caption: str) -> None:
        self.blocks.append(("video", Path(path), caption))

    def toc(self, level: int = 2) -> None:
        """A table of contents here: a link to every heading of ``level`` (and above) that the document holds when
        it is written."""
        self.blocks.append(("toc", level))

    @contextlib.contextmanager
    def details(self, summary: str) -> Iterator[None]:
        """The blocks added inside the ``with`` folded behind ``summary`` (<details>: closed until clicked, in
        both documents; GitHub renders the Markdown inside)."""
        self.blocks.append(("details", summary))
        try:
            yield
        finally:
            self.blocks.append(("/details",))

    def _anchors(self) -> dict[int, str]:
        """Each heading block's anchor (by block index): GitHub's slug of its text, "-1", "-2"... for repeats."""
        seen: dict[str, int] = {}
        out = {}
        for i, b in enumerate(self.blocks):
            if b[0] == "h":
                slug = anchor(b[2])
                k = seen.get(slug, 0)
                seen[slug] = k + 1
                out[i] = slug if k == 0 else f"{slug}-{k}"
        return out

    def _toc_items(self, level: int, anchors: dict[int, str], at: int) -> list[tuple[int, str, str]]:
        """(level, text, anchor) of every heading of ``level`` and above but the table of contents' own (the
        heading right before it, at block ``at``)."""
        return [(self.blocks[i][1], self.blocks[i][2], a) for i, a in anchors.items()
                if self.blocks[i][1] <= level and i != at - 1]

    def markdown(self, base: Path) -> str:
        out = [f"# {_md(_line(self.title))}", ""]
        anchors = self._anchors()
        for i, b in enumerate(self.blocks):
            kind = b[0]
            if kind == "h":
                out += ["#" * b[1] + " " + _md(_line(b[2])), ""]
            elif kind == "p":
                out += [_md_block(_md(_prose(b[1]))), ""]
            elif kind == "ul":
                out += [f"- {_md_block(_md(_line(x)))}" for x in b[1]] + [""]
            elif kind == "table":
                out.append(_md_row(b[1]))
                out.append("|" + "---|" * len(b[1]))
                out += [_md_row(r) for r in b[2]]
                out.append("")
            elif kind == "img":
                cap = _line(b[2])
                out += [f"![{_md_alt(cap)}]({_md_url(_rel(b[1], base))})", "", f"*{_md(cap)}*", ""]
            elif kind == "video":
                out += [f"[video: {_md_alt(_line(b[2]))}]({_md_url(_rel(b[1], base))})", ""]
            elif kind == "toc":
                items = self._toc_items(b[1], anchors, i)
                top = min((lv for lv, _, _ in items), default=2)
                out += ["  " * (lv - top) + f"- [{_md_alt(_line(t))}](#{a})" for lv, t, a in items] + [""]
            elif kind == "details":
                out += [f"<details><summary>{_inline(_line(b[1]))}</summary>", ""]
            elif kind == "/details":
                out += ["</details>", ""]
        return "\n".join(out)

    def html(self) -> str:
        parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}</title>",
                 "<style>body{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em;line-height:1.4}"
                 "table{border-collapse:collapse;font-size:0.85em}td,th{border:1px solid #bbb;padding:3px 6px}"
                 "th{background:#eee}img,video{max-width:100%}figcaption{font-style:italic;color:#444}"
                 "summary{cursor:pointer;color:#225}</style>"
                 "</head><body>", f"<h1>{html.escape(self.title)}</h1>"]
        anchors = self._anchors()
        for i, b in enumerate(self.blocks):
            kind = b[0]
            if kind == "h":
                parts.append(f"<h{b[1]} id='{anchors[i]}'>{_inline(_line(b[2]))}</h{b[1]}>")
            elif kind == "p":
                parts.append(f"<p>{_inline(_prose(b[1]))}</p>")
            elif kind == "ul":
                parts.append("<ul>" + "".join(f"<li>{_inline(_line(x))}</li>" for x in b[1]) + "</ul>")
            elif kind == "table":
                head = "".join(f"<th>{_inline(_cell_markup(h))}</th>" for h in b[1])
                body = "".join("<tr>" + "".join(f"<td>{_inline(_cell_markup(c))}</td>" for c in r) + "</tr>"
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
            elif kind == "toc":
                items = self._toc_items(b[1], anchors, i)
                top = min((lv for lv, _, _ in items), default=2)
                parts.append("<ul class='toc'>" + "".join(
                    f"<li style='margin-left:{1.5 * (lv - top):g}em'><a href='#{a}'>{_inline(_line(t))}</a></li>"
                    for lv, t, a in items) + "</ul>")
            elif kind == "details":
                parts.append(f"<details><summary>{_inline(_line(b[1]))}</summary>")
            elif kind == "/details":
                parts.append("</details>")
        parts.append("</body></html>")
        return "\n".join(parts)


#: What Markdown acts on in running text, escaped in a result string by :func:`esc` ("<" and "&" the writers keep as
#: text in any text; "_" only where it could open or close emphasis; "](" and "][" where they could make a link).
_ACTIVE = re.compile(r"[\\`*~$#]|(?<![0-9A-Za-z])_|_(?![0-9A-Za-z])|\](?=[(\[])")


def esc(text) -> str:
    """A string that comes from a result file (an error, a reason, a name) as text of the document's markup: on
    one line, every character Markdown would act on backslash-escaped (and "<", "&" kept as text by both writers),
    so that both documents show exactly the string (``<script>`` as text, ``**`` as two stars, no link). The one
    way such a string enters the document's text."""
    return _ACTIVE.sub(lambda m: "\\" + m.group(0), _line(str(text)))


def anchor(text: str) -> str:
    """GitHub's anchor of a heading: its visible text lower-cased, punctuation dropped (but "-" and "_"), spaces as
    "-" (repeats of a heading get "-1", "-2"... from :meth:`Document._anchors`)."""
    t = _plain(_line(text)).lower()
    return re.sub(r"[^\w\- ]", "", t).replace(" ", "-")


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


def _cell_markup(c) -> str:
    """A cell as markup: :class:`Markup` as it is, anything else as plain text (:func:`esc`)."""
    return _line(c) if isinstance(c, Markup) else esc(cell_text(c))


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


# -- the markup's tokens: an escaped character, a code span, a literal character -------------------------------

_TOKEN = re.compile(r"\\([!-/:-@\[-`{-~])|`([^`]*)`|(.)", re.S)  # CommonMark escapes any ASCII punctuation


def _tokens(markup: str) -> Iterator[tuple[str, str]]:
    """("esc", X) for a backslash escape, ("code", text) for a code span, ("lit", c) for any other character."""
    for m in _TOKEN.finditer(markup):
        if m.group(1) is not None:
            yield "esc", m.group(1)
        elif m.group(2) is not None:
            yield "code", m.group(2)
        else:
            yield "lit", m.group(3)


def _md(markup: str, table: bool = False) -> str:
    """Markup as Markdown: as written, but "<" and "&" always text (no raw HTML, no entity passes through from the
    text) and, in a table cell, every "|" escaped (code spans included: GFM splits cells before it parses them)."""
    out = []
    for kind, t in _tokens(markup):
        if kind == "esc":
            out.append("\\" + t)
        elif kind == "code":
            out.append("`" + (t.replace("|", "\\|") if table else t) + "`")
        elif t in "<&" or (table and t == "|"):
            out.append("\\" + t)
        else:
            out.append(t)
    return "".join(out)


def _md_block(text: str) -> str:
    """Markdown text that starts a paragraph or list item: a leading character that would make it a list, a quote,
    a heading or a rule is escaped (an error message "1. ..." or "- ..." stays text)."""
    m = re.match(r"\d{1,9}(?=[.)](?:\s|$))", text)
    if m:
        return m.group(0) + "\\" + text[m.end():]
    return "\\" + text if text[:1] in ("-", "+", "=", ">", "#", "[") else text


def _md_row(cells) -> str:
    return "| " + " | ".join(_md(_cell_markup(c), table=True) for c in cells) + " |"


def _md_alt(markup: str) -> str:
    """Alt or link text in Markdown: the markup as Markdown with every unescaped bracket and lone backslash
    escaped, so that a caption cannot end the link early."""
    out = []
    for kind, t in _tokens(markup):
        if kind == "esc":
            out.append("\\" + t)
        elif kind == "code":
            out.append("`" + t + "`")
        else:
            out.append("\\" + t if t in "[]\\<&" else t)
    return "".join(out)


def _md_url(url: str) -> str:
    """A link destination: in angle brackets when it holds spaces or parentheses."""
    return f"<{url}>" if re.search(r"[\s()<>]", url) else url


def _rel(p: Path, base: Path) -> str:
    try:
        return str(p.resolve().relative_to(base.resolve()))
    except ValueError:
        return str(p)


_BOLD = re.compile(r"\*\*(.+?)\*\*")
_ITALIC = re.compile(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])")


def _render(markup: str, bold: str, italic: str, code: str, text=html.escape) -> str:
    """Markup with **bold** and *italic* replaced by ``bold`` / ``italic`` (re templates), code spans by ``code``
    (a format string of the escaped text) and every character shown by ``text``: escaped characters and code spans
    are set aside first, so that they never take part in bold or italic."""
    held: list[str] = []
    parts = []
    for kind, t in _tokens(markup):
        if kind == "lit":
            parts.append(text(t))
            continue
        held.append(text(t) if kind == "esc" else code.format(text(t)))
        parts.append(f"\ue000{len(held) - 1}\ue001")
    s = _ITALIC.sub(italic, _BOLD.sub(bold, "".join(parts)))
    return re.sub("\ue000(\\d+)\ue001", lambda m: held[int(m.group(1))], s)


def _inline(markup: str) -> str:
    """Markup as HTML: text escaped, **bold**, *italic*, `code`, backslash escapes as their character."""
    return _render(markup, r"<b>\1</b>", r"<i>\1</i>", "<code>{}</code>")


def _plain(markup: str) -> str:
    """Markup's visible text without its markup, for alt text and anchors."""
    return _render(markup, r"\1", r"\1", "{}", text=str).strip()
