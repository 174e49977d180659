"""Exit codes of every `snake` command (README: 2 bad input naming the parameter, 3 ran but did not converge /
some points failed, 4 a simulation failed, saying where), and the chain options (--links N, --gait wave,
--gait-file) end to end.

Fast by design: the analytic engine, one-point grids, `snake_mj.cli.main.main([...])` in process (a command
that raised would fail the test, so "no traceback" holds there too); the real processes run once, in
parallel, for the no-traceback check. Where no cheap real case exists, monkeypatch makes the engine fail
(HybridOptions with max_events_per_period = 0 gives a genuine HybridSimulationError) or stands in for the
expensive study (report, reproduce). Each behaviour the README promises is a plain test."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from snake_mj.cli.main import main
from snake_mj.studies.sweep import columns_for

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
PI = math.pi

# --gait-file contents used below (written into the test's working directory).
GAIT_FILES = {
    # the shifted-circle preset (Eq. 9) as a Fourier gait: phi1 = -0.2pi + 0.1pi sin, phi2 = 0.2pi + 0.1pi cos
    "sc.json": json.dumps({"joints": [{"offset": -0.2 * PI, "sin": [0.1 * PI]},
                                      {"offset": 0.2 * PI, "cos": [0.1 * PI]}]}),
    "three_joints.json": json.dumps({"joints": [{"sin": [0.3]}, {"sin": [0.3]}, {"sin": [0.3]}]}),
    "bad.json": '{"joints": [{"offset": 0.0}',
    "nojoints.json": '{"omega": 2.0}',
    "unknown.json": json.dumps({"joints": [{"offset": 0.0, "bogus": 1.0}, {"sin": [0.3]}]}),
}


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """An empty working directory holding only the gait files (so 'nothing was written' can be checked)."""
    monkeypatch.chdir(tmp_path)
    for name, text in GAIT_FILES.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "afile").write_text("")
    return tmp_path


def written(workdir: Path) -> list[str]:
    """What a command left in the working directory besides the fixture's files."""
    keep = set(GAIT_FILES) | {"afile"}
    return sorted(str(p.relative_to(workdir)) for p in workdir.rglob("*") if p.name not in keep)


def err_lines(err: str) -> list[str]:
    return [x for x in err.splitlines() if x.strip()]


def no_converge_options(monkeypatch, module: str) -> None:
    """Make every hybrid integration in ``module`` fail for real: HybridOptions(max_events_per_period=0)."""
    import importlib

    from analytic.options import HybridOptions

    monkeypatch.setattr(importlib.import_module(module), "HybridOptions",
                        lambda *a, **k: HybridOptions(**{**k, "max_events_per_period": 0}))


# -- 2: bad input ----------------------------------------------------------------------------------

