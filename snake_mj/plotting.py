"""Matplotlib helpers shared by the paper reproduction and the report (Agg backend, no display)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

WHEEL_COLORS = ("tab:red", "tab:blue", "tab:green")


def save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def subplots(*args, **kw):
    return plt.subplots(*args, **kw)
