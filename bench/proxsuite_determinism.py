"""Are ProxSuite's solves bit-reproducible between processes, and what decides it?

Every run is a fresh Python process that does one job with the ``proxsuite`` backend and
hashes its results bit for bit:

- ``qp`` / ``lp``: solve the recorded force-QP (eq. 12) or gait-LP (eq. 8) stream of
  ``bench/problems/`` warm, in tick order, as the controller does (one persistent backend
  object, reset at each recorded window); the hash covers every solution x.
- ``closed-loop``: the default task (cylinder, gaits) for ``--duration`` simulated seconds
  in process (:func:`stack.experiment.run_experiment`, solver ``proxsuite``); the hash
  covers the recorded physics and commands (object pose, joint angles and velocities,
  torques, tactile normal forces) and the controller's force-QP solution ``forces``.

Each job runs ``--runs`` times under three conditions:

- ``auto``: ``import proxsuite`` as the backend does; ProxSuite's package loads its
  AVX-512, AVX2 or plain build, whichever the CPU supports (the report names the module).
- ``auto, fixed layout``: the same, with address-space layout randomisation off
  (``setarch -R``) and ``PYTHONHASHSEED=0``, so that every run's memory layout is the same.
- ``plain``: ProxSuite's build without AVX (``proxsuite_pywrap``), loaded through a folder
  that holds the package's ``__init__.py``, ``instructionset`` and that build only
  (symbolic links into the installed package; ``--shim DIR`` writes it for other uses,
  e.g. ``PYTHONPATH=DIR fingergait run --solver proxsuite``).

If the runs of ``auto`` differ and those of the other two conditions do not, the results
depend on where the memory lies, not on the data: vectorised arithmetic whose rounding
depends on alignment. Timing (median and p99 per solve) is reported to show what the AVX
build buys on problems of this size; it is wall clock on a shared machine.

Workers get this repository and, for ``plain``, the shim as their ``PYTHONPATH``, not the
caller's; ``PYTHONHASHSEED`` is set only for the fixed layout.

Run: ``.venv/bin/python -m bench.proxsuite_determinism`` (≈ 75 s with 4 runs; writes
``bench/results/proxsuite_determinism.md`` and ``.json``).
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.run import require_folder, require_number

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
JOBS = ("qp", "lp", "closed-loop")
CONDITIONS = ("auto", "auto, fixed layout", "plain")
#: Recorded series the closed-loop hash covers (physics, commands and the force-QP
#: solution; no timings).
PHYSICS_SERIES = ("object_pos", "object_yaw", "q", "qdot", "tau", "normal_force", "forces")
#: Seconds one worker process may take before the run is abandoned with an error.
WORKER_TIMEOUT_S = 600.0


def installed_package_dir() -> Path:
    """Folder of the installed ``proxsuite`` package (found without importing it).

    Raises:
        RuntimeError: proxsuite is not installed, or what this interpreter finds is a shim
            (``PYTHONPATH`` names one): the shim is built from the installed package.
    """
    spec = importlib.util.find_spec("proxsuite")
    if spec is None or not spec.submodule_search_locations or spec.origin is None:
        raise RuntimeError("proxsuite is not installed in this interpreter")
    init = Path(spec.origin)
    if init.is_symlink():
        raise RuntimeError(f"import proxsuite finds the shim {init.parent} (on PYTHONPATH?); "
                           "run without it so that the installed package is found")
    return init.parent


def make_shim(folder: Path) -> Path:
    """Write ``folder/proxsuite`` holding only ProxSuite's plain (non-AVX) build.

    The folder gets symbolic links to the installed package's ``__init__.py``, its
    ``instructionset`` module and ``proxsuite_pywrap`` (no ``_avx2`` / ``_avx512``), so
    that ``import proxsuite`` with ``folder`` first on ``PYTHONPATH`` loads the plain build.
    Returns ``folder``.

    Raises:
        RuntimeError: The installed package lacks one of these files, or ``folder/proxsuite``
            already exists.
    """
    src = installed_package_dir()
    wanted = {"__init__.py": sorted(src.glob("__init__.py")),
              "instructionset": sorted(src.glob("instructionset*.so")),
              "proxsuite_pywrap": sorted(src.glob("proxsuite_pywrap.*.so"))}
    missing = [name for name, found in wanted.items() if len(found) != 1]
    if missing:
        raise RuntimeError(f"the proxsuite package at {src} has no single file for: {', '.join(missing)}")
    pkg = folder / "proxsuite"
    if pkg.exists():
        raise RuntimeError(f"{pkg} already exists; give an empty or new folder")
    pkg.mkdir(parents=True)
    for (found,) in wanted.values():
        (pkg / found.name).symlink_to(found)
    return folder


def _hash_arrays(arrays) -> str:
    """SHA-256 over every array's shape and float64 bytes; ``None`` (a failed solve, no x)
    hashes as a marker of its own."""
    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"no solution;")
            continue
        a = np.ascontiguousarray(a, dtype=np.float64)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def work(job: str, limit: int, duration: float) -> dict:
    """One run of ``job`` in this process (the worker side): hash, iterations, timing."""
    from proxsuite import proxqp

    from bench.problemset import load_lps, load_qps
    from stack.solvers import make_lp_solver, make_qp_solver

    out = {"job": job, "module": proxqp.__name__}
    if job == "closed-loop":
        from stack.config import config_from_dict
        from stack.experiment import ExperimentSpec, run_experiment

        spec = ExperimentSpec(duration=duration, controller=config_from_dict({"solver": "proxsuite"}))
        t0 = time.perf_counter()
        series = run_experiment(spec).series
        out.update(hash=_hash_arrays(series[k] for k in PHYSICS_SERIES),
                   n=int(series["t"].shape[0]), wall_s=time.perf_counter() - t0,
                   lp_failed=int((~series["lp_ok"]).sum()), qp_failed=int((~series["qp_ok"]).sum()))
        return out
    stream = load_qps() if job == "qp" else load_lps()
    solver = (make_qp_solver if job == "qp" else make_lp_solver)("proxsuite")
    n = len(stream) if limit <= 0 else min(limit, len(stream))
    xs, times, iterations, failed, segment = [], [], 0, 0, None
    for i in range(n):
        if stream.segment[i] != segment:
            solver.reset()
            segment = stream.segment[i]
        problem = stream.problem(i)
        t0 = time.perf_counter()
        sol = solver.solve(problem)
        times.append(time.perf_counter() - t0)
        xs.append(sol.x)
        iterations += sol.iterations
        failed += sol.status != "solved"
    t = np.array(times) * 1e6
    out.update(hash=_hash_arrays(xs), n=n, iterations=iterations, failed=failed,
               median_us=float(np.median(t)), p99_us=float(np.percentile(t, 99)))
    return out


def _command(job: str, limit: int, duration: float) -> list[str]:
    return [sys.executable, "-m", "bench.proxsuite_determinism", "--worker", job,
            "--limit", str(limit), "--duration", repr(duration)]


def condition_runner(condition: str, shim: Path):
    """``(prefix, env)`` for a worker under ``condition``, or ``None`` with no ``setarch``."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHASHSEED")}
    path = [str(ROOT)]
    prefix: list[str] = []
    if condition == "plain":
        path.insert(0, str(shim))
    elif condition == "auto, fixed layout":
        setarch = shutil.which("setarch")
        if setarch is None:
            return None
        prefix = [setarch, "-R"]
        env["PYTHONHASHSEED"] = "0"
    env["PYTHONPATH"] = os.pathsep.join(path)
    return prefix, env


