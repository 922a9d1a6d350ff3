"""``report.md`` and ``report.html`` of an output folder: the summary table, the plots
(:mod:`services.plots`) and the video (:mod:`services.video`), all by relative links so
the folder can be moved or zipped as it is."""

from __future__ import annotations

import html
import json
import math
import time
from pathlib import Path

#: Rows of the summary table: (label, summary key path, format). Formats: "mm", "mrad",
#: "s", "ms" (a value in [s] shown in ms), "rad", "pct", "us", "bool", "int", "str",
#: "e3" (×10⁻³), "g", "dir" (a push direction).
SUMMARY_ROWS: tuple[tuple[str, str, str], ...] = (
    ("object", "object", "str"),
    ("solver", "solver", "str"),
    ("finger gaits", "gaits", "bool"),
    ("simulated time", "duration_s", "s"),
    ("completed", "completed", "bool"),
    ("grasp at", "grasp_s", "s"),
    ("settled at", "settle_s", "s"),
    ("rotation", "rotation_rad", "rad"),
    ("desired rotation", "desired_rotation_rad", "rad"),
    ("rotation while tracked", "rotation_tracked_rad", "rad"),
    ("tracking lost at", "tracking_lost_s", "s"),
    ("dropped", "dropped", "bool"),
    ("max position error (after settling)", "max_position_error_m", "mm"),
    ("rms position error (after settling)", "rms_position_error_m", "mm"),
    ("max orientation error (after settling)", "max_orientation_error_rad", "mrad"),
    ("gaits / aborted", ("gait_count", "gait_aborts"), "int"),
    ("ticks with Q̇* > 0 during gaits", "qdot_positive_fraction", "pct"),
    ("mean ΔQ per gait", "quality_gain_mean", "e3"),
    ("gaits with ΔQ > 0", "quality_gain_positive_fraction", "pct"),
    ("gaits with ΔQ > 0 of the breaking finger (eq. 5)", "own_quality_gain_positive_fraction", "pct"),
    ("sliding finger touching (share of gait ticks, eq. 9)", "sliding.contact_fraction", "pct"),
    ("sliding finger separations", "sliding.separations", "int"),
    ("sliding finger separation median / longest", ("sliding.separation_s_p50", "sliding.separation_s_max"), "ms"),
    ("LP / QP failures", ("lp_failures", "qp_failures"), "int"),
    ("controller tick p50 / p99 / max", ("tick_us.p50", "tick_us.p99", "tick_us.max"), "us"),
    ("controller tick CPU time p50 / p99 / max", ("tick_cpu_us.p50", "tick_cpu_us.p99", "tick_cpu_us.max"), "us"),
    ("stage p50: kinematics / quality / LP / QP", ("stage_us_p50.kinematics", "stage_us_p50.quality",
                                                   "stage_us_p50.lp", "stage_us_p50.qp"), "us"),
    ("mass error of the controller's belief", "mass_error", "pct"),
    ("push on the object", "disturbance_n", "N"),
    ("push direction (world frame)", "disturbance_direction", "dir"),
    ("max position error from the push on", "push.max_position_error_m", "mm"),
    ("recovery to 5 mm / 0.02 rad after the push (— : not recovered)", "push.recovery_s", "s"),
    ("first back within them for 1 s, after the push", "push.first_recovery_s", "s"),
    ("out again at (a later excursion)", "push.excursion_s", "s"),
    ("time off track (no gaits, desired motion paused)", "off_track_s", "s"),
    ("time the hand was wound up (desired motion paused, gaits on)", "wound_s", "s"),
    ("finger off the surface re-acquiring: longest stretch", "reacquire_s_max", "s"),
    ("stuck re-acquires returned to the last touching posture", "reacquire_returns", "int"),
    ("transport", "transport.mode", "str"),
    ("round trip p50 / p99", ("transport.round_trip_us.p50", "transport.round_trip_us.p99"), "us"),
    ("late ticks / safe-hold ticks", ("transport.late_ticks", "transport.safe_hold_ticks"), "int"),
)


def _get(summary: dict, key: str):
    v = summary
    for part in key.split("."):
        if not isinstance(v, dict) or part not in v:
            return _MISSING
        v = v[part]
    return v


_MISSING = object()


def fmt(v, kind: str) -> str:
    """One value of the summary formatted with its unit (``—`` for None / NaN)."""
    if v is None:
        return "—"
    if kind == "str":
        return str(v)
    if kind == "bool":
        return "yes" if v else "no"
    if kind == "dir":
        from stack.experiment import direction_label

        return direction_label(v)
    if not isinstance(v, (int, float)) or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if kind == "int":
        return f"{int(v)}"
    return {"mm": f"{v * 1e3:.2f} mm", "mrad": f"{v * 1e3:.2f} mrad", "s": f"{v:.2f} s", "ms": f"{v * 1e3:.0f} ms",
            "rad": f"{v:.3f} rad", "pct": f"{v * 100:.1f} %", "us": f"{v:.0f} µs", "e3": f"{v * 1e3:+.3f}×10⁻³", "N": f"{v:g} N"}.get(
        kind, f"{v:g}")


