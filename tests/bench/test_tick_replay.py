"""bench/tick_replay.py: the replay feeds the controller exactly what the closed loop fed
it (same commands bit for bit), and its figures are what its doc says."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench import tick_replay as tr
from stack.config import config_from_dict
from stack.controller import Mode
from stack.experiment import ExperimentSpec

#: Long enough for the grasp to settle and the manipulation to start [s].
DURATION = 2.0


@pytest.fixture(scope="module")
def recording():
    return tr.record(ExperimentSpec(duration=DURATION, controller=config_from_dict({"solver": "piqp"})))


def test_replay_reproduces_the_closed_loop_commands(recording):
    spec = ExperimentSpec(duration=DURATION, controller=config_from_dict({"solver": "piqp"}))
    r = tr.replay(recording.stream, spec, "piqp")
    assert len(recording.stream) == recording.tau.shape[0] == r.tau.shape[0]
    assert (r.mode >= Mode.HOLD).sum() > 100  # the grasp settled: manipulation ticks exist
    np.testing.assert_array_equal(r.tau, recording.tau)
    assert np.isfinite(r.total).all() and (r.total > 0).all()


def test_summary_min_over_repeats_is_a_lower_envelope(recording):
    spec = ExperimentSpec(duration=DURATION)
    runs = [tr.replay(recording.stream, spec, "exact") for _ in range(2)]
    s = tr.summarize(runs)
    assert s["repeats"] == 2 and s["ticks"] == len(recording.stream)
    assert s["max_tau_difference_between_repeats"] == 0.0 and s["modes_agree_between_repeats"]
    for key in ("p50", "p99", "max"):
        assert s["min_over_repeats"][key] <= s["per_run"][key]["min"] + 1e-9
        assert s["per_run"][key]["min"] <= s["per_run"][key]["median"] <= s["per_run"][key]["max"]
    manip = runs[0].mode >= Mode.HOLD
    assert s["manipulating_ticks"] == int(manip.sum())
    best = np.minimum(runs[0].total, runs[1].total)[manip] * 1e6
    assert s["min_over_repeats"]["p50"] == pytest.approx(float(np.median(best)))


def test_an_idle_gap_changes_the_timing_not_the_commands(recording):
    spec = ExperimentSpec(duration=DURATION)
    r = tr.replay(recording.stream[:300], spec, "piqp", idle_gap=0.001)
    np.testing.assert_array_equal(r.tau, recording.tau[:300])


def test_main_writes_the_report(tmp_path):
    argv = ["--duration", "1.2", "--repeats", "1", "--solvers", "exact", "piqp", "--idle-gaps", "0", "0.0005",
            "--out", str(tmp_path)]
    assert tr.main(argv) == 0
    report = json.loads((tmp_path / "tick_replay.json").read_text())
    assert set(report) == {"_meta", "rows"}
    cells = [(r["backend"], r["idle_gap_s"]) for r in report["rows"]]
    assert cells == [("exact", 0.0), ("piqp", 0.0), ("exact", 0.0005), ("piqp", 0.0005)]
    assert report["_meta"]["max_tau_difference_replay_vs_recording"] == 0.0
    assert report["_meta"]["command"] == " ".join(["python -m bench.tick_replay", *argv])
    md = (tmp_path / "tick_replay.md").read_text()
    assert "| exact | 0 |" in md and "| piqp | 0.5 |" in md


@pytest.mark.parametrize("argv, message", [
    (["--solvers", "piqp,cvxopt"], "unknown solver(s) ['cvxopt']; valid: exact, proxsuite, piqp"),
    (["--repeats", "0"], "--repeats must be >= 1"),
    (["--duration", "-1"], "--duration must be > 0"),
    (["--idle-gaps", "0,fast"], "--idle-gaps must be comma-separated numbers [s], got '0,fast'"),
    (["--idle-gaps", "0.5"], "idle gaps must be in [0, 0.1] s, got [0.5]"),
    (["--solvers", ","], "no solver to replay"),
    (["--solvers", "piqp", "cvxopt"], "unknown solver(s) ['cvxopt']; valid: exact, proxsuite, piqp"),
    (["--idle-gaps", "0", "fast"], "--idle-gaps must be comma-separated numbers [s], got '0,fast'"),
    (["--out", "/tmp/x/tick.md"], "--out is a folder"),
])
def test_bad_arguments_are_refused_with_the_reason(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        tr.main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
