"""The results store (snake_mj/studies/store.py, sweep.py) under attack: corrupt, truncated, junk and
duplicate rows, broken headers and identity files, permissions, stale temp files, a second writer,
and the size / path / frequency limits of the command line."""

import json
import os
import stat
import subprocess
import sys
import threading
import time

import pytest

from snake_mj.cli.main import main
from snake_mj.studies.store import FileLock, ResultsFileError, atomic_write_text, clean_stale_temps, load_csv_rows
from snake_mj.studies.sweep import COLUMNS, MAX_POINTS, frange, identity_of, run_sweep, sweep

GRID = [1.0, 2.0, 3.0, 4.0, 5.0]


class Line:
    """Deterministic picklable fake engine with an identity (so the meta file is written and checked)."""

    def __init__(self, tag: str = "a") -> None:
        self.tag, self.calls = tag, []

    def identity(self) -> dict:
        return {"engine": "fake", "tag": self.tag}

    def __call__(self, w: float) -> dict:
        self.calls.append(w)
        return {"delta_d_over_l": w / 10, "delta_theta": 0.5, "slip_percent": [10.0, 20.0, 30.0], "d_p_over_l": w,
                "gamma": 0.1, "kappa": 0.2, "mean_speed": 1.0, "periods": 2, "converged": True, "wall_s": 0.0,
                "method": "fake", "stable": True, "floquet": [0.25, 0.5, 0.75]}


@pytest.fixture
def done(tmp_path):
    """A finished 5-point sweep file and its exact text."""
    out = tmp_path / "s.csv"
    run_sweep(Line(), GRID, out, progress=False)
    return out, out.read_text()


def rerun(out, grid=GRID):
    eng = Line()
    res = sweep(eng, grid, out, progress=False)
    return eng, res


@pytest.mark.parametrize("cut", ["mid-line", "to '5.'", "inside floquet", "after last field"])
def test_a_cut_last_row_is_recomputed(done, capsys, cut):
    """A last row cut anywhere (mid-line, down to '5.', inside the quoted floquet field, or just before its
    line end) is not a result: the rerun recomputes exactly that point, says so once, and the file ends
    identical to the uncut one."""
    out, text = done
    last = text.splitlines(keepends=True)[-1]
    head = text[: -len(last)]
    cuts = {"mid-line": last[:40], "to '5.'": "5.", "inside floquet": last[: last.index('"[') + 6],
            "after last field": last.rstrip("\r\n")}
    out.write_text(head + cuts[cut])
    capsys.readouterr()
    eng, res = rerun(out)
    assert eng.calls == [5.0]
    assert out.read_text() == text
    err = capsys.readouterr().err
    assert err.count("incomplete or corrupt") == 1 and "1 rows in" in err and str(out) in err
    eng, _ = rerun(out)
    assert eng.calls == [] and "corrupt" not in capsys.readouterr().err


def test_junk_rows_are_set_aside_not_kept(done, capsys):
    """Junk rows ('1,2,3', 'nan,1', a well-sized row with converged 'maybe' or a non-number) never survive
    a rerun: they are moved to FILE.rejected and the file is the clean sweep again."""
    out, text = done
    good = text.splitlines()[2]
    bad_conv = good.replace(",True,", ",maybe,", 1)
    bad_num = "2.5,abc" + good[good.index(",", 4):]
    out.write_text(text + "1,2,3\r\nnan,1\r\n" + bad_conv + "\r\n" + bad_num + "\r\n")
    eng, res = rerun(out)
    assert eng.calls == [] and out.read_text() == text and res.held == 5
    rejected = (out.parent / "s.csv.rejected").read_text()
    assert "1,2,3" in rejected and "nan,1" in rejected and "maybe" in rejected and "abc" in rejected
    assert "4 rows in" in capsys.readouterr().err


