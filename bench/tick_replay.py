"""Controller compute per tick on one recorded observation stream, every backend side by side.

A closed-loop run's ``tick_us`` mixes two things: what the controller computes and what
the machine does meanwhile (on a shared 2-core VM, other work stretches random ticks).
This benchmark separates them. It records the observations of one lockstep run of the
default task (:func:`stack.experiment.run_experiment`, ``--record-solver``, default
piqp), then feeds that same stream to fresh controllers, once per backend and repeat,
interleaved (the order of the backends rotates every repeat), and reports per backend:

- **per run**: p50 / p99 / max of ``Diagnostics.times["total"]`` over the manipulation
  ticks of one replay (what a run's ``tick_us`` measures), median and range over the
  repeats;
- **min over repeats**: for every tick, the shortest of its ``repeats`` timings, then
  p50 / p99 / max over the ticks: the systematic cost of each tick with most of the
  machine's noise removed (a tick that is slow in every repeat does more work);
- hold / gait ticks apart, and the median stage times (kinematics, quality, lp, qp) of
  the min-over-repeats stream;
- **determinism**: the largest |Δτ| between the repeats of one backend (the controller
  is a function of its observation stream; 0 means bit-identical output).

``--idle-gaps 0,0.0015`` replays each backend also with the thread asleep for 1.5 ms
before every tick (untimed), as the controller service waits between two observations
(lockstep: the plant's step and two zenoh hops; realtime: the rest of the period). On
this VM a tick after an idle gap takes 1.6–2.1× as long for the same work: what an idle
vCPU costs on waking (caches, branch predictors), not the controller's work. This is why
the ``fingergait demo`` controller process reports slower ticks than ``fingergait run``.

The controller of a replay closes no loop: it sees the recorded observations whatever
it commands, so the modes of the other backends may drift from the recording (their
solutions differ in the last digits); the stream is identical for all of them.

Run: ``.venv/bin/python -m bench.tick_replay`` (writes ``bench/results/tick_replay.{md,json}``;
``--duration 20 --repeats 5`` by default, about 2 min; the committed results:
``--repeats 3 --idle-gaps 0,0.0015``, about 5 min).
"""

from __future__ import annotations

import argparse
import copy
import datetime
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bench.run import cpu_model, require_folder
from services.figures import percentiles_us
from stack.config import config_from_dict
from stack.controller import DualStageController, Mode
from stack.experiment import ExperimentSpec, controller_config, run_experiment
from stack.messages import Observation
from stack.model import HandModel
from stack.solvers import LP_BACKENDS

BACKEND_NAMES = tuple(LP_BACKENDS)

RESULTS = Path(__file__).resolve().parent / "results"
STAGES = ("kinematics", "quality", "lp", "qp")


class Recording(NamedTuple):
    """A lockstep run's input stream.

    Attributes:
        stream: The observation of every tick (copies).
        tau: The torques the controller commanded at every tick (n, 12) [N·m].
        summary: The run's summary (:func:`stack.experiment.summarize`).
    """

    stream: list[Observation]
    tau: np.ndarray
    summary: dict


def record(spec: ExperimentSpec) -> Recording:
    """Run ``spec`` in lockstep and keep what its controller saw and commanded."""
    stream: list[Observation] = []
    taus: list[np.ndarray] = []

    def prepare(ctrl: DualStageController) -> None:
        step = ctrl.step

        def recording_step(obs: Observation):
            stream.append(copy.deepcopy(obs))
            cmd, diag = step(obs)
            taus.append(cmd.tau.copy())
            return cmd, diag

        ctrl.step = recording_step  # instance attribute: this controller only

    result = run_experiment(spec, prepare=prepare)
    return Recording(stream, np.array(taus), result.summary)


@dataclass
class Replay:
    """Per-tick figures of one replay (n ticks).

    Attributes:
        total: ``Diagnostics.times["total"]`` (n,) [s].
        cpu: ``Diagnostics.times["cpu"]`` (n,) [s] (thread CPU time).
        stages: Stage times (n, 4) [s], columns :data:`STAGES`.
        mode: Controller mode (n,).
        tau: Commanded torques (n, 12) [N·m].
    """

    total: np.ndarray
    cpu: np.ndarray
    stages: np.ndarray
    mode: np.ndarray
    tau: np.ndarray


def replay(stream: list[Observation], spec: ExperimentSpec, solver: str, idle_gap: float = 0.0) -> Replay:
    """Feed ``stream`` to a fresh controller of ``spec`` with backend ``solver``; with
    ``idle_gap`` > 0 the thread sleeps that long [s] before every tick (untimed), as a
    service process idles between two observations."""
    cfg = config_from_dict({"solver": solver}, base=controller_config(spec))
    ctrl = DualStageController(cfg, HandModel(armature=spec.armature))
    n = len(stream)
    total, cpu, mode = np.empty(n), np.empty(n), np.empty(n, int)
    stages, tau = np.empty((n, len(STAGES))), np.empty((n, 12))
    for i, obs in enumerate(stream):
        if idle_gap > 0:
            time.sleep(idle_gap)  # not a synchronisation: the idle time between two observations
        cmd, diag = ctrl.step(obs)
        t = diag.times
        total[i], cpu[i], mode[i] = t["total"], t.get("cpu", np.nan), diag.mode
        stages[i] = [t.get(k, 0.0) for k in STAGES]
        tau[i] = cmd.tau
    return Replay(total, cpu, stages, mode, tau)


