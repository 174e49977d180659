"""The findings in README.md and the docs, written from a report's data: one value per quantity.

    python scripts/write_findings.py --report DIR   # read a built report (snake report --out DIR), write
                                                    # docs/findings.json and docs/img/headline.png, then the pages
    python scripts/write_findings.py                # rewrite the pages' blocks from docs/findings.json
    python scripts/write_findings.py --check        # exit 1 if a page's block is not what docs/findings.json gives

docs/findings.json holds what the pages print, taken from the report's own files (summary.json, paper/
paper_table.json, circle/circle.json, arbiter/arbiter.json) with the report's identity: the commit, grid, date,
machine and wall time of the build. The pages hold generated blocks between ``<!-- findings:NAME:begin -->`` and
``<!-- findings:NAME:end -->``; nothing between the markers is written by hand. The headline rows and sentence are
the report's own (snake_mj.report.headline_section), and numbers are printed as the report prints them
(snake_mj.report.document.number_text). tests/test_findings.py checks the blocks against the source and the
source against the engines.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from snake_mj.report.document import number_text  # noqa: E402

SOURCE = ROOT / "docs" / "findings.json"
HEADLINE_IMAGE = ROOT / "docs" / "img" / "headline.png"
#: Which blocks each page holds.
PAGES = {"README.md": ("headline", "timing", "paper"), "docs/index.md": ("headline",),
         "docs/findings.md": ("headline", "paper"), "docs/performance.md": ("timing",)}
#: The paper table's columns the pages print.
PAPER_KEYS = ("quantity", "paper", "ours", "ours_g10", "status")
#: The report's headline figure (snake_mj.report.comparison_section) and the longest side of its copy [px].
HEADLINE_FIGURE, HEADLINE_PX = "figures/delta_d_difference.png", 1000


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def _machine() -> str:
    model = ""
    try:
        model = next(ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                     if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{os.cpu_count()} cores" + (f" ({model})" if model else "") + f", {platform.system()} {platform.machine()}"


#: The code whose results the findings are: a report built with local changes here is not a commit's.
CODE = ("analytic", "snake_mj", "models")


def _identity(report: Path, commit: str | None) -> dict:
    """A report's identity: grid, the commit whose code built it (``commit``, default HEAD with ``dirty`` set if
    analytic/, snake_mj/ or models/ differ from it), when (summary.json's time) and on what."""
    summary = json.loads((report / "summary.json").read_text())
    built = datetime.datetime.fromtimestamp((report / "summary.json").stat().st_mtime, datetime.timezone.utc)
    return {"grid": summary["grid"], "commit": _git("rev-parse", "--short", commit or "HEAD"),
            "dirty": commit is None and bool(_git("status", "--porcelain", "--untracked-files=no", "--", *CODE)),
            "built": built.strftime("%Y-%m-%d %H:%M UTC"), "machine": _machine()}


def timing(report: Path, commit: str | None = None, load: str | None = None) -> dict:
    """The timing of a build that started from an empty directory (so its wall time is one): its identity, the
    command, wall time and stage times (summary.json), and ``load``, the machine's load during it as measured
    beside it (free text)."""
    summary = json.loads((report / "summary.json").read_text())
    return {**_identity(report, commit), "wall_s": round(summary["wall_s"], 1), "phase_s": summary["phase_s"],
            "load": load,
            "command": "snake report --out DIR" + ("" if (report / "videos").exists() else " --no-videos")}


def extract(report: Path, commit: str | None = None) -> dict:
    """What the pages print, from the report in ``report``, with the report's identity (:func:`_identity`)."""
    from snake_mj.report.headline_section import headline_rows, verdict_sentence
    from snake_mj.studies.compare import CHAIN_PLANS

    summary = json.loads((report / "summary.json").read_text())
    paper = json.loads((report / "paper" / "paper_table.json").read_text())
    circle = json.loads((report / "circle" / "circle.json").read_text())
    arbiter = json.loads((report / "arbiter" / "arbiter.json").read_text())["study"]
    cmps = {g: {"summary": s} for g, s in summary.items() if isinstance(s, dict) and "points" in s
            and not g.startswith("wave ")}
    chains = {n: {"summary": summary[f"wave {plan.name}"]} for n, plan in CHAIN_PLANS.items()
              if f"wave {plan.name}" in summary}
    rows = headline_rows(cmps, chains, circle.get("study", circle))
    return {
        "report": _identity(report, commit),
        "headline": {"sentence": verdict_sentence(rows, arbiter),
                     "rows": [dict(zip(("sweep", "points", "failed", "delta_d_rel_max", "delta_d_rel_median",
                                        "slip_abs_max", "reversal_difference"), r.cells())) for r in rows]},
        "paper": [{k: row[k] for k in PAPER_KEYS} for row in paper["rows"]],
    }


def _num(v) -> str:
    return "-" if v is None else (number_text(v) if isinstance(v, float) else str(v))


def _table(header: list[str], rows: list[list]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join(_num(c).replace("|", "\\|") for c in r) + " |" for r in rows]


def render(src: dict) -> dict[str, str]:
    """Each block's Markdown, from the source."""
    rep = src["report"]
    ident = (f"{rep['grid']} report of commit {rep['commit']}" + (" with local changes" if rep["dirty"] else "")
             + f", built {rep['built']}")
    head = src["headline"]
    # The sentence is the report's; "below" there is the report's own section
    sentence = head["sentence"].replace('("Three methods", below)', '(the report\'s "Three methods")')
    headline = [f"**{sentence}**", "",
                *_table(["sweep", "points", "failed", "max \\|Delta d\\| diff [%]", "median \\|Delta d\\| diff [%]",
                         "max slip diff [points]", "reversal diff [rad/s]"],
                        [[r[k] for k in ("sweep", "points", "failed", "delta_d_rel_max", "delta_d_rel_median",
                                         "slip_abs_max", "reversal_difference")] for r in head["rows"]]),
                "", f"MuJoCo against the hybrid model, worst sweep first; Delta d differences relative to the hybrid "
                    f"model's; slip % each engine's own, wheels MuJoCo cannot resolve left out ({ident}; generated by "
                    "scripts/write_findings.py)."]
    paper = [*_table(["quantity", "paper", "ours, g = 9.81", "ours, g = 10", "status"],
                     [[r[k] for k in PAPER_KEYS] for r in src["paper"]]),
             "", f"The hybrid model ({ident}; generated by scripts/write_findings.py)."]
    tm = src["timing"]
    phases = ", ".join(f"{k.replace('_', ' ')} {v:.0f} s" for k, v in tm["phase_s"].items())
    timing = [f"`{tm['command']}` (the {tm['grid']} grid, numba kernels compiled, every result computed afresh) took "
              f"**{tm['wall_s'] / 60:.1f} min** on {tm['machine']}" + (f", under a load of {tm['load']}" if tm["load"]
                                                                       else "")
              + f"; commit {tm['commit']}, {tm['built']} ({phases}; from the build's summary.json)."]
    return {"headline": "\n".join(headline), "paper": "\n".join(paper), "timing": "\n".join(timing)}


def _block(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- findings:{name}:begin -->\n)(.*?)(<!-- findings:{name}:end -->)", flags=re.S)


def blocks_of(text: str) -> dict[str, str]:
    """The generated blocks a page holds, by name (without the markers' newlines)."""
    return {m.group(1): m.group(2).strip("\n") for m in
            re.finditer(r"<!-- findings:(\w+):begin -->\n(.*?)<!-- findings:\1:end -->", text, flags=re.S)}


def write_pages(src: dict, check: bool = False) -> list[str]:
    """Write (or, with ``check``, compare) every page's blocks; the pages whose blocks differ."""
    out = render(src)
    stale = []
    for rel, names in PAGES.items():
        path = ROOT / rel
        text = path.read_text()
        new = text
        for name in names:
            if not _block(name).search(new):
                raise SystemExit(f"{rel}: no <!-- findings:{name}:begin/end --> markers")
            new = _block(name).sub(lambda m, name=name: m.group(1) + out[name] + "\n" + m.group(3), new)
        if new != text:
            stale.append(rel)
            if not check:
                path.write_text(new)
    return stale


def headline_image(report: Path) -> None:
    """docs/img/headline.png: the report's headline figure, resampled to HEADLINE_PX on its longest side and
    stored with a 256-colour palette (a plot's flat colours survive it; the file stays small)."""
    from PIL import Image

    with Image.open(report / HEADLINE_FIGURE) as img:
        img = img.convert("RGB")
        img.thumbnail((HEADLINE_PX, HEADLINE_PX), Image.Resampling.LANCZOS)
        img.quantize(256).save(HEADLINE_IMAGE, optimize=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", type=Path, help="a built report's directory: extract docs/findings.json from it")
    ap.add_argument("--commit", help="with --report / --timing: the commit whose code built it (default: HEAD)")
    ap.add_argument("--timing", type=Path, help="a report built from an empty directory: its wall time is the timing "
                                                "the pages print (default: keep the source's)")
    ap.add_argument("--load", help="with --timing: the machine's load during that build (as measured beside it)")
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if a page's block is stale")
    a = ap.parse_args(argv)
    old = json.loads(SOURCE.read_text()) if SOURCE.exists() else {}
    if a.report is not None or a.timing is not None:
        src = extract(a.report, a.commit) if a.report is not None else old
        src["timing"] = timing(a.timing, a.commit, a.load) if a.timing is not None else old["timing"]
        SOURCE.write_text(json.dumps(src, indent=1, ensure_ascii=False) + "\n")
        if a.report is not None:
            headline_image(a.report)
    src = json.loads(SOURCE.read_text())
    stale = write_pages(src, check=a.check)
    if a.check and stale:
        print("stale findings in " + ", ".join(stale) + ": run python scripts/write_findings.py", file=sys.stderr)
        return 1
    print(("up to date: " if a.check or not stale else "wrote: ") + ", ".join(stale or PAGES))
    return 0


if __name__ == "__main__":
    sys.exit(main())