def test_changed_duplicate_is_recomputed_identical_one_dropped(done):
    """Two different rows for one point: neither is trusted, the point is recomputed. An identical
    duplicate collapses to one row without recomputation."""
    out, text = done
    lines = text.splitlines(keepends=True)
    forged = lines[2].replace("0.2,", "0.9,", 1)
    out.write_text(text + forged)
    eng, _ = rerun(out)
    assert eng.calls == [2.0] and out.read_text() == text
    out.write_text(text + lines[3])
    eng, _ = rerun(out)
    assert eng.calls == [] and out.read_text() == text


def test_other_grid_rows_are_kept_as_the_union(done):
    """Resuming with a different grid keeps both grids' points and says how many the file holds."""
    out, _ = done
    eng, res = rerun(out, [1.5, 2.0, 2.5])
    assert eng.calls == [1.5, 2.5]
    assert (res.held, res.computed, res.reused) == (7, 2, 1)
    assert sorted(load_csv_rows(out, COLUMNS, "omega").rows) == [1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0]


@pytest.mark.parametrize("content, says", [
    (None, "no header line"),
    (b"\xff\xfe\x00garbage\x81\n1,2\n", "not UTF-8"),
    (b"omega,delta_d_over_l,junk\n", "header does not match"),
])
def test_unreadable_csv_is_refused_naming_the_file(done, content, says):
    """A missing header, random bytes or foreign columns: refused (ValueError -> exit 2) with the file named
    and what to do; nothing is overwritten."""
    out, text = done
    data = text.split("\n", 1)[1].encode() if content is None else content
    out.write_bytes(data)
    with pytest.raises(ResultsFileError, match=says) as exc:
        rerun(out)
    assert str(out) in str(exc.value) and "another --out" in str(exc.value)
    assert out.read_bytes() == data


@pytest.mark.parametrize("breakage, says", [
    ("list", "holds a JSON list"), ("dir", "is a directory"), ("garbage", "not valid JSON"),
    ("deleted", "has no identity file"), ("other", "other settings"),
])
def test_broken_meta_is_refused_naming_it(done, breakage, says):
    """The identity file beside the CSV: a list, a directory, garbage, missing or other settings - each
    refused with the file named and what to do."""
    out, _ = done
    meta = out.parent / "s.csv.meta.json"
    if breakage == "dir":
        meta.unlink()
        meta.mkdir()
    elif breakage == "deleted":
        meta.unlink()
    else:
        meta.write_text({"list": "[]", "garbage": "{nope", "other": json.dumps({"engine": "other"})}[breakage])
    with pytest.raises(ResultsFileError, match=says) as exc:
        rerun(out)
    assert "s.csv" in str(exc.value)


