"""Reproduce the paper's analytic figures (Figs. 2-13) and its table of numbers.

Usage: python scripts/reproduce_paper.py [--out results/paper] [--jobs 2] [--step 0.1]
"""

import argparse
import sys
from pathlib import Path

from snake_mj.paper.reproduce import reproduce


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="results/paper")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--step", type=float, default=0.1, help="omega step of the Fig. 9 sweep")
    a = p.parse_args()
    table = reproduce(Path(a.out), jobs=a.jobs, step=a.step)
    print((Path(a.out) / "paper_table.md").read_text())
    print(f"{table['failed_points']} failed sweep points; {table['wall_s']:.1f} s; figures in {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
