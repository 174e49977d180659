"""Issue 19, "nothing silently wrong": the reads that went past the results store, and the caches that checked
parsing only, under hostile records.

- The report's dense paper sweeps (comparison_section._dense) and the ladder's normal-force range read sweep CSVs
  through the store's validated reader (sweep.read_rows): a row edited in place, even to a plausible number, is
  never used.
- The JSON caches (compare's CachedEvaluate, the ladder's normal-force traces, the circle study's orbits.json)
  check every value: a record that parses but holds a value no engine writes (NaN, inf, slip % outside 0..100,
  a wrong type or length) is recomputed, never used and never raised from.
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import pytest

from snake_mj.studies.store import atomic_write_text, csv_text
from snake_mj.studies.sweep import columns_for, result_row


def _result(w: float, **over) -> dict:
    """A plausible `periodic --json` result at omega ``w`` (three wheels), with ``over`` replacing keys."""
    res = {"delta_d_over_l": 0.5 + w / 100, "delta_theta": 0.03, "slip_percent": [10.0, 0.0, 0.0], "d_p_over_l": 0.4,
           "gamma": 0.2, "kappa": 0.06, "mean_speed": 0.03, "periods": 3, "converged": True, "wall_s": 0.1,
           "method": "transient", "stable": True, "floquet": [0.5, [0.1, 0.2]],
           "normal_force_ratio": [[0.9, 1.1], [0.95, 1.05], [0.9, 1.0]], "friction_usage": [0.5, 0.4, 0.4]}
    res.update(over)
    return res


def _edit(path, old: str, new: str) -> None:
    """Change ``old`` to ``new`` in place in the file (exactly once), as a hand edit would."""
    text = path.read_text()
    assert text.count(old) == 1, (old, text)
    path.write_text(text.replace(old, new))


# -- 1. sweep CSVs read through the store ----------------------------------------------------------


@pytest.mark.parametrize("edit", ["plausible", "nan", "junk line"])
def test_normal_force_range_never_uses_an_edited_row(tmp_path, edit):
    """The ladder's N_i / (m_i g) range is read through the store: a row changed after it was written (to a
    plausible 0.5, to NaN) or a junk line appended does not widen it (the old csv.DictReader read took all three)."""
    from snake_mj.studies.ladder import EXTRA_COLUMNS, _ratio_range

    columns = columns_for(3) + EXTRA_COLUMNS
    rows = [result_row(2.0, _result(2.0), "", extra=EXTRA_COLUMNS),
            result_row(3.0, _result(3.0, normal_force_ratio=[[0.8, 1.0], [0.99, 1.2], [0.9, 1.0]]), "",
                       extra=EXTRA_COLUMNS)]
    path = tmp_path / "e.csv"
    atomic_write_text(path, csv_text(rows, columns))
    assert _ratio_range(path, columns) == [[0.8, 1.1], [0.95, 1.2], [0.9, 1.0]]
    if edit == "junk line":
        junk = '4.0' + ',' * (len(columns) - 4) + '"[[0.1, 9.0], [0.1, 9.0], [0.1, 9.0]]",,\n'
        path.write_text(path.read_text() + junk)
    else:
        _edit(path, "[[0.8, 1.0],", "[[0.5, 1.0]," if edit == "plausible" else "[[NaN, 1.0],")
    got = _ratio_range(path, columns)
    assert got == ([[0.8, 1.1], [0.95, 1.2], [0.9, 1.0]] if edit == "junk line" else
                   [[0.9, 1.1], [0.95, 1.05], [0.9, 1.0]])


@pytest.mark.parametrize("key", ["omega", "beta"])
def test_dense_paper_sweep_never_uses_an_edited_row(tmp_path, key):
    """The report's analytic curve (comparison_section._dense) comes through the store: rows in parameter order,
    and a row whose Delta d was edited in place to another plausible number is left out (csv.DictReader drew it)."""
    from snake_mj.report.comparison_section import _dense

    grid = [2.0, 3.0, 4.0]
    path = tmp_path / "paper" / "sweeps" / "analytic_shifted-circle.csv"
    rows = [result_row(w, _result(w, delta_d_over_l=0.25 * w), "", key) for w in reversed(grid)]
    atomic_write_text(path, csv_text(rows, columns_for(3, key)))
    assert [r[key] for r in _dense(tmp_path / "paper", "shifted-circle", key)] == grid
    _edit(path, "\n3.0,0.75,", "\n3.0,0.7,")
    dense = _dense(tmp_path / "paper", "shifted-circle", key)
    assert [(r[key], r["delta_d_over_l"]) for r in dense] == [(2.0, 0.5), (4.0, 1.0)]
    assert _dense(tmp_path / "paper", "ellipse", key) == []


# -- 2. JSON caches check values --------------------------------------------------------------------


class Engine:
    """A fake three-wheel engine for CachedEvaluate: a plausible result per x; counts its calls."""

    robot = SimpleNamespace(n_links=3)

    def __init__(self) -> None:
        self.calls: list[float] = []

    def __call__(self, x: float) -> dict:
        self.calls.append(x)
        return _result(x)


#: (id, result key, hostile value): each a record that parses but that no engine writes.
HOSTILE_RESULTS = [
    ("Delta d NaN", "delta_d_over_l", math.nan), ("Delta d inf", "delta_d_over_l", math.inf),
    ("Delta d negative", "delta_d_over_l", -0.1), ("d_p a string", "d_p_over_l", "0.4"),
    ("slip over 100", "slip_percent", [150.0, 0.0, 0.0]), ("slip negative", "slip_percent", [-1e308, 0.0, 0.0]),
    ("two wheels", "slip_percent", [10.0, 0.0]), ("slip NaN", "slip_percent", [math.nan, 0.0, 0.0]),
    ("periods -5", "periods", -5), ("periods 2.5", "periods", 2.5), ("converged 'yes'", "converged", "yes"),
    ("stable 'yes'", "stable", "yes"), ("floquet NaN", "floquet", [math.nan]),
    ("friction usage inf", "friction_usage", [math.inf, 0.4, 0.4]), ("gamma empty but Delta d not", "gamma", None),
    ("no d_p", "d_p_over_l", KeyError),
    ("common slip over 100", "slip_percent_common", [150.0, 0.0, 0.0]),
    ("common slip for two wheels", "slip_percent_common", [10.0, 0.0]),
    ("force count empty", "slip_percent_force", []), ("force count 1e9", "slip_percent_force", [1e9, 0.0, 0.0]),
]


@pytest.mark.parametrize("key, value", [c[1:] for c in HOSTILE_RESULTS], ids=[c[0] for c in HOSTILE_RESULTS])
def test_refine_cache_recomputes_records_with_impossible_values(tmp_path, capsys, key, value):
    """compare's JSON-lines cache: a record that parses but holds an impossible value (NaN, inf, negative Delta d,
    slip % outside 0..100, two wheels for three, periods -5, a string where a number or a bool goes, no d_p) is
    set aside and recomputed, never returned; the valid records beside it are reused (the old check looked at
    converged and slip_percent's type only, and returned most of these as results)."""
    from snake_mj.studies.compare import CachedEvaluate

    path = tmp_path / "mujoco_refine.jsonl"
    ev = CachedEvaluate(Engine(), path)
    ev(2.0), ev(3.0)
    records = [json.loads(x) for x in path.read_text().splitlines()]
    res = records[1]["result"]
    if value is KeyError:
        del res[key]
    else:
        res[key] = value
    path.write_text("".join(json.dumps(r) + "\n" for r in records))  # NaN / Infinity as Python's json writes them
    eng = Engine()
    ev = CachedEvaluate(eng, path)
    assert "1 records in" in capsys.readouterr().err
    assert ev(2.0) == _result(2.0) and ev(3.0) == _result(3.0)
    assert eng.calls == [3.0]
    assert (tmp_path / "mujoco_refine.jsonl.rejected").is_file()


def test_refine_cache_reuses_real_results(tmp_path):
    """Real engine results pass the value check: a MuJoCo-shaped result with its extra keys and the hybrid model's
    non-converged result with nulls are reused as written (none recomputed)."""
    from snake_mj.studies.compare import CachedEvaluate

    class Real(Engine):
        def __call__(self, x: float) -> dict:
            self.calls.append(x)
            if x > 5:  # not converged: the metrics of the last period, gamma / kappa undefined at Delta d = 0
                return _result(x, converged=False, delta_d_over_l=0.0, gamma=None, kappa=None, stable=None,
                               floquet=None, residual=math.nan, reason="max periods")
            return _result(x, slip_percent_common=[9.5, 0.0, 0.0], slip_percent_force=None, start="hybrid",
                           steps_per_period=8727, residual=1e-9)

    path = tmp_path / "r.jsonl"
    ev = CachedEvaluate(Real(), path)
    first = [ev(w) for w in (2.0, 6.0)]
    eng = Real()
    ev = CachedEvaluate(eng, path)
    assert [ev(w)["converged"] for w in (2.0, 6.0)] == [r["converged"] for r in first] and eng.calls == []


# -- the ladder's normal-force traces -----------------------------------------------------------------


@pytest.fixture
def traces(monkeypatch):
    """The ladder's rungs (ideal and b0.2), a robot, and a fake NormalForceTrace that returns a valid record for
    (rung, omega) and counts its calls (no MuJoCo run)."""
    from analytic.robot import RobotParams
    from snake_mj.studies import ladder

    robot = RobotParams()
    rungs = {r.name: r for r in ladder.ladder_rungs(dz_over_l=(0.2,))}
    calls = []

    def fake(self, point):
        rung, omega = point
        calls.append((rung.name, omega))
        part = {"t_over_T": [0.0, 0.5, 1.0], "ratio": [[1.0, 1.0, 1.0], [0.9, 1.1, 1.0], [1.0, 1.0, 1.0]],
                "converged": True}
        rec = {"rung": rung.name, "omega": omega, "identity": ladder._trace_identity(rung, robot), "mujoco": part}
        if rung.prototype.com_height > 0:
            rec["hybrid_coupled"] = dict(part)
        return ladder.json_safe(rec)

    monkeypatch.setattr(ladder.NormalForceTrace, "__call__", fake)
    return SimpleNamespace(robot=robot, rungs=rungs, calls=calls, ladder=ladder)


def _spoil(rec: dict, how: str) -> dict:
    """``rec`` made hostile in one way (``how``); its identity kept, so only a value check can tell."""
    m = rec["mujoco"]
    if how == "ratio NaN":
        m["ratio"][1][0] = math.nan
    elif how == "ratio inf":
        m["ratio"][2][2] = math.inf
    elif how == "two wheels":
        m["ratio"] = [r[:2] for r in m["ratio"]]
    elif how == "rows short":
        m["ratio"] = m["ratio"][:2]
    elif how == "time backwards":
        m["t_over_T"] = [0.0, 0.7, 0.5]
    elif how == "ratio a string":
        m["ratio"][0][1] = "1.0"
    elif how == "converged 'yes'":
        m["converged"] = "yes"
    elif how == "mujoco a list":
        rec["mujoco"] = [1, 2]
    elif how == "empty error":
        rec["mujoco"] = {"error": ""}
    elif how == "other rung":
        rec["rung"] = "ideal"
    elif how == "no coupled trace":
        del rec["hybrid_coupled"]
    return rec


TRACE_SPOILS = ["ratio NaN", "ratio inf", "two wheels", "rows short", "time backwards", "ratio a string",
                "converged 'yes'", "mujoco a list", "empty error", "other rung", "no coupled trace"]


@pytest.mark.parametrize("how", TRACE_SPOILS)
def test_normal_force_trace_cache_recomputes_hostile_records(tmp_path, capsys, traces, how):
    """normal_forces.json: a record with the right identity but a value no trace has (NaN / inf / a string in N_i,
    two wheels for three, fewer rows than times, time running backwards, converged "yes", the rung's part not a
    record or missing, another rung's record under this key) is recomputed with one stderr line, and the valid
    record beside it is reused (the old cache checked the identity only and returned these)."""
    cache = tmp_path / "normal_forces.json"
    pts = [(traces.rungs["ideal"], 3.6), (traces.rungs["b0.2"], 3.6)]
    first = traces.ladder._normal_force_traces(pts, traces.robot, cache, 1, None)
    assert len(traces.calls) == 2
    store = json.loads(cache.read_text())
    _spoil(store["b0.2@3.6"], how)
    cache.write_text(json.dumps(store))
    traces.calls.clear()
    again = traces.ladder._normal_force_traces(pts, traces.robot, cache, 1, None)
    assert traces.calls == [("b0.2", 3.6)]
    assert again == first
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1 and "b0.2@3.6" in err[0] and "recomputed" in err[0], err
    json.loads(cache.read_text())  # written back as strict JSON


def test_normal_force_trace_cache_survives_a_nan_in_another_record(tmp_path, traces):
    """A non-finite number in a record of a point this run does not need is not written back as NaN (the
    strict JSON write raised on it before); the points asked are computed."""
    cache = tmp_path / "normal_forces.json"
    cache.write_text('{"x@9": {"rung": "x", "omega": NaN}}')
    pts = [(traces.rungs["ideal"], 10.0)]
    got = traces.ladder._normal_force_traces(pts, traces.robot, cache, 1, None)
    assert got[0]["rung"] == "ideal" and traces.calls == [("ideal", 10.0)]
    assert json.loads(cache.read_text())["x@9"] == {"rung": "x", "omega": None}


# -- the circle study's orbits.json ---------------------------------------------------------------


@pytest.fixture(scope="module")
def circle_records():
    """Real records of each kind orbits.json holds (a search, the slip onset, a continuation), made by the
    circle study's own functions on a small problem and passed through JSON as the cache stores them."""
    from analytic.gaits import preset_gait
    from analytic.robot import RobotParams
    from snake_mj.studies import circle
    from snake_mj.studies.compare import row_to_result
    from snake_mj.studies.engines import PeriodicPoint

    robot = RobotParams()
    search = circle.search_orbits(robot, "circle", 2.0, starts=2)
    fn = PeriodicPoint("analytic", robot, preset_gait("circle", 2.0), continuation=False)
    pts = []
    for w in (2.0, 2.5):
        res = fn(w)
        p = row_to_result(result_row(w, res, "", extra=("friction_usage",)), "omega")
        p["friction_usage"] = res["friction_usage"]
        pts.append(p)
    onset = circle.slip_onset(robot, pts)
    by_w = {round(p["omega"], 9): p for p in pts}
    cont = circle._continuation(robot, [2.0, 2.5], by_w, [search])
    ident = {"robot": "paper"}
    return {"search": ({"what": "search", "robot": ident, "gait": "circle", "omega": 2.0, "starts": 2, "seed": 0,
                        "tol": circle.TOL}, json.loads(json.dumps(search))),
            "onset": ({"what": "onset", "robot": ident, "grid": [2.0, 2.5]}, json.loads(json.dumps(onset))),
            "continuation": ({"what": "continuation", "robot": ident, "grid": [2.0, 2.5]},
                             json.loads(json.dumps(cont)))}


def _circle_spoil(kind: str, rec: dict, how: str) -> dict:
    """``rec`` (a record of ``kind``) made hostile in one way."""
    if how == "junk":
        return [1, 2]  # type: ignore[return-value]
    if kind == "search":
        o = rec["orbits"][0]
        {"slip 150": lambda: o["slip_percent"].__setitem__(0, 150.0),
         "Delta d NaN": lambda: o.__setitem__("delta_d_over_l", math.nan),
         "section mode 2": lambda: o["section_mode"].__setitem__(0, 2),
         "basin 1.5": lambda: o.__setitem__("basin", 1.5),
         "two wheels": lambda: o.__setitem__("slip_percent", o["slip_percent"][:2]),
         "floquet text": lambda: o.__setitem__("floquet", ["0.5"]),
         "orbits text": lambda: rec.__setitem__("orbits", "none"),
         "other omega": lambda: rec.__setitem__("omega", 8.0)}[how]()
    elif kind == "onset":
        {"omega negative": lambda: rec.__setitem__("omega", -1.0),
         "usage inf": lambda: rec["friction_usage"].__setitem__(0, math.inf),
         "wheel 5": lambda: rec.__setitem__("wheels", [5]),
         "check slip 101": lambda: rec["check"]["above"].__setitem__("slip_percent", [101.0, 0.0, 0.0]),
         "confirmed 'yes'": lambda: rec.__setitem__("confirmed", "yes")}[how]()
    else:
        st = rec["passes"][0]["steps"][0]
        {"step Delta theta text": lambda: st.__setitem__("delta_theta", "0"),
         "step slip -1": lambda: st["slip_percent"].__setitem__(1, -1.0),
         "no on_periodic": lambda: st.pop("on_periodic"),
         "passes null": lambda: rec.__setitem__("passes", None),
         "wall inf": lambda: rec.__setitem__("wall_s", math.inf)}[how]()
    return rec


CIRCLE_SPOILS = [("search", h) for h in ("junk", "slip 150", "Delta d NaN", "section mode 2", "basin 1.5", "two wheels",
                                         "floquet text", "orbits text", "other omega")] + \
    [("onset", h) for h in ("junk", "omega negative", "usage inf", "wheel 5", "check slip 101", "confirmed 'yes'")] + \
    [("continuation", h) for h in ("junk", "step Delta theta text", "step slip -1", "no on_periodic", "passes null",
                                   "wall inf")]


@pytest.mark.parametrize("kind, how", CIRCLE_SPOILS, ids=[f"{k}: {h}" for k, h in CIRCLE_SPOILS])
def test_orbit_cache_recomputes_hostile_records(tmp_path, capsys, circle_records, kind, how):
    """orbits.json: a search, onset or continuation record that parses but holds what the study never writes (slip
    % outside 0..100, NaN, inf, a section mode of 2, a basin of 1.5, two wheels for three, text for numbers, another
    point's record, junk) is recomputed with one line on stderr, never returned (the old cache returned any entry
    under its key); the unspoilt record is reused as written."""
    import copy

    from snake_mj.studies.circle import OrbitCache

    settings, rec = circle_records[kind]
    path = tmp_path / "orbits.json"
    OrbitCache(path).get(settings, lambda: copy.deepcopy(rec))
    assert OrbitCache(path).get(settings, lambda: pytest.fail("a valid record was recomputed")) == rec
    store = json.loads(path.read_text())
    (key,) = store
    store[key] = _circle_spoil(kind, store[key], how)
    path.write_text(json.dumps(store))
    capsys.readouterr()
    calls = []
    got = OrbitCache(path).get(settings, lambda: calls.append(1) or copy.deepcopy(rec))
    assert calls == [1] and got == rec
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1 and "orbits.json" in err[0] and "recomputed" in err[0], err
    assert json.loads(path.read_text())[key] == rec
