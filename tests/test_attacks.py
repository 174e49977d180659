"""Hostile invocations of the `snake` command: options that would be silently replaced or ignored, paths and
gait files meant to break it. Each must end with its exit code (2: bad input) and one stderr line naming what
is wrong - never a traceback, never a result computed for settings other than the ones asked - quickly.

Run in-process through snake_mj.cli.main.main (fast); the one that could exhaust memory runs in a subprocess
under a memory limit."""

import resource
import subprocess
import sys
import time

import pytest

from snake_mj.cli.main import main

MAP = ["map", "--x", "beta1=0.5:0.6:0.1", "--y", "mu=0.2:0.2:0.1", "--jobs", "1", "--out", "m"]
OPT = ["optimize", "--omega-min", "2", "--omega-max", "3"]


def gait_file(kind: str, tmp_path) -> str:
    """A hostile --gait-file: non-UTF-8 bytes, an empty file, a directory, or JSON nested 20,000 deep."""
    p = tmp_path / "g.json"
    if kind == "directory":
        p.mkdir()
    else:
        p.write_bytes({"non-utf8": b'{"joints": [\xff\xfe\x81]}', "empty": b"",
                       "nested": b'{"joints": [' + b"[" * 20000 + b"]" * 20000 + b"]}"}[kind])
    return str(p)


def out_path(kind: str, tmp_path) -> str:
    """A hostile --out: an existing regular file, a directory named like a video, or a path below a regular file."""
    if kind == "file":
        (tmp_path / "taken").write_text("not a directory")
        return str(tmp_path / "taken")
    if kind == "directory.mp4":
        (tmp_path / "v.mp4").mkdir()
        return str(tmp_path / "v.mp4")
    (tmp_path / "plain").write_text("a file, not a directory")
    return str(tmp_path / "plain" / ("v.mp4" if kind == "below-a-file.mp4" else "out"))


def placed(a: str, tmp_path) -> str:
    """``a``, or for "GAIT:kind" / "OUT:kind" the hostile file it names, made in ``tmp_path``."""
    if a.startswith("GAIT:"):
        return gait_file(a.split(":", 1)[1], tmp_path)
    if a.startswith("OUT:"):
        return out_path(a.split(":", 1)[1], tmp_path)
    return a