def run_worker(prefix: list[str], env: dict, job: str, limit: int, duration: float) -> dict:
    """Start one worker process and return its JSON result.

    Raises:
        RuntimeError: The worker failed, timed out or printed no result or a malformed one
            (with its stderr).
    """
    cmd = [*prefix, *_command(job, limit, duration)]
    try:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=WORKER_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired as exc:
        raise RuntimeError(f"worker {' '.join(cmd)} took more than {WORKER_TIMEOUT_S:g} s") from exc
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"worker {' '.join(cmd)} exited {proc.returncode} without a result; "
                           f"stderr: {proc.stderr.strip()[-2000:]}")
    try:
        return json.loads(lines[-1])
    except json.JSONDecodeError as exc:
        raise RuntimeError(f"worker {' '.join(cmd)} printed a malformed result ({exc}): {lines[-1][:200]!r}") from exc


def run(jobs, runs: int, limit: int, duration: float, command: str, progress=print) -> dict:
    """Every job × condition × run; returns the report (see :func:`markdown`)."""
    started = datetime.datetime.now(datetime.timezone.utc)
    t0 = time.perf_counter()
    cells = []
    with tempfile.TemporaryDirectory(prefix="proxsuite-shim-") as tmp:
        shim = make_shim(Path(tmp))
        for job in jobs:
            for condition in CONDITIONS:
                runner = condition_runner(condition, shim)
                if runner is None:
                    cells.append({"job": job, "condition": condition, "skipped": "setarch not found"})
                    continue
                results = [run_worker(*runner, job, limit, duration) for _ in range(runs)]
                cell = {"job": job, "condition": condition, "runs": results,
                        "distinct": len({r["hash"] for r in results}),
                        "modules": sorted({r["module"] for r in results})}
                cells.append(cell)
                progress(f"{job:12s} {condition:20s} {cell['distinct']} distinct of {runs} "
                         f"({', '.join(cell['modules'])})")
    return {"command": command, "started_utc": started.isoformat(timespec="seconds"),
            "wall_s": time.perf_counter() - t0, "runs": runs, "limit": limit,
            "duration_s": duration, "load_after": os.getloadavg()[0], "cells": cells}