def test_meta_without_its_csv_is_replaced(tmp_path):
    """An identity file whose CSV is gone protects nothing: a new sweep replaces it (no false 'other settings')."""
    out = tmp_path / "s.csv"
    (tmp_path / "s.csv.meta.json").write_text(json.dumps({"engine": "other"}))
    eng, res = rerun(out)
    assert res.computed == 5
    assert json.loads((tmp_path / "s.csv.meta.json").read_text())["engine"] == "fake"


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_outputs_follow_the_umask(tmp_path, mask, mode):
    """Everything written through the temp-file rename gets the mode open() would give under the umask."""
    old = os.umask(mask)
    try:
        run_sweep(Line(), [1.0], tmp_path / "s.csv", progress=False)
        atomic_write_text(tmp_path / "index.html", "<p>")
    finally:
        os.umask(old)
    for name in ("s.csv", "s.csv.meta.json", "index.html"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode, name


def test_rewrite_keeps_an_existing_files_mode(tmp_path):
    """A file the user chmod-ed keeps its mode when rewritten."""
    p = tmp_path / "r.md"
    atomic_write_text(p, "a")
    p.chmod(0o640)
    atomic_write_text(p, "b")
    assert stat.S_IMODE(p.stat().st_mode) == 0o640 and p.read_text() == "b"


def test_stale_temp_files_are_cleaned(tmp_path):
    """Temp files of dead writers (and of the old naming) are removed by the next write; a live writer's stays."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    p = tmp_path / "s.csv"
    stale = [tmp_path / f"s.csv.{dead.pid}-x1y2.tmp", tmp_path / "s.csvabcd1234.tmp"]
    live = tmp_path / f"s.csv.{os.getppid()}-zz.tmp"
    for f in stale + [live]:
        f.write_text("half")
    run_sweep(Line(), [1.0], p, progress=False)
    assert not any(f.exists() for f in stale) and live.exists()
    assert clean_stale_temps(p) == 0
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(["s.csv", "s.csv.meta.json", "s.csv.rows.sha256",
                                                                 live.name])


def test_a_second_writer_waits_then_reuses(tmp_path, capsys):
    """While one job holds a file's lock, another on the same file waits (saying so), then resumes from it."""
    out = tmp_path / "s.csv"
    lock = FileLock(out)
    lock.acquire()
    eng = Line()
    th = threading.Thread(target=run_sweep, args=(eng, [1.0, 2.0], out), kwargs={"progress": True})
    try:
        th.start()
        deadline = time.monotonic() + 5
        while "waiting" not in capsys.readouterr().err and time.monotonic() < deadline:
            time.sleep(0.02)
        assert th.is_alive() and not out.exists() and eng.calls == []
    finally:
        lock.release()
        th.join(10)
    assert eng.calls == [1.0, 2.0] and not (tmp_path / "s.csv.lock").exists()


def test_corrupt_refine_cache_records_are_redone(tmp_path, capsys):
    """compare's JSON-lines cache: junk and cut records are set aside and recomputed, valid ones reused."""
    from snake_mj.studies.compare import CachedEvaluate

    path = tmp_path / "analytic_refine.jsonl"
    ev = CachedEvaluate(Line(), path)
    ev(2.0), ev(3.0)
    path.write_text(path.read_text() + '[1, 2]\n{"x": "nan", "result": {}}\n{"x": 4.0, "res')
    eng = Line()
    ev = CachedEvaluate(eng, path)
    assert "3 records in" in capsys.readouterr().err
    assert ev(2.0)["delta_d_over_l"] == 0.2 and ev(4.0) and eng.calls == [4.0]
    assert [json.loads(x)["x"] for x in path.read_text().splitlines()] == [2.0, 3.0, 4.0]


# -- limits ----------------------------------------------------------------------------------------


def test_huge_grid_is_refused_before_it_is_built():
    """--omega-step 1e-9 is refused at once (no list of 8e9 floats), naming the flag and the limit."""
    t = time.perf_counter()
    with pytest.raises(ValueError, match=r"--omega-step 1e-09 .* limit is 100,000"):
        frange(2.0, 10.0, 1e-9)
    with pytest.raises(ValueError, match="limit"):
        frange(1e-300, 1e300, 1e-300)  # (hi - lo) / step overflows: still a clear refusal, not OverflowError
    assert time.perf_counter() - t < 0.1
    assert len(frange(0.0, 1.0, 1.0 / (MAX_POINTS - 1))) == MAX_POINTS


@pytest.mark.parametrize("out, says", [("", "--out is empty"), ("/dev/null", "not a regular file"),
                                       ("/proc/x.csv", "cannot write in /proc"), ("DIR", "is a directory")])
def test_bad_out_paths_exit_2(tmp_path, capsys, out, says):
    """Empty, special, unwritable and directory --out paths exit 2 with one line naming --out."""
    out = str(tmp_path) if out == "DIR" else out
    assert main(["sweep", "--omega-min", "2", "--omega-max", "2", "--out", out]) == 2
    err = capsys.readouterr().err
    assert says in err and "--out" in err and "Traceback" not in err


def test_jobs_are_capped_at_the_cores(tmp_path, capsys):
    """--jobs 1000 runs on at most the available cores, with a note."""
    from snake_mj.studies.executor import available_cores, cap_jobs

    assert cap_jobs(1000, 6, quiet=True) == min(6, available_cores())
    assert cap_jobs(1000, 6) and "capped at" in capsys.readouterr().err


def test_mujoco_frequency_limit_and_no_log_file(tmp_path, monkeypatch, capsys):
    """A frequency beyond --omega's physical range exits 2 naming the option; the MuJoCo step's own limit (a
    period spans 20 steps of dt_max) is named in rad/s by the engine for a caller that bypasses the parser; and
    nothing (MUJOCO_LOG.TXT) is written into the working directory."""
    from snake_mj.mujoco_engine.sim import check_resolved

    monkeypatch.chdir(tmp_path)
    assert main(["periodic", "--engine", "mujoco", "--omega", "1e6"]) == 2
    assert "argument --omega: must be in" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"omega <= 1571 rad/s"):
        check_resolved(1e6)
    check_resolved(1000.0)  # the top of --omega's range is within the step's resolution
    assert main(["sweep", "--engine", "mujoco", "--omega-min", "2", "--omega-max", "2000", "--omega-step", "1000",
                 "--out", "m.csv"]) == 2
    import mujoco

    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/><geom size='.1'/></body></worldbody>"
                                       "</mujoco>")
    d = mujoco.MjData(m)
    d.qvel[0] = 1e300  # provokes a MuJoCo warning, which would be appended to MUJOCO_LOG.TXT
    mujoco.mj_step(m, d)
    assert list(tmp_path.iterdir()) == []


