"""Inputs of the `snake` command: every numeric option has a documented physical range (snake_mj.cli.ranges, the one
table), and a value outside it exits 2 naming the option - never an overflow that "converges", an internal name
or a crash; every option has help with its unit, range and default; the Python API refuses what would overflow;
plain output is a short table with units and sensible precision."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from analytic.gaits import FourierGait, preset_gait
from analytic.robot import ChainParams, RobotParams
from snake_mj.cli.main import build_parser, main
from snake_mj.cli.ranges import RANGES, markdown, ranged

ROOT = Path(__file__).resolve().parent.parent


def _subparsers():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


@pytest.mark.parametrize("argv, flag", [
    (["--m0", "1e308"], "--m0"),  # m g = inf: it exited 0 "converged"
    (["--omega", "5e-324"], "--omega"),  # named the internal y0
    (["--omega", "1e308"], "--omega"),  # exit 4 "no Coulomb-consistent mode"
    (["--g", "1e-300"], "--g"),
    (["--g", "1e308"], "--g"),
    (["--h", "1e-300"], "--h"),
    (["--h", "1e308"], "--h"),  # ZeroDivisionError / OverflowError
    (["--mu1", "inf"], "--mu1"),
    (["--m5", "1e308", "--links", "6", "--gait", "wave"], "--m5"),
])
def test_extreme_values_exit_2_naming_the_option(argv, flag, capsys):
    """The issue's extreme values: exit 2, one line naming the option and its range, before any work."""
    capsys.readouterr()
    assert main(["periodic", "--omega", "4", *argv]) == 2
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1 and f"argument {flag}: must be in {RANGES[flag].text()}" in err[0], err


def test_every_numeric_option_has_a_range_and_help():
    """Every option of every command has help text; every numeric one takes its range's type function (so its
    range is enforced and shown in --help)."""
    missing, unranged = [], []
    for name, sp in _subparsers().items():
        for a in sp._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            flag = a.option_strings[0] if a.option_strings else a.dest
            if not a.help or a.help == argparse.SUPPRESS:
                missing.append(f"{name} {flag}")
            if a.type in (float, int):  # a plain number: no range (apply_ranges found none in the table)
                unranged.append(f"{name} {flag}")
            if getattr(a.type, "range", None) is not None:
                assert a.type.range is RANGES[a.type.flag]
    assert missing == [] and unranged == [], (missing, unranged)


def test_help_lists_chain_options_with_units_ranges_and_defaults():
    """`snake periodic --help` lists --m3 .. --m7 and --mu3 .. (they were hidden), each option's range with its
    unit and its default."""
    text = _subparsers()["periodic"].format_help()
    flat = " ".join(text.split())
    for flag in ("--m3", "--m7", "--mu3", "--mu7", "--alpha3"):
        assert re.search(rf"^\s+{flag} ", text, re.M), flag
    assert "gravitational acceleration [m/s^2] (range 0.1 .. 100 m/s^2; default: 9.81)" in flat
    assert "(range 0.01 .. 1000 rad/s)" in flat  # --omega
    assert "default: analytic" in flat  # --engine


def test_range_bounds_are_inclusive_and_sane():
    """Each range is lo < hi; its ends are accepted by the parser, a step beyond refused, nan and inf refused."""
    for flag, r in RANGES.items():
        assert r.lo < r.hi and r.why, flag
        typ = ranged(flag)
        assert typ(str(r.lo)) == r.lo and typ(str(r.hi)) == r.hi, flag
        for bad in ("nan", "inf", repr(r.hi + max(1.0, abs(r.hi)) * 1e-3)):
            with pytest.raises(argparse.ArgumentTypeError):
                typ(bad)


def test_schema_lists_the_ranges():
    """docs/schema.md's "Input ranges" section holds the table of snake_mj.cli.ranges, row for row."""
    doc = (ROOT / "docs" / "schema.md").read_text()
    assert "## Input ranges" in doc
    section = doc.split("<!-- input-ranges -->\n", 1)[1]
    assert section.split("\n\n", 1)[0].strip() == markdown()


