"""The `snake` command's outputs are what docs/schema.md says, key by key (issue 20, item 6).

The tables under each ``<!-- schema: NAME -->`` line of docs/schema.md are parsed here; the real commands run on
tiny inputs (the hybrid model on one- to four-point grids, one MuJoCo point, one MuJoCo torque run) in process,
and every key they print must be documented with a matching type, every key documented as ``always`` must be
there, and a key documented for one engine (``engine: A, B``) may appear only in that engine's output. With
stderr not a terminal (as here) the commands print no progress bar: their stderr holds no carriage return.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from snake_mj.cli.main import main
from snake_mj.studies.engines import ENGINES

ROOT = Path(__file__).resolve().parent.parent
SCHEMA = ROOT / "docs" / "schema.md"
HEADER = ["key", "type", "unit", "when", "meaning"]
ATOMS = {"number", "integer", "string", "bool", "null", "object"}


def tables() -> dict[str, dict[str, dict]]:
    """{table name: {key: {"type", "when", ...}}} of every ``<!-- schema: NAME -->`` table, in document order."""
    out: dict[str, dict[str, dict]] = {}
    lines = SCHEMA.read_text().splitlines()
    for i, line in enumerate(lines):
        m = re.fullmatch(r"<!-- schema: (\S+) -->", line.strip())
        if not m:
            continue
        rows = []
        for row in lines[i + 1:]:
            if not row.startswith("|"):
                break
            rows.append([c.strip() for c in row.strip().strip("|").split("|")])
        assert rows and rows[0] == HEADER, f"table {m.group(1)}: header {rows[:1]}"
        assert set(rows[1][0]) <= set("-: "), f"table {m.group(1)}: no separator row"
        body = {}
        for r in rows[2:]:
            assert len(r) == len(HEADER), f"table {m.group(1)}: row {r} has {len(r)} cells"
            assert r[0] not in body, f"table {m.group(1)}: {r[0]} documented twice"
            body[r[0]] = dict(zip(HEADER, r))
        out[m.group(1)] = body
    return out


def _alternatives(t: str) -> list[str]:
    """``t`` split at its top-level " or " (not inside list[...])."""
    parts, depth, cur = [], 0, ""
    i = 0
    while i < len(t):
        if t.startswith(" or ", i) and depth == 0:
            parts.append(cur)
            cur, i = "", i + 4
            continue
        depth += {"[": 1, "]": -1}.get(t[i], 0)
        cur += t[i]
        i += 1
    return parts + [cur]


def matches(value, t: str) -> bool:
    """Whether a JSON value has the documented type ``t`` (docs/schema.md, "Table syntax")."""
    for alt in _alternatives(t):
        if alt.startswith("list[") and alt.endswith("]"):
            if isinstance(value, list) and all(matches(v, alt[5:-1]) for v in value):
                return True
        elif alt == "number" and isinstance(value, (int, float)) and not isinstance(value, bool):
            return True
        elif alt == "integer" and isinstance(value, int) and not isinstance(value, bool):
            return True
        elif (alt, type(value)) in (("string", str), ("bool", bool), ("object", dict)):
            return True
        elif alt == "null" and value is None:
            return True
    return False


def _valid_type(t: str) -> bool:
    return all(_valid_type(a[5:-1]) if a.startswith("list[") and a.endswith("]") else a in ATOMS
               for a in _alternatives(t))


def _engines_of(row: dict) -> set[str] | None:
    when = row["when"]
    return {e.strip() for e in when[len("engine:"):].split(",")} if when.startswith("engine:") else None


def problems(obj: dict, rows: dict[str, dict], prefix: str = "", engine: str | None = None) -> list[str]:
    """Every way ``obj`` (the object at ``prefix``) departs from ``rows``: undocumented keys, wrong types, keys
    documented as always that are missing, another engine's keys; nested objects checked where rows go deeper."""
    bad = []
    level = {k[len(prefix):]: r for k, r in rows.items() if k.startswith(prefix) and
             not re.search(r"\.|\[\]", k[len(prefix):])}
    engine = obj.get("engine", engine) if isinstance(obj.get("engine"), str) else engine
    for name, value in obj.items():
        path = prefix + name
        row = level.get(name)
        if row is None:
            bad.append(f"{path}: not documented")
            continue
        if not matches(value, row["type"]):
            bad.append(f"{path}: {value!r:.80} is not {row['type']}")
        only = _engines_of(row)
        if only is not None and engine not in only:
            bad.append(f"{path}: documented for {sorted(only)} only, printed by {engine}")
        if isinstance(value, dict):
            if any(k.startswith(path + ".*.") for k in rows):  # one entry per engine (or other name)
                for key, entry in value.items():
                    bad += problems(entry, rows, path + ".*.", key if key in ENGINES else engine)
            elif any(k.startswith(path + ".") for k in rows):
                bad += problems(value, rows, path + ".", engine)
        elif isinstance(value, list) and any(k.startswith(path + "[].") for k in rows):
            for entry in value:
                bad += problems(entry, rows, path + "[].", engine)
    bad += [f"{prefix}{name}: documented as always, missing" for name, r in level.items()
            if r["when"] == "always" and name not in obj]
    return bad


