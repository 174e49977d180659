"""Your own gait through every command: --gait-file (omega in the file or from --omega) and the --alpha1 .. --beta2
overrides, `snake compare` included, with exit 2 naming --omega where neither gives a frequency."""

from __future__ import annotations

import json
import math

import pytest

from snake_mj.cli.main import main

PI = math.pi
# the shifted-circle preset (Eq. 9) as a Fourier gait, with its own omega and without
SC = {"joints": [{"offset": -0.2 * PI, "sin": [0.1 * PI]}, {"offset": 0.2 * PI, "cos": [0.1 * PI]}]}


@pytest.fixture
def files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "with_omega.json").write_text(json.dumps({"omega": 4.0, **SC}))
    (tmp_path / "no_omega.json").write_text(json.dumps(SC))
    (tmp_path / "with_omega.toml").write_text("omega = 4.0\n" + "".join(
        f"[[joints]]\noffset = {j['offset']!r}\n" + "".join(f"{k} = [{v[0]!r}]\n" for k, v in j.items()
                                                             if k != "offset") for j in SC["joints"]))
    return tmp_path


def run_json(argv, capsys) -> tuple[int, dict]:
    capsys.readouterr()
    code = main(argv)
    out = capsys.readouterr().out
    return code, json.loads(out) if out.strip().startswith("{") else {}


@pytest.mark.parametrize("name", ["with_omega.json", "with_omega.toml"])
def test_periodic_takes_omega_from_the_gait_file(files, capsys, name):
    """`snake periodic --gait-file F` with omega in F runs at F's omega, as the preset at that omega does."""
    code, out = run_json(["periodic", "--gait-file", name, "--json"], capsys)
    assert code == 0 and out["omega"] == 4.0
    _, ref = run_json(["periodic", "--gait", "shifted-circle", "--omega", "4", "--json"], capsys)
    assert out["delta_d_over_l"] == pytest.approx(ref["delta_d_over_l"], rel=1e-9)
    code, out = run_json(["periodic", "--gait-file", name, "--omega", "5", "--json"], capsys)  # --omega wins
    assert code == 0 and out["omega"] == 5.0


@pytest.mark.parametrize("cmd", ["periodic", "orbits", "render"])
def test_no_omega_anywhere_exits_2_naming_it(files, capsys, cmd):
    """A gait file without omega and no --omega: exit 2, one line naming --omega and the file (not argparse's
    'required' nor a traceback); nothing is written."""
    extra = ["--out", "v.mp4"] if cmd == "render" else []
    capsys.readouterr()
    assert main([cmd, "--gait-file", "no_omega.json", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--omega is needed" in err[0] and "no_omega.json" in err[0]
    assert not (files / "v.mp4").exists()


def test_orbits_takes_omega_from_the_gait_file(files, capsys):
    """`snake orbits --gait-file F` (omega in F) runs at F's omega."""
    code, out = run_json(["orbits", "--gait-file", "with_omega.json", "--starts", "1", "--json"], capsys)
    assert code == 0 and out["orbits"][0]["omega"] == 4.0


def test_map_takes_omega_from_the_gait_file(files, capsys):
    """`snake map --gait-file F` over robot axes takes F's omega (it needed --omega)."""
    capsys.readouterr()
    code = main(["map", "--gait-file", "with_omega.json", "--x", "mu=0.2:0.3:0.1", "--y", "eta=1:1:1",
                 "--jobs", "1", "--out", "m"])
    assert code == 0, capsys.readouterr().err
    rows = (files / "m" / "map.csv").read_text().splitlines()
    assert len(rows) == 3


def test_compare_takes_a_gait_file(files, capsys):
    """`snake compare --gait-file F --out DIR` sweeps F over omega on both engines: agreement.json names the file's
    gait, and the hybrid model's side is `snake periodic`'s at the same omega."""
    code, summary = run_json(["compare", "--gait-file", "no_omega.json", "--omega-min", "4", "--omega-max", "4.5",
                              "--omega-step", "0.5", "--jobs", "1", "--out", "cmp"], capsys)
    assert code == 0 and summary["compared"] == 2 and summary["failed"] == 0
    res = json.loads((files / "cmp" / "agreement.json").read_text())
    assert res["gait"]["name"] == "file:no_omega.json" and res["engines"] == ["analytic", "mujoco"]
    assert [p["omega"] for p in res["points"]] == [4.0, 4.5]
    _, ref = run_json(["periodic", "--gait-file", "no_omega.json", "--omega", "4", "--json"], capsys)
    assert res["points"][0]["analytic"]["delta_d_over_l"] == pytest.approx(ref["delta_d_over_l"], rel=1e-6)
    assert abs(summary["delta_d_rel_max"]) < 0.05  # MuJoCo agrees with the hybrid model here (both engines ran)


def test_compare_takes_preset_overrides(files, capsys):
    """`snake compare --gait shifted-circle --beta1 0.4` compares the overridden gait, not the preset."""
    code, _ = run_json(["compare", "--gait", "shifted-circle", "--beta1", "0.4", "--omega-min", "4",
                        "--omega-max", "4", "--jobs", "1", "--out", "cmp"], capsys)
    assert code == 0
    res = json.loads((files / "cmp" / "agreement.json").read_text())
    assert res["gait"]["beta1"] == 0.4 and res["gait"]["alpha1"] == pytest.approx(-0.2 * PI)
    _, ref = run_json(["periodic", "--beta1", "0.4", "--omega", "4", "--json"], capsys)
    assert res["points"][0]["analytic"]["delta_d_over_l"] == pytest.approx(ref["delta_d_over_l"], rel=1e-6)


def test_compare_refuses_overrides_of_an_amplitude_sweep(files, capsys):
    """Overrides on an amplitude-* preset (it sweeps beta itself): exit 2 naming the override and why."""
    capsys.readouterr()
    assert main(["compare", "--gait", "amplitude-ellipse", "--alpha1", "0.1", "--out", "cmp"]) == 2
    err = capsys.readouterr().err
    assert "--alpha1" in err and "sweeps the amplitude beta" in err


def test_a_gait_files_omega_keeps_the_omega_range(tmp_path, capsys):
    """A --gait-file's omega stands in for --omega and keeps its physical range: 1e6 rad/s in the file exits 2 naming
    the file and the range, as `--omega 1e6` does (the parser's range saw only the option)."""
    f = tmp_path / "g.json"
    f.write_text('{"omega": 1e6, "joints": [{"sin": [0.5], "cos": [0.0]}, {"sin": [0.0], "cos": [0.5]}]}')
    assert main(["periodic", "--gait-file", str(f)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "must be in 0.01 .. 1000 rad/s" in err