def _stats_us(x: np.ndarray) -> dict:
    """``{"n", "p50", "p99", "max"}`` of times given in [s], in [µs]."""
    return {"n": int(np.size(x)), **percentiles_us(x)}


def summarize(runs: list[Replay]) -> dict:
    """Figures of the repeats of one backend (see the module doc)."""
    manip = runs[0].mode >= Mode.HOLD
    per_run = [_stats_us(r.total[manip]) for r in runs]
    per_run_cpu = [_stats_us(r.cpu[manip]) for r in runs]
    best = np.min([r.total for r in runs], axis=0)
    best_cpu = np.min([r.cpu for r in runs], axis=0)
    best_stages = np.min([r.stages for r in runs], axis=0)
    hold = runs[0].mode == Mode.HOLD
    gait = runs[0].mode == Mode.GAIT
    stage_p50 = {}
    for j, name in enumerate(STAGES):
        sel = (runs[0].stages[:, j] > 0) & manip  # the stage ran (lp: gait ticks)
        stage_p50[name] = percentiles_us(best_stages[sel, j])["p50"]
    modes_agree = all(np.array_equal(r.mode, runs[0].mode) for r in runs[1:])
    return {
        "repeats": len(runs),
        "ticks": int(runs[0].mode.size),
        "manipulating_ticks": int(manip.sum()),
        "gait_ticks": int(gait.sum()),
        "per_run": {key: {"median": float(np.median([s[key] for s in per_run])),
                          "min": float(min(s[key] for s in per_run)),
                          "max": float(max(s[key] for s in per_run))}
                    for key in ("p50", "p99", "max")},
        "per_run_cpu_p99_median": float(np.median([c["p99"] for c in per_run_cpu])),
        "min_over_repeats": _stats_us(best[manip]),
        "min_over_repeats_cpu": _stats_us(best_cpu[manip]),
        "hold_min_over_repeats": _stats_us(best[hold]),
        "gait_min_over_repeats": _stats_us(best[gait]),
        "stage_p50_min_over_repeats_us": stage_p50,
        "max_tau_difference_between_repeats": float(max(
            (np.abs(r.tau - runs[0].tau).max() for r in runs[1:]), default=0.0)),
        "modes_agree_between_repeats": bool(modes_agree),
    }


def run(duration: float, repeats: int, solvers: list[str], record_solver: str,
        idle_gaps: tuple[float, ...] = (0.0,), command: str | None = None) -> dict:
    """Record once, replay ``repeats`` × ``solvers`` × ``idle_gaps`` interleaved; the
    report as a dict (``rows``: one per backend and idle gap; ``command``: the command line
    it records, default this process's)."""
    unknown = [s for s in [*solvers, record_solver] if s not in BACKEND_NAMES]
    if unknown:
        raise ValueError(f"unknown solver(s) {unknown}; valid: {', '.join(BACKEND_NAMES)}")
    if not solvers:
        raise ValueError("no solver to replay")
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if not idle_gaps or not all(0.0 <= g <= 0.1 for g in idle_gaps):
        raise ValueError(f"idle gaps must be in [0, 0.1] s, got {list(idle_gaps)}")
    spec = ExperimentSpec(duration=duration, controller=config_from_dict({"solver": record_solver}))
    t0 = time.monotonic()
    rec = record(spec)
    cells = [(s, g) for g in idle_gaps for s in solvers]
    runs: dict[tuple[str, float], list[Replay]] = {c: [] for c in cells}
    load = []
    for k in range(repeats):
        for j in range(len(cells)):
            cell = cells[(j + k) % len(cells)]
            runs[cell].append(replay(rec.stream, spec, *cell))
            load.append(os.getloadavg()[0])
    first = runs.get((record_solver, idle_gaps[0]))
    return {
        "_meta": {
            "command": command or " ".join(["python -m bench.tick_replay", *sys.argv[1:]]),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
            "duration_s": duration, "repeats": repeats, "record_solver": record_solver,
            "idle_gaps_s": list(idle_gaps),
            "recorded_run": {k: rec.summary.get(k) for k in ("rotation_rad", "gait_count", "dropped", "tick_us")},
            "load_1min": {"min": min(load), "max": max(load), "mean": float(np.mean(load))},
            "wall_s": time.monotonic() - t0,
            # the controller is a function of its observation stream: a replay with the
            # recording's backend commands what the closed loop commanded (0: bit for bit)
            "max_tau_difference_replay_vs_recording": (
                float(np.abs(first[0].tau - rec.tau).max()) if first is not None else None),
        },
        "rows": [{"backend": s, "idle_gap_s": g, **summarize(runs[(s, g)])} for s, g in cells],
    }


