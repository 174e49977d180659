"""Benchmark (issue 21): `snake report` as a user runs it, whole process, with where its time and cores go.

Runs `snake report --out DIR [--grid G]` as a subprocess into a fresh directory (every result computed afresh;
the kernels are compiled first, untimed, if the cache is cold) and prints:

1. the wall time, from exec to exit;
2. each stage's time (summary.json's phase_s) with the machine's mean CPU use over it, sampled from /proc/stat
   once a second (all cores: 100 % = every core busy; other processes on the machine count too), and the seconds
   under 60 %: where cores stood idle, e.g. one point left running at a sweep's end;
3. the engines' compute, from the result files' per-point wall_s: core-seconds and points per study and engine
   (MuJoCo: the physics-bound part);
4. the CPU the run took: the machine's busy core-seconds, the report's own process's, and the engines' (3.), with the
   wall time that CPU needs at least on this machine's cores.

    python scripts/bench_report.py [--grid default|tiny|full] [--keep DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path


def cpu_sampler(samples: list[tuple[float, float]], stop: threading.Event) -> None:
    """(time, busy fraction of all cores) once a second until ``stop``, from /proc/stat's first line."""

    def read() -> tuple[int, int]:
        with open("/proc/stat") as f:
            vals = [int(v) for v in f.readline().split()[1:9]]
        return sum(vals), vals[3] + vals[4]  # total, idle + iowait

    prev = read()
    while not stop.wait(1.0):
        cur = read()
        total, idle = cur[0] - prev[0], cur[1] - prev[1]
        samples.append((time.perf_counter(), 1.0 - idle / total if total > 0 else 0.0))
        prev = cur


def machine_busy_s() -> float:
    """Core-seconds every core of the machine has been busy since boot (/proc/stat's first line)."""
    with open("/proc/stat") as f:
        vals = [int(v) for v in f.readline().split()[1:9]]
    return (sum(vals) - vals[3] - vals[4] - vals[7]) / os.sysconf("SC_CLK_TCK")  # not idle, iowait or steal


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` so far (/proc/PID/stat), or None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def follow_cpu(pid: int, last: list[float], stop: threading.Event) -> None:
    """Keep ``last[0]`` at process ``pid``'s CPU seconds, read 10 times a second until ``stop`` or its exit."""
    while not stop.wait(0.1):
        got = process_cpu_s(pid)
        if got is None:
            return
        last[0] = got


def engine_seconds(out: Path) -> Counter:
    """{(study, engine): [core-seconds, points]} from every result CSV's wall_s column under ``out``."""
    acc: Counter = Counter()
    for f in sorted(out.rglob("*.csv")):
        with f.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows or "wall_s" not in rows[0]:
            continue
        rel = f.relative_to(out)
        study = rel.parts[0]
        hybrid = f.stem.startswith(("analytic", "hybrid")) or f.stem == "map"
        engine = "hybrid model" if hybrid else f.stem
        if study == "ladder" and not hybrid:
            engine = "mujoco (ladder rungs)"
        acc[(study, engine, "s")] += sum(float(r["wall_s"] or 0.0) for r in rows)
        acc[(study, engine, "n")] += len(rows)
    return acc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", default="default", choices=("tiny", "default", "full"))
    ap.add_argument("--keep", default=None, help="write the report here (default: a temporary directory)")
    a = ap.parse_args(argv)
    if a.keep is not None and (not a.keep.strip() or Path(a.keep).exists() and not Path(a.keep).is_dir()):
        ap.error(f"--keep must name a directory (new or empty), got {a.keep!r}")
    try:
        return _bench(a.grid, a.keep)
    except KeyboardInterrupt:  # the report (same process group) got the Ctrl-C too and stops with its results kept
        print("bench_report: stopped by SIGINT", file=sys.stderr)
        return 130


def _bench(grid: str, keep: str | None) -> int:
    from analytic.jit import kernels_cached

    if not (kernels_cached("fast_kernel") and kernels_cached("timestep_kernel")):
        print("compiling the kernels first (untimed) ...", file=sys.stderr)
        if subprocess.run([sys.executable, "-m", "analytic.warm"]).returncode != 0:
            raise SystemExit("bench_report: compiling the kernels failed (python -m analytic.warm says why)")
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} before the run")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(keep) if keep else Path(tmp) / "report"
        if out.exists() and any(out.iterdir()):
            raise SystemExit(f"bench_report: {out} is not empty: the benchmark computes every result afresh")
        samples: list[tuple[float, float]] = []
        stop = threading.Event()
        sampler = threading.Thread(target=cpu_sampler, args=(samples, stop), daemon=True)
        cmd = [sys.executable, "-m", "snake_mj.cli.main", "report", "--out", str(out), "--grid", grid]
        t0, busy0 = time.perf_counter(), machine_busy_s()
        sampler.start()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        own = [0.0]  # the report's own process: its CPU seconds, last read before it exited
        follower = threading.Thread(target=follow_cpu, args=(proc.pid, own, stop), daemon=True)
        follower.start()
        lines = [(time.perf_counter(), line) for line in proc.stderr]  # each stderr line with when it arrived
        code = proc.wait()
        wall, machine = time.perf_counter() - t0, machine_busy_s() - busy0
        stop.set()
        sampler.join()
        follower.join()
        if code not in (0, 3):
            raise SystemExit(f"bench_report: snake report exited {code}\n{''.join(x for _, x in lines)[-2000:]}")
        summary = json.loads((out / "summary.json").read_text())
        print(f"1. snake report --grid {grid}: {wall:.1f} s whole process (exit {code})")
        print("2. stages (summary.json), with the machine's CPU use over each:")
        # the stages begin where the report says its first stage ("[0/6]" compiling or "[1/6]"): after the imports
        start = next((t for t, x in lines if x.startswith(("[0/6]", "[1/6]"))), t0)
        for name, secs in summary["phase_s"].items():
            seg = [c for t, c in samples if start < t <= start + secs]
            mean = f"{100 * sum(seg) / len(seg):5.1f} %" if seg else "    - "
            idle = sum(1 for c in seg if c < 0.6)
            print(f"  {name:<16} {secs:7.1f} s   CPU {mean}   {idle:4d} s under 60 %")
            start += secs
        busy = [c for _, c in samples]
        if busy:
            print(f"  {'all':<16} {summary['wall_s']:7.1f} s   CPU {100 * sum(busy) / len(busy):5.1f} %")
        print("3. engine compute (per-point wall_s of the result files):")
        acc = engine_seconds(out)
        keys = sorted({k[:2] for k in acc}, key=lambda k: -acc[k + ("s",)])
        for study, engine in keys:
            s, n = acc[(study, engine, "s")], acc[(study, engine, "n")]
            print(f"  {study:<26} {engine:<22} {s:7.1f} core-s  {int(n):4d} points  {s / max(n, 1):6.2f} s a point")
        engines = sum(v for k, v in acc.items() if k[2] == "s")
        print(f"  {'all':<49} {engines:7.1f} core-s")
        print("4. CPU over the run:")
        print(f"  the machine, all cores busy         {machine:7.1f} core-s (other processes too)")
        print(f"  the report's own process            {own[0]:7.1f} core-s (figures, videos' share, the paper's "
              f"reference runs, writing, dask's scheduler and client)")
        print(f"  engine compute (3.)                 {engines:7.1f} core-s (mostly on the workers)")
        cores = os.cpu_count() or 1
        print(f"  a floor: that CPU on {cores} cores       {machine / cores:7.1f} s of wall time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