def summary_rows(summary: dict) -> list[tuple[str, str]]:
    """(label, formatted value) of every :data:`SUMMARY_ROWS` entry present in ``summary``."""
    rows = []
    for label, key, kind in SUMMARY_ROWS:
        keys = key if isinstance(key, tuple) else (key,)
        vals = [_get(summary, k) for k in keys]
        if all(v is _MISSING for v in vals):
            continue
        if key == "disturbance_direction" and not summary.get("disturbance_n"):
            continue  # no push: its direction says nothing
        parts = [fmt(None if v is _MISSING else v, kind) for v in vals]
        if kind in ("us",) and len(parts) > 1:
            parts = [p.replace(" µs", "") for p in parts[:-1]] + [parts[-1]]
        rows.append((label, " / ".join(parts)))
    t = summary.get("time_in_mode_s")
    if isinstance(t, dict):
        rows.append(("time in mode", ", ".join(f"{k} {v:.1f} s" for k, v in t.items())))
    return rows


def _md_escape(s: str) -> str:
    return s.replace("|", "\\|")


def write_report(run_dir: Path, plots=None, video=None, video_error: str | None = None,
                 command: str | None = None) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` in ``run_dir``.

    Args:
        run_dir: The output folder (with ``summary.json``).
        plots: :class:`services.plots.Plot` list; None: the plot files present in the folder.
        video: :class:`services.video.VideoInfo`, or None: ``video.mp4`` if present.
        video_error: Why there is no video (shown instead of it).
        command: The command line that made the run (shown at the top).
    Returns:
        The paths of ``report.md`` and ``report.html``.
    """
    from .plots import PLOTS, Plot

    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    if plots is None:
        plots = [Plot(n, title, run_dir / n) for n, title in PLOTS if (run_dir / n).exists()]
    video_file = Path(video.path).name if video is not None else ("video.mp4" if (run_dir / "video.mp4").exists()
                                                                  else None)
    if video is not None:
        vnote = (f"{video.frames} frames at {video.fps:g} fps, {video.width}×{video.height}, "
                 f"rendered with {video.backend} at {video.render_fps:.0f} frames/s")
    else:
        vnote = ""
    vnote_full = ("replay of the recorded joint angles and object pose (no physics); red arrows: measured "
                  "fingertip normal forces (10 mm per N); yellow fingertip: the finger that gaits"
                  + (f"; {vnote}" if vnote else ""))
    rows = summary_rows(summary)
    stamp = time.strftime("%Y-%m-%d %H:%M:%S")
    title = f"fingergait run report — {run_dir.name}"

    md = [f"# {title}", ""]
    if command:
        md += [f"Command: `{command}`", ""]
    md += [f"Written {stamp}. Files: [summary.json](summary.json), [timeseries.npz](timeseries.npz)"
           + (", [spec.json](spec.json)" if (run_dir / "spec.json").exists() else "") + ".", "",
           "## Summary", "", "| quantity | value |", "|---|---|"]
    md += [f"| {_md_escape(a)} | {_md_escape(b)} |" for a, b in rows]
    md += ["", "## Video", ""]
    if video_file:
        md += [f"[{video_file}]({video_file}) — {vnote_full}.", ""]
    else:
        md += [f"No video: {video_error or 'not requested (--no-video)'}.", ""]
    md += ["## Plots", ""]
    if not plots:
        md += ["No plots (--no-plots, or the run recorded fewer than 2 ticks).", ""]
    for p in plots:
        md += [f"### {p.title}", "", f"![{p.title}]({p.name})", ""]
    md_path = run_dir / "report.md"
    md_path.write_text("\n".join(md))

    e = html.escape
    h = ["<!doctype html>", "<html><head><meta charset='utf-8'>", f"<title>{e(title)}</title>",
         "<style>body{font-family:sans-serif;max-width:1000px;margin:1em auto;padding:0 1em}"
         "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}"
         "img,video{max-width:100%}</style>", "</head><body>", f"<h1>{e(title)}</h1>"]
    if command:
        h.append(f"<p>Command: <code>{e(command)}</code></p>")
    h.append(f"<p>Written {e(stamp)}. Files: <a href='summary.json'>summary.json</a>, "
             "<a href='timeseries.npz'>timeseries.npz</a>, <a href='report.md'>report.md</a>.</p>")
    h += ["<h2>Summary</h2>", "<table><tr><th>quantity</th><th>value</th></tr>"]
    h += [f"<tr><td>{e(a)}</td><td>{e(b)}</td></tr>" for a, b in rows]
    h += ["</table>", "<h2>Video</h2>"]
    if video_file:
        h += [f"<video controls loop muted src='{e(video_file)}'></video>", f"<p>{e(vnote_full)}.</p>"]
    else:
        h.append(f"<p>No video: {e(video_error or 'not requested (--no-video)')}.</p>")
    h.append("<h2>Plots</h2>")
    for p in plots:
        h += [f"<h3>{e(p.title)}</h3>", f"<img src='{e(p.name)}' alt='{e(p.title)}'>"]
    h.append(f"<details><summary>summary.json</summary><pre>{e(json.dumps(summary, indent=2))}</pre></details>")
    h.append("</body></html>")
    html_path = run_dir / "report.html"
    html_path.write_text("\n".join(h))
    return md_path, html_path
