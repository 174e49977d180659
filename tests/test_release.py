"""What a user needs to reuse and cite the toolkit: a license, a citation file, a changelog, one version."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import snake_mj

ROOT = Path(__file__).resolve().parent.parent
tomllib = pytest.importorskip("tomllib")  # Python 3.11+


def test_license_is_bsd_3_clause_and_pyproject_says_so():
    """LICENSE holds the BSD 3-Clause text and pyproject.toml declares the same license."""
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License")
    assert "Neither the name of the copyright holder" in text
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["license"] == {"text": "BSD-3-Clause"}


def test_citation_cff_cites_the_software_and_the_paper():
    """CITATION.cff is valid YAML with the software's version and the paper (Yona & Or) as preferred citation."""
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert cff["version"] == snake_mj.__version__
    assert cff["license"] == "BSD-3-Clause"
    paper = cff["preferred-citation"]
    assert paper["type"] == "article"
    assert "wheeled three-link snake model" in paper["title"]
    assert [a["family-names"] for a in paper["authors"]] == ["Yona", "Or"]
    assert "doi" not in paper  # the paper file gives none: none invented


def test_changelog_has_a_section_for_this_version():
    """CHANGELOG.md follows Keep a Changelog and has a section for the current version."""
    text = (ROOT / "CHANGELOG.md").read_text()
    assert "Keep a Changelog" in text
    assert re.search(rf"^## \[{re.escape(snake_mj.__version__)}\] - \d{{4}}-\d{{2}}-\d{{2}}$", text, re.M)


def test_version_has_one_source():
    """pyproject.toml reads the version from snake_mj.__version__ (no second copy), and it is 0.2.0."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "snake_mj.__version__"}
    assert snake_mj.__version__ == "0.2.0"


def test_snake_version_prints_the_version():
    """`snake --version` prints "snake 0.2.0" and exits 0."""
    out = subprocess.run([sys.executable, "-m", "snake_mj.cli", "--version"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"snake {snake_mj.__version__}"
