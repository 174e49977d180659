"""The documentation stays true: every code block of the tutorials, of docs/getting-started.md, docs/gaits.md and
docs/api.md runs; the site builds with warnings as errors; the README stays a user's README; and no file of the
repository points at a file outside it.

A page's ```bash and ```python blocks run in order in a fresh directory, as one Python script: a bash block through
`bash -euo pipefail` (with `snake` this repository's command), the python blocks as the script's own code, so later
blocks use earlier names. Blocks fenced as ```console, ```text or ```json are shown, not run."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
BLOCK = re.compile(r"^```(bash|python)[ \t]*\n(.*?)^```[ \t]*$", flags=re.M | re.S)
#: `snake` is this checkout's command, whatever else is installed.
SNAKE = 'snake() { "$SNAKE_PYTHON" -m snake_mj.cli.main "$@"; }\n'
#: The tutorials and the pages with runnable examples (docs/api.md has its own test below).
PAGES = ["getting-started.md", "gaits.md", "reference.md", "tutorials/reproduce-paper.md", "tutorials/own-gait.md",
         "tutorials/chains.md", "tutorials/dask-map.md"]


def blocks(page: Path) -> list[tuple[str, str]]:
    """(language, code) of each runnable block of a page, in order."""
    return [(m.group(1), m.group(2)) for m in BLOCK.finditer(page.read_text())]


def page_script(page: Path) -> str:
    """The page's blocks as one Python script, its work under the `__main__` guard (as a user's script has it)."""
    body = ["import subprocess"]
    for lang, code in blocks(page):
        if lang == "bash":
            body.append(f"subprocess.run(['bash', '-euo', 'pipefail', '-c', {SNAKE + code!r}], check=True)")
        else:
            body.append(code)
    return 'if __name__ == "__main__":\n' + textwrap.indent("\n".join(body), "    ") + "\n"


def run_page(page: Path, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    script = cwd / (page.stem + "_page.py")
    script.write_text(page_script(page))
    env = dict(os.environ, PYTHONPATH=str(ROOT), SNAKE_PYTHON=sys.executable, MPLBACKEND="Agg",
               PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    return subprocess.run([sys.executable, str(script)], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=env)


def test_blocks_are_found():
    """The block pattern finds bash and python blocks and skips the shown-only ones (a pattern that finds nothing
    would make every page test pass vacuously)."""
    page = DOCS / "tutorials" / "own-gait.md"
    langs = [lang for lang, _ in blocks(page)]
    assert "bash" in langs and "python" in langs
    assert not any("venv" in code for _, code in blocks(DOCS / "getting-started.md"))  # ```console: not run


@pytest.mark.parametrize("name", PAGES)
def test_page_code_runs(name, tmp_path):
    """Every bash and python block of the page runs, in order, without error."""
    page = DOCS / name
    assert blocks(page), f"{name} has no runnable block"
    r = run_page(page, tmp_path)
    assert r.returncode == 0, f"{name}:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"


def test_reading_the_report_runs(tiny_report, tmp_path):
    """docs/tutorials/reading-report.md runs on a copy of the tiny report (its `snake report --grid tiny` reuses every
    result there), and reads the summary, the paper table and the verdicts."""
    shutil.copytree(tiny_report[0], tmp_path / "report")
    r = run_page(DOCS / "tutorials" / "reading-report.md", tmp_path)
    assert r.returncode == 0, f"{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert "grid: tiny" in r.stdout and " -> " in r.stdout


def test_api_guide_examples_run(tmp_path):
    """Every ```python block of docs/api.md, concatenated (later blocks use earlier names), runs without error."""
    code = [c for lang, c in blocks(DOCS / "api.md") if lang == "python"]
    assert len(code) >= 6
    script = tmp_path / "api_examples.py"
    script.write_text("\n".join(code))
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "0.5357" in r.stdout  # Delta d / l of the shifted circle at omega = 3.6 (the paper: 0.54)


def test_site_builds_strict(tmp_path):
    """`mkdocs build --strict` succeeds: no broken link, anchor or API reference, and the command-line reference is
    generated from the parser (every command has its section)."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)], cwd=ROOT,
                       capture_output=True, text=True, timeout=600, env=dict(os.environ, NO_MKDOCS_2_WARNING="1"))
    assert r.returncode == 0, r.stderr[-4000:]
    cli = (site / "cli.html").read_text()
    from snake_mj.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    assert all(f'id="snake-{name}"' in cli for name in sub.choices)
    assert "--omega" in cli and "cli-reference" not in cli


def test_readme_python_runs(tmp_path):
    """The README's Python example runs (its shell blocks install and build; the tutorials run those commands)."""
    code = [c for lang, c in blocks(ROOT / "README.md") if lang == "python"]
    assert code
    script = tmp_path / "readme.py"
    script.write_text("\n".join(code))
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0, r.stderr[-3000:]


def test_readme_is_a_users_readme():
    """README.md: at most 200 lines, the two commands, and no development history."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    assert "snake report --out report" in text and "bash .ci/run" in text
    for word in ("this session", "issue 2", "issue 1", "before/after", "an earlier session", "we now"):
        assert word not in text.lower(), word


def test_no_reference_outside_the_repository():
    """Code and docs cite only files of this repository (nothing beside or above its root)."""
    bad = []
    for p in ROOT.rglob("*"):
        if ".git" in p.parts or "site" in p.relative_to(ROOT).parts[:1] or not p.is_file() \
                or p.suffix not in (".py", ".md", ".toml", ".xml"):
            continue
        text = p.read_text(errors="replace")
        if re.search(r"\.\./shared|DESIGN\.md", text) and p.name != "test_docs.py":
            bad.append(str(p.relative_to(ROOT)))
    assert bad == []