def _us(x: float) -> str:
    return "—" if x != x else f"{x:.0f}"


def markdown(report: dict) -> str:
    """The report as a Markdown page."""
    meta = report["_meta"]
    rr = meta["recorded_run"]
    out = [
        "# Controller compute per tick on one recorded stream (replay)",
        "",
        f"Generated by `{meta['command']}` on {meta['date']}; {meta['cpu']} ({meta['cores']} cores), "
        f"Python {meta['python']}; load average (1 min) during the replays "
        f"{meta['load_1min']['min']:.2f}–{meta['load_1min']['max']:.2f}; {meta['wall_s']:.0f} s wall.",
        "",
        f"Stream: the observations of a {meta['duration_s']:g} s lockstep run of the default task with "
        f"`{meta['record_solver']}` (rotation {rr['rotation_rad']:.2f} rad, {rr['gait_count']} gaits, "
        f"dropped: {rr['dropped']}), fed to a fresh controller {meta['repeats']}× per backend, interleaved "
        f"(largest |Δτ| of the `{meta['record_solver']}` replay against the recorded commands: "
        f"{meta['max_tau_difference_replay_vs_recording']} N·m). "
        "Manipulation ticks only (after the grasp). See `bench/tick_replay.py` for the definitions.",
        "",
        "| backend | idle gap ms | per run p50 µs | per run p99 µs (range) | per run p99 CPU µs | per run max µs "
        "| min over repeats p50 / p99 / max µs "
        "| hold p50 / p99 µs | gait p50 / p99 µs | stages p50 µs (kin / quality / lp / qp) | max Δτ between repeats |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        pr, mo, h, g, st = (r["per_run"], r["min_over_repeats"], r["hold_min_over_repeats"],
                            r["gait_min_over_repeats"], r["stage_p50_min_over_repeats_us"])
        out.append(
            f"| {r['backend']} | {r['idle_gap_s'] * 1e3:g} | {_us(pr['p50']['median'])} | {_us(pr['p99']['median'])} ({_us(pr['p99']['min'])}–"
            f"{_us(pr['p99']['max'])}) | {_us(r['per_run_cpu_p99_median'])} | {_us(pr['max']['median'])} | {_us(mo['p50'])} / {_us(mo['p99'])} / "
            f"{_us(mo['max'])} | {_us(h['p50'])} / {_us(h['p99'])} | {_us(g['p50'])} / {_us(g['p99'])} | "
            f"{_us(st['kinematics'])} / {_us(st['quality'])} / {_us(st['lp'])} / {_us(st['qp'])} | "
            f"{r['max_tau_difference_between_repeats']:.1e} N·m |")
    out += [
        "",
        "Per run: over the manipulation ticks of one replay (median and range over the repeats): what a "
        "run's `tick_us` reports; CPU: the same from the thread's CPU time (`time.thread_time`, without the "
        "time the OS gave to other threads). Min over repeats: each tick's shortest time over the repeats, then the "
        "percentiles over ticks: the cost of the controller's work with most of the machine's noise removed. "
        "Their difference at p99 is the share of a run's tail that comes from the machine, not from the ticks. "
        "Idle gap: the thread sleeps that long before every tick (untimed), as the controller service idles "
        "between two observations; ticks after an idle gap are slower on this VM although they do the same work.",
        "",
    ]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.tick_replay", description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=20.0, help="simulated time of the recorded run [s]")
    p.add_argument("--repeats", type=int, default=5, help="replays per backend")
    p.add_argument("--solvers", nargs="+", default=list(BACKEND_NAMES),
                   help="backends, space- or comma-separated (as the other bench scripts: piqp exact)")
    p.add_argument("--record-solver", default="piqp", help="backend of the recorded run")
    p.add_argument("--idle-gaps", nargs="+", default=["0"],
                   help="sleeps before every tick [s], space- or comma-separated, e.g. 0,0.0015 or 0 0.0015")
    p.add_argument("--out", type=Path, default=RESULTS, help="folder of tick_replay.{md,json}")
    args = p.parse_args(argv)
    if not args.duration > 0:
        p.error(f"--duration must be > 0, got {args.duration}")
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    require_folder(p, args.out, "tick_replay")
    gaps_text = ",".join(args.idle_gaps)
    try:
        gaps = tuple(float(g) for g in gaps_text.split(",") if g)
    except ValueError:
        p.error(f"--idle-gaps must be comma-separated numbers [s], got {gaps_text!r}")
    solvers = [s for x in args.solvers for s in x.split(",") if s]
    try:
        report = run(args.duration, args.repeats, solvers, args.record_solver, gaps,
                     command=" ".join(["python -m bench.tick_replay", *(sys.argv[1:] if argv is None else argv)]))
    except ValueError as exc:
        p.error(str(exc))
    (args.out / "tick_replay.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "tick_replay.md").write_text(markdown(report))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