GAIT_CASES = [  # (options, the parameter the error must name); for every command with gait options
    (["--links", "1"], "--links"),
    (["--links", "9"], "--links"),
    (["--links", "4", "--gait", "shifted-circle"], "--links 4"),
    (["--alpha3", "0.1"], "--alpha3"),
    (["--links", "3", "--gait", "wave", "--alpha3", "0.1"], "--alpha3"),
    (["--lag", "0.3"], "--lag"),
    (["--gait-file", "three_joints.json"], "--gait-file"),
    (["--gait-file", "bad.json"], "--gait-file bad.json"),
    (["--gait-file", "nojoints.json"], "joints"),
    (["--gait-file", "unknown.json"], "bogus"),
    (["--gait-file", "missing.json"], "--gait-file missing.json"),
    (["--gait", "wave", "--beta1", "0.2"], "--beta1"),
    (["--links", "4", "--gait", "wave", "--m5", "0.2"], "--m5"),
    (["--links", "4", "--gait", "wave", "--mu4", "0.2"], "--mu4"),
    (["--mu1", "-0.1"], "mu1"),
]
ROBOT_CASES = [  # for the studies without gait options (compare, report)
    (["--links", "1"], "--links"),
    (["--links", "9"], "--links"),
    (["--m5", "0.2"], "--m5"),
    (["--mu1", "-0.1"], "mu1"),
]
COMMANDS = {  # a valid command line of each, minus what the cases add
    "periodic": ["periodic", "--omega", "2"],
    "sweep": ["sweep", "--omega-min", "2", "--omega-max", "2", "--out", "s.csv"],
    "optimize": ["optimize", "--omega-min", "2", "--omega-max", "3"],
    "render": ["render", "--engine", "analytic", "--omega", "2", "--periods", "1", "--out", "v.mp4"],
    "compare": ["compare", "--gait", "shifted-circle", "--omega-min", "2", "--omega-max", "2", "--out", "cmp"],
    "report": ["report", "--no-videos", "--out", "rep"],
    "reproduce": ["reproduce", "--out", "paper"],
}
OTHER_CASES = [
    (["sweep", "--jobs", "0"], "--jobs"),
    (["compare", "--jobs", "0"], "--jobs"),
    (["report", "--jobs", "0"], "--jobs"),
    (["reproduce", "--jobs", "0"], "--jobs"),
    (["sweep", "--out", "/proc/x.csv"], "--out"),
    (["sweep", "--out", "afile/x.csv"], "--out"),
    (["sweep", "--out", "."], "--out"),
    (["render", "--out", "/proc/v.mp4"], "--out"),
    (["render", "--out", "v.avi"], "--out"),
    (["render", "--periods", "0"], "periods"),
    (["compare", "--out", "afile"], "--out"),
    (["compare", "--out", "/proc/cmp"], "--out"),
    (["compare", "--omega-min", "2", "--omega-max", "2", "--omega-step", "1e-9", "--omega-max", "100"],
     "--omega-step"),
    (["compare", "--gait", "amplitude-ellipse"], "--omega-min"),
    (["compare", "--lag", "0.3"], "--lag"),
    (["report", "--out", "afile"], "--out"),
    (["report", "--out", "/proc/rep"], "--out"),
    (["reproduce", "--out", "afile"], "--out"),
    (["reproduce", "--out", "/proc/paper"], "--out"),
    (["optimize", "--omega-min", "3", "--omega-max", "2"], "--omega-min"),
    (["periodic", "--omega", "-1"], "omega"),
]


def _cases():
    for cmd in ("periodic", "sweep", "optimize", "render"):
        for opts, name in GAIT_CASES:
            yield pytest.param(COMMANDS[cmd] + opts, name, id=f"{cmd} {' '.join(opts)}")
    for cmd in ("compare", "report"):
        for opts, name in ROBOT_CASES:
            yield pytest.param(COMMANDS[cmd] + opts, name, id=f"{cmd} {' '.join(opts)}")
    for opts, name in OTHER_CASES:
        yield pytest.param(COMMANDS[opts[0]] + opts[1:], name, id=" ".join(opts))


def assert_bad_input(argv: list[str], name: str, workdir: Path, capsys) -> None:
    capsys.readouterr()
    assert main(argv) == 2
    err = err_lines(capsys.readouterr().err)
    # "snake: error:" from a command's checks, "snake CMD: error: argument --X:" from the parser's (a range)
    assert len(err) == 1 and re.match(r"snake( [a-z]+)?: error:", err[0]), err
    assert name in err[0], err
    assert written(workdir) == [], "bad input must be refused before anything is written"


@pytest.mark.parametrize("argv, name", list(_cases()))
def test_bad_input_exits_2_naming_the_parameter(workdir, capsys, argv, name):
    """Bad input to any command exits 2 with one 'snake: error:' line on stderr that names the parameter,
    before anything is written (argparse re-parses later options, so the last --out / --omega-max wins)."""
    assert_bad_input(argv, name, workdir, capsys)


