"""`fingergait run` leaves plots, video and report in its output folder; `--no-plots` /
`--no-video` switch them off; a video that cannot be rendered fails loudly (exit 3)."""

from __future__ import annotations

import json

from services import cli
from services.plots import PLOTS
from services.report import fmt, summary_rows


def test_run_writes_plots_video_and_report(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["run", "--duration", "2.5", "--solver", "exact", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"wrote in {out}: 7 plots" in printed and "video.mp4 (75 frames" in printed
    for name in ("summary.json", "timeseries.npz", "spec.json", "video.mp4", "report.md", "report.html"):
        assert (out / name).is_file(), name
    assert json.loads((out / "spec.json").read_text())["duration"] == 2.5
    md = (out / "report.md").read_text()
    assert "| solver | exact |" in md and "| simulated time | 2.50 s |" in md
    assert "[video.mp4](video.mp4)" in md and "75 frames at 30 fps" in md
    for name, _ in PLOTS:
        if name != "fig9_disturbance.png":
            assert f"]({name})" in md and (out / name).is_file()
    html = (out / "report.html").read_text()
    assert "<video controls" in html and "fig7_pose_error.png" in html

    # the same folder again without plots and video: nothing of the earlier run is left
    assert cli.main(["run", "--duration", "0.5", "--solver", "exact", "--out", str(out), "--no-plots",
                     "--no-video"]) == 0
    assert not (out / "video.mp4").exists() and not list(out.glob("*.png"))
    md = (out / "report.md").read_text()
    assert "No video: not requested (--no-video)" in md and "No plots" in md


def test_a_video_that_cannot_be_rendered_fails_loudly(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert cli.main(["run", "--duration", "0.3", "--solver", "exact", "--out", str(out), "--no-plots",
                     "--no-video"]) == 0
    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    assert cli.main(["report", str(out), "--no-plots"]) == 3
    err = capsys.readouterr().err
    assert "cannot" in err or "not supported" in err
    assert "No video: fingergait: MUJOCO_GL='nonsense'" in (out / "report.md").read_text()


def test_report_subcommand_needs_an_output_folder(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "summary.json not found" in capsys.readouterr().err


def test_summary_rows_format_units():
    rows = dict(summary_rows({"max_position_error_m": 0.00328, "tick_us": {"p50": 489.6, "p99": 5006.0, "max": 8e4},
                              "dropped": False, "tracking_lost_s": None, "gait_count": 36, "gait_aborts": 1}))
    assert rows["max position error (after settling)"] == "3.28 mm"
    assert rows["controller tick p50 / p99 / max"] == "490 / 5006 / 80000 µs"
    assert rows["dropped"] == "no" and rows["tracking lost at"] == "—" and rows["gaits / aborted"] == "36 / 1"
    assert fmt(float("nan"), "mm") == "—"
    sliding = dict(summary_rows({"sliding": {"contact_fraction": 0.694, "separations": 1646,
                                             "separation_s_p50": 0.004, "separation_s_max": 0.022}}))
    assert sliding["sliding finger touching (share of gait ticks, eq. 9)"] == "69.4 %"
    assert sliding["sliding finger separations"] == "1646"
    assert sliding["sliding finger separation median / longest"] == "4 ms / 22 ms"


def test_summary_rows_of_a_push():
    pushed = {"push": {"max_position_error_m": 0.035, "recovery_s": 1.7}, "off_track_s": 2.706}
    rows = dict(summary_rows(pushed))
    assert rows["max position error from the push on"] == "35.00 mm"
    assert rows["recovery to 5 mm / 0.02 rad after the push (— : not recovered)"] == "1.70 s"
    assert rows["time off track (no gaits, desired motion paused)"] == "2.71 s"
    not_recovered = dict(summary_rows({"push": {"max_position_error_m": 0.2, "recovery_s": None}}))
    assert not_recovered["recovery to 5 mm / 0.02 rad after the push (— : not recovered)"] == "—"
    assert not any("push" in label for label in dict(summary_rows({"push": None})))
