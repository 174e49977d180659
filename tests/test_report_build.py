"""`snake report` end to end on the tiny grid (build_report(grid="tiny")): report.md and index.html are
written with every section, the prose's numbers are the run's, and index.html opened in headless Chromium
loads every image and video with no console error (DevTools protocol over a small stdlib websocket client).

Chromium is Debian's `chromium` (.ci/run installs it); without it the browser test is skipped, saying so.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

from snake_mj.report.document import number_text

SECTIONS = ("Headline agreement", "The paper's numbers, reproduced", "Hybrid model vs MuJoCo, gait by gait",
            "Longer chains", "Parameter map and optimal gait", "Which predictions survive real physics",
            "The circle gait", "Videos", "Where the engines disagree and why")
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)


@pytest.mark.slow
def test_tiny_report_has_every_section(tiny_report):
    """The tiny build writes report.md, index.html and summary.json; both documents have every section
    (Longer chains included, with a table row per N = 2, 4, 5), say they are the tiny grid, and the HTML
    inlines as many images as report.md links, plus at least one video. Fails if a section, figure or
    video is missing or the tiny grid is not labelled as such."""
    out, summary, _ = tiny_report
    md, page = (out / "report.md").read_text(), (out / "index.html").read_text()
    for title in SECTIONS:
        assert f"## {title}" in md, title
        assert re.search(f"<h2 id='[^']+'>{re.escape(html.escape(title))}", page), title
    assert "tiny (--grid tiny)" in md and summary["grid"] == "tiny"
    # the headline (issue 20): a bold verdict first (in the summary, issue 29), then every sweep, the circle gait and
    # the chains included
    assert md.index("## Summary") < md.index("## Contents") < md.index("## Headline agreement")
    assert md[md.index("## Summary"):].split("\n\n")[1].startswith("**Over ")
    head = md[md.index("## Headline agreement"):md.index("## The paper's numbers")]
    assert "| circle gait (the circle study) |" in head
    assert all(f"| wave, N = {n} (longer chains) |" in head for n in (2, 4, 5))
    for n in (2, 4, 5):
        assert f"### N = {n}: point by point" in md and f"wave N{n}" in summary
    n_img = md.count("![")
    assert n_img >= 8 and page.count("<img src='data:image/png;base64,") == n_img
    assert page.count("<video ") >= 1 and md.count("[video: ") == page.count("<video ")
    assert set(summary["phase_s"]) == {"paper", "compare", "chains", "map_optimum", "real_physics", "figures_videos",
                                      "write"}
    assert (out / "map" / "map.csv").is_file() and (out / "optimal_gait.json").is_file()


@pytest.mark.slow
def test_report_says_its_units_once_and_prints_no_fraction_where_it_prints_percent(tiny_report):
    """Issue 20, item 6: the built report states its convention (slip in % of the period, the JSON's fractions
    printed in %) once, at its top (the headline section, before the first table); and the quantities it used to
    print as fractions beside the same kind in % (a search's basin "0.17", Appendix C's friction usage "3.61" where
    the circle section said "89.4 %", MuJoCo's creep "|lambda_i| / mu_i N_i is 0.5532", the torque table's relative
    difference "1.182e-05", the arbiter's "1e-5 relative") are printed in % (or not at all on the tiny grid)."""

    from snake_mj.report.headline_section import UNITS_SENTENCE

    out, _, _ = tiny_report
    md = (out / "report.md").read_text()
    assert md.count(UNITS_SENTENCE) == 1
    assert md.index(UNITS_SENTENCE) < md.index("## The paper's numbers") and md.index(UNITS_SENTENCE) < md.index("|")
    assert re.findall(r"basin \d+\.\d", md) == [] and "1e-5 relative" not in md
    assert re.findall(r"\(mu_i N_i\) is \d+\.\d+ %", md) and not re.findall(r"\(mu_i N_i\) is \d+\.\d+\.", md)
    assert re.findall(r"\(mu_i N_i\) = [\d., /]+ %", md) and not re.findall(r"\(mu_i N_i\) = [\d., ]+ along", md)
    assert "| t_singular rel. difference [%] |" in md


@pytest.mark.slow
def test_longer_chains_prose_is_the_runs_numbers(tiny_report):
    """Every agreement number the 'Longer chains' prose states per N (median and max Delta d difference,
    the worst point's Delta d of both engines) is the run's agreement.json value as formatted; a failed
    point appears with its reason; the uniform two-link statement is there. Fails if prose is written from
    frozen numbers or a failure is left out."""
    out, _, _ = tiny_report
    md = (out / "report.md").read_text()
    section = md[md.index("## Longer chains"):md.index("## Videos")]
    for n in (2, 4, 5):
        c = json.loads((out / "chains" / f"N{n}" / "agreement.json").read_text())
        s = c["summary"]
        for p in c["points"]:
            if "error" in p["difference"]:
                assert f"omega = {p['omega']:g}: {p['difference']['error'][:200]}" in section
        if not s["compared"]:
            assert f"**N = {n}** (" in section and "no point could be compared" in section
            continue
        assert f"median {100 * s['delta_d_rel_median']:.3f} %, at most {100 * s['delta_d_rel_max']:.3f} %" in section
        worst = max((p for p in c["points"] if "error" not in p["difference"]),
                    key=lambda p: abs(p["difference"]["delta_d_rel"]))
        assert (f"hybrid {worst['analytic']['delta_d_over_l']:.5f} l, MuJoCo "
                f"{worst['mujoco']['delta_d_over_l']:.5f} l") in section
    assert "A uniform two-link chain" in section and "does not move in the hybrid model" in section


@pytest.mark.slow
def test_report_tables_render_in_a_markdown_viewer(tiny_report):
    """report.md parsed as a Markdown viewer does (markdown-it-py, GFM tables): every table line has its header's
    column count, every line that looks like a table row is part of a rendered table, and the tables are those of
    index.html, cell for cell. Fails on a "|" left unescaped in a header or cell (e.g. |Delta d|), which splits it
    or stops the table rendering, or on writers that disagree."""
    from test_report_document import HtmlDoc, markdown_tables, table_problems

    out, _, _ = tiny_report
    md, page = (out / "report.md").read_text(), (out / "index.html").read_text()
    assert table_problems(md) == []
    tables, html_tables = markdown_tables(md), HtmlDoc(page).tables
    assert len(tables) == len(html_tables) == page.count("<table>") >= 10
    for t, h in zip(tables, html_tables):
        assert [t["header"]] + t["rows"] == h


@pytest.mark.slow
def test_report_reads_contents_summary_folds_one_verdicts_table(tiny_report):
    """Issue 29, item 5: a table of contents links every section's anchor (GitHub's slug in report.md, the id of its
    <h2> in index.html); the summary up front holds the headline sentence, the three-method verdicts as one table
    (a row per case, no verdict bullets) and what the paper got wrong; long explanations fold behind <details> in
    both documents; the time stepper's error bar is printed once per case, in the verdicts table, in % as the gap
    beside it (it was "+- 2.8e-03" in one table and "bar 1.9e-03" in the verdict beside it). Fails on a section
    missing from the contents, a broken anchor, verdicts as bullets or an error bar stated twice."""
    from test_report_document import HtmlDoc, markdown_tables

    from snake_mj.report.arbiter_section import OUTCOME, RULE
    from snake_mj.studies.arbiter import verdict_numbers

    out, _, _ = tiny_report
    md, page = (out / "report.md").read_text(), (out / "index.html").read_text()
    h2 = re.findall(r"^## (.+)$", md, re.M)
    toc = md[md.index("## Contents"):md.index("## Headline agreement")]
    links = re.findall(r"^- \[(.+?)\]\(#([\w-]+)\)$", toc, re.M)
    assert [t.replace("\\", "") for t, _ in links] == [t for t in h2 if t != "Contents"]
    ids = set(re.findall(r"<h[1-6] id='([^']+)'>", page))
    assert all(a in ids for _, a in links) and all(f"href='#{a}'" in page for _, a in links)
    # the summary: headline sentence, the verdicts table, the paper's errors, before any other section
    summ = md[md.index("## Summary"):md.index("## Contents")]
    arb = json.loads((out / "arbiter" / "arbiter.json").read_text())
    study = arb.get("study", arb)
    (verdicts,) = [t for t in markdown_tables(summ)]
    assert verdicts["header"][:3] == ["case", "in question", "verdict"]
    assert [r[0] for r in verdicts["rows"]] == [c["case"] for c in study["cases"]]
    k = verdicts["header"].index("time stepper error bar [%]")
    for c, row in zip(study["cases"], verdicts["rows"]):
        v = verdict_numbers(c)
        assert row[2].startswith(OUTCOME[v["outcome"]]) and c["verdict"].startswith(row[2].split(" (")[0][:20])
        assert row[k] == number_text(100 * v["error_bar"])
    assert "What the paper got wrong" in summ and md.count(RULE) == summ.count(RULE) == 1
    section = md[md.index("## Three methods"):md.index("## The geometric view")]
    assert "+- " not in section and not re.search(r"\bbar \d", section) and not re.search(r"^- \*\*", section, re.M)
    # folds
    assert md.count("<details><summary>") == page.count("<details><summary>") >= 8
    assert md.count("</details>") == page.count("</details>") == md.count("<details><summary>")
    assert len(HtmlDoc(page).tables) == len(markdown_tables(md))


#: A failed point's error as an edited cache could hold it: raw HTML and Markdown-active text, within the 60
#: characters the agreement table prints.
HOSTILE_ERROR = "<script>alert(1)</script> **b** [l](javascript:x) _i_ `c` &amp;"


@pytest.mark.slow
def test_a_cached_error_string_reaches_both_documents_as_text(tiny_report, tmp_path):
    """Issue 30, item 8: a cache file's text enters report.md and index.html escaped. A copy of the tiny report has
    one MuJoCo point of the shifted circle turned into a failed row whose error holds <script> and Markdown markup
    (written through the store, so its row checksum matches, as an edited cache can re-sign itself); the rebuild
    reuses it, and both documents show the error as text: no <script> element, no bold, link or code span from
    it, the agreement table's cell and the disagreement bullet reading the error itself. Fails on a writer that
    copies a result string's markup through (report.md held `failed: <script>...`)."""
    import csv
    import io

    from test_report_document import _rendered_html, markdown_tables

    from snake_mj.report.build import build_report
    from snake_mj.studies.store import atomic_write_text, csv_text

    src, _, _ = tiny_report
    out = tmp_path / "report"
    shutil.copytree(src, out)
    path = out / "shifted-circle" / "mujoco.csv"
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    columns = list(rows[0])
    rows[0] = dict.fromkeys(columns, "") | {"omega": rows[0]["omega"], "converged": "False", "error": HOSTILE_ERROR}
    atomic_write_text(path, csv_text(rows, columns))
    build_report(out, grid="tiny", jobs=1, videos=False)
    md, page = (out / "report.md").read_text(), (out / "index.html").read_text()
    shown = "failed: " + HOSTILE_ERROR[:60]
    for rendered in (_rendered_html(md), page):
        low = rendered.lower()
        assert "<script" not in low and "<a href=\"javascript" not in low and "<strong>b</strong>" not in low
        assert "<b>b</b>" not in low and "<code>c</code>" not in low
        text = html.unescape(re.sub(r"<[^>]+>", "", rendered))
        assert shown in text and HOSTILE_ERROR in text  # the table's cell, and the bullet's 80 characters
    section = md[md.index("### shifted-circle"):md.index("### ellipse")]
    (_, agreement) = markdown_tables(section)
    assert agreement["rows"][0][3] == shown


@pytest.mark.slow
def test_ladder_resolution_is_one_value_with_one_definition(tiny_report):
    """Issue 29: the ladder's resolution was "+- 0.5" in the table (one estimate's) and "+- 1.00 rad/s" in the
    bullets (a shift's). Every resolution the ladder section prints is now a shift's (the two estimates' half
    grid steps added, :func:`ladder_section.shift_resolution`), printed alike, and the section defines it once."""
    from snake_mj.report.ladder_section import RESOLUTION_TEXT, shift_resolution

    out, _, _ = tiny_report
    md = (out / "report.md").read_text()
    section = md[md.index("## Which predictions survive real physics"):md.index("## The circle gait")]
    lad = json.loads((out / "ladder" / "ladder.json").read_text())
    lad = lad.get("ladder", lad)
    allowed = {f"{r:.2f}" for g in lad["gaits"].values() for e in g["rungs"].values()
               for k in ("slip_onset", "reversal", "max_delta_d") if (r := shift_resolution(e, k)) is not None}
    printed = re.findall(r"(?:\+- |R = )(\d+\.\d+)", section)
    assert set(printed) <= allowed, (printed, allowed)
    assert section.count(RESOLUTION_TEXT) == 1 and md.count(RESOLUTION_TEXT) == 1


@pytest.mark.slow
def test_report_images_have_alt_text_and_no_negative_zero(tiny_report):
    """Every <img> of index.html has non-empty alt text, the alt texts are report.md's image captions in order
    and each report.md image links a file of the report; no number in either document is printed as a negative
    zero ("-0.000"). Fails on an image without a caption, a broken image link or a signed zero."""
    import urllib.parse

    from test_report_document import HtmlDoc, markdown_images

    out, _, _ = tiny_report
    md, page = (out / "report.md").read_text(), (out / "index.html").read_text()
    imgs, md_imgs = HtmlDoc(page).images, markdown_images(md)
    assert len(imgs) == len(md_imgs) >= 8
    assert all(i.get("alt", "").strip() for i in imgs)
    assert [i["alt"] for i in imgs] == [m["alt"] for m in md_imgs]
    assert all((out / urllib.parse.unquote(m["src"])).is_file() for m in md_imgs)
    signed_zero = re.compile(r"(?<![\w.)\]])-0(?:\.0*)?(?:e[-+]?\d+)?(?![\w.])")
    for text in (md, re.sub(r"base64,[^'\"]*", "", page)):
        assert signed_zero.findall(text) == []


@pytest.mark.slow
def test_tiny_report_is_quick(tiny_report):
    """The tiny grid exists so that the whole build can be tested: it must stay far below the default build.
    Measured by what it computes, which does not depend on the machine's load: at most 200 sweep rows over all
    its CSV files (135 now; the default build writes 622), and by a wall-time ceiling of 600 s that only a
    runaway build reaches. The wall time alone was the guard (200 s) until the suite ran on two pytest-xdist
    workers: the tiny build took 134 s alone (embedded cluster), 166 s on the real scheduler of the shared
    fixture, 346 s beside the other worker's tests, while the default build takes 454 s alone on this 2-core
    machine. Fails when a tiny grid grows into a real one."""
    out, _, wall = tiny_report
    rows = 0
    for path in out.rglob("*.csv"):
        with path.open() as f:
            rows += max(0, sum(1 for _ in f) - 1)
    assert rows <= 200, f"{rows} sweep rows in the tiny build"
    assert wall < 600, f"{wall:.0f} s"


# -- headless Chromium through the DevTools protocol ------------------------------------------------


class _WebSocket:
    """The client side of RFC 6455, text frames only: enough for the DevTools protocol."""

    def __init__(self, url: str, timeout: float = 60.0) -> None:
        assert url.startswith("ws://")
        hostport, _, path = url[5:].partition("/")
        host, _, port = hostport.partition(":")
        self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
                           ).encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("websocket handshake: connection closed")
            head += chunk
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"websocket handshake refused: {head[:200]!r}")
        self.buf = head.split(b"\r\n\r\n", 1)[1]

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                raise ConnectionError("websocket closed")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def send(self, text: str) -> None:
        data = text.encode()
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                bytes([0x80 | 126]) + struct.pack(">H", n) if n < 1 << 16 else
                                bytes([0x80 | 127]) + struct.pack(">Q", n))
        mask = os.urandom(4)
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def recv(self) -> str:
        parts = []
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if b1 & 0x80 else None
            data = self._read(n)
            if mask:
                data = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
            op = b0 & 0x0F
            if op == 8:
                raise ConnectionError("websocket closed by the browser")
            if op in (9, 10):  # ping / pong: not used by DevTools
                continue
            parts.append(data)
            if b0 & 0x80:
                return b"".join(parts).decode()

    def close(self) -> None:
        self.sock.close()


