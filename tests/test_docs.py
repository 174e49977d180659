"""docs/api.md stays true: its Python examples run, in order, as one script; and no file of the repository
points at a file outside it."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_api_guide_examples_run(tmp_path):
    """Every ```python block of docs/api.md, concatenated (later blocks use earlier names), runs without error."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), flags=re.S)
    assert len(blocks) >= 6
    script = tmp_path / "api_examples.py"
    script.write_text("\n".join(blocks))
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "0.5357" in r.stdout  # Delta d / l of the shifted circle at omega = 3.6 (the paper: 0.54)


def test_no_reference_outside_the_repository():
    """Code and docs cite only files of this repository (nothing beside or above its root)."""
    bad = []
    for p in ROOT.rglob("*"):
        if ".git" in p.parts or not p.is_file() or p.suffix not in (".py", ".md", ".toml", ".xml"):
            continue
        text = p.read_text(errors="replace")
        if re.search(r"\.\./shared|DESIGN\.md", text) and p.name != "test_docs.py":
            bad.append(str(p.relative_to(ROOT)))
    assert bad == []