def run(capsys, argv: list[str], rc: int = 0):
    """(stdout parsed as one JSON object, stderr) of ``snake argv`` in this process."""
    assert main(argv) == rc, argv
    out, err = capsys.readouterr()
    assert "\r" not in err, f"a progress bar with stderr not a terminal: {err[-300:]!r}"
    return json.loads(out), err


SCHEMAS = tables()
PERIODIC = {**SCHEMAS["periodic"], **SCHEMAS["periodic.engine"]}


def test_the_schema_tables_parse():
    """docs/schema.md has every table the commands need, each row with a known type and a known engine."""
    assert set(SCHEMAS) >= {"periodic", "periodic.engine", "sweep.csv", "map.csv", "orbits", "orbits.orbit",
                            "optimize", "optimize.gait", "torque", "compare"}
    for name, rows in SCHEMAS.items():
        for key, row in rows.items():
            assert _valid_type(row["type"]), f"{name}: {key} has type {row['type']!r}"
            assert row["when"] and row["meaning"], f"{name}: {key} says neither when nor what"
            assert (_engines_of(row) or set()) <= set(ENGINES), f"{name}: {key} names an unknown engine"
    assert all(_engines_of(r) for r in SCHEMAS["periodic.engine"].values()), "periodic.engine: a row without engine"
    assert not set(SCHEMAS["periodic"]) & set(SCHEMAS["periodic.engine"])


def test_the_checker_fails_on_what_it_must_catch():
    """problems() reports an undocumented key, a wrong type, a missing 'always' key and another engine's key."""
    good = {k: 0.0 for k in ("omega", "delta_d_over_l", "delta_theta", "d_p_over_l", "mean_speed", "wall_s")}
    good.update(engine="analytic", slip_percent=[1.0], gamma=None, kappa=None, periods=2, converged=True,
                method="transient", normal_force_ratio=[[1.0, 1.0]], friction_usage=[1.0], slip_floor=0.0,
                slip_percent_common=[1.0])
    assert problems(good, PERIODIC) == []
    assert problems({**good, "bogus": 1}, PERIODIC) == ["bogus: not documented"]
    assert "periods" in problems({**good, "periods": 2.5}, PERIODIC)[0]
    assert problems({k: v for k, v in good.items() if k != "kappa"}, PERIODIC) == [
        "kappa: documented as always, missing"]
    assert "mujoco" in problems({**good, "start": "hybrid"}, PERIODIC)[0]


@pytest.mark.parametrize("argv", [
    ["--omega", "3.6"],
    ["--omega", "3.6", "--method", "transient"],
    ["--engine", "mujoco", "--omega", "3.6"],
    ["--engine", "smooth", "--omega", "3.6"],
    ["--engine", "timestep", "--omega", "3.6", "--converge"],
], ids=["analytic", "analytic-transient", "mujoco", "smooth", "timestep-converge"])
def test_periodic(capsys, argv):
    """`snake periodic --json` of every engine: the periodic table and that engine's own keys."""
    out, _ = run(capsys, ["periodic", "--gait", "shifted-circle", "--json", *argv])
    assert problems(out, PERIODIC) == []


