"""``fingergait compare DIR_A DIR_B ... [--out DIR]``: several output folders side by side.

Writes into ``--out`` (default ``runs/compare``) one table (``compare.md``, also printed)
and overlaid plots of all runs against time:

- ``compare_orientation_error.png``: norm of the orientation error [mrad] (log scale);
- ``compare_rotation.png``: object rotation about z [rad] and the desired rotation
  (e.g. with / without gaits, paper Fig. 5);
- ``compare_quality.png``: grasp quality Q;
- ``compare_position_error.png``: norm of the position error [mm].
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from .plots import DPI, load_run
from .report import fmt

#: Columns of the comparison table: (header, summary key, format of services.report.fmt).
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("object", "object", "str"),
    ("solver", "solver", "str"),
    ("gaits", "gaits", "bool"),
    ("duration", "duration_s", "s"),
    ("rotation", "rotation_rad", "rad"),
    ("rotation tracked", "rotation_tracked_rad", "rad"),
    ("tracking lost at", "tracking_lost_s", "s"),
    ("dropped", "dropped", "bool"),
    ("max pos err", "max_position_error_m", "mm"),
    ("max ori err", "max_orientation_error_rad", "mrad"),
    ("gait count", "gait_count", "int"),
    ("mass error", "mass_error", "pct"),
    ("push", "disturbance_n", "N"),
    ("tick p50", "tick_us.p50", "us"),
    ("tick p99", "tick_us.p99", "us"),
)


def run_names(dirs: list[Path]) -> list[str]:
    """Short unique names: the folder names, or longer path tails where those repeat."""
    dirs = [Path(d).resolve() for d in dirs]
    for depth in range(1, 8):
        names = [os.path.join(*d.parts[-depth:]) for d in dirs]
        if len(set(names)) == len(names):
            return names
    return [str(d) for d in dirs]


def _value(summary: dict, key: str):
    v = summary
    for part in key.split("."):
        if not isinstance(v, dict):
            return None
        v = v.get(part)
    return v


def table(names: list[str], summaries: list[dict]) -> str:
    """Markdown table: one row per run, the :data:`COLUMNS`."""
    head = "| run | " + " | ".join(c[0] for c in COLUMNS) + " |"
    sep = "|---" * (len(COLUMNS) + 1) + "|"
    rows = [head, sep]
    for name, s in zip(names, summaries):
        rows.append(f"| {name} | " + " | ".join(fmt(_value(s, k), kind) for _, k, kind in COLUMNS) + " |")
    return "\n".join(rows)


def _overlay(names, runs, path: Path, ylabel: str, title: str, series_fn, logy: bool = False,
             desired_fn=None) -> Path:
    from .plots import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i, (name, (_, s)) in enumerate(zip(names, runs)):
        y = series_fn(s)
        if y is None:
            continue
        if logy:
            y = np.where(y > 0, y, np.nan)
        ax.plot(s["t"], y, lw=1.0, label=name)
        if desired_fn is not None and i == 0 and desired_fn(s) is not None:
            ax.plot(s["t"], desired_fn(s), color="grey", lw=2.5, alpha=0.5, label="desired", zorder=0)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def write_compare(dirs: list[Path], out: Path) -> tuple[Path, list[Path], str]:
    """Compare the output folders ``dirs``; returns (compare.md, plot paths, the table)."""
    if len(dirs) < 1:
        raise ValueError("compare needs at least one output folder")
    for d in dirs:
        if not (Path(d) / "summary.json").is_file() or not (Path(d) / "timeseries.npz").is_file():
            raise FileNotFoundError(f"{d}: not an output folder (needs summary.json and timeseries.npz)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [load_run(d) for d in dirs]
    names = run_names(dirs)
    tab = table(names, [r[0] for r in runs])

    def ori(s):
        return np.linalg.norm(s["pose_error"][:, 3:], axis=1) * 1e3 if "pose_error" in s else None

    def pos(s):
        return np.linalg.norm(s["pose_error"][:, :3], axis=1) * 1e3 if "pose_error" in s else None

    plots = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        plots.append(_overlay(names, runs, out / "compare_orientation_error.png", "orientation error [mrad] (log)",
                              "Orientation error |δ| of the object", ori, logy=True))
        plots.append(_overlay(names, runs, out / "compare_rotation.png", "rotation about z [rad]",
                              "Object rotation (with / without gaits: paper Fig. 5)", lambda s: s["object_yaw"],
                              desired_fn=lambda s: s.get("des_yaw")))
        plots.append(_overlay(names, runs, out / "compare_quality.png", "grasp quality Q [×10⁻³]",
                              "Grasp quality Q", lambda s: s["Q"] * 1e3 if "Q" in s else None))
        plots.append(_overlay(names, runs, out / "compare_position_error.png", "position error [mm]",
                              "Position error |p − p_des| of the object", pos))
    md = ["# fingergait comparison", "", "Runs: " + ", ".join(f"`{Path(d)}`" for d in dirs), "", tab, ""]
    rel = lambda p: os.path.relpath(p, out)  # noqa: E731
    for p in plots:
        md += [f"![{p.stem}]({rel(p)})", ""]
    md_path = out / "compare.md"
    md_path.write_text("\n".join(md))
    return md_path, plots, tab
