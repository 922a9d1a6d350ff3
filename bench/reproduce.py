"""Run the paper's experiments (Sec. 6) and the robustness table; write a Markdown report.

    .venv/bin/python bench/reproduce.py [--duration 40] [--jobs 2] [--out bench/results/reproduction.md]

Each row is one in-process closed-loop run (``stack.experiment.run_experiment``) with the
default controller configuration; only the listed option changes. Figures are measured,
not asserted; the paper's targets are in the last columns of the header comment.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing as mp
import platform
import time
from pathlib import Path

from stack.config import ControllerConfig, config_from_dict
from stack.experiment import ExperimentSpec, run_experiment
from stack.plant import ObjectSpec

ROWS = [
    ("cylinder, gaits, proxsuite", {"solver": "proxsuite"}, {}, {}),
    ("cylinder, gaits, piqp", {"solver": "piqp"}, {}, {}),
    ("cylinder, gaits, exact", {"solver": "exact"}, {}, {}),
    ("cylinder, no gaits (Fig. 5a)", {"task": {"gaits": False}}, {}, {}),
    ("ellipsoid, gaits (Fig. 6)", {}, {"shape": "ellipsoid"}, {}),
    ("cylinder, mass error 25 %, push 2 N (Fig. 9)", {}, {}, {"mass_error": 0.25, "disturbance_n": 2.0}),
    ("ellipsoid, mass error 25 %, push 2 N", {}, {"shape": "ellipsoid"}, {"mass_error": 0.25, "disturbance_n": 2.0}),
    ("cylinder r −20 % (0.032 m)", {}, {"radius": 0.032}, {}),
    ("cylinder r +20 % (0.048 m)", {}, {"radius": 0.048}, {}),
    ("cylinder mass 0.3 kg", {}, {"mass": 0.3}, {}),
    ("cylinder mass 0.7 kg", {}, {"mass": 0.7}, {}),
    ("cylinder friction 0.7", {}, {"friction": 0.7}, {}),
    ("cylinder friction 1.2", {}, {"friction": 1.2}, {}),
]


def _one(args):
    name, ctrl, obj, extra, duration = args
    spec = ExperimentSpec(duration=duration, controller=config_from_dict(ctrl),
                          object=ObjectSpec(**obj), **extra)
    t0 = time.perf_counter()
    result = run_experiment(spec)
    s = result.summary
    s["wall_s"] = time.perf_counter() - t0
    return name, s


def _fmt(v, scale=1.0, nd=1):
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v * scale:.{nd}f}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=40.0)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("bench/results/reproduction.md"))
    p.add_argument("--only", nargs="*", help="row names (substring match)")
    p.add_argument("--solvers", nargs="*", default=["piqp", "proxsuite", "exact"],
                   help="every row without its own solver also runs with these (robustness table); "
                        "the main table shows the first (the default, piqp)")
    a = p.parse_args()
    rows = [r for r in ROWS if not a.only or any(o in r[0] for o in a.only)]
    jobs = [(*r, a.duration) for r in rows]
    extra_jobs = [(f"{r[0]} [{solver}]", {**r[1], "solver": solver}, r[2], r[3], a.duration)
                  for r in rows if "solver" not in r[1] for solver in a.solvers[1:]]
    with mp.Pool(a.jobs) as pool:
        all_results = pool.map(_one, jobs + extra_jobs)
    results = all_results[:len(jobs)]
    extra = dict(all_results[len(jobs):])
    lines = [
        f"# Reproduction runs ({a.duration:.0f} s each)", "",
        f"Machine: {platform.processor() or platform.machine()}, {mp.cpu_count()} cores, Python "
        f"{platform.python_version()}; {a.jobs} runs in parallel; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "Command: `.venv/bin/python bench/reproduce.py`. Paper (Sec. 6.3): continuous rotation with gaits, "
        "< 90° without; max position error 5 mm, max orientation error 0.02 rad; Q̇ > 0 during gaits.",
        "'Tracked' rotation: up to the first time after settling that the orientation error exceeds 0.1 rad. "
        "Errors are maxima after settling (grasp + lift time + 0.5 s) over the whole run, including after a drop. "
        "ΔQ: Q at the end minus Q at the start of each completed gait (includes the holders, which keep turning "
        "with the object); 'own Q_h term ↑': share of gaits in which the breaking finger's own term of Q_h (eq. 1) "
        "increased.", "",
        "| run | rotation tracked / final [rad] | dropped | max pos err [mm] | max ori err [mrad] | gaits | Q̇>0 share | "
        "mean ΔQ per gait | ΔQ>0 share | own Q_h term ↑ share | tick p50/p99 [µs] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in results:
        lines.append(
            f"| {name} | {_fmt(s['rotation_tracked_rad'], nd=2)} / {_fmt(s['rotation_rad'], nd=2)} | "
            f"{'**yes** at ' + _fmt(s['first_lost_s']) + ' s' if s['dropped'] else 'no'} | "
            f"{_fmt(s['max_position_error_m'], 1e3)} | {_fmt(s['max_orientation_error_rad'], 1e3)} | "
            f"{s['gait_count']} | {_fmt(s['qdot_positive_fraction'], nd=3)} | "
            f"{_fmt(s['quality_gain_mean'], 1e4, 2)}e-4 | {_fmt(s['quality_gain_positive_fraction'], nd=2)} | "
            f"{_fmt(s['own_manipulability_gain_positive_fraction'], nd=2)} | {s['tick_us']['p50']:.0f} / {s['tick_us']['p99']:.0f} |")
    lines.append("")
    if extra:
        lines += [f"Robustness over solvers (the same row with {', '.join(a.solvers)}; the closed loop is chaotic, "
                  "so solver differences of 1e-9–1e-5 N grow into different runs): held = not dropped; "
                  "'lost' = first time fewer than 3 fingers touched.", "",
                  "| run | " + " | ".join(a.solvers) + " |", "|---|" + "---|" * len(a.solvers)]
        varied = [(name, s) for name, s in results if f"{name} [{a.solvers[1]}]" in extra]
        for name, s in varied:
            cells = [s] + [extra[f"{name} [{solver}]"] for solver in a.solvers[1:]]
            lines.append(f"| {name} | " + " | ".join(
                ("**dropped** at " + _fmt(c['first_lost_s']) + " s" if c["dropped"] else
                 "held" + (f" (lost at {_fmt(c['first_lost_s'])} s, re-grasped)" if c["first_lost_s"] else ""))
                + f", {_fmt(c['max_position_error_m'], 1e3)} mm" for c in cells) + " |")
        runs = list(extra.values()) + [s for _, s in varied]
        lines += ["", f"Held in {sum(not c['dropped'] for c in runs)} of {len(runs)} runs "
                      "(the no-gait baseline and the combined ellipsoid row are expected to drop).", ""]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    a.out.with_suffix(".json").write_text(json.dumps(dict(all_results), indent=1, default=float) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