def test_render_frame_limits(tmp_path):
    """Render refuses a frame beyond the offscreen buffer and too many frames before simulating anything."""
    from analytic import RobotParams, preset_gait
    from snake_mj.render import video

    g = preset_gait("shifted-circle", 5.0)
    with pytest.raises(ValueError, match="--width: the frame would be 100,000 px"):
        video.render_video(RobotParams(), g, 1, tmp_path / "v.mp4", width=100_000)
    with pytest.raises(ValueError, match="2 panes"):
        video.render_video(RobotParams(), g, 1, tmp_path / "v.mp4", mode="side-by-side", width=5000)
    with pytest.raises(ValueError, match="frames"):
        video.render_video(RobotParams(), g, 1e6, tmp_path / "v.mp4")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("breakage", ["other", "deleted", "garbage"])
def test_a_managed_directory_sets_stale_results_aside(done, capsys, breakage):
    """Inside set_aside_stale_results (the report's directory, which the tool owns): a sweep file of other
    settings, without an identity or with a broken one is moved to FILE.stale with its identity file, said once
    on stderr, and recomputed in full; outside it the same file is refused (test above)."""
    from snake_mj.studies.store import set_aside_stale_results

    out, text = done
    meta = out.parent / "s.csv.meta.json"
    if breakage == "deleted":
        meta.unlink()
    else:
        meta.write_text({"garbage": "{nope", "other": json.dumps({"engine": "other"})}[breakage])
    with set_aside_stale_results():
        eng, res = rerun(out)
    assert res.computed == len(GRID) and eng.calls == GRID
    assert (out.parent / "s.csv.stale").read_text() == text
    assert json.loads(meta.read_text()) == identity_of(Line())
    assert capsys.readouterr().err.count("moved aside") == 1
    eng, res = rerun(out)  # outside the block, the fresh file resumes as usual
    assert res.computed == 0


def test_keyed_result_reuses_only_its_own_key(tmp_path):
    """A study cached as one JSON object (keyed_result): reused for the same key, recomputed for another key or a
    broken file, and written atomically (no temp file left)."""
    from snake_mj.studies.store import keyed_result

    path, calls = tmp_path / "sub" / "opt.json", []

    def compute(v):
        def f():
            calls.append(v)
            return {"value": v}
        return f

    assert keyed_result(path, {"a": 1}, compute(1)) == {"value": 1}
    assert keyed_result(path, {"a": 1}, compute(2)) == {"value": 1} and calls == [1]
    assert keyed_result(path, {"a": 2}, compute(3)) == {"value": 3} and calls == [1, 3]
    path.write_text("{broken")
    assert keyed_result(path, {"a": 2}, compute(4)) == {"value": 4}
    assert json.loads(path.read_text()) == {"key": {"a": 2}, "result": {"value": 4}}
    assert not list(path.parent.glob("*.tmp"))


# -- rows the store can vouch for: ranges, nulls, checksums ---------------------------------------


