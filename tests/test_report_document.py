"""The report's document model (snake_mj.report.document) writes valid documents: every Markdown table keeps
its shape whatever its cells hold ("|", line breaks, None, nan, -0.0), the HTML writer shows the same cells,
numbers are printed one way (four significant digits, no negative zero) and every image has its caption as
alt text in both documents.

report.md is parsed with markdown-it-py (GFM tables, as a Markdown viewer renders them), index.html with the
stdlib html.parser. The helpers here are also used on the built report (tests/test_report_build.py).
"""

from __future__ import annotations

import html
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from snake_mj.report.document import Document, Markup

markdown_it = pytest.importorskip("markdown_it", reason="markdown-it-py is a test dependency (pip install .[test])")


# -- parsing helpers (also used by tests/test_report_build.py) ----------------------------------------


def _raw_cells(line: str) -> int:
    """How many cells a GFM table line has: split on unescaped pipes, the outer pipes optional."""
    s = line.strip()
    s = s[1:] if s.startswith("|") else s
    s = s[:-1] if s.endswith("|") and not s.endswith("\\|") else s
    return len(re.split(r"(?<!\\)\|", s))


def _text(inline) -> str:
    """The visible text of an inline token (text and code spans; markup dropped)."""
    return "".join(c.content for c in inline.children or [] if c.type in ("text", "code_inline", "softbreak"))


def markdown_tables(md: str) -> list[dict]:
    """Each table of ``md`` as markdown-it renders it: its header and body cells (visible text), the cell count
    of each of its source lines, and its source line range."""
    tokens = markdown_it.MarkdownIt("commonmark").enable("table").parse(md)
    lines = md.splitlines()
    tables, cur, row = [], None, None
    for i, t in enumerate(tokens):
        if t.type == "table_open":
            start, end = t.map
            cur = {"header": [], "rows": [], "lines": (start, end),
                   "raw_counts": [_raw_cells(lines[k]) for k in range(start, end) if k != start + 1]}
        elif t.type == "tr_open":
            row = []
        elif t.type in ("th_open", "td_open"):
            row.append(_text(tokens[i + 1]))
        elif t.type == "tr_close":
            (cur["header"].extend(row) if not cur["header"] else cur["rows"].append(row))
        elif t.type == "table_close":
            tables.append(cur)
    return tables


def markdown_images(md: str) -> list[dict]:
    """Every image of ``md``: its alt text and source as markdown-it parses them."""
    out = []
    for t in markdown_it.MarkdownIt("commonmark").parse(md):
        for c in t.children or []:
            if c.type == "image":
                out.append({"alt": _text(c), "src": c.attrs.get("src")})
    return out


def table_problems(md: str) -> list[str]:
    """What a Markdown viewer would get wrong: a table line with more or fewer cells than its header, a line
    that looks like a table row but is not part of a rendered table."""
    problems = []
    tables = markdown_tables(md)
    for t in tables:
        n = len(t["header"])
        problems += [f"table at line {t['lines'][0] + 1}: a line has {c} cells, the header {n}"
                     for c in t["raw_counts"] if c != n]
    inside = {k for t in tables for k in range(*t["lines"])}
    problems += [f"line {k + 1} is not in a rendered table: {line[:80]!r}"
                 for k, line in enumerate(md.splitlines()) if line.lstrip().startswith("|") and k not in inside]
    return problems


class HtmlDoc(HTMLParser):
    """index.html's tables (rows of cell texts, header row first) and images (their attributes)."""

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.tables: list[list[list[str]]] = []
        self.images: list[dict] = []
        self._cell: list[str] | None = None
        self.feed(text)
        self.close()

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "img":
            self.images.append(dict(attrs))

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


# -- Document.table with hostile cells -----------------------------------------------------------------

HEADER = ["max |Delta d| diff [%]", "note", "value"]
ROWS = [["a|b", "Fig. 4: max |lambda_i|", None],
        [Markup("`x | y`"), "back\\|slash", math.nan],
        ["line\nbreak", "two\r\nlines", -0.0]]


def _doc(tmp_path: Path) -> Document:
    doc = Document("t")
    doc.table(HEADER, ROWS)
    return doc


def test_pipes_in_headers_and_cells_do_not_split_a_table(tmp_path):
    """A "|" in a header or a cell (in text, in a Markup cell's code span, after a backslash) is escaped: the table
    renders with three columns on every line and each cell shows its text. Fails with unescaped pipes (the header then
    has more cells than the delimiter row and no table renders at all)."""
    md = _doc(tmp_path).markdown(tmp_path)
    assert table_problems(md) == []
    (t,) = markdown_tables(md)
    assert t["header"] == HEADER
    assert [r[:2] for r in t["rows"][:2]] == [["a|b", "Fig. 4: max |lambda_i|"], ["x | y", "back\\|slash"]]


