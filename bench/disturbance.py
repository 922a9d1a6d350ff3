r"""Push map (paper Fig. 9, widened): how hard and when the object can be pushed.

    .venv/bin/python -m bench.disturbance                    # 2 objects × 3 pushes × 3 times × 4 variants, 40 s (≈ 11 min)
    .venv/bin/python -m bench.disturbance --forces 2 --at 10 --objects cylinder --variants default
    .venv/bin/python -m bench.disturbance --render-only      # rewrite the Markdown from the JSON
    .venv/bin/python -m bench.disturbance --directions x+ x- y+ y- z+ z- --forces 2 4 --at 17 \
        --variants default stiff --out bench/results/disturbance_directions.md   # push directions (≈ 7 min)
    .venv/bin/python -m bench.disturbance --variants default stiff \
        --config bench/configs/first_tick_start_check.toml --out /tmp/d.md     # under a configuration

Every cell is one :func:`stack.experiment.run_experiment` (lockstep, one process) of the
default task with the controller's mass belief off by ``--mass-error`` (0.25, as in the
paper's Fig. 9) and a push of ``F`` [N] along a world axis (``--directions``: ``x+`` … ``z-``,
default ``x+``, horizontal; ``z-`` pushes down) for ``--push-duration`` [s] starting at ``T`` [s]. The push is on the object (MuJoCo ``xfrc_applied``), the
controller is not told about it. Per cell, from the summary's ``push`` section
(:func:`stack.experiment.push_recovery`): the largest position/orientation error from the
push on, the recovery time after the push (errors back within the paper's 5 mm /
0.02 rad for the rest of the run), whether the object was dropped (and contact-loss
episodes), the rotation, gaits, gait aborts and deferrals, and the time off track.

``--variants`` also runs every cell with parts of the controller's own push handling
switched off, to show what each does beyond the case it was set from (default: the first
four): ``default``; ``no pause`` (``task.pause_off_track = false``: gaits are held off
while the object is off track, but the desired motion goes on); ``no off-track gate``
(``gait.track_*`` = 1000: never off track, i.e. the controller without the gate); ``no
feedforward`` (``force.sliding_feedforward = false``: the holders carry W_des only, the
sliding finger's push and drag are left to the impedance error, as the paper's eq. 12 and
``bench/configs/no_feedforward.toml``); ``no start check``
(``gait.start_torque_fraction = 1.0``: a gait is taken back only if its holders would need
more than the whole effort limit); and, on request, ``stiff``: the
translational gains of eq. (11) 4× the paper's (K = 200 N/m, B = 10 N·s/m, I = 200
N/(m·s); the paper's K = 50 N/m lets a 4 N push move the object by 50-80 mm).
``--config FILE`` (a controller TOML, as ``fingergait run --config``) is under every cell,
the variants' overrides on top of it.

Cells run ``--jobs`` at a time in separate processes (default 2 = the cores here). Writes
``bench/results/disturbance.{md,json}`` (``--out``).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

from bench.reproduce import base_config, fmt, machine_line, machine_meta, read_results
from bench.run import require_number
from stack.config import config_from_dict
from stack.experiment import (RECOVERED_HOLD_S, RECOVERED_ORIENTATION_RAD, RECOVERED_POSITION_M, ExperimentSpec,
                              direction_label, run_experiment)
from stack.plant import ObjectSpec

RESULTS = Path(__file__).resolve().parent / "results"
#: Controller overrides of the variants (``default``: none).
VARIANTS = {
    "default": {},
    "no pause": {"task": {"pause_off_track": False}},
    "no off-track gate": {"gait": {"track_position_error": 1000.0, "track_orientation_error": 1000.0,
                                   "track_velocity_error": 1000.0}},
    "no start check": {"gait": {"start_torque_fraction": 1.0}},
    "stiff": {"impedance": {"K": [200.0, 200.0, 200.0, 10.0, 10.0, 2.5], "B": [10.0, 10.0, 10.0, 0.1, 0.1, 0.025],
                            "I": [200.0, 200.0, 200.0, 1.0, 1.0, 0.25]}},
    "no feedforward": {"force": {"sliding_feedforward": False}},
}
#: Push directions by command-line name (world frame; z is up, so ``z-`` pushes the object
#: down). Names and table labels (``+x`` … ``-z``, :func:`stack.experiment.direction_label`)
#: differ because argparse takes a leading ``-`` for an option.
DIRECTIONS = {"x+": (1.0, 0.0, 0.0), "x-": (-1.0, 0.0, 0.0), "y+": (0.0, 1.0, 0.0), "y-": (0.0, -1.0, 0.0),
              "z+": (0.0, 0.0, 1.0), "z-": (0.0, 0.0, -1.0)}
#: The variants run by default (``no start check`` only on request: it fires in 0-2 cells).
DEFAULT_VARIANTS = ("default", "no pause", "no off-track gate", "no feedforward")


def cell_name(obj: str, force: float, at: float, variant: str, direction: str = "x+") -> str:
    """``"cylinder, 2 N at 6 s"``, with ``" along -y"`` for a push not along +x (``direction``
    a :data:`DIRECTIONS` name) and the variant in brackets if not the default."""
    label = direction_label(DIRECTIONS[direction])
    return (f"{obj}, {force:g} N" + ("" if label == "+x" else f" along {label}") + f" at {at:g} s"
            + ("" if variant == "default" else f" [{variant}]"))


def run_cell(args: tuple) -> tuple[str, dict]:
    """One cell: ``(object, force [N], start [s], direction name, variant, duration [s],
    push duration [s], mass error, base config or None)`` → (name, summary with ``wall_s``)."""
    obj, force, at, direction, variant, duration, push_duration, mass_error, base = args
    spec = ExperimentSpec(duration=duration, controller=config_from_dict(VARIANTS[variant], base=base),
                          object=ObjectSpec(shape=obj), mass_error=mass_error, disturbance_n=force,
                          disturbance_direction=DIRECTIONS[direction],
                          disturbance_at=at, disturbance_duration=push_duration)
    t0 = time.perf_counter()
    s = run_experiment(spec).summary
    s["wall_s"] = time.perf_counter() - t0
    s["cell"] = {"object": obj, "force_n": force, "at_s": at, "direction": direction_label(DIRECTIONS[direction]),
                 "variant": variant}
    return cell_name(obj, force, at, variant, direction), s


def _row(name: str, s: dict) -> str:
    p = s["push"]
    held = f"**dropped** (lost at {fmt(s['first_lost_s'])} s)" if s["dropped"] else "held"
    if not s["dropped"] and s["lost_episodes"]:
        held += f" ({s['lost_episodes']} losses, re-grasped)"
    rec = _recovery(p)
    return (f"| {name} | {held} | {fmt(p['max_position_error_m'], 1e3)} | {fmt(p['max_orientation_error_rad'], 1e3)} | "
            f"{rec} | {fmt(s['rotation_rad'], nd=2)} | {s['gait_count']} | {s.get('gait_aborts', 0)} | "
            f"{s.get('gait_deferrals', 0)} | {fmt(s.get('off_track_s'), nd=2)} | {fmt(s.get('wound_s'), nd=2)} |")


def _recovery(p: dict) -> str:
    """The recovery cell: the time back within the bounds for good, or the first recovery
    and when the object went out again (summaries from before ``first_recovery_s``
    have only the former)."""
    first, exc = p.get("first_recovery_s"), p.get("excursion_s")
    if exc is None:
        return fmt(p["recovery_s"], nd=2) if p["recovered"] else "not recovered"
    tail = f"for good {fmt(p['recovery_s'], nd=2)}" if p["recovered"] else "not back by the end"
    return f"{fmt(first, nd=2)}, out again at {fmt(exc, nd=1)} s, {tail}"


def render(meta: dict, results: dict) -> str:
    """The Markdown report of ``results`` (cell name → summary)."""
    head = ("| cell | held | max pos err from the push [mm] | max ori err [mrad] | recovery after the push [s] | "
            "rotation [rad] | gaits | gait aborts | gait deferrals | off track [s] | wound [s] |")
    lines = [
        f"# Push map ({meta['duration']:.0f} s runs, mass error {meta['mass_error']:.0%})", "",
        f"{machine_line(meta)} Command: `{meta.get('command', '.venv/bin/python -m bench.disturbance')}` (module doc: what a cell is)."
        + (f" Controller configuration under every cell: `{meta['config']}` ({meta['config_overrides']})."
           if meta.get("config") else ""),
        f"Each cell: the default task (0.5 kg, rotation 0.2 rad/s with gaits), the controller believing the mass "
        f"{meta['mass_error']:.0%} off, a push of F along world "
        f"{', '.join(direction_label(DIRECTIONS[d]) for d in meta.get('directions', ['x+']))} (z up) "
        f"for {meta['push_duration']:g} s from T. "
        f"'Recovery': time from the push's end until position and orientation errors stay within "
        f"{RECOVERED_POSITION_M * 1e3:g} mm / {RECOVERED_ORIENTATION_RAD:g} rad (the paper's targets) for the "
        f"rest of the run; where they went out again later, the time until they were first back within for "
        f"{RECOVERED_HOLD_S:g} s, when they went out again (a later excursion, s into the run) and the time for "
        "good. 'Off track': time the object was more than 10 mm / 0.05 rad / 0.05 m/s off its "
        "trajectory (no gaits then, the desired motion paused); 'wound': time the desired motion waited for the "
        "gaits to unwind the hand (`TaskConfig.pause_wound`). Paper (Fig. 9): a 2 N push, errors recover.", ""]
    for i, variant in enumerate(meta["variants"]):
        cells = [n for n in meta["cells"] if results[n]["cell"]["variant"] == variant]
        if variant != "default":
            lines += [f"{'The same cells, ' if i else 'The cells with the controller variant '}{variant} "
                      f"({_VARIANT_NOTES[variant]}):", ""]
        lines += [head, "|---|---|---|---|---|---|---|---|---|---|---|"]
        lines += [_row(n, results[n]) for n in cells]
        lines += ["", _tally([results[n] for n in cells]), ""]
    return "\n".join(lines) + "\n"


_VARIANT_NOTES = {
    "no pause": "`task.pause_off_track = false`: gaits are gated as by default, but the desired motion goes on "
                "while the object is off track",
    "no start check": "`gait.start_torque_fraction = 1.0`: a gait is taken back only if its holders would need "
                      "more than the whole effort limit; the default 0.6 takes it back above 60 %",
    "stiff": "translational impedance 4× the paper's: `impedance.K` = 200 N/m, `B` = 10 N·s/m (the paper's damping ratio, "
             "B / (2 √(K m)) = 0.5 with the 0.5 kg object), `I` = 200 N/(m·s), rotation as the paper",
    "no feedforward": "`force.sliding_feedforward = false`: the holders carry the impedance wrench W_des only, the "
                      "sliding finger's push and friction drag are left to the impedance error (the paper's eq. 12; "
                      "`bench/configs/no_feedforward.toml`)",
    "no off-track gate": "`gait.track_position_error`, `track_orientation_error`, `track_velocity_error` = 1000: "
                         "never off track, gaits start and run whatever the tracking error and the desired motion "
                         "never pauses (the controller before the gate)",
}


def _tally(runs: list[dict]) -> str:
    held = [s for s in runs if not s["dropped"]]
    rec = [s for s in held if s["push"]["recovered"]]
    times = sorted(s["push"]["recovery_s"] for s in rec)
    worst = f"; recovery at most {times[-1]:.2f} s" if times else ""
    first = [s["push"]["first_recovery_s"] for s in held if s["push"].get("first_recovery_s") is not None]
    later = [s for s in held if s["push"].get("excursion_s") is not None]
    extra = (f"; back within the bounds for {RECOVERED_HOLD_S:g} s after the push in {len(first)} of {len(runs)} "
             f"(at most {max(first):.2f} s after it), {len(later)} of them out again later" if first else "")
    return f"Held {len(held)} of {len(runs)}; recovered {len(rec)} of {len(runs)}{worst}{extra}."


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["cylinder", "ellipsoid"], choices=["cylinder", "ellipsoid"])
    p.add_argument("--forces", nargs="+", type=float, default=[2.0, 3.0, 4.0], help="push magnitudes [N]")
    p.add_argument("--at", nargs="+", type=float, default=[6.0, 17.0, 28.0], help="push start times [s]")
    p.add_argument("--directions", nargs="+", default=["x+"], choices=list(DIRECTIONS),
                   help="push directions (world frame, z up: z- pushes down)")
    p.add_argument("--push-duration", type=float, default=1.0, help="[s]")
    p.add_argument("--mass-error", type=float, default=0.25)
    p.add_argument("--duration", type=float, default=40.0, help="simulated time per cell [s]")
    p.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=list(VARIANTS),
                   help="controller variants to run every cell with (module doc)")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="controller configuration TOML under every cell, the variants' overrides on top")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=RESULTS / "disturbance.md")
    p.add_argument("--render-only", action="store_true", help="rewrite OUT from the JSON next to it")
    a = p.parse_args(argv)
    out_json = a.out.with_suffix(".json")
    if a.render_only:
        data, meta = read_results(p, out_json)
    else:
        if a.jobs < 1:
            p.error("--jobs must be >= 1")
        require_number(p, "--duration", a.duration, unit="s")
        require_number(p, "--forces", a.forces, unit="N")
        require_number(p, "--push-duration", a.push_duration, unit="s")
        require_number(p, "--at", a.at, zero_ok=True, unit="s")
        if not (math.isfinite(a.mass_error) and a.mass_error > -1):
            p.error(f"--mass-error must be finite and > -1 (the controller's mass belief (1 + FRAC) m), "
                    f"got {a.mass_error}")
        late = [t for t in a.at if t + a.push_duration >= a.duration]
        if late:
            p.error(f"pushes at {late} s do not end before the run does ({a.duration:g} s)")
        base, overrides = base_config(p, a.config, "cells", solver_option=False)
        variants = list(dict.fromkeys(a.variants))
        directions = list(dict.fromkeys(a.directions))
        cells = [(o, f, t, d, v, a.duration, a.push_duration, a.mass_error, base)
                 for v in variants for o in a.objects for d in directions for f in a.forces for t in a.at]
        with mp.Pool(min(a.jobs, len(cells))) as pool:
            done = pool.map(run_cell, cells)
        data = dict(done)
        meta = {"duration": a.duration, "mass_error": a.mass_error, "push_duration": a.push_duration,
                "jobs": a.jobs, "variants": variants, "directions": directions, "cells": [n for n, _ in done],
                "command": " ".join([".venv/bin/python -m bench.disturbance",
                                     *(argv if argv is not None else sys.argv[1:])]),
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