class Still(Line):
    """A fake engine whose orbit does not move: Delta d = 0, so gamma and kappa are undefined (None)."""

    def __call__(self, w: float) -> dict:
        return dict(super().__call__(w), delta_d_over_l=0.0, d_p_over_l=0.0, mean_speed=0.0, gamma=None, kappa=None)


def edit_field(out, omega: str, column: str, value: str) -> None:
    """Set ``column`` of the row for ``omega`` to ``value`` in place (the rest of the file byte for byte)."""
    import csv
    import io

    lines = out.read_text().splitlines(keepends=True)
    header = next(csv.reader([lines[0]]))
    for i, line in enumerate(lines[1:], start=1):
        fields = next(csv.reader([line.rstrip("\r\n")]))
        if fields[0] == omega:
            fields[header.index(column)] = value
            buf = io.StringIO()
            csv.writer(buf).writerow(fields)
            lines[i] = buf.getvalue()
            break
    else:
        raise AssertionError(f"no row for omega = {omega}")
    out.write_text("".join(lines))


def drop_checksums(out) -> None:
    """Make ``out`` look like a file written before row checksums were kept."""
    (out.parent / (out.name + ".rows.sha256")).unlink(missing_ok=True)


@pytest.mark.parametrize("column, value", [
    ("delta_d_over_l", "nan"), ("delta_d_over_l", "inf"), ("delta_d_over_l", "-0.5"), ("slip_percent_0", "-1e308"),
    ("slip_percent_1", "100.5"), ("periods", "-5"), ("periods", "0"), ("periods", "2.5"), ("wall_s", "-1.0"),
    ("mean_speed", "-1e-3"), ("gamma", "4.0"), ("gamma", ""), ("kappa", "inf"), ("delta_theta", "-inf"),
    ("d_p_over_l", ""), ("floquet", "[NaN, 0.5]"), ("floquet", '["x"]'),
])
def test_implausible_values_are_rejected_and_recomputed(done, capsys, column, value):
    """A converged row whose field is out of its type or range (Delta d nan / inf / negative, a slip of -1e308 or
    over 100 %, periods -5 / 0 / 2.5, a negative time or speed, gamma outside [0, pi], gamma empty where Delta d > 0,
    a non-finite Floquet multiplier) is set aside with the reason and recomputed - even in a file without row
    checksums, where the range check is all there is. Fails if such a row is reused."""
    out, text = done
    drop_checksums(out)
    edit_field(out, "2.0", column, value)
    capsys.readouterr()
    eng, res = rerun(out)
    assert eng.calls == [2.0] and out.read_text() == text
    err = capsys.readouterr().err
    assert "1 rows in" in err and column in err
    assert column in (out.parent / "s.csv.rejected").read_text()


def test_zero_displacement_rows_are_reused(tmp_path):
    """A genuine orbit with Delta d = 0 has gamma and kappa undefined (empty in the CSV): its rows are reused on
    every rerun, not rejected as corrupt; a number in gamma there is not plausible and is recomputed."""
    out = tmp_path / "z.csv"
    sweep(Still(), GRID, out, progress=False)
    text = out.read_text()
    assert all(r["gamma"] == r["kappa"] == "" for r in load_csv_rows(out, COLUMNS, "omega").rows.values())
    eng = Still()
    res = sweep(eng, GRID, out, progress=False)
    assert eng.calls == [] and res.reused == len(GRID)
    drop_checksums(out)
    edit_field(out, "3.0", "gamma", "0.1")
    eng = Still()
    sweep(eng, GRID, out, progress=False)
    assert eng.calls == [3.0] and out.read_text() == text


def test_a_row_edited_to_a_plausible_number_is_recomputed(done, capsys):
    """A row edited in place to another plausible value (Delta d / l 0.2 -> 0.3, converged as before) fails its
    checksum: set aside in FILE.rejected, recomputed, never reused; the file ends as it was written."""
    out, text = done
    edit_field(out, "2.0", "delta_d_over_l", "0.3")
    capsys.readouterr()
    eng, _ = rerun(out)
    assert eng.calls == [2.0] and out.read_text() == text
    assert "checksum" in capsys.readouterr().err
    assert "0.3" in (out.parent / "s.csv.rejected").read_text()