def test_line_breaks_none_nan_and_negative_zero_cells(tmp_path):
    """A cell with a line break stays on its row (the break becomes a space), None is "-", nan "nan", and -0.0 is
    printed "0". Fails if a newline ends the table row or a negative zero keeps its sign."""
    md = _doc(tmp_path).markdown(tmp_path)
    assert table_problems(md) == []
    (t,) = markdown_tables(md)
    assert len(t["rows"]) == len(ROWS)
    assert [r[2] for r in t["rows"]] == ["-", "nan", "0"]
    assert t["rows"][2][:2] == ["line break", "two lines"]


def test_html_writer_shows_the_same_cells(tmp_path):
    """index.html's table has the same header and cells as report.md renders (no "\\|" left in it). Fails if the
    two writers format or escape a cell differently."""
    doc = _doc(tmp_path)
    (t,) = markdown_tables(doc.markdown(tmp_path))
    (h,) = HtmlDoc(doc.html()).tables
    assert h == [t["header"]] + t["rows"]


def test_numbers_are_printed_one_way(tmp_path):
    """Floats in a column have four significant digits, fixed point from 1e-3 to 1e4 and scientific outside, in
    one style; numpy floats and ints are formatted like Python's; a number that rounds to zero loses its sign in
    cells and in prose (-0.000 -> 0.000) while a small non-zero number keeps it. Fails on 3-digit scientific
    values beside 4-digit fixed ones, or on "-0" / "-0.000"."""
    values = [6.479123, 0.00012346, -1.5e-12, 12345.6, 2.0, np.float64(-0.0), np.float32(0.5), np.int64(7), 3,
              -0.0123456, math.inf]
    doc = Document("t")
    doc.table(["x"], [[v] for v in values])
    doc.para("Delta theta = -0.000 rad and -0 l; the shift is -0.0012 rad/s, from -0.00e+00 to 1e-05.")
    doc.bullets(["gap -0.000% at omega = 2"])
    md = doc.markdown(tmp_path)
    (t,) = markdown_tables(md)
    assert [r[0] for r in t["rows"]] == ["6.479", "1.235e-04", "-1.5e-12", "1.235e+04", "2", "0", "0.5", "7", "3",
                                         "-0.01235", "inf"]
    for text in (md, doc.html()):
        assert "Delta theta = 0.000 rad and 0 l; the shift is -0.0012 rad/s, from 0.00e+00 to 1e-05." in text
        assert "gap 0.000% at omega = 2" in text
        assert "-0.000" not in text


def test_images_have_their_caption_as_alt_text(tmp_path):
    """Each image's caption is its alt text: in index.html (markup removed, entities escaped) and in report.md,
    where brackets or a backslash in a caption and a space in the file name do not break the image link. Fails on
    an <img> without alt text or a caption or path that ends the Markdown link early."""
    fig = tmp_path / "figures" / "a figure.png"
    fig.parent.mkdir()
    fig.write_bytes(b"\x89PNG\r\n\x1a\n")
    caption = "**Delta d** of both engines [%] against `omega` <rad/s> & 'slip', ending in a backslash \\"
    plain = "Delta d of both engines [%] against omega <rad/s> & 'slip', ending in a backslash \\"
    doc = Document("t")
    doc.image(fig, caption)
    (img,) = HtmlDoc(doc.html()).images
    assert img.get("alt") == plain
    (im,) = markdown_images(doc.markdown(tmp_path))
    assert im["src"] == "figures/a%20figure.png"
    assert im["alt"].replace("Delta d", "**Delta d**").replace("omega", "`omega`") == caption


def test_the_checks_catch_a_broken_table():
    """The table check itself can fail: a row with an extra cell and a header whose pipe splits it are reported
    (so a clean result on the report means something)."""
    bad_row = "| a | b |\n|---|---|\n| 1 | 2 | 3 |\n"
    assert any("3 cells, the header 2" in p for p in table_problems(bad_row))
    bad_header = "| max |Delta d| | b |\n|---|---|\n| 1 | 2 |\n"
    assert markdown_tables(bad_header) == [] and table_problems(bad_header)


# -- strings from result files are text, never markup -------------------------------------------------

HOSTILE = "<script>alert(1)</script> **b** _i_ [l](javascript:x) `c` | &amp; ~~s~~ $x$ \\ # h"