@pytest.mark.parametrize("make", [
    lambda: RobotParams(m0=1e308),
    lambda: RobotParams(g=1e-300, m1=1e-30),
    lambda: ChainParams.uniform(4, mass=1e200),
    lambda: preset_gait("shifted-circle", 5e-324),
    lambda: preset_gait("shifted-circle", 1e308),
    lambda: FourierGait((0.0,), ((0.3,),), ((0.0,),), 1e300),
])
def test_python_api_refuses_overflow(make):
    """The parameter dataclasses refuse what would overflow (m g = inf) or make a period infinite, naming it."""
    with pytest.raises(ValueError, match=r"m0|m1|mass|omega"):
        make()


def test_plain_output_is_a_table_with_units(capsys):
    """`snake periodic` without --json prints one row per key with its unit, numbers at 6 significant digits (it
    printed bare 15-digit floats); --json keeps full precision."""
    capsys.readouterr()
    assert main(["periodic", "--omega", "4"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines()}
    assert "rad/s" in rows["omega"] and "m/s" in rows["mean_speed"] and "%" in rows["slip_percent"]
    digits = [len(m.replace(".", "").lstrip("0")) for m in re.findall(r"\d+\.\d+", out)]
    assert digits and max(digits) <= 6, out
    assert main(["periodic", "--omega", "4", "--json"]) == 0
    assert re.search(r"\d\.\d{10,}", capsys.readouterr().out)


def test_optimize_plain_output_is_a_table_with_units(capsys):
    """`snake optimize` without --json prints the optimum as a table with units (it printed indented JSON)."""
    capsys.readouterr()
    assert main(["optimize", "--omega-min", "3", "--omega-max", "4"]) == 0
    out = capsys.readouterr().out
    assert not out.lstrip().startswith("{")
    rows = {line.split()[0]: line for line in out.splitlines()}
    assert rows["omega"].endswith("rad/s") and rows["value"].endswith("l (per period)")
    assert rows["bracket"].endswith("rad/s")


@pytest.mark.parametrize("axis, words", [
    ("omega=1e-300:2:0.5", "--x omega=1e-300:2:...: 1e-300 is outside --omega's range"),
    ("mu=0.1:1e308:1e307", "outside --mu's range"),
    ("alpha1=-10:0:1", "outside --alpha1's range"),
])
def test_map_axes_keep_their_options_ranges(axis, words, capsys, tmp_path):
    """A map axis over a parameter with an option keeps that option's range: exit 2 naming the axis, nothing
    written."""
    capsys.readouterr()
    assert main(["map", "--x", axis, "--y", "eta=1:1:1", "--omega", "3", "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert words in err, err
    assert not (tmp_path / "m").exists()


def test_orbit_table_prints_an_unresolved_wheel_as_null():
    """`snake orbits`' plain table: one aligned row an orbit under headings with units; a wheel whose slip % the
    engine could not resolve (None) prints as null, as in the JSON (the old line rounded None: TypeError)."""
    from snake_mj.cli.tables import orbit_table

    text = orbit_table([{"branch": "periodic", "delta_d_over_l": 5.147539, "delta_theta": 2.5e-13,
                         "slip_percent": [None, None, 0.0], "basin": 1.0, "stable": None}])
    head, row = text.splitlines()
    assert head.split("  ")[0] == "branch" and "Delta d [l]" in head and "slip [% of period, per wheel]" in head
    assert row.split()[:3] == ["periodic", "5.14754", "2.5e-13"] and "[null, null, 0]" in row
    assert head.index("Delta d") == row.index("5.14754")  # aligned columns


def test_orbits_plain_output_of_a_mujoco_run_with_unresolved_wheels(capsys):
    """`snake orbits --engine mujoco` on the circle gait below its onset (MuJoCo's friction at the cone, no wheel
    moving: slip % null on two wheels) prints its table and exits 0 (it crashed with a traceback on the null)."""
    assert main(["orbits", "--engine", "mujoco", "--gait", "circle", "--omega", "4"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("1 orbit(s) from 1 start(s)") and out[1].startswith("branch")
    assert "null" in out[2] and out[2].startswith("periodic")
