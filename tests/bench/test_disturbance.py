"""bench/disturbance.py: a cell is the run its name says, the report shows what the
summaries hold, and bad arguments are refused before anything runs."""

from __future__ import annotations

import json

import pytest

from bench import disturbance as dist
from stack.config import config_from_dict


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One short cell in the default variant and without the start check: a 2 N push
    during the rotation ramp, under a ``--config`` that picks the solver."""
    out = tmp_path_factory.mktemp("dist") / "d.md"
    cfg = out.parent / "exact.toml"
    cfg.write_text('solver = "exact"\n')
    code = dist.main(["--objects", "cylinder", "--forces", "2", "--at", "2.0", "--push-duration", "0.3",
                      "--duration", "3.0", "--jobs", "2", "--variants", "default", "no start check",
                      "--config", str(cfg), "--out", str(out)])
    assert code == 0
    return out, json.loads(out.with_suffix(".json").read_text())


def test_cells_are_the_runs_their_names_say(tiny):
    _, data = tiny
    meta = data["_meta"]
    assert meta["cells"] == ["cylinder, 2 N at 2 s", "cylinder, 2 N at 2 s [no start check]"]
    assert meta["variants"] == ["default", "no start check"]
    assert meta["command"].startswith(".venv/bin/python -m bench.disturbance --objects cylinder --forces 2 ")
    plain, ablated = data[meta["cells"][0]], data[meta["cells"][1]]
    for s, variant in ((plain, "default"), (ablated, "no start check")):
        assert s["cell"] == {"object": "cylinder", "force_n": 2.0, "at_s": 2.0, "direction": "+x",
                             "variant": variant}
        assert s["disturbance_direction"] == [1.0, 0.0, 0.0]
        assert s["disturbance_n"] == 2.0 and s["mass_error"] == 0.25 and s["duration_s"] == 3.0
        assert s["solver"] == "exact"  # --config is under every variant (the default solver is piqp)
        assert s["push"]["push_s"] == [2.0, 2.3]
        # the push moved the object: more than the 5 mm it is held to without one
        assert s["push"]["max_position_error_m"] > 0.005
        assert not s["dropped"]


def test_report_shows_the_summaries(tiny):
    out, data = tiny
    text = out.read_text()
    meta = data["_meta"]
    s = data[meta["cells"][0]]
    assert "| cylinder, 2 N at 2 s | held" in text
    assert f"| {s['push']['max_position_error_m'] * 1e3:.1f} |" in text
    assert text.count("Held ") == 2  # one tally per table
    assert f"Command: `{meta['command']}`" in text
    assert meta["config_overrides"] == {"solver": "exact"}
    assert f"Controller configuration under every cell: `{meta['config']}` ({{'solver': 'exact'}})." in text
    # --render-only rewrites the same text from the JSON
    out.write_text("")
    assert dist.main(["--render-only", "--out", str(out)]) == 0
    assert out.read_text() == text


def test_every_variant_is_a_valid_controller_configuration():
    for name, overrides in dist.VARIANTS.items():
        config_from_dict(overrides)  # raises on an unknown or bad field
        assert name == "default" or name in dist._VARIANT_NOTES
    assert not config_from_dict(dist.VARIANTS["no feedforward"]).force.sliding_feedforward


@pytest.mark.parametrize("argv, message", [
    (["--forces", "0"], "must be finite and > 0"),
    (["--push-duration", "-1"], "must be finite and > 0"),
    (["--at", "39.5"], "do not end before the run does"),
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--variants", "tuned"], "invalid choice"),
    (["--duration", "-3"], "--duration must be finite and > 0"),
    (["--at", "-1"], "--at must be finite and >= 0"),
    (["--forces", "nan"], "must be finite and > 0"),
    (["--mass-error", "-1.5"], "--mass-error must be finite and > -1"),
])
def test_bad_arguments_are_refused(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        dist.main(argv + ["--out", str(tmp_path / "d.md")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()


def test_unreadable_config_is_refused(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[gait]\nstart_check_forces = \"sometimes\"\n")
    for path in (tmp_path / "missing.toml", bad):
        with pytest.raises(SystemExit) as exc:
            dist.main(["--config", str(path), "--out", str(tmp_path / "d.md")])
        assert exc.value.code == 2
        assert f"--config {path}" in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()


def test_render_only_without_json_is_an_error(tmp_path, capsys):
    with pytest.raises(SystemExit):
        dist.main(["--render-only", "--out", str(tmp_path / "none.md")])
    assert "does not exist" in capsys.readouterr().err


def test_recovery_cell_shows_a_later_excursion():
    base = {"recovered": True, "recovery_s": 1.92}
    assert dist._recovery(base) == "1.92"  # a summary from before first_recovery_s
    assert dist._recovery({**base, "first_recovery_s": 1.92, "excursion_s": None}) == "1.92"
    later = {"recovered": False, "recovery_s": None, "first_recovery_s": 3.4, "excursion_s": 36.66}
    assert dist._recovery(later) == "3.40, out again at 36.7 s, not back by the end"
    back = {**later, "recovered": True, "recovery_s": 20.1}
    assert dist._recovery(back) == "3.40, out again at 36.7 s, for good 20.10"
    assert dist._recovery({"recovered": False, "recovery_s": None}) == "not recovered"