@pytest.mark.parametrize("argv, name", [
    (COMMANDS["sweep"] + ["--omega-step", "0"], "--omega-step"),
    (COMMANDS["compare"] + ["--omega-step", "0"], "--omega-step"),
    (COMMANDS["reproduce"] + ["--step", "0"], "--step"),
    (COMMANDS["sweep"] + ["--omega-min", "3", "--omega-max", "2"], "--omega-m"),
    (COMMANDS["compare"] + ["--omega-min", "3", "--omega-max", "2"], "--omega-m"),
], ids=["sweep step 0", "compare step 0", "reproduce step 0", "sweep min > max", "compare min > max"])
def test_bad_grid_names_the_flag(workdir, capsys, argv, name):
    """--omega-step 0 or --omega-min > --omega-max (sweep, compare), --step 0 (reproduce): exit 2 naming the flag."""
    assert_bad_input(argv, name, workdir, capsys)


@pytest.mark.parametrize("cmd", ["periodic", "sweep", "optimize", "render", "compare", "report"])
def test_negative_mu_names_mu(workdir, capsys, cmd):
    """A negative --mu (all wheels) exits 2 naming --mu."""
    assert_bad_input(COMMANDS[cmd] + ["--mu", "-0.1"], "--mu", workdir, capsys)


def test_optimize_nonpositive_omega_min_names_it(workdir, capsys):
    """`snake optimize --omega-min 0` exits 2 naming --omega-min."""
    assert_bad_input(COMMANDS["optimize"][:1] + ["--omega-min", "0", "--omega-max", "3"], "--omega-min",
                     workdir, capsys)


@pytest.mark.parametrize("cmd", ["compare", "report"])
def test_three_link_study_with_a_longer_chain_is_refused(workdir, capsys, cmd):
    """`snake compare --gait shifted-circle --links 4` (a three-link preset) and `snake report --links 4` (the
    paper's robot) exit 2 naming --links before anything is written (compare used to run every point to a
    failure and crash writing agreement.json; report used to start the paper figures first)."""
    assert_bad_input(COMMANDS[cmd] + ["--links", "4"], "--links", workdir, capsys)


SUBPROCESS_CASES = {  # one bad input per command, run as the real `snake` process
    "periodic": COMMANDS["periodic"] + ["--links", "4", "--gait", "shifted-circle"],
    "sweep": COMMANDS["sweep"] + ["--gait-file", "bad.json"],
    "optimize": COMMANDS["optimize"] + ["--gait", "wave", "--beta1", "0.2"],
    "render": COMMANDS["render"] + ["--links", "4", "--gait", "wave", "--m5", "0.2"],
    "compare": COMMANDS["compare"] + ["--jobs", "0"],
    "report": COMMANDS["report"] + ["--links", "9"],
    "reproduce": COMMANDS["reproduce"] + ["--out", "afile"],
}


