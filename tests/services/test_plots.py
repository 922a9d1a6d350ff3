"""Plots of an output folder: every PNG is written, the gait bookkeeping is right, and
Fig. 9 appears only when a push or a mass error was applied."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services import plots
from services.outputs import write_run
from stack.experiment import ExperimentSpec, run_experiment

ALWAYS = ("fig7_pose_error.png", "fig8_quality.png", "rotation.png", "gait_timeline.png", "joint_angles.png",
          "contact_forces.png", "tick_time.png")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    res = run_experiment(ExperimentSpec(duration=1.5))
    return res.summary, res.series


def png_size(path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", path
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def test_all_plots_are_written(run, tmp_path):
    summary, series = run
    write_run(tmp_path, summary, series)
    written = plots.write_plots(tmp_path)
    names = [p.name for p in written]
    assert names == list(ALWAYS)  # no Fig. 9 without a push or a mass error
    for p in written:
        w, h = png_size(p.path)
        assert w >= 600 and h >= 300 and p.path.stat().st_size > 10_000


def test_fig9_with_a_push_uses_the_push_time_of_spec_json(run, tmp_path):
    summary, series = run
    write_run(tmp_path, {**summary, "disturbance_n": 2.0}, series)
    (tmp_path / "spec.json").write_text(json.dumps({"disturbance_at": 1.0, "disturbance_duration": 0.2}))
    assert plots.disturbance_window(json.loads((tmp_path / "summary.json").read_text()),
                                    plots.load_spec(tmp_path)) == (1.0, 0.2)
    names = [p.name for p in plots.write_plots(tmp_path)]
    assert "fig9_disturbance.png" in names


def test_fig9_with_a_mass_error_only(run, tmp_path):
    summary, series = run
    path = plots.plot_disturbance({**summary, "mass_error": 0.25}, series, {}, tmp_path / "f9.png")
    assert path is not None and png_size(path)[0] >= 600
    assert plots.plot_disturbance(summary, series, {}, tmp_path / "none.png") is None


def synthetic_gait_series() -> dict:
    t = np.arange(0, 3.0, 0.01)
    mode = np.ones(len(t), int)
    brk = np.full(len(t), -1)
    ev = np.zeros(len(t), int)
    for finger, (a, b, code) in enumerate([(50, 80, 2), (120, 150, 2), (200, 210, 3)]):
        mode[a:b + 1] = 2
        brk[a:b + 1] = finger
        ev[a], ev[b] = 1, code
    mode[280:] = 2  # an unfinished gait at the end
    brk[280:] = 3
    ev[280] = 1
    return {"t": t, "mode": mode, "breaking": brk, "gait_event": ev}


def test_gaits_from_mode_and_breaking_finger():
    gs = plots.gaits(synthetic_gait_series())
    assert [(g.finger, g.i0, g.i1, g.aborted, g.finished) for g in gs] == [
        (0, 50, 80, False, True), (1, 120, 150, False, True), (2, 200, 210, True, True), (3, 280, 299, False, False)]
    assert np.isclose(gs[0].t0, 0.5) and np.isclose(gs[0].t1, 0.8)
    typical = plots.typical_gait(gs)
    assert typical is not None and not typical.aborted and typical.finished


def test_a_run_with_gaits_zooms_on_one(tmp_path):
    s = synthetic_gait_series()
    n = len(s["t"])
    s.update(Q=np.linspace(3e-3, 4e-3, n), qdot_rate=np.where(s["mode"] == 2, 1e-3, np.nan))
    path = plots.plot_quality({"object": "cylinder", "solver": "exact", "gaits": True}, s, tmp_path / "q.png")
    assert png_size(path)[0] >= 600


def test_load_spec_is_empty_without_a_spec_and_refuses_a_corrupt_one(tmp_path):
    assert plots.load_spec(tmp_path) == {}  # a plant's folder: no spec.json
    (tmp_path / "spec.json").write_text('{"disturbance_at": 1.0,')
    with pytest.raises(ValueError, match=r"spec.json: not valid JSON"):
        plots.load_spec(tmp_path)
    (tmp_path / "spec.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"spec.json: expected a JSON object, got list"):
        plots.load_spec(tmp_path)