def _rendered_html(md: str) -> str:
    """report.md as a Markdown viewer renders it (CommonMark with raw HTML allowed, GFM tables)."""
    return markdown_it.MarkdownIt("commonmark", {"html": True}).enable(["table", "strikethrough"]).render(md)


def test_a_result_string_is_text_in_both_documents(tmp_path):
    """A string from a result file, passed through esc() into a paragraph, a list item, a caption and (as any
    string cell is) a table cell, shows as exactly that text in report.md rendered and in index.html: no raw HTML
    (<script>), no bold, italic, link, code, strike-through or math from its Markdown-active characters, and a
    list item or paragraph that starts like a list or heading stays text. Fails if a writer copies the string's
    markup through (the Markdown writer did: report.md held `failed: <script>...`)."""
    from snake_mj.report.document import esc

    fig = tmp_path / "f.png"
    fig.write_bytes(b"\x89PNG\r\n\x1a\n")
    doc = Document("t")
    doc.para("failed: " + esc(HOSTILE))
    doc.para(esc("1. not a list"))
    doc.bullets([esc(HOSTILE), esc("# not a heading"), esc("- not a sublist")])
    doc.image(fig, "caption " + esc(HOSTILE))
    doc.table(["h"], [["failed: " + HOSTILE]])
    md, page = doc.markdown(tmp_path), doc.html()
    # report.md sets a caption in italics as a whole (index.html: <figcaption>): the writer's, not the string's
    for rendered in (re.sub(r"<p><em>(caption .*?)</em></p>", r"<p>\1</p>", _rendered_html(md)), page):
        low = rendered.lower()
        assert "<script" not in low and "javascript:" not in low.replace("[l](javascript:x)", "")
        for tag in ("<strong>", "<b>", "<em>", "<i>", "<a ", "<code>", "<s>", "<del>", "<ol", "<h2", "<h1>h"):
            assert tag not in low.replace("<h1>t</h1>", ""), (tag, rendered)
    # the visible text is the string, in both documents
    (t,) = markdown_tables(md)
    (h,) = HtmlDoc(page).tables
    assert t["rows"] == [["failed: " + HOSTILE]] and h[1] == ["failed: " + HOSTILE]
    for rendered in (_rendered_html(md), page):
        text = html.unescape(re.sub(r"<[^>]+>", "", rendered))
        assert text.count(HOSTILE) == 4  # the paragraph, the list item, the caption and the cell
        assert "1. not a list" in text and "# not a heading" in text and "- not a sublist" in text
    (img,) = HtmlDoc(page).images
    assert img["alt"] == "caption " + HOSTILE
    (im,) = markdown_images(md)
    assert im["alt"] == "caption " + HOSTILE


def test_text_written_by_the_report_keeps_its_markup_and_never_passes_html(tmp_path):
    """The report's own text keeps its markup (**bold**, *italic*, `code`) in both documents, while a "<" or "&" in it
    is text (no raw HTML from any text); headings get GitHub's anchors, the table of contents links them and
    details blocks fold their content, in both documents. Fails if the markup is escaped away, or if an anchor or
    a fold is missing from either document."""
    doc = Document("t")
    doc.heading("Contents")
    doc.toc(2)
    doc.heading("The paper's numbers, reproduced")
    doc.para("**bold** and *it* and `--engine timestep`; |v_i| < 1e-3 & more <b>raw</b>")
    with doc.details("More about it"):
        doc.para("folded text")
    doc.heading("The paper's numbers, reproduced")
    md, page = doc.markdown(tmp_path), doc.html()
    r = _rendered_html(md)
    for rendered in (r, page):
        assert re.search(r"<(strong|b)>bold</(strong|b)>", rendered) and re.search(r"<(em|i)>it</(em|i)>", rendered)
        assert "<code>--engine timestep</code>" in rendered
        assert "&lt;b&gt;raw&lt;/b&gt;" in rendered and "|v_i| &lt; 1e-3 &amp; more" in rendered
        assert re.search(r"<details><summary>More about it</summary>\s*<p>folded text</p>\s*</details>", rendered)
    assert "[The paper's numbers, reproduced](#the-papers-numbers-reproduced)" in md
    assert "[The paper's numbers, reproduced](#the-papers-numbers-reproduced-1)" in md
    assert "<h2 id='the-papers-numbers-reproduced'>" in page and "<h2 id='the-papers-numbers-reproduced-1'>" in page
    assert "href='#the-papers-numbers-reproduced-1'" in page and "href='#contents'" not in page  # not its own heading
