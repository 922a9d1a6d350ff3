r"""Run the paper's experiments (Sec. 6) and the robustness table; write a Markdown report.

    .venv/bin/python bench/reproduce.py [--duration 40] [--jobs 2] [--out bench/results/reproduction.md]
    .venv/bin/python bench/reproduce.py --only ROW... --merge   # re-run some rows into the existing report
    .venv/bin/python bench/reproduce.py --config bench/configs/stiff.toml \
        --out bench/results/reproduction_stiff.md                # every row with other controller settings

Each row is one in-process closed-loop run (``stack.experiment.run_experiment``) with the
default controller configuration (or ``--config FILE``'s, a controller configuration TOML
as for ``fingergait run --config``); only the listed option changes. Figures are measured,
not asserted; the paper's targets are in the last columns of the header comment.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing as mp
import platform
import sys
import time
from pathlib import Path

from bench.run import cpu_model, package_versions, require_number
from stack.config import ConfigError, ControllerConfig, config_from_dict, load_config
from stack.experiment import ExperimentSpec, run_experiment
from stack.plant import ContactSpec, ObjectSpec
from stack.solvers import available_solvers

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
    ("ellipsoid semi-axes −20 % (0.042, 0.037, 0.037 m)", {},
     {"shape": "ellipsoid", "semi_axes": (0.0416, 0.0368, 0.0368)}, {}),
    ("ellipsoid semi-axes +20 % (0.062, 0.055, 0.055 m)", {},
     {"shape": "ellipsoid", "semi_axes": (0.0624, 0.0552, 0.0552)}, {}),
    ("ellipsoid mass 0.3 kg", {}, {"shape": "ellipsoid", "mass": 0.3}, {}),
    ("ellipsoid mass 0.7 kg", {}, {"shape": "ellipsoid", "mass": 0.7}, {}),
    ("ellipsoid friction 0.7", {}, {"shape": "ellipsoid", "friction": 0.7}, {}),
    ("ellipsoid friction 1.2", {}, {"shape": "ellipsoid", "friction": 1.2}, {}),
    ("ellipsoid, 90 s", {}, {"shape": "ellipsoid"}, {"duration": 90.0}),
    ("ellipsoid semi-axes +20 %, 90 s", {}, {"shape": "ellipsoid", "semi_axes": (0.0624, 0.0552, 0.0552)},
     {"duration": 90.0}),
    ("cylinder, 90 s", {}, {}, {"duration": 90.0}),
    # a stress case, not the paper's: with MuJoCo's default (softer) contact a distal link
    # lies on this object and a gaiting fingertip gets stuck behind it (GaitConfig.reacquire_stall)
    ("ellipsoid semi-axes +20 %, mass 0.49 kg, MuJoCo's default contact (solref 0.02 s), 60 s", {},
     {"shape": "ellipsoid", "semi_axes": (0.0624, 0.0552, 0.0552), "mass": 0.49},
     {"duration": 60.0, "contact": ContactSpec(solref=(0.02, 1.0))}),
]


def _push_end(extra: dict) -> float:
    """When a row's push ends [s] (the experiment's defaults unless the row sets them)."""
    d = ExperimentSpec()
    return extra.get("disturbance_at", d.disturbance_at) + extra.get("disturbance_duration", d.disturbance_duration)


def _one(args):
    name, ctrl, obj, extra, duration, base = args
    spec = ExperimentSpec(controller=config_from_dict(ctrl, base=base), object=ObjectSpec(**obj),
                          **{"duration": duration, **extra})  # a row may set its own duration
    t0 = time.perf_counter()
    result = run_experiment(spec)
    s = result.summary
    s["wall_s"] = time.perf_counter() - t0
    return name, s


def config_overrides(config: ControllerConfig) -> dict:
    """The fields of ``config`` that differ from the defaults, as nested dicts (what a
    report prints of a ``--config`` file)."""
    ours, default = dataclasses.asdict(config), dataclasses.asdict(ControllerConfig())

    def diff(a: dict, b: dict) -> dict:
        out = {}
        for k, v in a.items():
            if isinstance(v, dict):
                sub = diff(v, b[k])
                if sub:
                    out[k] = sub
            elif v != b[k]:
                out[k] = list(v) if isinstance(v, tuple) else v
        return out

    return diff(ours, default)


def base_config(p: argparse.ArgumentParser, path: Path | None, what: str,
                solver_option: bool = True) -> tuple[ControllerConfig | None, dict]:
    """The ``--config FILE`` under every run of a benchmark and what it changes
    (:func:`config_overrides`); ``(None, {})`` without one. A file that cannot be read
    is a usage error naming it (``what``: "rows", "cells"); so is one that sets the solver
    where the benchmark has a ``--solvers`` option (``solver_option``)."""
    if path is None:
        return None, {}
    try:
        base = load_config(path)
    except (OSError, ConfigError) as exc:
        p.error(f"--config {path}: {exc}")
    overrides = config_overrides(base)
    if solver_option and "solver" in overrides:
        p.error(f"--config {path} sets the solver; the {what}' solvers are --solvers")
    return base, overrides


def read_results(p: argparse.ArgumentParser, out_json: Path) -> tuple[dict, dict]:
    """``--render-only``: the results (name → summary) and ``_meta`` of ``out_json``; a
    usage error if the file is missing or has no ``_meta``."""
    if not out_json.is_file():
        p.error(f"--render-only: {out_json} does not exist (run without --render-only first)")
    data = json.loads(out_json.read_text())
    if "_meta" not in data:
        p.error(f"--render-only: {out_json} has no '_meta' entry (written by an older version)")
    meta = data.pop("_meta")
    return data, meta


#: Packages whose versions decide a run's digits (the simulator, the model, the solvers).
RUN_PACKAGES = ("mujoco", "pin", "piqp", "proxsuite", "scipy", "numpy", "numba")


def machine_meta() -> dict:
    """Where and when a results file was measured (CPU model, cores, Python, package
    versions of :data:`RUN_PACKAGES`, UTC time)."""
    return {"machine": cpu_model(), "cores": mp.cpu_count(),
            "python": platform.python_version(), "versions": package_versions(RUN_PACKAGES),
            "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


def fmt(v, scale=1.0, nd=1, unit=""):
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v * scale:.{nd}f}{unit}"


def _err(s: dict, key: str) -> str:
    """A max-error cell [mm or mrad]: '—' for a dropped run, whose object may have fallen
    off the table (the max over the whole run is then meaningless)."""
    return "— (dropped)" if s["dropped"] else fmt(s[key], 1e3)


def _table(intro: str, columns: list[str], rows: list[list[str]]) -> list[str]:
    """A paragraph and a Markdown table of ``rows`` (no lines at all without rows)."""
    if not rows:
        return []
    return ([intro, "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
            + ["| " + " | ".join(r) + " |" for r in rows] + [""])


def in_parallel(jobs: int) -> str:
    """``"2 runs in parallel"`` / ``"1 run in parallel"``."""
    return f"{jobs} run{'s' if jobs != 1 else ''} in parallel"


def _packages(versions: dict | None) -> str:
    """``", mujoco 4.2.0, pin 4.1.0, …"``: the recorded package versions (none recorded: "")."""
    return "".join(f", {pkg} {ver or 'not installed'}" for pkg, ver in (versions or {}).items())


def _where(rerun: dict) -> str:
    """A merged re-run's machine and package versions (``""`` for re-runs recorded before
    they were)."""
    return f"; on {rerun['machine']}{_packages(rerun.get('versions'))}" if "machine" in rerun else ""


def machine_line(meta: dict) -> str:
    """The reports' first sentence: machine, cores, Python, package versions (reports
    written before they were recorded have none), runs in parallel, when."""
    return (f"Machine: {meta['machine']}, {meta['cores']} cores, Python {meta['python']}{_packages(meta.get('versions'))}; "
            f"{in_parallel(meta['jobs'])}; {meta['when']}.")


def _old_command(meta: dict) -> str:
    """The command line of a report written before reports recorded theirs (its options
    other than ``--config`` / ``--out`` are not known)."""
    return (".venv/bin/python bench/reproduce.py"
            + (f" --config {meta['config']} --out {meta.get('out', '...')}" if meta.get("config") else ""))


def render(meta: dict, results: list, extra: dict) -> str:
    """The Markdown report of a run of :func:`main`: ``results`` are (row name, summary)
    pairs of the main table, ``extra`` the same rows with the other solvers."""
    solvers = meta["solvers"]
    lines = [
        f"# Reproduction runs ({meta['duration']:.0f} s each unless the row says otherwise)", "",
        f"{machine_line(meta)} Tick times are wall clock with the given number of runs sharing the cores "
        "(CPU-time p99 in brackets: the thread's own CPU time, so preemption is not in it); the controller's "
        "speed alone is measured in `bench/` (`fingergait bench`, `results/solvers.md`, `results/sweep.md`).",
        f"Command: `{meta['command'] if 'command' in meta else _old_command(meta)}`. Paper (Sec. 6.3): continuous rotation with gaits, "
        "< 90° without; max position error 5 mm, max orientation error 0.02 rad; Q̇ > 0 during gaits. "
        "How far this hand can turn the cylinder without gaits: `results/no_gait_limit.md`.",
        *([f"Controller configuration: `{meta['config']}` on top of the defaults (every row's own change on top "
           f"of that): `{json.dumps(meta['config_overrides'], sort_keys=True)}`."] if meta.get("config") else []),
        *[f"Re-run on {r['when']} with `{r.get('command', '--merge')}` ({in_parallel(r['jobs'])}"
          f"{_where(r)}), after a change that only they exercise: {', '.join(r['rows'])}."
          for r in meta.get("reruns", [])],
        "'Tracked' rotation: up to the first time after settling that the orientation error exceeds 0.1 rad. "
        "Errors are maxima after settling (grasp + lift time + 0.5 s) over the whole run. "
        "ΔQ: Q at the end minus Q at the start of each completed gait (includes the holders' manipulability, which "
        "keeps changing as they turn with the object); 'ΔQ_b': the part of ΔQ that eq. (5)-(8) optimise, Q as a "
        "function of the breaking finger's state, w1 ΔQ_o + w2 Δ(its own term of Q_h) "
        "(`stack.experiment.breaking_finger_gains`). 'Touching': share of gait ticks on which the sliding "
        "finger's tactile force is above 0 (eq. 9 keeps it on the surface; `stack.experiment.sliding_contact`).", "",
        "| run | rotation tracked / final [rad] | dropped | max pos err [mm] | max ori err [mrad] | gaits | Q̇>0 share | "
        "mean ΔQ per gait | ΔQ>0 share | ΔQ_b>0 share | touching | tick p50 / p99 [µs] (CPU-time p99) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in results:
        lines.append(
            f"| {name} | {fmt(s['rotation_tracked_rad'], nd=2)} / {fmt(s['rotation_rad'], nd=2)} | "
            f"{'**yes** at ' + fmt(s['first_lost_s']) + ' s' if s['dropped'] else 'no'} | "
            f"{_err(s, 'max_position_error_m')} | {_err(s, 'max_orientation_error_rad')} | "
            f"{s['gait_count']} | {fmt(s['qdot_positive_fraction'], nd=3)} | "
            f"{fmt(s['quality_gain_mean'], 1e4, 2, ' e-4')} | {fmt(s['quality_gain_positive_fraction'], nd=2)} | "
            f"{fmt(s['own_quality_gain_positive_fraction'], nd=2)} | "
            f"{fmt((s.get('sliding') or {}).get('contact_fraction'), nd=2)} | "
            f"{s['tick_us']['p50']:.0f} / {s['tick_us']['p99']:.0f} ({s['tick_cpu_us']['p99']:.0f}) |")
    lines.append("")
    pushed = [(name, s) for name, s in results if s.get("push")]
    lines += _table(
        "Push rows (`stack.experiment.push_recovery`): the largest errors from the push's start on; "
        "'recovery': time from the push's end until position and orientation errors stay within 5 mm / "
        "0.02 rad for the rest of the run; 'off track': time the object was more than 10 mm / 0.05 rad "
        "/ 0.05 m/s off its trajectory (no gaits then, the desired motion paused).",
        ["run", "push [s]", "max pos / ori err from the push [mm / mrad]", "recovery [s]", "contact-loss episodes",
         "off track [s]"],
        [[name, f"{s['push']['push_s'][0]:g}–{s['push']['push_s'][1]:g}",
          f"{fmt(s['push']['max_position_error_m'], 1e3)} / {fmt(s['push']['max_orientation_error_rad'], 1e3)}",
          fmt(s["push"]["recovery_s"], nd=2) if s["push"]["recovered"] else "not recovered",
          str(s["lost_episodes"]), fmt(s.get("off_track_s"), nd=2)] for name, s in pushed])
    lines += _table(
        "Rows in which a finger was off the surface for longer than `gait.reacquire_after` and moved back "
        "onto the object (`GaitConfig.reacquire_*`): the longest such stretch, and how often a stuck one "
        "(its tip not moving toward its target for `reacquire_stall`) returned in joint space to the posture "
        "of its last touch; the time the hand was wound up (desired motion paused).",
        ["run", "re-acquire ticks", "longest [s]", "stuck returns", "wound [s]"],
        [[name, str(s["reacquire_ticks"]), fmt(s.get("reacquire_s_max"), nd=2), str(s.get("reacquire_returns", "—")),
          fmt(s.get("wound_s"), nd=2)] for name, s in results if s.get("reacquire_ticks")])
    if extra:
        lines += [f"Robustness over solvers (the same row with {', '.join(solvers)}; the closed loop is chaotic, "
                  "so solver differences of 1e-9–1e-5 N grow into different runs): held = not dropped; "
                  "'lost' = first time fewer than 3 fingers touched; then the max position error.", "",
                  "| run | " + " | ".join(solvers) + " |", "|---|" + "---|" * len(solvers)]
        varied = [(name, s) for name, s in results if f"{name} [{solvers[1]}]" in extra]
        for name, s in varied:
            cells = [s] + [extra[f"{name} [{solver}]"] for solver in solvers[1:]]
            lines.append(f"| {name} | " + " | ".join(
                "**dropped** at " + fmt(c['first_lost_s']) + " s" if c["dropped"] else
                "held" + (f" (lost at {fmt(c['first_lost_s'])} s, re-grasped)" if c["first_lost_s"] else "")
                + f", {fmt(c['max_position_error_m'], 1e3)} mm" for c in cells) + " |")
        runs = list(extra.values()) + [s for _, s in varied]
        dropped = sorted([n for n, c in extra.items() if c["dropped"]]
                         + [f"{n} [{solvers[0]}]" for n, c in varied if c["dropped"]])
        lines += ["", f"Held in {len(runs) - len(dropped)} of {len(runs)} runs"
                  + (f"; dropped: {', '.join(dropped)}." if dropped else "."), ""]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=40.0)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("bench/results/reproduction.md"))
    p.add_argument("--only", nargs="*", help="row names (substring match)")
    p.add_argument("--solvers", nargs="*", default=["piqp", "proxsuite", "exact"], choices=available_solvers()["lp"],
                   help="every row without its own solver also runs with these (robustness table); "
                        "the main table shows the first (the default, piqp)")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="controller configuration TOML under every row (as `fingergait run --config`; "
                        "default: the built-in defaults)")
    p.add_argument("--merge", action="store_true",
                   help="with --only: run those rows and replace them in OUT's JSON (the others are kept; the "
                        "report says which rows were re-run when)")
    p.add_argument("--render-only", action="store_true",
                   help="rewrite OUT from the JSON next to it (OUT with .json) without running anything")
    a = p.parse_args(argv)
    out_json = a.out.with_suffix(".json")
    if not a.render_only:  # refused before anything runs or is written
        require_number(p, "--duration", a.duration, unit="s")
        if a.jobs < 1:
            p.error(f"--jobs must be >= 1, got {a.jobs}")
        if a.only is not None and not a.only:
            p.error("--only needs at least one row name (substring of a row; all rows: leave --only out)")
        if a.only:
            unmatched = [o for o in a.only if not any(o in r[0] for r in ROWS)]
            if unmatched:
                p.error(f"--only: no row matches {unmatched}; the rows: " + "; ".join(r[0] for r in ROWS))
        rows = [r for r in ROWS if not a.only or any(o in r[0] for o in a.only)]
        short = [r[0] for r in rows if r[3].get("disturbance_n") and _push_end(r[3]) >= r[3].get("duration", a.duration)]
        if short:
            p.error(f"the push of rows {short} ({ExperimentSpec().disturbance_at:g}-{_push_end({}):g} s) does not "
                    f"end before the run does (--duration {a.duration:g})")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    if a.render_only:
        data, meta = read_results(p, out_json)
        names = meta["rows"]
        missing = [n for n in names if n not in data]
        if missing:
            raise SystemExit(f"--render-only: {out_json} lacks the rows {missing}")
        results = [(n, data[n]) for n in names]
        extra = {k: v for k, v in data.items() if k not in names}
    else:
        if len(a.solvers) < 1:
            p.error("--solvers needs at least one name")
        if a.merge and not (a.only and out_json.is_file()):
            p.error(f"--merge needs --only and an existing {out_json}")
        base, overrides = base_config(p, a.config, "rows")
        old_meta = None
        if a.merge:  # refused before running anything
            old_meta = json.loads(out_json.read_text())["_meta"]
            if (old_meta["duration"], old_meta["solvers"]) != (a.duration, a.solvers):
                p.error(f"--merge: {out_json} was run with --duration {old_meta['duration']} --solvers "
                        f"{' '.join(old_meta['solvers'])}; run with the same")
            if old_meta.get("config_overrides", {}) != overrides:
                p.error(f"--merge: {out_json} was run with the controller configuration "
                        f"{old_meta.get('config', 'of the defaults')} ({old_meta.get('config_overrides', {})}), "
                        f"this run with {a.config or 'the defaults'} ({overrides}); run with the same")
        if old_meta is not None:
            unknown = [r[0] for r in rows if r[0] not in old_meta["rows"]]
            if unknown:
                p.error(f"--merge: rows {unknown} are not in {out_json}")
        jobs = [(*r, a.duration, base) for r in rows]
        extra_jobs = [(f"{r[0]} [{solver}]", {**r[1], "solver": solver}, r[2], r[3], a.duration, base)
                      for r in rows if "solver" not in r[1] for solver in a.solvers[1:]]
        with mp.Pool(a.jobs) as pool:
            all_results = pool.map(_one, jobs + extra_jobs)
        results = all_results[:len(jobs)]
        extra = dict(all_results[len(jobs):])
        meta = {"duration": a.duration, "jobs": a.jobs, "solvers": a.solvers, "rows": [n for n, _ in results],
                "command": " ".join([".venv/bin/python bench/reproduce.py", *(argv if argv is not None else sys.argv[1:])]),
                **machine_meta()}
        if a.config is not None:
            meta["config"], meta["config_overrides"], meta["out"] = str(a.config), overrides, str(a.out)
        if a.merge:
            old = json.loads(out_json.read_text())
            old_meta = old.pop("_meta")
            old_meta["reruns"] = [*old_meta.get("reruns", []),
                                  {"when": meta["when"], "jobs": a.jobs, "rows": meta["rows"],
                                   "command": meta["command"], "machine": meta["machine"],
                                   "versions": meta["versions"]}]
            data, meta = {**old, **dict(all_results)}, old_meta
            results = [(n, data[n]) for n in meta["rows"]]
            extra = {k: v for k, v in data.items() if k not in meta["rows"]}
            all_results = list(data.items())
        out_json.write_text(json.dumps({"_meta": meta, **dict(all_results)}, indent=1, default=float) + "\n")
    text = render(meta, results, extra)
    a.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