class _DevTools:
    """Commands and events of one page target."""

    def __init__(self, ws_url: str) -> None:
        self.ws, self.next_id, self.events = _WebSocket(ws_url), 0, []

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]
            self.events.append(msg)

    def wait_for(self, method: str, timeout: float = 60.0) -> dict:
        t_end = time.monotonic() + timeout
        for e in self.events:
            if e.get("method") == method:
                return e
        while time.monotonic() < t_end:
            msg = json.loads(self.ws.recv())
            self.events.append(msg)
            if msg.get("method") == method:
                return msg
        raise TimeoutError(method)


#: Waits for every <img> to decode and every <video> to have decoded data (or to fail), then reports each.
_CHECK_MEDIA = """(async () => {
  const wait = (v) => (v.readyState >= 2 || v.error) ? Promise.resolve() : new Promise((ok) => {
      v.addEventListener('loadeddata', ok); v.addEventListener('error', ok); setTimeout(ok, 20000); });
  const out = [];
  for (const im of document.images) {
    try { await im.decode(); } catch (e) {}
    out.push({tag: 'img', ok: im.complete && im.naturalWidth > 0, w: im.naturalWidth});
  }
  for (const v of document.querySelectorAll('video')) {
    await wait(v);
    out.push({tag: 'video', ok: !v.error && v.readyState >= 2 && v.duration > 0 && v.videoWidth > 0,
              readyState: v.readyState, duration: v.duration, w: v.videoWidth, error: v.error && v.error.message});
  }
  return JSON.stringify(out);
})()"""


