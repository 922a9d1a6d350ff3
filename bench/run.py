"""Run the solver benchmarks and write a JSON and a Markdown report.

    .venv/bin/python -m bench.run            # full: all backends, all recorded problems,
                                             # 20 s closed-loop runs -> bench/results/solvers.{json,md}
    .venv/bin/python -m bench.run --quick    # seconds-long smoke -> bench/results/solvers-quick.{json,md}
    .venv/bin/python -m bench.run --quick -- -k lp    # extra arguments after -- go to pytest
    .venv/bin/python -m bench.run --sweep [--quick]   # the closed-loop sweep instead (bench/sweep.py)
                                                      # -> bench/results/sweep[-quick].{json,md}
    .venv/bin/python -m bench.run --load [--quick]    # the load benchmark instead (bench/load.py: monitors
                                                      # on / off, realtime soak) -> bench/results/load[-quick].{json,md}

It runs ``pytest bench/test_bench_solvers.py --benchmark-json ...`` in a child process
(same interpreter, working directory the repository root), then writes

- ``PREFIX.json``: pytest-benchmark's JSON (so ``pytest-benchmark compare`` reads it)
  without the raw per-round data, NaN as null, plus a ``fingergait`` section with the
  machine description and the load average seen during the run;
- ``PREFIX.md``: one table per benchmark group (gait LP warm/cold, force QP warm/cold,
  closed-loop stage timings) and the machine description.

``main(argv)`` returns the pytest exit code (0: every benchmark ran). With ``--sweep`` it
runs :func:`bench.sweep.main` instead (solver × control rate × transport closed loops;
``--quick``, ``--duration``, ``--out``, ``--report-only`` are handed over, arguments after
``--`` too, e.g. ``-- --solvers piqp --transports realtime``) and returns its exit code.
With ``--load`` it runs :func:`bench.load.main` the same way (``--quick``, ``--duration``
= simulated s per monitor run, ``--out``, ``--report-only``; e.g. ``-- --soak-seconds 120``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"
RESULTS = BENCH / "results"
#: Full benchmark: all recorded problems (0), closed-loop runs of this many simulated s.
FULL = {"problems": 0, "duration": 20.0}
#: Smoke version.
QUICK = {"problems": 100, "duration": 5.0}
PACKAGES = ("numpy", "scipy", "proxsuite", "piqp", "pin", "mujoco", "pytest-benchmark")


# --------------------------------------------------------------------------- machine
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def package_versions(packages=PACKAGES) -> dict[str, str | None]:
    """Installed versions of ``packages`` (``None``: not installed)."""
    versions = {}
    for pkg in packages:
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return versions


def machine_info() -> dict:
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "versions": package_versions(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


class LoadSampler:
    """Samples the 1-minute load average every ``period`` s in a background thread."""

    def __init__(self, period: float = 2.0) -> None:
        self.period = period
        self.samples: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append(os.getloadavg()[0])
            self._stop.wait(self.period)

    def __enter__(self):
        self.before = os.getloadavg()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.after = os.getloadavg()

    def summary(self) -> dict:
        s = self.samples or [float("nan")]
        return {"before_1_5_15min": list(self.before), "after_1_5_15min": list(self.after),
                "during_1min_min": min(s), "during_1min_max": max(s),
                "during_1min_mean": sum(s) / len(s), "samples": len(self.samples)}


# --------------------------------------------------------------------------- command line
def require_number(parser: argparse.ArgumentParser, name: str, value, *, zero_ok: bool = False,
                   unit: str | None = None, note: str = "") -> None:
    """``parser.error`` (usage, exit 2) unless ``value`` (a number, or a list of them, as
    ``nargs`` gives) is None or finite and > 0 (``zero_ok``: >= 0); the message names the
    option ``name`` (``unit`` in brackets, ``note`` appended, e.g. " (0: all)")."""
    values = value if isinstance(value, (list, tuple)) else [value]
    if all(v is None or (math.isfinite(v) and (v >= 0 if zero_ok else v > 0)) for v in values):
        return
    shown = f"{value:g}" if values is not value else str(list(value))
    parser.error(f"{name} must be finite and {'>= 0' if zero_ok else '> 0'}" + (f" [{unit}]" if unit else "")
                 + f"{note}, got {shown}")


def require_folder(parser: argparse.ArgumentParser, out: Path, stem: str) -> None:
    """Create the ``--out`` folder ``out`` (the script writes ``stem.md`` and ``stem.json``
    into it) before anything runs, or ``parser.error`` (usage, exit 2) when it names a
    ``.md`` / ``.json`` file, is an existing file or cannot be created."""
    if out.suffix in (".md", ".json") or (out.exists() and not out.is_dir()):
        parser.error(f"--out is a folder (it gets {stem}.md and {stem}.json), got {str(out)!r}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"--out {str(out)!r}: cannot create the folder ({exc.strerror or exc})")


def read_report_json(parser: argparse.ArgumentParser, path: Path, option: str = "--report-only") -> dict:
    """The JSON object in ``path`` (a report written by a bench script), or ``parser.error``
    naming ``option`` when the file is missing, unreadable or not a JSON object."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        parser.error(f"{option}: no such file: {path}")
    except OSError as exc:
        parser.error(f"{option}: cannot read {path}: {exc.strerror or exc}")
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        parser.error(f"{option}: {path} is not a JSON file ({exc})")
    if not isinstance(data, dict):
        parser.error(f"{option}: {path} is not a report JSON (its top level is not an object)")
    return data


