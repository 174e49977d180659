"""The long `snake` commands say what they are doing (issue 20, item 7): progress on stderr, stdout clean.

The real program runs with stderr on a pseudo-terminal (progress bars show only on a terminal, the sweeps'
convention) and stdout on a pipe, on tiny budgets; all commands at once, in parallel, so the module costs
about its slowest command. SNAKE_TICK_DELAY=0 makes the lines that tick (work without a count of its own) show
at once instead of after 2 s, so that a fast tiny run shows them too. One more run with stderr on a pipe
checks that nothing of the progress reaches a log.
"""

from __future__ import annotations

import fcntl
import json
import os
import pty
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

#: One pytest-xdist worker runs the whole module (--dist loadgroup), so the commands run once.
pytestmark = pytest.mark.xdist_group("cli_progress")

ROOT = Path(__file__).resolve().parent.parent
SNAKE = [sys.executable, "-m", "snake_mj.cli.main"]
TIMEOUT_S = 600

#: name -> the command's arguments (the output directory, where it has one, is added by the fixture).
COMMANDS = {
    "optimize": ["optimize", "--over", "beta1", "--budget", "10", "--jobs", "1", "--omega-min", "2", "--omega-max",
                 "3", "--json"],
    "orbits": ["orbits", "--gait", "circle", "--omega", "6", "--starts", "2", "--json"],
    "compare": ["compare", "--gait", "wave", "--links", "2", "--omega-min", "3", "--omega-max", "3", "--jobs", "1",
                "--out"],
    "periodic-smooth": ["periodic", "--engine", "smooth", "--gait", "shifted-circle", "--omega", "3.6", "--json"],
    "sweep": ["sweep", "--omega-min", "3", "--omega-max", "3.5", "--omega-step", "0.5", "--out"],
}


def _start(argv: list[str], tty: bool, cwd: Path):
    """A running `snake argv`, stdout on a pipe, stderr on a pseudo-terminal of 160 columns (tty) or a pipe."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), SNAKE_TICK_DELAY="0")
    if not tty:
        return subprocess.Popen(SNAKE + argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                cwd=cwd, env=env), None
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 160, 0, 0))  # tqdm sizes its bar to it
    p = subprocess.Popen(SNAKE + argv, stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, cwd=cwd, env=env)
    os.close(slave)
    return p, master


def _read_until_done(runs: dict) -> dict[str, tuple[int, str, str]]:
    """{name: (exit code, stdout, stderr)} once every run ended, the terminals drained as they write (a full one
    would block its writer)."""
    err = {name: b"" for name in runs}
    open_ = {m: name for name, (_, m) in runs.items() if m is not None}
    deadline = time.monotonic() + TIMEOUT_S
    while open_ and time.monotonic() < deadline:
        ready, _, _ = select.select(list(open_), [], [], 0.5)
        for m in ready:
            try:
                chunk = os.read(m, 65536)
            except OSError:  # EIO: the other end closed (the process ended)
                chunk = b""
            if chunk:
                err[open_[m]] += chunk
            else:
                os.close(m)
                del open_[m]
    out = {}
    for name, (p, m) in runs.items():
        o, e = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
        out[name] = (p.returncode, o.decode(), (err[name] if m is not None else e).decode(errors="replace"))
    return out


@pytest.fixture(scope="module")
def done(tmp_path_factory) -> dict[str, tuple[int, str, str]]:
    """Every command of COMMANDS on a terminal, plus `orbits` with stderr on a pipe ("orbits-pipe"), in parallel."""
    tmp = tmp_path_factory.mktemp("progress")
    runs = {}
    for name, argv in COMMANDS.items():
        if argv[-1] == "--out":
            argv = argv + [str(tmp / (name + (".csv" if name == "sweep" else "")))]
        runs[name] = _start(argv, True, tmp)
    runs["orbits-pipe"] = _start(COMMANDS["orbits"], False, tmp)
    return _read_until_done(runs)


def _ok(done, name: str) -> str:
    """The command's stderr, once it exited 0 with one JSON object on stdout (nothing of the progress there)."""
    rc, out, err = done[name]
    assert rc == 0, err[-2000:]
    json.loads(out)
    return err


def test_optimize_shows_evaluations_and_the_best_so_far(done):
    """`snake optimize --over` shows each stage's bar: the global search and the polish counting evaluations with
    the best Delta d / l so far, then the other engine, the presets and the no-slip optimum."""
    err = _ok(done, "optimize")
    for what in ("optimize analytic Delta d / l: global search", "optimize analytic Delta d / l: polish",
                 "optimize: the optimum on mujoco", "optimize: presets at their best frequency",
                 "optimize: no-slip optimum: global search"):
        assert what in err, what
    assert "eval" in err and "best Delta d / l " in err


def test_orbits_shows_its_starts(done):
    """`snake orbits` counts its starts (then the mirror images of a symmetric gait) and the converged ones."""
    err = _ok(done, "orbits")
    assert "orbits analytic circle at omega = 6 rad/s: starts" in err and "converged" in err and "start" in err


def test_compare_says_which_pair_runs(done):
    """`snake compare` shows one line per engine pair over its whole run, beside the sweeps' bars (in words)."""
    err = _ok(done, "compare")
    assert "compare wave: analytic vs mujoco (sweeps)" in err
    assert "compare wave N2: sweep analytic" in err and "compare wave N2: sweep mujoco" in err


def test_smooth_periodic_shows_a_ticking_line(done):
    """`snake periodic --engine smooth` (up to a minute) shows what runs and for how long."""
    err = _ok(done, "periodic-smooth")
    assert "periodic orbit, smooth, shifted-circle at omega = 3.6 rad/s: 00:0" in err


def test_sweep_bar_says_what_it_computes(done):
    """The sweep's bar names the command, the engine and the gait ("sweep analytic shifted-circle")."""
    rc, out, err = done["sweep"]
    assert rc == 0 and out == ""
    assert "sweep analytic shifted-circle" in err and "2/2" in err


def test_no_progress_where_stderr_is_not_a_terminal(done):
    """With stderr on a pipe (a log) `snake orbits` prints its JSON and no progress at all."""
    err = _ok(done, "orbits-pipe")
    assert "starts" not in err and "\r" not in err
