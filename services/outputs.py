"""The output folder of a run: ``summary.json`` and ``timeseries.npz``."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

#: Summary fields printed after a run.
DIGEST_FIELDS = ("object", "solver", "gaits", "duration_s", "rotation_rad", "max_position_error_m",
                 "max_orientation_error_rad", "dropped", "gait_count", "qdot_positive_fraction",
                 "quality_gain_mean", "tick_us")


def check_output_folder(out: Path, flag: str = "--out") -> None:
    """Before a run: create the output folder ``out`` and check that it can be written;
    else a ValueError naming ``flag``."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{flag} {out}: cannot create the output folder: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {out}: the output folder is not writable")


def write_run(out: Path, summary: dict, series: dict) -> None:
    """Write ``summary.json`` and ``timeseries.npz`` into ``out`` (created if needed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    np.savez_compressed(out / "timeseries.npz", **series)


def digest(summary: dict) -> dict:
    """The printed part of a summary (plus the ``transport`` section when present)."""
    d = {k: summary[k] for k in DIGEST_FIELDS if k in summary}
    if "transport" in summary:
        t = summary["transport"]
        d["transport"] = {k: t[k] for k in ("mode", "round_trip_us", "loop_period_us", "late_ticks",
                                            "safe_hold_ticks", "rejected", "stale", "overruns") if k in t}
    return d


def print_digest(summary: dict, out: Path) -> None:
    print(json.dumps(digest(summary), indent=2, default=float))
    print(f"wrote {out}/summary.json and {out}/timeseries.npz")