# --------------------------------------------------------------------------- JSON
def _clean(value):
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def strip_data(output: dict) -> dict:
    """pytest-benchmark JSON without the raw per-round timings."""
    for b in output.get("benchmarks", []):
        b.get("stats", {}).pop("data", None)
    return output


# --------------------------------------------------------------------------- Markdown
def _f(v, fmt: str = ".1f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, fmt)


def _solver_table(rows: list[dict], kind: str) -> list[str]:
    if kind == "lp":
        head = ("| backend | median µs | p99 µs | max µs | sgm µs | ratio (sgm) | own median µs | "
                "success | iters mean/max | max obj err | max x err (n) | max violation |")
    else:
        head = ("| backend | median µs | p99 µs | max µs | sgm µs | ratio (sgm) | own median µs | "
                "success | iters mean/max | max ‖AΔx‖∞ | max force err N | max rel obj err | "
                "max violation |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for e in rows:
        common = (f"| {e['backend']} | {_f(e.get('median_us'))} | {_f(e.get('p99_us'))} | "
                  f"{_f(e.get('max_us'))} | {_f(e.get('sgm_us'))} | "
                  f"{_f(e.get('ratio_to_fastest_sgm'), '.2f')} | "
                  f"{_f(e.get('backend_solve_median_us'))} | "
                  f"{_f(100 * e['success_rate'], '.2f')} % ({e['failures']} failed) | "
                  f"{_f(e.get('mean_iterations'), '.1f')}/{e.get('max_iterations')} | ")
        if kind == "lp":
            lines.append(common + f"{_f(e.get('max_objective_error'), '.1e')} | "
                         f"{_f(e.get('max_x_error'), '.1e')} ({e.get('x_compared')}) | "
                         f"{_f(e.get('max_violation'), '.1e')} |")
        else:
            lines.append(common + f"{_f(e.get('max_Ax_error'), '.1e')} | "
                         f"{_f(e.get('max_force_error_N'), '.1e')} | "
                         f"{_f(e.get('max_objective_rel_error'), '.1e')} | "
                         f"{_f(e.get('max_violation'), '.1e')} |")
    return lines


def _loop_table(rows: list[dict]) -> list[str]:
    stages = ("kinematics", "quality", "lp", "qp", "tick_manip", "tick_all")
    head = "| backend | " + " | ".join(f"{s} p50 / p99 / max µs" for s in stages) + \
        " | gaits | LP / QP failures |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for e in rows:
        st = e.get("stages", {})
        cells = [f"{_f(st.get(s, {}).get('p50_us'))} / {_f(st.get(s, {}).get('p99_us'))} / "
                 f"{_f(st.get(s, {}).get('max_us'), '.0f')}" for s in stages]
        lines.append(f"| {e['backend']} | " + " | ".join(cells) +
                     f" | {e.get('gait_count')} | {e.get('lp_failures')} / {e.get('qp_failures')} |")
    return lines


def markdown(output: dict, mode: str, command: str) -> str:
    info = output.get("fingergait", {})
    m, load = info.get("machine", {}), info.get("load", {})
    benches = output.get("benchmarks", [])
    solver = [b["extra_info"] for b in benches if b.get("extra_info", {}).get("bench") == "solver"]
    loop = [b["extra_info"] for b in benches if b.get("extra_info", {}).get("bench") == "closed_loop"]
    order = {"exact": 0, "proxsuite": 1, "piqp": 2}
    out = [
        f"# Solver benchmarks ({mode})",
        "",
        f"Generated by `{command}` on {m.get('date')}. Times are wall-clock µs per call on a "
        "shared VM: compare rows of one run, not runs of different days.",
        "",
        "## Machine",
        "",
        "| | |",
        "|---|---|",
        f"| CPU | {m.get('cpu')} |",
        f"| cores | {m.get('cores')} |",
        f"| platform | {m.get('platform')} |",
        f"| Python | {m.get('python')} |",
    ]
    for pkg, ver in m.get("versions", {}).items():
        out.append(f"| {pkg} | {ver} |")
    if load:
        out.append(
            f"| load average (1 min) | before {_f(load['before_1_5_15min'][0], '.2f')}, during "
            f"{_f(load['during_1min_min'], '.2f')}–{_f(load['during_1min_max'], '.2f')} "
            f"(mean {_f(load['during_1min_mean'], '.2f')}), after "
            f"{_f(load['after_1_5_15min'][0], '.2f')} |")
    out += [
        f"| wall time of the run | {_f(info.get('wall_s'), '.0f')} s |",
        "",
        "## What is measured",
        "",
        "Recorded problems from a real closed-loop run (`bench/problems/`, see "
        "`bench/README.md`). One pytest-benchmark round = one `backend.solve(problem)` call, "
        "timed with `time.perf_counter` (update + solve + copy + building the Solution, what "
        "the controller pays). **warm**: one persistent object over the recorded stream in "
        "tick order (reset at the start of each recorded window); **cold**: a fresh object "
        "per problem (built untimed; its first solve is timed). sgm: shifted geometric mean "
        "(shift 10 µs); ratio: sgm over the fastest backend of the same table; own median: the "
        "backend's own `Solution.solve_time_s` (update + solve + copy, without building the "
        "Solution and its objective / violation). Errors are "
        "against the exact backend: LP objective gap, x error only where the optimum is "
        "unique and well separated (n = problems compared); QP ‖A(x − x*)‖∞ (A x "
        "determines the cost, λ is not unique), forces ‖B(x − x*)‖∞ [N] and relative "
        "objective error. Violation: largest box / equality violation.",
        "",
    ]
    for kind, title in (("lp", "Gait LP (eq. 8)"), ("qp", "Force QP (eq. 12)")):
        for start in ("warm", "cold"):
            rows = sorted((e for e in solver if e["kind"] == kind and e["start"] == start),
                          key=lambda e: order.get(e["backend"], 9))
            if not rows:
                continue
            out += [f"## {title}, {start} start ({rows[0]['problems']} problems)", ""]
            out += _solver_table(rows, kind)
            out.append("")
    if loop:
        loop = sorted(loop, key=lambda e: order.get(e["backend"], 9))
        out += [
            f"## Closed-loop controller stages ({_f(loop[0].get('duration_s'), '.0f')} s "
            f"simulated, default task, {loop[0].get('ticks')} ticks)",
            "",
            "The controller's own per-stage times (`Diagnostics.times`, perf_counter) per "
            "tick; LP: gait ticks only (the stage includes building the LP), quality / QP / "
            "tick_manip: ticks after the grasp, tick_all: every tick. One run per backend "
            "(the backend solves both the LP and the QP).",
            "",
        ]
        out += _loop_table(loop)
        out.append("")
    return "\n".join(out)


# --------------------------------------------------------------------------- main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="fingergait bench" if sys.argv[1:2] == ["bench"] else "python -m bench.run", description=__doc__.split("\n")[0],
        epilog="Arguments after -- are passed to pytest (with --sweep / --load: to bench.sweep / bench.load).")
    p.add_argument("--quick", action="store_true",
                   help=f"smoke version ({QUICK['problems']} problems, {QUICK['duration']:g} s loops)")
    p.add_argument("--problems", type=int, default=None, help="problems per stream (0: all)")
    p.add_argument("--duration", type=float, default=None, help="closed-loop simulated s")
    p.add_argument("--out", type=Path, default=None,
                   help="output prefix (default bench/results/solvers, or solvers-quick)")
    p.add_argument("--report-only", type=Path, default=None, metavar="JSON",
                   help="only rewrite the Markdown next to a JSON written by this script")
    p.add_argument("--sweep", action="store_true",
                   help="run the closed-loop sweep (bench/sweep.py: solver × rate × transport) instead; "
                        "arguments after -- go to bench.sweep")
    p.add_argument("--load", action="store_true",
                   help="run the load benchmark (bench/load.py: monitors on / off, realtime soak) instead; "
                        "arguments after -- go to bench.load")
    argv = list(sys.argv[1:] if argv is None else argv)
    shown = " ".join([p.prog, shlex.join(argv)]).strip()  # the command as run (recorded in the report)
    extra: list[str] = []
    if "--" in argv:
        k = argv.index("--")
        argv, extra = argv[:k], argv[k + 1:]
    args = p.parse_args(argv)
    if args.sweep and args.load:
        p.error("--sweep and --load are exclusive")
    require_number(p, "--problems", args.problems, zero_ok=True, note=" (0: all recorded problems)")
    require_number(p, "--duration", args.duration, unit="s")
    if args.sweep or args.load:
        if args.sweep:
            from bench import sweep as target
        else:
            from bench import load as target

        if args.problems is not None:
            p.error(f"--problems does not apply to --{'sweep' if args.sweep else 'load'}")
        sub_argv = (["--quick"] if args.quick else []) + \
            (["--duration", repr(args.duration)] if args.duration is not None else []) + \
            (["--out", str(args.out)] if args.out is not None else []) + \
            (["--report-only", str(args.report_only)] if args.report_only is not None else [])
        return target.main(sub_argv + extra)
    if args.report_only is not None:
        output = read_report_json(p, args.report_only)
        info = output.get("fingergait", {})
        md_path = args.report_only.with_suffix(".md")
        md_path.write_text(markdown(output, info.get("mode", "?"), info.get("command", "?")))
        print(f"bench.run: wrote {md_path}")
        return 0
    preset = QUICK if args.quick else FULL
    problems = preset["problems"] if args.problems is None else args.problems
    duration = preset["duration"] if args.duration is None else args.duration
    prefix = args.out or RESULTS / ("solvers-quick" if args.quick else "solvers")
    mode = "quick" if args.quick else "full"

    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "bench.json"
        cmd = [sys.executable, "-m", "pytest", str(BENCH / "test_bench_solvers.py"),
               "-q", "-p", "no:cacheprovider", "--benchmark-json", str(raw),
               "--bench-problems", str(problems), "--bench-duration", str(duration), *extra]
        t0 = time.perf_counter()
        with LoadSampler() as load:
            rc = subprocess.call(cmd, cwd=ROOT)
        wall = time.perf_counter() - t0
        if not raw.exists():
            print(f"bench.run: pytest wrote no JSON (exit {rc})", file=sys.stderr)
            return rc or 1
        output = json.loads(raw.read_text())
    output = strip_data(output)
    output["fingergait"] = {
        "mode": mode, "command": shown, "pytest": cmd[1:], "wall_s": wall,
        "problems_per_stream": problems or "all", "closed_loop_duration_s": duration,
        "machine": machine_info(), "load": load.summary(), "pytest_exit": rc,
    }
    output = _clean(output)
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    json_path = prefix.with_suffix(".json")
    md_path = prefix.with_suffix(".md")
    json_path.write_text(json.dumps(output, indent=1) + "\n")
    md_path.write_text(markdown(output, mode, shown))
    print(f"bench.run: wrote {json_path} and {md_path} ({wall:.0f} s, pytest exit {rc})")
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