def open_in_chromium(html: Path, tmp: Path) -> tuple[list[dict], list[str]]:
    """(media, errors): each <img>/<video> of ``html`` as loaded by headless Chromium, and every console
    error, uncaught exception and browser log error of the page."""
    import tempfile

    tmp.mkdir(parents=True, exist_ok=True)
    profile = Path(tempfile.mkdtemp(prefix="chromium-profile-", dir=tmp))  # fresh: no stale DevToolsActivePort
    proc = subprocess.Popen(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--mute-audio", "--autoplay-policy=no-user-gesture-required", f"--user-data-dir={profile}",
         "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        port_file = profile / "DevToolsActivePort"
        t_end = time.monotonic() + 60
        while not (port_file.exists() and port_file.read_text().strip()):
            if proc.poll() is not None:
                raise RuntimeError(f"chromium exited: {proc.stderr.read().decode()[-2000:]}")
            if time.monotonic() > t_end:
                raise RuntimeError("chromium did not open its DevTools port within 60 s")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        dt = _DevTools(pages[0]["webSocketDebuggerUrl"])
        for domain in ("Page", "Runtime", "Log"):
            dt.call(f"{domain}.enable")
        dt.call("Page.navigate", url=html.resolve().as_uri())
        dt.wait_for("Page.loadEventFired", timeout=120)
        res = dt.call("Runtime.evaluate", expression=_CHECK_MEDIA, awaitPromise=True, returnByValue=True,
                      timeout=120000)
        media = json.loads(res["result"]["value"])
        errors = []
        for e in dt.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                errors.append("console: " + " ".join(str(a.get("value", a.get("description"))) for a in p["args"]))
            elif m == "Runtime.exceptionThrown":
                errors.append("exception: " + json.dumps(p["exceptionDetails"])[:300])
            elif m == "Log.entryAdded" and p["entry"]["level"] == "error":
                errors.append(f"log ({p['entry'].get('source')}): {p['entry']['text']}")
        dt.ws.close()
        return media, errors
    finally:
        proc.kill()
        proc.wait(timeout=30)


needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                                    "(.ci/run installs it: apt-get install chromium)")