def test_bad_input_processes_print_one_line_and_no_traceback(workdir):
    """The real processes (all seven commands, started together): exit 2, one stderr line, no traceback."""
    procs = {cmd: subprocess.Popen([sys.executable, "-m", "snake_mj.cli.main", *argv], cwd=workdir, env=ENV,
                                   text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for cmd, argv in SUBPROCESS_CASES.items()}
    try:
        for cmd, p in procs.items():
            out, err = p.communicate(timeout=60)
            assert p.returncode == 2, (cmd, err)
            assert "Traceback" not in err and len(err_lines(err)) == 1, (cmd, err)
            assert re.match(r"snake( [a-z]+)?: error:", err) and out == "", (cmd, err)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
    assert written(workdir) == []


# -- 3: did not converge / some points failed -------------------------------------------------------
# The analytic engine under change makes real non-converging cases come and go (the circle gait at omega = 2
# was one: its all-stick orbit broke the Coulomb law). So the engine is made to stop short for real: the
# fixed-point solver with tol = 1e-300, one Newton step and one plain period never converges, and reports
# converged = false with its residual, as any non-converged orbit does.

STALL_PATCH = """
import analytic.optimize, analytic.poincare
_real = analytic.poincare.periodic_fixed_point
def _stalled(robot, gait, tol=1e-8, options=None, **kw):
    return _real(robot, gait, 1e-300, options, **{**kw, "max_newton": 1, "max_periods": 1})
analytic.poincare.periodic_fixed_point = analytic.optimize.periodic_fixed_point = _stalled
"""
FAIL_PATCH = """
import analytic.options, analytic.poincare, analytic.hybrid
def _failing(*a, **k):
    return analytic.options.HybridOptions(**{**k, "max_events_per_period": 0})
analytic.poincare.HybridOptions = analytic.hybrid.HybridOptions = _failing
"""


def not_converging(monkeypatch) -> None:
    """Make the analytic fixed-point solver stop before it converges (STALL_PATCH, through monkeypatch)."""
    import analytic.optimize
    import analytic.poincare

    real = analytic.poincare.periodic_fixed_point

    def stalled(robot, gait, tol=1e-8, options=None, **kw):
        return real(robot, gait, 1e-300, options, **{**kw, "max_newton": 1, "max_periods": 1})

    monkeypatch.setattr(analytic.poincare, "periodic_fixed_point", stalled)
    monkeypatch.setattr(analytic.optimize, "periodic_fixed_point", stalled)


def test_periodic_not_converged_exits_3(workdir, capsys, monkeypatch):
    """`snake periodic --json` on an orbit that does not converge: prints converged false, exits 3, and says
    why in one stderr line."""
    not_converging(monkeypatch)
    assert main(["periodic", "--engine", "analytic", "--omega", "5", "--json"]) == 3
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert out["converged"] is False and out["omega"] == 5.0
    err = err_lines(cap.err)
    assert len(err) == 1 and err[0].startswith("not converged") and "residual" in err[0], err


def test_sweep_with_a_non_converged_point_exits_3(workdir, capsys, monkeypatch):
    """A sweep whose points do not converge writes every point with its reason (never drops one) and exits 3."""
    not_converging(monkeypatch)
    argv = ["sweep", "--omega-min", "2", "--omega-max", "5", "--omega-step", "3", "--jobs", "1", "--out", "s.csv"]
    assert main(argv) == 3
    err = capsys.readouterr().err
    assert "2 points asked" in err and "2 failed or not converged" in err and "omega = 5.0: not converged" in err
    rows = {float(r["omega"]): r for r in csv.DictReader(open("s.csv"))}
    assert sorted(rows) == [2.0, 5.0]
    assert all(r["converged"] == "False" and r["error"].startswith("not converged") for r in rows.values())


def test_sweep_with_a_failed_simulation_exits_3_with_the_reason(workdir, capsys, monkeypatch):
    """A sweep point whose simulation fails (HybridSimulationError) is written with the error, time and mode,
    and the sweep exits 3 (README: a sweep exits 3 if any point failed)."""
    no_converge_options(monkeypatch, "analytic.poincare")
    assert main(["sweep", "--omega-min", "5", "--omega-max", "5", "--jobs", "1", "--out", "s.csv"]) == 3
    assert "1 failed or not converged" in capsys.readouterr().err
    (row,) = csv.DictReader(open("s.csv"))
    assert row["converged"] == "False" and row["error"].startswith("HybridSimulationError")
    assert "t = " in row["error"] and "mode = " in row["error"]


def test_compare_with_a_non_converged_point_exits_3(workdir, capsys, monkeypatch):
    """`snake compare` whose analytic point does not converge: the point counts as failed in agreement.json
    (the MuJoCo side still runs) and the command exits 3."""
    not_converging(monkeypatch)
    assert main(["compare", "--gait", "shifted-circle", "--omega-min", "2", "--omega-max", "2", "--jobs", "1",
                 "--out", "cmp"]) == 3
    summary = json.loads(capsys.readouterr().out)
    assert summary["points"] == 1 and summary["failed"] == 1
    agreement = json.loads(Path("cmp/agreement.json").read_text())
    assert "error" in agreement["points"][0]["difference"]
    assert agreement["points"][0]["mujoco"]["converged"] is True


def test_compare_with_a_failed_simulation_exits_3(workdir, capsys, monkeypatch):
    """A compare whose analytic simulation fails (HybridSimulationError) keeps the point as failed, exits 3."""
    no_converge_options(monkeypatch, "analytic.poincare")
    assert main(["compare", "--gait", "shifted-circle", "--omega-min", "5", "--omega-max", "5", "--jobs", "1",
                 "--out", "cmp"]) == 3
    assert json.loads(capsys.readouterr().out)["failed"] == 1
    (row,) = csv.DictReader(open("cmp/analytic.csv"))
    assert row["error"].startswith("HybridSimulationError")


def test_optimize_not_converged_exits_3(workdir, capsys, monkeypatch):
    """`snake optimize` where no orbit converges exits 3 (ran, did not converge), not 4."""
    not_converging(monkeypatch)
    assert main(["optimize", "--omega-min", "3", "--omega-max", "4"]) == 3


def _fake_report(failed: int, paper_failed: int):
    def build_report(out, **kw):
        return {"shifted-circle": {"points": 3, "failed": failed}, "ellipse": {"points": 2, "failed": 0},
                "paper_failed_points": paper_failed, "wall_s": 0.0}
    return build_report


@pytest.mark.parametrize("failed, paper_failed, code", [(0, 0, 0), (1, 0, 3), (0, 2, 3)])
def test_report_exit_code_follows_failed_points(workdir, capsys, monkeypatch, failed, paper_failed, code):
    """`snake report` exits 3 when a comparison or a paper sweep has failed points, 0 otherwise (the study
    itself is stubbed: the real one takes ~1.5 min)."""
    import snake_mj.report.build as build

    monkeypatch.setattr(build, "build_report", _fake_report(failed, paper_failed))
    assert main(["report", "--no-videos", "--out", "rep"]) == code
    assert ("failed or non-converged points" in capsys.readouterr().err) == bool(code)


@pytest.mark.parametrize("failed, code", [(0, 0), (3, 3)])
def test_reproduce_exit_code_follows_failed_points(workdir, capsys, monkeypatch, failed, code):
    """`snake reproduce` prints the table and exits 3 when sweep points failed, 0 otherwise (study stubbed)."""
    import snake_mj.paper.reproduce as rep

    def reproduce(out, jobs=2, step=0.1, robot=None):
        out.mkdir(parents=True, exist_ok=True)
        (out / "paper_table.md").write_text("| quantity |\n")
        return {"failed_points": failed, "wall_s": 0.0}

    monkeypatch.setattr(rep, "reproduce", reproduce)
    assert main(["reproduce", "--out", "paper"]) == code
    cap = capsys.readouterr()
    assert "| quantity |" in cap.out and f"{failed} failed sweep points" in cap.err


# -- 4: a simulation failed --------------------------------------------------------------------------


def assert_simulation_failed(err: str) -> None:
    """One stderr line: 'snake: simulation failed: HybridSimulationError: ...' with where (time, mode, state)."""
    lines = err_lines(err)
    assert len(lines) == 1, lines
    assert lines[0].startswith("snake: simulation failed: HybridSimulationError"), lines
    assert "t = " in lines[0] and "mode = " in lines[0] and "state = " in lines[0], lines


def test_processes_exit_3_and_4_without_a_traceback(workdir):
    """The real processes (the engine stopped short / failing, patched before main runs): `snake periodic`
    exits 3 printing converged false with one stderr line, and 4 with one line giving time, mode and state;
    neither prints a traceback."""
    argv = ["periodic", "--omega", "5", "--json"]
    cases = {3: STALL_PATCH, 4: FAIL_PATCH}
    procs = {code: subprocess.Popen([sys.executable, "-c", patch + "import sys\nfrom snake_mj.cli.main import main\n"
                                     f"sys.exit(main({argv!r}))"], cwd=workdir, env=ENV, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for code, patch in cases.items()}
    try:
        got = {code: (p.communicate(timeout=60), p.returncode) for code, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
    (out3, err3), rc3 = got[3]
    assert rc3 == 3 and json.loads(out3)["converged"] is False, err3
    assert "Traceback" not in err3 and len(err_lines(err3)) == 1 and err3.startswith("not converged"), err3
    (out4, err4), rc4 = got[4]
    assert rc4 == 4 and out4 == "" and "Traceback" not in err4, err4
    assert_simulation_failed(err4)


def test_periodic_simulation_failure_exits_4(workdir, capsys, monkeypatch):
    """`snake periodic` whose hybrid integration fails exits 4 with one line giving time, mode and state."""
    no_converge_options(monkeypatch, "analytic.poincare")
    assert main(["periodic", "--omega", "5", "--json"]) == 4
    cap = capsys.readouterr()
    assert cap.out == ""
    assert_simulation_failed(cap.err)


def test_optimize_simulation_failure_exits_4(workdir, capsys, monkeypatch):
    """`snake optimize` whose hybrid integration fails exits 4 with one line giving time, mode and state."""
    no_converge_options(monkeypatch, "analytic.poincare")
    assert main(["optimize", "--omega-min", "5", "--omega-max", "6"]) == 4
    assert_simulation_failed(capsys.readouterr().err)


def test_render_simulation_failure_exits_4(workdir, capsys, monkeypatch):
    """`snake render --engine analytic` whose simulation fails exits 4 (before any OpenGL) and writes no MP4."""
    no_converge_options(monkeypatch, "analytic.hybrid")
    assert main(COMMANDS["render"][:3] + ["--omega", "5", "--periods", "1", "--out", "v.mp4"]) == 4
    assert_simulation_failed(capsys.readouterr().err)
    assert written(workdir) == []


@pytest.mark.parametrize("cmd", ["report", "reproduce"])
def test_study_simulation_failure_exits_4(workdir, capsys, monkeypatch, cmd):
    """A HybridSimulationError escaping `snake report` / `reproduce` (outside a sweep) exits 4 with one line."""
    import numpy as np

    import snake_mj.paper.reproduce as rep
    import snake_mj.report.build as build
    from analytic.hybrid import HybridSimulationError

    def fail(*a, **k):
        raise HybridSimulationError("no Coulomb-consistent mode", 0.25, np.zeros(6), (1, 0, 0))

    monkeypatch.setattr(build, "build_report", fail)
    monkeypatch.setattr(rep, "reproduce", fail)
    assert main(COMMANDS[cmd]) == 4
    assert_simulation_failed(capsys.readouterr().err)


# -- the chain options end to end ---------------------------------------------------------------------


def test_periodic_four_link_wave_has_four_slip_entries(workdir, capsys):
    """`snake periodic --links 4 --gait wave --omega 3 --json`: one JSON object whose slip_percent has one entry
    per wheel (4), each a percentage; exit 0, or 3 with converged false (convergence is not what this checks)."""
    rc = main(["periodic", "--links", "4", "--gait", "wave", "--omega", "3", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert (rc, out["converged"]) in ((0, True), (3, False))
    assert len(out["slip_percent"]) == 4
    assert all(0.0 <= s <= 100.0 + 1e-9 for s in out["slip_percent"])


def test_sweep_five_link_wave_writes_five_slip_columns(workdir, capsys):
    """`snake sweep --links 5 --gait wave` writes the header with slip_percent_0 .. slip_percent_4 (columns_for(5))
    and one complete row per point, with its five slip percentages (exit 0, or 3 if a point did not converge)."""
    rc = main(["sweep", "--links", "5", "--gait", "wave", "--omega-min", "3", "--omega-max", "3.1",
               "--omega-step", "0.1", "--out", "w.csv"])
    with open("w.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == columns_for(5)
    assert [c for c in rows[0] if c.startswith("slip_percent")] == [f"slip_percent_{i}" for i in range(5)]
    assert len(rows) == 3 and all(len(r) == len(rows[0]) for r in rows)
    recs = [dict(zip(rows[0], r)) for r in rows[1:]]
    assert rc == (0 if all(r["converged"] == "True" for r in recs) else 3)
    for rec in recs:
        assert (rec["converged"] == "True") == (rec["error"] == "")
        assert all(0.0 <= float(rec[f"slip_percent_{i}"]) <= 100.0 + 1e-9 for i in range(5))


@pytest.mark.parametrize("omega", ["3.6", "8"])
def test_gait_file_matches_the_equivalent_preset(workdir, capsys, omega):
    """The shifted circle written as a --gait-file Fourier gait gives the preset's Delta d / l to 1e-12 (and
    the same slip), at 3.6 (all-stick section) and 8 rad/s (Newton on a slipping orbit)."""
    got = {}
    for src in (["--gait", "shifted-circle"], ["--gait-file", "sc.json"]):
        assert main(["periodic", "--links", "3", "--omega", omega, "--json", *src]) == 0
        got[src[0]] = json.loads(capsys.readouterr().out)
    a, b = got["--gait"], got["--gait-file"]
    assert a["converged"] == b["converged"] and a["method"] == b["method"]
    assert abs(a["delta_d_over_l"] - b["delta_d_over_l"]) <= 1e-12
    assert a["slip_percent"] == pytest.approx(b["slip_percent"], abs=1e-9)


def test_the_program_exits_fast_with_its_code_its_output_and_its_exit_hooks(workdir):
    """`snake` run as a program ends with os._exit once its work is done (the interpreter's teardown of numpy,
    numba, scipy and dask cost 0.3-0.4 s a command). What a normal exit gives must survive it: the command's
    code (3: not converged, the engine stopped short), all of stdout through a pipe (buffered, flushed before
    the exit), and the exit hooks (the embedded dask cluster is closed by one), which run before it; an executor
    left open does not make it wait forever."""
    program = (STALL_PATCH + "import atexit, concurrent.futures, sys\n"
               "atexit.register(lambda: print('exit hook ran', file=sys.stderr))\n"
               # an executor left open with an idle worker: the interpreter wakes it at exit (threading's exit
               # callbacks) before it waits for the thread; waiting first would hang
               "pool = concurrent.futures.ThreadPoolExecutor(1); pool.submit(int).result()\n"
               "from snake_mj.cli.main import main\n"
               "sys.argv = ['snake', 'periodic', '--omega', '5', '--json']\n"
               "main()\n"
               "print('main returned', file=sys.stderr)\n")
    p = subprocess.run([sys.executable, "-c", program], cwd=workdir, env=BUFFERED_ENV, text=True,
                       capture_output=True, timeout=60)
    assert p.returncode == 3, p.stderr
    assert json.loads(p.stdout)["converged"] is False  # the whole JSON document arrived
    assert "exit hook ran" in p.stderr, p.stderr
    assert "main returned" not in p.stderr  # main() itself ended the process: the fast exit was taken


#: The environment of the fast-exit tests: stdout block-buffered, as a user's pipe is (with PYTHONUNBUFFERED set every
#: print is written at once and a missing final flush would lose nothing), and no coverage tracer in the child (a
#: traced process exits normally).
BUFFERED_ENV = {k: v for k, v in ENV.items() if k != "PYTHONUNBUFFERED" and not k.startswith("COV")}


def test_the_fast_exit_reports_a_lost_stdout_as_the_interpreter_does(workdir):
    """Where stdout's final flush fails (its reader went away before the buffered JSON was written) the program exits
    120, as the interpreter does, not 0: a script must not read success when output was lost. With stdout closed
    from the start (print writes nothing) it exits 0 without a traceback (the flush of a missing stream was an
    AttributeError)."""
    argv = [sys.executable, "-m", "snake_mj.cli.main", "periodic", "--omega", "5", "--json"]
    p = subprocess.Popen(argv, cwd=workdir, env=BUFFERED_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    p.stdout.close()  # the reader goes away before the command has written anything
    err = p.stderr.read()
    assert p.wait(timeout=60) == 120 and "Traceback" not in err, err
    closed = subprocess.run(argv, cwd=workdir, env=BUFFERED_ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, timeout=60, pass_fds=(), close_fds=True,
                            preexec_fn=lambda: os.close(1))
    assert closed.returncode == 0 and "Traceback" not in closed.stderr, closed.stderr