def _span(values, fmt="{:.1f}") -> str:
    lo, hi = min(values), max(values)
    return fmt.format(lo) if lo == hi else f"{fmt.format(lo)}–{fmt.format(hi)}"


def markdown(report: dict) -> str:
    """The report as a markdown page."""
    out = [
        "# ProxSuite: bit-reproducible between processes?",
        "",
        f"Generated by `{report['command']}` on {report['started_utc']} "
        f"({report['wall_s']:.0f} s; 1-min load after {report['load_after']:.2f}). "
        f"{report['runs']} fresh processes per job and condition (see `bench/proxsuite_determinism.py`): "
        "`qp` / `lp` solve the recorded stream of `bench/problems/` warm with the `proxsuite` backend "
        f"({'all' if report['limit'] <= 0 else 'the first ' + str(report['limit'])} problems), "
        f"`closed-loop` runs the default task {report['duration_s']:g} s with it. "
        "*distinct* = how many different results (SHA-256 of every solution x, or of the run's "
        "recorded physics, torques and force-QP solutions) the runs gave: 1 = bit-reproducible.",
        "",
        "| job | condition | ProxSuite module | distinct results | iterations | failed solves | median µs | p99 µs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in report["cells"]:
        if "skipped" in c:
            out.append(f"| {c['job']} | {c['condition']} | not run: {c['skipped']} | | | | | |")
            continue
        rs = c["runs"]
        mods = ", ".join(m.split(".")[1] if "." in m else m for m in c["modules"])
        if c["job"] == "closed-loop":
            fails = _span([r["lp_failed"] + r["qp_failed"] for r in rs], "{:d}")
            out.append(f"| {c['job']} | {c['condition']} | {mods} | **{c['distinct']}** of {len(rs)} | | "
                       f"{fails} (LP + QP ticks) | | |")
        else:
            out.append(f"| {c['job']} | {c['condition']} | {mods} | **{c['distinct']}** of {len(rs)} | "
                       f"{_span([r['iterations'] for r in rs], '{:d}')} | {_span([r['failed'] for r in rs], '{:d}')} | "
                       f"{_span([r['median_us'] for r in rs])} | {_span([r['p99_us'] for r in rs])} |")
    out += [
        "",
        "*auto*: the build ProxSuite's package picks for this CPU. *fixed layout*: the same with "
        "`setarch -R` (no address-space randomisation) and `PYTHONHASHSEED=0`. *plain*: ProxSuite's "
        "build without AVX, loaded through a folder holding only it. Iterations are summed over "
        "the stream; times are per solve, wall clock, runs one after the other.",
        "",
    ]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.proxsuite_determinism",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--jobs", nargs="+", default=list(JOBS), help=f"any of {', '.join(JOBS)}")
    p.add_argument("--runs", type=int, default=4, help="processes per job and condition")
    p.add_argument("--limit", type=int, default=0, help="first N recorded problems (0: all)")
    p.add_argument("--duration", type=float, default=5.0, help="closed-loop simulated time [s]")
    p.add_argument("--out", type=Path, default=RESULTS,
                   help="folder of proxsuite_determinism.{md,json}")
    p.add_argument("--shim", type=Path, metavar="DIR",
                   help="only write DIR/proxsuite (the plain build) and print how to use it")
    p.add_argument("--worker", choices=JOBS, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker is not None:
        print(json.dumps(work(args.worker, args.limit, args.duration)))
        return 0
    if args.shim is not None:
        shim = args.shim.resolve()
        try:
            make_shim(shim)
        except (RuntimeError, OSError) as exc:
            p.error(f"--shim {args.shim}: {exc}")
        print(f"PYTHONPATH={shim}  # import proxsuite now loads its plain build")
        return 0
    unknown = [j for j in args.jobs if j not in JOBS]
    if unknown:
        p.error(f"unknown job(s) {', '.join(map(repr, unknown))}; valid: {', '.join(JOBS)}")
    if args.runs < 2:
        p.error(f"--runs must be >= 2 (reproducibility needs two runs to compare), got {args.runs}")
    require_number(p, "--duration", args.duration, unit="s")
    require_number(p, "--limit", args.limit, zero_ok=True, note=" (0: all)")
    require_folder(p, args.out, "proxsuite_determinism")
    command = " ".join(["python -m bench.proxsuite_determinism", *(sys.argv[1:] if argv is None else argv)])
    report = run(args.jobs, args.runs, args.limit, args.duration, command)
    (args.out / "proxsuite_determinism.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "proxsuite_determinism.md").write_text(markdown(report))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