@pytest.mark.slow
@needs_chromium
def test_checker_catches_broken_media_and_console_errors(tmp_path):
    """The browser check itself can fail: a page with a corrupt PNG, a corrupt MP4 and a console.error gives
    two failed media entries and a console error (so a clean result on the report means something)."""
    bad = tmp_path / "bad.html"
    bad.write_text("<!doctype html><html><body><img src='data:image/png;base64,iVBORw0KGgoAAAA='>"
                   "<video muted src='data:video/mp4;base64,AAAAIGZ0eXBpc29t'></video>"
                   "<script>console.error('broken on purpose')</script></body></html>")
    media, errors = open_in_chromium(bad, tmp_path)
    assert [m["tag"] for m in media] == ["img", "video"] and not any(m["ok"] for m in media)
    assert any("broken on purpose" in e for e in errors)


@pytest.mark.slow
@needs_chromium
def test_report_html_loads_in_headless_chromium(tiny_report, tmp_path):
    """index.html of the tiny build in headless Chromium: every <img> decodes (naturalWidth > 0), every
    <video> decodes its H.264 data (readyState >= 2, duration > 0, videoWidth > 0, no media error), and the
    page logs no console error, exception or failed resource. Fails on a broken figure, a video the browser
    cannot play, or any page error."""
    out, _, _ = tiny_report
    media, errors = open_in_chromium(out / "index.html", tmp_path)
    assert sum(m["tag"] == "img" for m in media) == (out / "report.md").read_text().count("![")
    assert sum(m["tag"] == "video" for m in media) >= 1
    assert [m for m in media if not m["ok"]] == []
    assert errors == []