#: (id, argv, exit code, a word stderr must hold, seconds allowed). "GAIT:kind" and "OUT:kind" are replaced by such a
#: file (gait_file, out_path).
ATTACKS = [
    # argparse's own refusals, on one line like every other (issue 19: the usage first, several lines)
    ("periodic --engine bogus (argparse)", ["periodic", "--engine", "bogus"], 2, "--engine", 5),
    ("periodic --omega abc (argparse)", ["periodic", "--omega", "abc"], 2, "--omega", 5),
    ("sweep without --out (argparse)", ["sweep", "--omega-min", "2"], 2, "--out", 5),
    ("an unknown subcommand (argparse)", ["frobnicate"], 2, "frobnicate", 5),
    ("no subcommand (was: 'the following arguments are required: cmd')", [], 2, "give a command: periodic, sweep", 5),
    # the commands without a compute-heavy attack below: refused before any work, nothing written
    ("report --out ''", ["report", "--out", ""], 2, "--out", 5),
    ("report --grid bogus", ["report", "--out", "r", "--grid", "bogus"], 2, "--grid", 5),
    ("reproduce --out ''", ["reproduce", "--out", ""], 2, "--out", 5),
    ("reproduce --jobs -1", ["reproduce", "--out", "rp", "--jobs", "-1"], 2, "--jobs", 5),
    ("compare --out ''", ["compare", "--gait", "ellipse", "--out", ""], 2, "--out", 5),
    ("compare --engines analytic,analytic", ["compare", "--gait", "ellipse", "--engines", "analytic,analytic",
                                             "--out", "c"], 2, "--engines", 5),
    ("geometry --out ''", ["geometry", "--gait", "shifted-circle", "--out", ""], 2, "--out", 5),
    ("geometry --gait nosuch", ["geometry", "--gait", "nosuch"], 2, "--gait", 5),
    ("an unknown flag (argparse)", ["periodic", "--omega", "3", "--omgea", "3"], 2, "--omgea", 5),
    ("map --omega 0 (was: computed at omega = 1)", MAP + ["--omega", "0"], 2, "--omega", 5),
    ("map --omega nan", MAP + ["--omega", "nan"], 2, "--omega", 5),
    ("map --omega -3", MAP + ["--omega=-3"], 2, "--omega", 5),
    ("map --omega inf", MAP + ["--omega", "inf"], 2, "--omega", 5),
    ("map --omega while omega is an axis (was: ignored)",
     ["map", "--x", "omega=2:3:1", "--y", "mu=0.2:0.2:0.1", "--omega", "5", "--jobs", "1", "--out", "m"], 2,
     "--omega", 5),
    ("map --out ''", MAP[:-1] + ["", "--omega", "2"], 2, "--out", 5),
    ("sweep --out ''", ["sweep", "--omega-min", "2", "--omega-max", "2", "--out", ""], 2, "--out", 5),
    ("optimize --engine mujoco (was: ignored)", OPT + ["--engine", "mujoco"], 2, "--engine", 5),
    ("optimize --bounds (was: ignored)", OPT + ["--bounds", "omega=2.5:3"], 2, "--bounds", 5),
    ("optimize --budget (was: ignored)", OPT + ["--budget", "5"], 2, "--budget", 5),
    ("optimize --method transient (was: ignored)", OPT + ["--method", "transient"], 2, "--method", 5),
    ("optimize --jobs (was: ignored)", OPT + ["--jobs", "2"], 2, "--jobs", 5),
    ("optimize --scheduler (was: ignored)", OPT + ["--scheduler", "tcp://127.0.0.1:1"], 2, "--scheduler", 5),
    ("optimize --omega-max inf", ["optimize", "--omega-min", "2", "--omega-max", "inf"], 2, "--omega-max", 5),
    ("optimize --omega-min nan", ["optimize", "--omega-min", "nan", "--omega-max", "3"], 2, "--omega-min", 5),
    ("optimize --over beta1 --omega-max inf", ["optimize", "--over", "beta1", "--omega-max", "inf", "--jobs", "1"], 2,
     "--omega-max", 5),
    ("optimize --over beta1 --budget -5", ["optimize", "--over", "beta1", "--budget", "-5", "--jobs", "1"], 2,
     "--budget", 5),
    ("map --scheduler garbage (was: a 20 s hang, then a traceback)", MAP + ["--omega", "2", "--scheduler", "garbage"],
     2, "--scheduler", 3),
    ("sweep --scheduler on a refused port (was: 10 s)", ["sweep", "--omega-min", "2", "--omega-max", "2",
                                                         "--scheduler", "tcp://127.0.0.1:1", "--out", "s.csv"],
     2, "--scheduler", 3),
    ("torque --dt 1 (was: Delta d / l 27.1 against 1.39, exit 0)", ["torque", "--engine", "mujoco", "--dt", "1"], 2,
     "--dt", 5),
    # beyond the options' ranges (snake_mj.cli.ranges) the parser refuses them; at the range's end the engine's
    # own guard still stops the run
    ("torque --engine mujoco --tau1 1e6 (was: ran on without end, MuJoCo's NaN reset and stepped on)",
     ["torque", "--engine", "mujoco", "--tau1", "1e6", "--tau2", "0"], 2, "argument --tau1: must be in", 5),
    ("torque --engine mujoco --tau1 10 (the range's end)",
     ["torque", "--engine", "mujoco", "--tau1", "10", "--tau2", "0"], 4, "lost contact", 20),
    ("periodic --engine mujoco --com-height 1e6 (was: converged, a NaN normal force, 2,505 MuJoCo lines)",
     ["periodic", "--engine", "mujoco", "--model", "prototype", "--gait", "shifted-circle", "--omega", "3.6",
      "--com-height", "1e6", "--json"], 2, "argument --com-height: must be in", 5),
    ("periodic --gait-file non-UTF-8", ["periodic", "--gait-file", "GAIT:non-utf8", "--omega", "2"], 2,
     "--gait-file", 5),
    ("periodic --gait-file empty", ["periodic", "--gait-file", "GAIT:empty", "--omega", "2"], 2, "--gait-file", 5),
    ("periodic --gait-file nested 20,000 deep (was: 'simulation failed: RecursionError', exit 4)",
     ["periodic", "--gait-file", "GAIT:nested", "--omega", "2"], 2, "nested too deeply", 5),
    ("map --x alpha0 on the three-link robot (was: a TypeError traceback)",
     ["map", "--x", "alpha0=0:1:1", "--y", "mu=0.2:0.2:0.1", "--omega", "3", "--out", "m"], 2, "--x alpha0", 5),
    ("periodic --gait-file a directory", ["periodic", "--gait-file", "GAIT:directory", "--omega", "2"], 2,
     "--gait-file", 5),
    ("periodic --model prototype --servo-bandwidth 1e4 (was: 200 periods, 72 s, not converged)",
     ["periodic", "--engine", "mujoco", "--model", "prototype", "--gait", "shifted-circle", "--omega", "3.6",
      "--servo-bandwidth", "1e4"], 2, "--servo-bandwidth", 5),
    ("periodic --servo-bandwidth just above its limit with a torque limit",
     ["periodic", "--engine", "mujoco", "--servo-bandwidth", "4142.2", "--servo-torque-limit", "0.18",
      "--omega", "3.6"], 2, "4142 rad/s", 5),
    # the servos then cannot move the joints: the run is not of the gait (sim.SHAPE_ERROR_LIMIT), a failed simulation
    ("periodic --servo-torque-limit 1e-6 (was, at 1e-12: 200 periods, 25 s, a motion reported)",
     ["periodic", "--engine", "mujoco", "--servo-bandwidth", "30", "--servo-torque-limit", "1e-6", "--omega", "3.6"],
     4, "the servos do not follow the gait", 10),
] + [  # snake orbits
    (f"orbits --omega {w} (was: 'omega must be ...', no flag named)", ["orbits", "--omega", w], 2, "--omega", 5)
    for w in ("nan", "inf", "0", "-1")
] + [
    ("orbits --starts 1e9 (was: ran on, filling memory)", ["orbits", "--omega", "3", "--starts", "1000000000"], 2,
     "--starts", 5),
    ("orbits --starts 0", ["orbits", "--omega", "3", "--starts", "0"], 2, "--starts", 5),
    ("orbits --starts -1", ["orbits", "--omega", "3", "--starts=-1"], 2, "--starts", 5),
    ("orbits --seed -1 (was: numpy's 'expected non-negative integer')", ["orbits", "--omega", "3", "--seed=-1"], 2,
     "--seed", 5),
    ("orbits --engine mujoco --starts 4 (was: ignored)", ["orbits", "--engine", "mujoco", "--omega", "3", "--starts",
                                                          "4"], 2, "--starts", 5),
    ("orbits --engine timestep --seed 4 (was: ignored)", ["orbits", "--engine", "timestep", "--omega", "3", "--seed",
                                                          "4"], 2, "--seed", 5),
    ("orbits --engine mujoco --omega 1e5", ["orbits", "--engine", "mujoco", "--omega", "1e5"], 2,
     "argument --omega: must be in", 5),
    ("orbits --mu nan", ["orbits", "--omega", "3", "--mu", "nan"], 2, "--mu", 5),
] + [  # snake render: every number named by its flag (render_video's own checks named its parameters)
    (f"render {flag} {v}", ["render", "--omega", "3", flag, v, "--out", "v.mp4"], 2, flag, 5)
    for flag, values in (("--omega", ("nan", "0", "-3", "inf")), ("--periods", ("nan", "0", "-1", "inf", "1e9")),
                         ("--fps", ("nan", "0", "-30", "inf", "1e9")), ("--width", ("0", "-640", "641", "100000")),
                         ("--height", ("0", "15", "100000")), ("--speed", ("nan", "0", "-1", "inf", "1e9")))
    for v in values
] + [
    ("render --omega 1e5 (beyond MuJoCo's frequency limit and --omega's range)",
     ["render", "--omega", "1e5", "--out", "v.mp4"], 2, "argument --omega: must be in", 5),
] + [
    (f"render --out {what}", ["render", "--omega", "3", "--out", out], 2, "--out", 5)
    for what, out in (("''", ""), ("' '", " "), (".", "."), ("a.txt", "a.txt"), ("/dev/null", "/dev/null"),
                      ("a directory v.mp4", "OUT:directory.mp4"), ("below a regular file", "OUT:below-a-file.mp4"))
] + [  # snake ladder
    ("ladder --out '' (was: wrote the whole ladder into the working directory)", ["ladder", "--out", ""], 2,
     "--out", 5),
    ("ladder --out ' '", ["ladder", "--out", " "], 2, "--out", 5),
    ("ladder --out /dev/null", ["ladder", "--out", "/dev/null"], 2, "--out", 5),
    ("ladder --out a regular file", ["ladder", "--out", "OUT:file"], 2, "--out", 5),
    ("ladder --out below a regular file", ["ladder", "--out", "OUT:below-a-file"], 2, "--out", 5),
    ("ladder --model ideal (was: ignored, the prototype's rungs ran)", ["ladder", "--out", "l", "--model", "ideal"], 2,
     "--model", 5),
    ("ladder --servo-bandwidth 1e4 (was: rungs d and e ran 60 periods a point)",
     ["ladder", "--out", "l", "--servo-bandwidth", "1e4"], 2, "--servo-bandwidth", 5),
    ("ladder --wheel-mass 1e6 (was: every point of rungs c and e failed, exit 3)",
     ["ladder", "--out", "l", "--wheel-mass", "1e6"], 2, "--wheel-mass", 5),
    ("ladder --wheel-pairs 1e6 (was: every point failed, exit 3)", ["ladder", "--out", "l", "--wheel-pairs", "1e6"], 2,
     "--wheel-pairs", 5),
    ("ladder --wheel-radius 1e6 (was: every point failed, exit 3)",
     ["ladder", "--out", "l", "--wheel-radius", "1e6"], 2, "--wheel-radius", 5),
    ("ladder --jobs 0", ["ladder", "--out", "l", "--jobs", "0"], 2, "--jobs", 5),
    ("ladder --grid tiny --full", ["ladder", "--out", "l", "--grid", "tiny", "--full"], 2, "--full", 5),
    ("ladder --scheduler garbage", ["ladder", "--out", "l", "--scheduler", "garbage"], 2, "--scheduler", 3),
] + [
    (f"ladder {flag} {v}", ["ladder", "--out", "l", flag, v], 2, flag, 5)
    for flag, values in (("--com-height", ("nan", "inf", "-1")), ("--wheel-pairs", ("0", "nan", "inf")),
                         ("--wheel-radius", ("0", "-1", "inf")), ("--wheel-mass", ("0", "nan")),
                         ("--servo-torque-limit", ("0", "-1", "nan", "inf")),
                         ("--servo-bandwidth", ("0", "nan", "inf", "-30")))
    for v in values
]