def test_a_damaged_checksum_file_only_costs_recomputation(done):
    """A checksum file that is garbage vouches for nothing: every row is recomputed (none trusted), and the
    rewrite restores both files."""
    out, text = done
    sums = out.parent / "s.csv.rows.sha256"
    good = sums.read_text()
    sums.write_bytes(b"\x00garbage\n0123\n")
    eng, _ = rerun(out)
    assert eng.calls == GRID and out.read_text() == text and sums.read_text() == good


def test_older_files_without_checksums_are_resumed_then_signed(done, capsys):
    """A file from before row checksums (no FILE.rows.sha256) is resumed: its plausible rows are reused, and the
    next write adds the checksums, after which an edit in place is caught."""
    out, text = done
    drop_checksums(out)
    eng, res = rerun(out, GRID + [6.0])
    assert eng.calls == [6.0] and res.reused == len(GRID)
    assert (out.parent / "s.csv.rows.sha256").is_file()
    edit_field(out, "4.0", "delta_theta", "0.25")
    eng, _ = rerun(out, GRID + [6.0])
    assert eng.calls == [4.0]


@pytest.mark.parametrize("junk", ["2.5,1\r3,4", "2.5,\x00,1", "2.5," + "9" * 200_000, '2.5,"open quote'],
                         ids=["carriage-return", "nul", "huge-field", "open-quote"])
def test_lines_the_csv_module_cannot_parse_are_rejected_not_a_crash(done, capsys, junk):
    """A line with a bare carriage return inside, a NUL byte, a field over the csv module's size limit or an open
    quote is one more rejected line (no csv.Error out of the store); the sweep resumes clean."""
    out, text = done
    with out.open("a", newline="") as f:
        f.write(junk + "\n")
    eng, res = rerun(out)
    assert eng.calls == [] and res.held == len(GRID) and out.read_text() == text
    assert "1 rows in" in capsys.readouterr().err


# -- figures and videos: written whole, reused only whole -------------------------------------------


def _mp4_box(kind: bytes, payload: bytes = b"") -> bytes:
    return (8 + len(payload)).to_bytes(4, "big") + kind + payload


def test_artefact_ok_tells_whole_figures_and_videos(tmp_path):
    """artefact_ok: a PNG written by the report's save() and an MP4 whose boxes tile the file (ftyp first, a moov)
    are reusable; a 0-byte file, a cut PNG, random bytes named .png, a cut MP4 or one without moov, a directory and
    a missing file are not."""
    from snake_mj.report.plotting import save, subplots
    from snake_mj.studies.store import artefact_ok

    fig, ax = subplots()
    ax.plot([0, 1], [1, 0])
    png = save(fig, tmp_path / "f.png")
    mp4 = _mp4_box(b"ftyp", b"isom\0\0\2\0") + _mp4_box(b"moov", b"x" * 40) + _mp4_box(b"mdat", b"y" * 100)
    cases = {"good.png": png.read_bytes(), "good.mp4": mp4, "empty.png": b"", "empty.mp4": b"",
             "cut.png": png.read_bytes()[:-20], "noise.png": os.urandom(300), "cut.mp4": mp4[:-7],
             "nomoov.mp4": _mp4_box(b"ftyp", b"isom") + _mp4_box(b"mdat", b"y" * 10),
             "noftyp.mp4": _mp4_box(b"moov", b"x") + _mp4_box(b"ftyp", b"isom")}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "d.png").mkdir()
    assert {n: artefact_ok(tmp_path / n) for n in [*cases, "d.png", "missing.mp4"]} == {
        n: n.startswith("good") for n in [*cases, "d.png", "missing.mp4"]}


