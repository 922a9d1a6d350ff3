"""Robustness corners: the issue's ranges combined, not one at a time.

    .venv/bin/python -m bench.corners                  # 2 objects × 2 sizes × 2 masses × 2 frictions, 40 s (≈ 3 min; 3 solvers ≈ 9 min)
    .venv/bin/python -m bench.corners --objects ellipsoid --sizes 0.8 --masses 0.7 --frictions 1.2
    .venv/bin/python -m bench.corners --solvers piqp exact --config bench/configs/stiff.toml --out /tmp/c.md
    .venv/bin/python -m bench.corners --render-only    # rewrite the Markdown from the JSON

``bench/reproduce.py``'s robustness rows change one thing at a time (size ±20 %, mass 0.3 /
0.7 kg, friction 0.7 / 1.2). This runs every combination of them: each cell is one
:func:`stack.experiment.run_experiment` (lockstep, one process) of the default task (lift
11 mm, rotate at 0.2 rad/s with gaits) with the object's size scaled by ``--sizes`` (the
cylinder's radius, its height kept; the ellipsoid's three semi-axes), its mass and
its friction set, and the controller's default configuration (or ``--config FILE``'s). The
controller is told none of it but the mass (``impedance.mass_estimate``, as every row of
the reproduction); its friction pyramids keep ``force.mu`` (0.7 by default).

Per cell, from the run's summary: held or dropped, the rotation, the largest position and
orientation errors after settling, gaits, gait starts taken back (``gait_deferrals``), and
the time the hand was wound up (``wound_s``); then a tally against the issue's targets
(≥ 2π rad, no drop, ≤ 5 mm, ≤ 0.02 rad). Figures are measured, not asserted.

Cells run ``--jobs`` at a time in separate processes (default 2 = the cores here). Writes
``bench/results/corners.{md,json}`` (``--out``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

from bench.reproduce import base_config, fmt, machine_line, machine_meta, read_results
from stack.config import config_from_dict
from stack.experiment import ExperimentSpec, run_experiment
from stack.plant import ObjectSpec

RESULTS = Path(__file__).resolve().parent / "results"
#: The issue's targets (paper, Sec. 6): rotation [rad], position [m] and orientation [rad] error.
TARGET_ROTATION, TARGET_POSITION, TARGET_ORIENTATION = 2 * math.pi, 0.005, 0.02


def scaled_object(shape: str, size: float, mass: float, friction: float) -> ObjectSpec:
    """The default ``shape`` with its size (the cylinder's radius, its height kept; all
    three semi-axes of the ellipsoid, as the reproduction's ±20 % rows) scaled by ``size``,
    and ``mass`` [kg], ``friction`` [1]."""
    base = ObjectSpec(shape=shape)
    if shape == "cylinder":
        return ObjectSpec(shape=shape, radius=base.radius * size, mass=mass, friction=friction)
    return ObjectSpec(shape=shape, semi_axes=tuple(a * size for a in base.semi_axes), mass=mass, friction=friction)


def cell_name(shape: str, size: float, mass: float, friction: float, solver: str) -> str:
    """``"ellipsoid ×0.8, 0.7 kg, μ 1.2, piqp"``."""
    return f"{shape} ×{size:g}, {mass:g} kg, μ {friction:g}, {solver}"


def run_cell(args: tuple) -> tuple[str, dict]:
    """One cell: ``(shape, size, mass [kg], friction, solver, duration [s], base config or
    None)`` → (name, summary with ``wall_s`` and ``cell``)."""
    shape, size, mass, friction, solver, duration, base = args
    spec = ExperimentSpec(controller=config_from_dict({"solver": solver}, base=base),
                          object=scaled_object(shape, size, mass, friction), duration=duration)
    t0 = time.perf_counter()
    s = run_experiment(spec).summary
    s["wall_s"] = time.perf_counter() - t0
    s["cell"] = {"object": shape, "size": size, "mass_kg": mass, "friction": friction, "solver": solver}
    return cell_name(shape, size, mass, friction, solver), s


def meets_targets(s: dict) -> bool:
    """Held, ≥ 2π rad, and within 5 mm / 0.02 rad after settling."""
    return (not s["dropped"] and s["rotation_rad"] >= TARGET_ROTATION
            and s["max_position_error_m"] <= TARGET_POSITION and s["max_orientation_error_rad"] <= TARGET_ORIENTATION)


def _row(name: str, s: dict) -> str:
    held = f"**dropped** (lost at {fmt(s['first_lost_s'], nd=1)} s)" if s["dropped"] else "held"
    pos = "—" if s["dropped"] else fmt(s["max_position_error_m"], 1e3, nd=2)
    ori = "—" if s["dropped"] else fmt(s["max_orientation_error_rad"], 1e3)
    return (f"| {name} | {held} | {fmt(s['rotation_rad'], nd=2)} | {pos} | {ori} | {s['gait_count']} | "
            f"{s.get('gait_deferrals', 0)} | {fmt(s.get('wound_s'), nd=1)} | {'yes' if meets_targets(s) else 'no'} |")


def tally(runs: list[dict]) -> str:
    """One line: how many cells held and met each target."""
    n = len(runs)
    held = [s for s in runs if not s["dropped"]]
    turned = sum(s["rotation_rad"] >= TARGET_ROTATION for s in held)
    pos = [s["max_position_error_m"] for s in held]
    ori = [s["max_orientation_error_rad"] for s in held]
    within = sum(p <= TARGET_POSITION for p in pos)
    within_o = sum(o <= TARGET_ORIENTATION for o in ori)
    worst = (f" (held cells: {min(s['rotation_rad'] for s in held):.2f}–{max(s['rotation_rad'] for s in held):.2f} "
             f"rad, {min(pos) * 1e3:.1f}–{max(pos) * 1e3:.1f} mm, {min(ori) * 1e3:.1f}–{max(ori) * 1e3:.1f} mrad)"
             if held else "")
    return (f"Held {len(held)} of {n}; ≥ 2π rad in {turned}; within 5 mm in {within} and 0.02 rad in {within_o}; "
            f"all targets in {sum(meets_targets(s) for s in runs)} of {n}{worst}.")


def render(meta: dict, results: dict) -> str:
    """The Markdown report of ``results`` (cell name → summary)."""
    cfg = (f" Controller configuration: `{meta['config']}` ({meta['config_overrides']})." if meta.get("config")
           else " Controller: the default configuration.")
    lines = [
        f"# Robustness corners ({meta['duration']:g} s runs)", "",
        f"{machine_line(meta)} Command: `{meta.get('command', '.venv/bin/python -m bench.corners')}` (module "
        f"doc: what a cell is).{cfg}",
        "Every combination of the object sizes (×: the cylinder's radius, the ellipsoid's semi-axes), masses and "
        "frictions; the default task otherwise (lift 11 mm, rotate at 0.2 rad/s with gaits). Errors: maxima after "
        "settling. 'Deferred': gait starts taken back because the holders would need more than "
        "`gait.start_torque_fraction` of their effort limit; 'wound': time the desired motion waited for the gaits "
        "to unwind the hand. Targets (the issue, from the paper): ≥ 2π rad, no drop, ≤ 5 mm, ≤ 0.02 rad.", "",
        "| cell | held | rotation [rad] | max pos err [mm] | max ori err [mrad] | gaits | deferred | wound [s] | "
        "targets |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_row(n, results[n]) for n in meta["cells"]]
    lines += ["", tally([results[n] for n in meta["cells"]])]
    if len(meta["solvers"]) > 1:
        lines += [f"- {solver}: " + tally([results[n] for n in meta["cells"] if results[n]["cell"]["solver"] == solver])
                  for solver in meta["solvers"]]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["cylinder", "ellipsoid"], choices=["cylinder", "ellipsoid"])
    p.add_argument("--sizes", nargs="+", type=float, default=[0.8, 1.2], help="size factors [1]")
    p.add_argument("--masses", nargs="+", type=float, default=[0.3, 0.7], help="[kg]")
    p.add_argument("--frictions", nargs="+", type=float, default=[0.7, 1.2], help="friction coefficients [1]")
    p.add_argument("--solvers", nargs="+", default=["piqp"], choices=["piqp", "proxsuite", "exact"])
    p.add_argument("--duration", type=float, default=40.0, help="simulated time per cell [s]")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="controller configuration TOML under every cell (as `fingergait run --config`)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=RESULTS / "corners.md")
    p.add_argument("--render-only", action="store_true", help="rewrite OUT from the JSON next to it")
    a = p.parse_args(argv)
    out_json = a.out.with_suffix(".json")
    if a.render_only:
        data, meta = read_results(p, out_json)
    else:
        if a.jobs < 1:
            p.error("--jobs must be >= 1")
        if not a.duration > 0:
            p.error("--duration must be > 0")
        for opt, values in (("--sizes", a.sizes), ("--masses", a.masses), ("--frictions", a.frictions)):
            if not all(math.isfinite(v) and v > 0 for v in values):
                p.error(f"{opt} must be finite and > 0, got {values}")
        base, overrides = base_config(p, a.config, "cells")
        solvers = list(dict.fromkeys(a.solvers))
        grid = list(itertools.product(dict.fromkeys(a.objects), dict.fromkeys(a.sizes), dict.fromkeys(a.masses),
                                      dict.fromkeys(a.frictions), solvers))
        cells = [(*g, a.duration, base) for g in grid]
        with mp.Pool(min(a.jobs, len(cells))) as pool:
            done = pool.map(run_cell, cells)
        data = dict(done)
        meta = {"duration": a.duration, "jobs": a.jobs, "solvers": solvers, "cells": [n for n, _ in done],
                "command": " ".join([".venv/bin/python -m bench.corners", *(argv if argv is not None else sys.argv[1:])]),
                **machine_meta()}
        if a.config is not None:
            meta["config"], meta["config_overrides"] = str(a.config), overrides
        a.out.parent.mkdir(parents=True, exist_ok=True)
        out_json.write_text(json.dumps({"_meta": meta, **data}, indent=1, default=float) + "\n")
    text = render(meta, data)
    a.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
