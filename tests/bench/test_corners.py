"""bench/corners.py: a cell is the run its name says, the report and its tally show what
the summaries hold, and bad arguments are refused before anything runs."""

from __future__ import annotations

import json
import math

import pytest

from bench import corners


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One short cell: the small heavy ellipsoid with high friction (grasp and lift)."""
    out = tmp_path_factory.mktemp("corners") / "c.md"
    code = corners.main(["--objects", "ellipsoid", "--sizes", "0.8", "--masses", "0.7", "--frictions", "1.2",
                         "--duration", "2.0", "--jobs", "1", "--out", str(out)])
    assert code == 0
    return out, json.loads(out.with_suffix(".json").read_text())


def test_cell_is_the_run_its_name_says(tiny):
    _, data = tiny
    meta = data["_meta"]
    assert meta["cells"] == ["ellipsoid ×0.8, 0.7 kg, μ 1.2, piqp"]
    assert meta["command"].startswith(".venv/bin/python -m bench.corners --objects ellipsoid --sizes 0.8 ")
    s = data[meta["cells"][0]]
    assert s["cell"] == {"object": "ellipsoid", "size": 0.8, "mass_kg": 0.7, "friction": 1.2, "solver": "piqp"}
    spec = s["object_spec"]
    assert spec["shape"] == "ellipsoid" and spec["mass"] == 0.7 and spec["friction"] == 1.2
    assert spec["semi_axes"] == pytest.approx([0.8 * 0.052, 0.8 * 0.046, 0.8 * 0.046], rel=1e-12)
    assert s["solver"] == "piqp" and s["duration_s"] == 2.0
    assert not s["dropped"]  # grasped and lifted within the 2 s


def test_report_shows_the_summary(tiny):
    out, data = tiny
    text = out.read_text()
    name = data["_meta"]["cells"][0]
    s = data[name]
    assert f"| {name} | held | {s['rotation_rad']:.2f} | {s['max_position_error_m'] * 1e3:.2f} |" in text
    # 2 s cannot turn 2π: the tally says so
    assert "Held 1 of 1; ≥ 2π rad in 0;" in text and "all targets in 0 of 1" in text
    assert f"Command: `{data['_meta']['command']}`" in text
    out.write_text("")
    assert corners.main(["--render-only", "--out", str(out)]) == 0
    assert out.read_text() == text


def _summary(rotation=7.0, pos=0.004, ori=0.01, dropped=False):
    return {"rotation_rad": rotation, "max_position_error_m": pos, "max_orientation_error_rad": ori,
            "dropped": dropped, "gait_count": 3, "first_lost_s": 1.0}


@pytest.mark.parametrize("s, ok", [
    (_summary(), True),
    (_summary(rotation=2 * math.pi - 1e-9), False),
    (_summary(pos=0.00501), False),
    (_summary(ori=0.0201), False),
    (_summary(dropped=True), False),
])
def test_meets_targets(s, ok):
    assert corners.meets_targets(s) is ok


def test_tally_counts_each_target():
    runs = [_summary(), _summary(pos=0.0052), _summary(dropped=True)]
    line = corners.tally(runs)
    assert line.startswith("Held 2 of 3; ≥ 2π rad in 2; within 5 mm in 1 and 0.02 rad in 2; all targets in 1 of 3")
    assert "4.0–5.2 mm" in line


def test_object_scaling():
    cyl = corners.scaled_object("cylinder", 1.2, 0.3, 0.7)
    assert cyl.radius == pytest.approx(0.048) and cyl.height == 0.1 and (cyl.mass, cyl.friction) == (0.3, 0.7)
    ell = corners.scaled_object("ellipsoid", 1.2, 0.7, 1.2)
    assert ell.semi_axes == pytest.approx((0.0624, 0.0552, 0.0552))


@pytest.mark.parametrize("argv, message", [
    (["--sizes", "0"], "--sizes must be finite and > 0"),
    (["--masses", "-0.5"], "--masses must be finite and > 0"),
    (["--frictions", "nan"], "--frictions must be finite and > 0"),
    (["--duration", "0"], "--duration must be > 0"),
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--solvers", "osqp"], "invalid choice"),
])
def test_bad_arguments_are_refused(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        corners.main(argv + ["--out", str(tmp_path / "c.md")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()


def test_config_that_sets_the_solver_is_refused(capsys, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('solver = "exact"\n')
    with pytest.raises(SystemExit):
        corners.main(["--config", str(cfg), "--out", str(tmp_path / "c.md")])
    assert "sets the solver" in capsys.readouterr().err


def test_render_only_without_json_is_an_error(tmp_path, capsys):
    with pytest.raises(SystemExit):
        corners.main(["--render-only", "--out", str(tmp_path / "none.md")])
    assert "does not exist" in capsys.readouterr().err
