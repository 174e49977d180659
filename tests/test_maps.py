"""`snake map`: two-parameter maps on dask.distributed - a map point is `snake periodic` with the same
parameters, a rerun recomputes nothing, other settings are refused, a real scheduler with two workers
started here runs the map, and a worker killed mid-map loses no point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from real_cluster import real_cluster as _real_cluster
from real_cluster import stop as _stop

from snake_mj.cli.main import main
from snake_mj.studies.maps import Axis, map_grid
from snake_mj.studies.params import GaitSpec, apply_params
from snake_mj.studies.store import load_csv_rows
from snake_mj.studies.sweep import columns_for

ENV = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
SMALL = ["--x", "omega=3:4:0.5", "--y", "mu=0.15:0.25:0.1", "--gait", "shifted-circle", "--jobs", "1"]


def _rows(out: Path, x: str, y: str) -> dict:
    return load_csv_rows(out / "map.csv", columns_for(3, (x, y)), (x, y)).rows


def test_a_map_point_is_snake_periodic_with_the_same_parameters(tmp_path, capsys):
    """Every point of a small analytic map equals `snake periodic --json` at that (omega, mu), to the last digit."""
    assert main(["map", *SMALL, "--out", str(tmp_path)]) == 0
    rows = _rows(tmp_path, "omega", "mu")
    assert len(rows) == 6
    capsys.readouterr()
    for (w, mu), row in rows.items():
        assert main(["periodic", "--gait", "shifted-circle", "--omega", str(w), "--mu", str(mu), "--json"]) == 0
        ref = json.loads(capsys.readouterr().out)
        assert float(row["delta_d_over_l"]) == ref["delta_d_over_l"]
        assert [float(row[f"slip_percent_{i}"]) for i in range(3)] == ref["slip_percent"]
    assert (tmp_path / "map_metrics.png").stat().st_size > 0 and (tmp_path / "map_slip.png").exists()


def test_rerun_recomputes_nothing_and_other_settings_are_refused(tmp_path, capsys):
    """A second identical `snake map` reuses every finished point (0 computed); one with another gait on the
    same directory exits 2 naming the identity file (map.meta.json)."""
    assert main(["map", *SMALL, "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["map", *SMALL, "--out", str(tmp_path)]) == 0
    assert "0 computed by this run, 6 reused" in capsys.readouterr().err
    other = [a if a != "shifted-circle" else "ellipse" for a in SMALL]
    assert main(["map", *other, "--out", str(tmp_path)]) == 2
    assert "map.meta.json" in capsys.readouterr().err


@pytest.mark.parametrize("args, word", [
    (["--x", "omega=3:4", "--y", "mu=0.1:0.2:0.1"], "--x"),
    (["--x", "omega=3:4:0.5", "--y", "speed=0.1:0.2:0.1"], "speed"),
    (["--x", "omega=3:4:0.5", "--y", "omega=3:4:0.5"], "two different"),
    (["--x", "omega=1:1000:1e-4", "--y", "mu=0.1:0.3:0.001"], "limit"),
    (["--x", "mu=0.1:0.2:0.1", "--y", "eta=1:2:1"], "--omega"),
    (["--x", "omega=3:4:0.5", "--y", "lag=0:1:0.5"], "--lag"),
])
def test_bad_map_options_exit_2_naming_them(tmp_path, capsys, args, word):
    """Bad axes (syntax, unknown name, the same twice, too many points, no frequency, a parameter the gait
    does not have) exit 2 with one line naming the problem, before any point runs."""
    assert main(["map", *args, "--gait", "shifted-circle", "--out", str(tmp_path)]) == 2
    assert word in capsys.readouterr().err
    assert not (tmp_path / "map.csv").exists()


def test_parameters_are_applied_as_the_command_line_names_them():
    """eta sets the body link's half-length (h = eta l), mu every wheel, alpha_j / beta_j the Eq. 9 gait,
    lag and beta the wave; a grid runs x fastest."""
    from analytic.robot import ChainParams, RobotParams

    r, g = apply_params(RobotParams(), GaitSpec("shifted-circle"), 2.0, {"eta": 1.5, "mu": 0.3, "alpha1": -0.1})
    assert r.h == pytest.approx(0.15) and set(r.mus) == {0.3} and g.alpha1 == -0.1 and g.omega == 2.0
    r, g = apply_params(ChainParams.uniform(4), GaitSpec("wave", n_links=4), 3.0, {"lag": 1.0, "beta": 0.4})
    assert g.n_joints == 3 and g.sin[1][0] == pytest.approx(0.4 * 0.5403023058681398)
    assert map_grid(Axis("omega", 1, 2, 1), Axis("mu", 0.1, 0.2, 0.1)) == [(1, 0.1), (2, 0.1), (1, 0.2), (2, 0.2)]


@pytest.mark.slow
def test_map_on_a_real_scheduler_survives_a_killed_worker(tmp_path):
    """A `dask scheduler` and two `dask worker`s on 127.0.0.1 started here; `snake map --scheduler` runs on them;
    one worker (nanny and process) is SIGKILLed mid-map. The map completes (exit 0) with every grid point
    exactly once, and its values equal the same map run on this machine."""
    procs, address = _real_cluster(tmp_path, 2)
    try:
        out = tmp_path / "remote"
        grid = ["--x", "omega=2:10:0.5", "--y", "mu=0.1:0.3:0.05", "--gait", "shifted-circle"]  # 17 x 5 = 85
        snake = subprocess.Popen([sys.executable, "-m", "snake_mj.cli", "map", *grid, "--scheduler", address,
                                  "--out", str(out)], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True, start_new_session=True)
        procs.append(snake)
        csv = out / "map.csv"
        for _ in range(1200):  # wait until some points are in, then kill a worker
            if csv.exists() and len(csv.read_text().splitlines()) > 10:
                break
            time.sleep(0.1)
        _stop(procs[1])
        _, err = snake.communicate(timeout=600)
        assert snake.returncode == 0, err[-2000:]
        remote = _rows(out, "omega", "mu")
        assert len(remote) == 85
        local_dir = tmp_path / "local"
        assert main(["map", *grid, "--jobs", "1", "--out", str(local_dir)]) == 0
        local = _rows(local_dir, "omega", "mu")
        assert {k: r["delta_d_over_l"] for k, r in remote.items()} == {k: r["delta_d_over_l"] for k, r in local.items()}
    finally:
        for p in procs:
            _stop(p)


@pytest.mark.slow
def test_compare_on_a_real_scheduler(tmp_path):
    """`snake compare --scheduler`: both engines' sweeps of the ellipse run on a `dask scheduler` with one
    `dask worker` started here, and agree exactly with the same comparison run on this machine."""
    procs, address = _real_cluster(tmp_path, 1)
    try:
        grid = ["compare", "--gait", "ellipse", "--omega-min", "4.4", "--omega-max", "4.8", "--omega-step", "0.4"]
        assert main([*grid, "--scheduler", address, "--out", str(tmp_path / "remote")]) == 0
        assert main([*grid, "--jobs", "1", "--out", str(tmp_path / "local")]) == 0
        remote, local = (json.loads((tmp_path / d / "agreement.json").read_text()) for d in ("remote", "local"))
        assert [p["mujoco"]["delta_d_over_l"] for p in remote["points"]] == \
            [p["mujoco"]["delta_d_over_l"] for p in local["points"]]
        assert remote["summary"]["points"] == 2 and remote["summary"]["failed"] == 0
    finally:
        for p in procs:
            _stop(p)


@pytest.mark.slow
def test_report_on_a_real_scheduler(tiny_report, tmp_path):
    """`snake report --scheduler`: the tiny report (the one every report test reads, tests/conftest.py) was built
    with its sweeps (paper, compare, chains, ladder, smooth, circle) as tasks on a `dask scheduler` with two `dask
    worker`s started for it, and completed with no failed point; a scheduler that cannot be reached exits 2 naming
    --scheduler before anything is computed."""
    out, summary, _ = tiny_report
    assert (out / "index.html").exists()
    assert summary["scheduler_tasks"] >= 10  # every stage's sweeps, not one
    assert main(["report", "--grid", "tiny", "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x" / "index.html").exists()


def test_map_axes_carry_units_and_the_wheel_count_a_discrete_colour_bar(tmp_path, monkeypatch):
    """Issue 20: every map axis says its unit (omega [rad/s]; mu has none), and the number of slipping wheels, a
    count, gets one colour per value with a tick at each (0 .. 3), not a continuous 0-3 scale."""
    import snake_mj.report.maps as maps

    assert main(["map", *SMALL, "--out", str(tmp_path)]) == 0
    rows = list(_rows(tmp_path, "omega", "mu").values())
    figs = []
    monkeypatch.setattr(maps, "save", lambda fig, path: figs.append(fig) or path)
    maps.map_figures(rows, "omega", "mu", tmp_path / "again")
    axes = [ax for ax in figs[0].axes if ax.get_title()]
    assert {ax.get_xlabel() for ax in axes} == {"omega [rad/s]"} and {ax.get_ylabel() for ax in axes} == {"mu"}
    wheels = next(ax for ax in axes if ax.get_title() == "wheels that slip")
    mesh = wheels.collections[0]
    assert mesh.norm.vmin == -0.5 and mesh.norm.vmax == 3.5 and mesh.cmap.N == 4
    assert list(mesh.colorbar.get_ticks()) == [0, 1, 2, 3]