def _id(case) -> str:
    return case.values[0] if hasattr(case, "values") else case[0]


@pytest.mark.parametrize("name, argv, code, says, seconds", ATTACKS, ids=[_id(c) for c in ATTACKS])
def test_hostile_invocation(tmp_path, monkeypatch, capsys, name, argv, code, says, seconds):
    """One hostile invocation (its id says which): exits with ``code`` within ``seconds``, with exactly one stderr
    line that names ``says`` and holds no traceback, and writes nothing into the working directory but what the
    test put there. Fails where the option is silently replaced or ignored (the command then computes and exits
    0 or 3), or where the error is a traceback or several lines."""
    from snake_mj.studies.engines import warm_kernel

    warm_kernel()  # the compiled kernels loaded (compiled, on a cold cache) before the clock starts
    monkeypatch.chdir(tmp_path)
    argv = [placed(a, tmp_path) for a in argv]
    before = sorted(p.name for p in tmp_path.iterdir())
    t = time.perf_counter()
    rc = main(argv)
    took = time.perf_counter() - t
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip()]
    assert rc == code, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert says in lines[0], lines[0]
    assert took < seconds, f"{took:.1f} s"
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))  # 1 GiB: an unbounded read fails fast, not the host


def test_gait_file_dev_zero_is_refused_by_size(tmp_path):
    """`snake periodic --gait-file /dev/zero` (endless) is refused by a size limit: exit 2 within 10 s, one stderr
    line naming --gait-file, no traceback. Run in a subprocess under a 1 GiB address-space limit so that the
    unbounded read it does today fails fast instead of exhausting the machine's memory."""
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "snake_mj.cli", "periodic", "--gait-file", "/dev/zero", "--omega", "2"],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path, preexec_fn=_limit_memory)
    took = time.perf_counter() - t
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "--gait-file" in lines[0] and "Traceback" not in r.stderr, \
        r.stderr[-500:]
    assert took < 10