def test_a_failed_figure_save_leaves_the_old_figure(tmp_path):
    """save() writes through a temp file: a savefig that dies half-way leaves the previous figure byte for byte
    and no temp file; a PNG path gets PNG bytes although the temp name has no .png."""
    from snake_mj.report.plotting import save, subplots
    from snake_mj.studies.store import artefact_ok

    path = tmp_path / "fig.png"
    fig, _ = subplots()
    save(fig, path)
    old = path.read_bytes()
    assert artefact_ok(path)
    fig, _ = subplots()

    def dies(target, **kw):
        with open(target, "wb") as f:
            f.write(b"\x89PNG half")
        raise MemoryError("killed while drawing")

    fig.savefig = dies
    with pytest.raises(MemoryError):
        save(fig, path)
    assert path.read_bytes() == old and sorted(p.name for p in tmp_path.iterdir()) == ["fig.png"]



def test_a_video_the_encoder_left_broken_is_not_installed(tmp_path, monkeypatch):
    """render_video checks what the encoder wrote before renaming it over --out: an encoder that returns without
    error but leaves a cut MP4 (no moov) fails the render (RuntimeError, exit 4) and the previous video stays
    byte for byte, with no temp file left. Runs without GL: frames and trajectories are stubbed."""
    from types import SimpleNamespace

    import numpy as np

    from analytic import RobotParams, preset_gait
    from snake_mj.render import video

    monkeypatch.setattr(video, "default_trajectory", lambda *a: SimpleNamespace(t=np.array([0.0, 10.0])))
    monkeypatch.setattr(video, "choose_gl_backend", lambda: "egl")
    monkeypatch.setattr(video, "render_frames", lambda *a, **k: iter(()))
    monkeypatch.setattr(video, "_encode", lambda frames, path, size, fps: path.write_bytes(_mp4_box(b"ftyp")) and 3)
    out = tmp_path / "v.mp4"
    old = _mp4_box(b"ftyp", b"isom") + _mp4_box(b"moov", b"m") + _mp4_box(b"mdat", b"d")
    out.write_bytes(old)
    with pytest.raises(RuntimeError, match="no valid MP4"):
        video.render_video(RobotParams(), preset_gait("shifted-circle", 5.0), 1, out)
    assert out.read_bytes() == old and [p.name for p in tmp_path.iterdir()] == ["v.mp4"]

# -- property: corruption is detected or harmless ---------------------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_BASE: dict[str, bytes] = {}
PLAUSIBLE = ["0.1", "0.3", "0.2", "2", "3", "1.0", "0.0", "", "True", "False", "nan", "-1e308", "1e308", "-5",
             "[0.25, 0.5]", "fake", "x"]


def base_files() -> dict[str, bytes]:
    """The files of one finished 5-point sweep (CSV, identity, checksums), made once."""
    import tempfile
    from pathlib import Path

    if not _BASE:
        with tempfile.TemporaryDirectory() as d:
            run_sweep(Line(), GRID, Path(d) / "s.csv", progress=False)
            _BASE.update({p.name: p.read_bytes() for p in Path(d).iterdir()})
    return _BASE


def corrupt(draw, data: bytes) -> bytes:
    """``data`` with one to three random corruptions: byte flips, truncation, field edits, duplicated, deleted,
    swapped or junk lines."""
    import csv
    import io

    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["flip", "cut", "edit", "dup", "junk", "delete", "swap"]))
        lines = data.split(b"\n")
        if kind == "flip" and data:
            i = draw(st.integers(0, len(data) - 1))
            data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
        elif kind == "cut" and data:
            data = data[:draw(st.integers(0, len(data) - 1))]
        elif kind == "edit" and len(lines) > 2:
            i = draw(st.integers(1, len(lines) - 2))
            try:
                fields = next(csv.reader([lines[i].decode().rstrip("\r")]), [])
            except (UnicodeDecodeError, csv.Error):
                continue
            if not fields:
                continue
            j = draw(st.integers(0, len(fields) - 1))
            fields[j] = draw(st.one_of(st.sampled_from(PLAUSIBLE), st.floats().map(repr), st.text(max_size=6)))
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\r").writerow(fields)
            lines[i] = buf.getvalue().encode("utf-8", "surrogatepass")
            data = b"\n".join(lines)
        elif kind in ("dup", "junk") and len(lines) > 1:
            new = (lines[draw(st.integers(1, len(lines) - 1))] if kind == "dup"
                   else draw(st.binary(max_size=60)))
            lines.insert(draw(st.integers(1, len(lines))), new)
            data = b"\n".join(lines)
        elif kind == "delete" and len(lines) > 2:
            del lines[draw(st.integers(1, len(lines) - 2))]
            data = b"\n".join(lines)
        elif kind == "swap" and len(lines) > 3:
            i, j = draw(st.integers(1, len(lines) - 2)), draw(st.integers(1, len(lines) - 2))
            lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
    return data