def _csv(path: Path) -> tuple[list[str], list[dict]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return list(rows[0]), rows


def _cell_matches(cell: str, t: str) -> bool:
    """A CSV cell against a documented type: empty is null, True/False a bool, lists JSON."""
    alts = _alternatives(t)
    if cell == "":
        return "null" in alts or "string" in alts
    for alt in alts:
        try:
            value = {"number": float, "integer": int, "bool": {"True": True, "False": False}.__getitem__,
                     "string": str}.get(alt, json.loads)(cell)
        except (ValueError, KeyError):
            continue
        if alt in ("number", "integer", "bool", "string") or matches(value, alt):
            return True
    return False


def _sweep_columns(n_links: int) -> list[str]:
    cols = []
    for key in SCHEMAS["sweep.csv"]:
        cols += [key.replace("{i}", str(i)) for i in range(n_links)] if "{i}" in key else [key]
    return cols


def _check_rows(rows: list[dict], table: dict[str, dict]) -> list[str]:
    def row_of(col: str) -> dict:
        return table.get(re.sub(r"_\d+$", "_{i}", col)) or table[col]

    return [f"{col} = {cell!r} is not {row_of(col)['type']}" for r in rows for col, cell in r.items()
            if not _cell_matches(cell, row_of(col)["type"])]


def test_sweep_csv(capsys, tmp_path):
    """A two-point `snake sweep` writes exactly the documented columns, in order, with cells of their types."""
    main(["sweep", "--omega-min", "3", "--omega-max", "3.5", "--omega-step", "0.5", "--out", str(tmp_path / "s.csv")])
    capsys.readouterr()
    header, rows = _csv(tmp_path / "s.csv")
    assert header == _sweep_columns(3)
    assert len(rows) == 2 and _check_rows(rows, SCHEMAS["sweep.csv"]) == []


def test_map_csv(capsys, tmp_path):
    """A 2 x 2 `snake map` (omega x mu) writes its axes, then the sweep columns without a second omega."""
    assert main(["map", "--x", "omega=3:3.5:0.5", "--y", "mu=0.2:0.3:0.1", "--jobs", "1", "--out",
                 str(tmp_path / "m")]) == 0
    capsys.readouterr()
    header, rows = _csv(tmp_path / "m" / "map.csv")
    assert header == ["omega", "mu"] + _sweep_columns(3)[1:]
    table = {**SCHEMAS["sweep.csv"], "mu": SCHEMAS["map.csv"]["{y}"]}
    assert len(rows) == 4 and _check_rows(rows, table) == []


def test_orbits(capsys):
    """`snake orbits --json` on the symmetric circle gait: its keys, and each orbit has the periodic keys."""
    out, _ = run(capsys, ["orbits", "--gait", "circle", "--omega", "6", "--starts", "2", "--json"])
    assert problems(out, SCHEMAS["orbits"]) == []
    assert out["orbits"]
    for o in out["orbits"]:
        assert problems(o, {**PERIODIC, **SCHEMAS["orbits.orbit"]}) == []


def test_optimize_frequency(capsys):
    """`snake optimize --json` (the frequency only) prints the documented keys, the engine named."""
    out, _ = run(capsys, ["optimize", "--omega-min", "2", "--omega-max", "3", "--json"])
    assert problems(out, SCHEMAS["optimize"]) == []


def test_optimize_gait(capsys):
    """`snake optimize --over beta1 --json` prints the documented keys: the value as `value`, the metrics under
    the names every command uses (delta_d_over_l, mean_speed), in the optimum and the other engine's run."""
    out, _ = run(capsys, ["optimize", "--over", "beta1", "--budget", "10", "--jobs", "1", "--omega-min", "2",
                          "--omega-max", "3", "--json"])
    assert problems(out, SCHEMAS["optimize.gait"]) == []
    assert out["value"] == out["delta_d_over_l"] and out["other_engine"]["engine"] == "mujoco"


def test_torque(capsys):
    """`snake torque --engine both --json` (constant torques, a short run): both engines' keys and the no-slip
    check."""
    out, _ = run(capsys, ["torque", "--engine", "both", "--t-end", "0.4", "--json"])
    assert problems(out, SCHEMAS["torque"]) == []
    assert set(out["engines"]) == {"analytic", "mujoco"}


def test_compare(capsys, tmp_path):
    """`snake compare` of a two-link wave at one omega prints the documented summary."""
    assert main(["compare", "--gait", "wave", "--links", "2", "--omega-min", "3", "--omega-max", "3", "--jobs", "1",
                 "--out", str(tmp_path / "c")]) == 0
    out, err = capsys.readouterr()
    assert "\r" not in err
    assert problems(json.loads(out), SCHEMAS["compare"]) == []