def test_a_scheduler_with_no_workers_is_reported_and_the_job_stops(tmp_path, monkeypatch, capsys):
    """A dask scheduler that has no workers: the sweep says so on stderr ("0 workers; waiting up to ..."), waits
    the stated time and stops with a ClusterError naming the cure, its file kept (issue 19: it waited forever,
    silently)."""
    from dask.distributed import LocalCluster

    from analytic import RobotParams, preset_gait
    from snake_mj.studies import executor
    from snake_mj.studies.engines import PeriodicPoint
    from snake_mj.studies.sweep import sweep

    monkeypatch.setattr(executor, "WORKER_WAIT_S", 1.0)
    with LocalCluster(n_workers=0, processes=False, dashboard_address="127.0.0.1:0") as cluster:
        fn = PeriodicPoint("analytic", RobotParams(), preset_gait("ellipse", 3.0))
        t = time.perf_counter()
        with pytest.raises(executor.ClusterError, match="no workers"):
            sweep(fn, [3.0, 3.5], tmp_path / "s.csv", scheduler=cluster.scheduler_address)
        assert time.perf_counter() - t < 10
    assert "0 workers; waiting up to 1 s" in capsys.readouterr().err


def test_a_figure_that_cannot_be_drawn_is_not_called_bad_input(tmp_path, monkeypatch, capsys):
    """Drawing a command's figures fails after its results are written (here matplotlib's ValueError, from the
    map's figure function): one line saying that drawing failed and where the results are, exit 4, map.csv kept
    (issue 19: it came out as 'snake: error: ...', exit 2, as if the arguments were wrong)."""
    import snake_mj.report.maps as maps_figures

    def broken(*args, **kwargs):
        raise ValueError("Image size of 1x100000000 pixels is too large")

    monkeypatch.setattr(maps_figures, "map_figures", broken)
    out = tmp_path / "m"
    rc = main(["map", "--x", "omega=2:3:1", "--y", "mu=0.2:0.2:0.1", "--jobs", "1", "--out", str(out)])
    lines = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert rc == 4, lines
    assert len(lines) == 1 and "drawing the map's figures failed (ValueError: Image size" in lines[0], lines
    assert str(out / "map.csv") in lines[0] and (out / "map.csv").is_file()