def _setup(d, data: bytes):
    from pathlib import Path

    for name, content in base_files().items():
        (Path(d) / name).write_bytes(data if name == "s.csv" else content)
    return Path(d) / "s.csv"


def _header(data: bytes) -> bytes:
    return data.split(b"\n", 1)[0].rstrip(b"\r")


@settings(derandomize=True, max_examples=400, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_property_corrupt_rows_are_never_accepted(data):
    """Random corruption of a valid sweep file (byte flips, truncation, field edits, duplicated / deleted /
    swapped rows, junk lines): reading it back either refuses the whole file (only where the header line was
    damaged) or accepts only rows equal to the ones written - every damaged row is rejected."""
    import tempfile

    orig = base_files()["s.csv"]
    bad = corrupt(data.draw, orig)
    with tempfile.TemporaryDirectory() as d:
        want = load_csv_rows(_setup(d, orig), COLUMNS, "omega").rows
        out = _setup(d, bad)
        try:
            got = load_csv_rows(out, COLUMNS, "omega")
        except ResultsFileError:
            assert _header(bad) != _header(orig)
            return
    assert {k: r for k, r in got.rows.items() if r != want.get(k)} == {}


@settings(derandomize=True, max_examples=60, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_property_a_rerun_restores_the_sweep(data):
    """After random corruption, a rerun of the sweep recomputes exactly the points whose rows were not accepted,
    and the file then holds every point's row as first written (or the file is refused for a damaged header)."""
    import tempfile

    orig = base_files()["s.csv"]
    bad = corrupt(data.draw, orig)
    with tempfile.TemporaryDirectory() as d:
        out = _setup(d, orig)
        want = load_csv_rows(out, COLUMNS, "omega").rows
        out.write_bytes(bad)
        try:
            kept = load_csv_rows(out, COLUMNS, "omega").rows
        except ResultsFileError:
            assert _header(bad) != _header(orig)
            return
        eng = Line()
        sweep(eng, GRID, out, progress=False)
        assert eng.calls == [w for w in GRID if w not in kept]
        assert load_csv_rows(out, COLUMNS, "omega").rows == want


class _MultiLineFailure:
    """A point function whose points do not converge, with a reason over several lines (an engine's message)."""

    def identity(self) -> dict:
        return {"engine": "test-multiline"}

    def __call__(self, p: float) -> dict:
        return {"delta_d_over_l": 0.1, "delta_theta": 0.0, "slip_percent": [0.0, 0.0, 0.0], "d_p_over_l": 0.1,
                "gamma": 1.0, "kappa": 0.0, "mean_speed": 0.01, "periods": 3, "converged": False,
                "reason": "first line\nsecond line\r\nthird", "method": "transient"}


def test_a_failed_row_whose_reason_has_line_breaks_is_reused_not_recomputed(tmp_path):
    """A non-converged point's reason is stored on one line: a rerun reuses the row (issue 19: a line break in
    the error field made the row unreadable, so it was recomputed on every rerun and .rejected grew)."""
    out = tmp_path / "s.csv"
    first = sweep(_MultiLineFailure(), [1.0, 2.0], out, progress=False)
    assert first.computed == 2 and "\n" not in first.rows[0]["error"]
    assert first.rows[0]["error"] == "not converged: first line second line third"
    again = sweep(_MultiLineFailure(), [1.0, 2.0], out, progress=False)
    assert again.computed == 0 and again.reused == 2
    assert not list(tmp_path.glob("*.rejected*"))
