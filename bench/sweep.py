"""Closed-loop sweep (issue 6): solver × control rate × transport on the default task.

    .venv/bin/python -m bench.sweep            # 3 solvers × 4 rates × 3 transports, 8 s simulated each
    .venv/bin/python -m bench.sweep --quick    # piqp × {500, 1000 Hz} × 3 transports, 2 s each
    .venv/bin/python -m bench.run --sweep [--quick]     # the same through bench/run.py
    .venv/bin/python -m bench.sweep --solvers piqp --rates 500 2000 --transports realtime --duration 4

Every cell runs the default task (cylinder, gaits, seed 0) for ``duration`` simulated
seconds with ``control_dt = 1 / rate`` (a controller TOML ``control_dt = ...`` handed to
``--config``: there is no run option for the rate; the plant's physics step is 0.5 ms, so
the rate must divide 2000 Hz). Cells run one after the other (never two at once):

* **inproc**: :func:`stack.experiment.run_experiment` in this process, spec built by
  :func:`services.cli.build_spec` from the same run options as the services get.
* **lockstep** / **realtime**: a fresh ``fingergait controller`` and ``fingergait plant``
  pair per cell, on two free loopback ports. The services cannot change the control
  period at run time (it fixes the plant's tick count and is checked at the handshake),
  and the plant process ends after one run and writes its summary only then (a
  ``plant/reset`` discards the record of the current run), so a cell cannot reuse the
  processes of the previous one. What the services let a client drive is driven through
  their queryables: the controller starts first (listening on its own port, as for
  ``fingergait query config``), the sweep sets the cell's solver with
  ``controller/config?solver=NAME`` before the plant exists (it applies from the first
  run), checks it during the run with ``controller/config``, and follows the run with
  ``plant/info`` (tick, simulated time and the plant's wall clock in the reply header:
  the real-time factor; a run whose tick stops advancing is stopped). Children are
  started and stopped by PID through :class:`services.supervisor.Supervisor`; every wait
  is bounded.

Per cell: the summary's errors after settling, rotation, dropped, gaits; controller tick
compute p50/p99 (inproc: ``summary["tick_us"]``; services: ``transport.controller_compute_us``,
each command once); round trip p50/p99 (``transport.round_trip_us``); late ticks; the
real-time factor (simulated time / wall time of the control loop, start-up excluded).

Late ticks: realtime counts what the plant counted (no command within ``late_after`` =
0.85 control period of the tick's deadline). Lockstep and inproc have no deadline (the
plant waits), so the sweep counts the ticks that *would* have been late on the wall clock
with the same window: round trip (lockstep) or controller compute (inproc) longer than
0.85·control_dt. "Sustained" = fewer than 1 % late ticks by that measure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.run import read_report_json, require_number

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"

SOLVERS = ("proxsuite", "piqp", "exact")
RATES_HZ = (250, 500, 1000, 2000)
TRANSPORTS = ("inproc", "lockstep", "realtime")
#: Simulated seconds per cell (full sweep): at 500 Hz the first gait starts near 3 s.
DURATION_S = 8.0
QUICK = {"solvers": ("piqp",), "rates": (500, 1000), "transports": TRANSPORTS, "duration": 2.0}
#: Plant physics step [s] (``ExperimentSpec.physics_dt``): control_dt must be a multiple.
PHYSICS_DT = 0.0005
#: Fewer late ticks than this fraction = the rate is sustained.
SUSTAINED_LATE_FRACTION = 0.01
#: plant/info polling period during a service cell [s].
POLL_S = 0.2


class CellError(RuntimeError):
    """A cell did not complete (message says why)."""


def rate_error(rate_hz) -> str | None:
    """Why ``rate_hz`` cannot be a control rate (None: it can): it must be > 0 and make
    ``control_dt`` a whole number of physics steps."""
    if not rate_hz > 0:
        return f"rate {rate_hz} Hz: must be > 0"
    steps = 1.0 / (rate_hz * PHYSICS_DT)
    if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
        return (f"rate {rate_hz} Hz: control_dt must be a multiple of the {PHYSICS_DT * 1e3:g} ms physics "
                f"step (rates dividing {1 / PHYSICS_DT:g} Hz)")
    return None


@dataclass(frozen=True)
class Cell:
    solver: str
    rate_hz: int
    transport: str
    duration: float

    def __post_init__(self) -> None:
        if self.transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {TRANSPORTS}, got {self.transport!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        why = rate_error(self.rate_hz)
        if why:
            raise ValueError(why)
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be > 0 [s], got {self.duration}")

    @property
    def control_dt(self) -> float:
        return round(1.0 / (self.rate_hz * PHYSICS_DT)) * PHYSICS_DT

    @property
    def ticks(self) -> int:
        return int(round(self.duration / self.control_dt))

    @property
    def late_budget_s(self) -> float:
        from services.plant_service import LATE_AFTER_FRACTION

        return LATE_AFTER_FRACTION * self.control_dt

    @property
    def name(self) -> str:
        return f"{self.solver}-{self.rate_hz}hz-{self.transport}"


def grid(solvers=SOLVERS, rates=RATES_HZ, transports=TRANSPORTS, duration=DURATION_S) -> list[Cell]:
    """Cells in run order: transports innermost, so the three transports of one solver and
    rate run back to back (the VM drifts over minutes)."""
    return [Cell(s, int(r), t, float(duration)) for s in solvers for r in rates for t in transports]


def grid_mode(cells: list[Cell]) -> str:
    """What ``cells`` are, for the report's title: "full" (the default grid), "quick" (the
    ``--quick`` grid), else "custom: solvers × rates × transports, duration"."""
    def key(cs):
        return sorted((c.solver, c.rate_hz, c.transport, c.duration) for c in cs)

    if key(cells) == key(grid()):
        return "full"
    if key(cells) == key(grid(QUICK["solvers"], QUICK["rates"], QUICK["transports"], QUICK["duration"])):
        return "quick"
    solvers = sorted({c.solver for c in cells}, key=SOLVERS.index)
    rates = sorted({c.rate_hz for c in cells})
    transports = sorted({c.transport for c in cells}, key=TRANSPORTS.index)
    return (f"custom: {', '.join(solvers)} × {', '.join(map(str, rates))} Hz × {', '.join(transports)}, "
            f"{cells[0].duration:g} s")


# --------------------------------------------------------------------------- helpers
def write_config(path: Path, control_dt: float) -> Path:
    """Controller TOML setting only the control period (``--config``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# bench.sweep: control rate {1 / control_dt:g} Hz\ncontrol_dt = {control_dt!r}\n")
    return path


def run_options(cell: Cell, config: Path, solver: bool) -> list[str]:
    """Run options of the cell (the default task); ``solver``: also ``--solver``."""
    argv = ["--duration", repr(cell.duration), "--config", str(config)]
    return argv + (["--solver", cell.solver] if solver else [])


def build_spec(argv: list[str]):
    """The experiment spec the services build from the same run options."""
    from services.cli import build_spec as _build
    from services.options import add_run_options

    p = argparse.ArgumentParser()
    add_run_options(p)
    return _build(p.parse_args(argv))


def _pct(a: np.ndarray) -> dict:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _finite(v):
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _free_port() -> int:
    from services.demo import free_port

    return free_port()


def cpu_snapshot() -> tuple[float, float]:
    """(CPU seconds used by the whole machine, by this process and its reaped children)
    so far; the difference over a cell is what other processes used meanwhile."""
    import resource

    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
        busy = (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")  # minus idle, iowait
    except (OSError, ValueError, IndexError):
        busy = float("nan")
    own = sum(getattr(resource.getrusage(who), f) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
              for f in ("ru_utime", "ru_stime"))
    return busy, own


def _tail(path: Path, lines: int = 15) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(text[-lines:])


def record(cell: Cell, summary: dict, series: dict, *, rtf: float | None, wall_s: float) -> dict:
    """The cell's row (SI units except µs for times, as in the summaries)."""
    n = len(series["t"])
    budget = cell.late_budget_s
    tr = summary.get("transport")
    if tr is None:  # inproc: compute over the budget
        compute = summary["tick_us"]
        late = int(np.count_nonzero(np.asarray(series["tick_s"]) > budget))
        late_measure = "compute > 0.85·dt"
        rtt = None
        extra = {}
    else:
        compute = tr["controller_compute_us"]
        rtt = {k: _finite(tr["round_trip_us"][k]) for k in ("p50", "p99", "max")}
        if tr["mode"] == "realtime":
            late = int(tr["late_ticks"])
            late_measure = "plant (no command in 0.85·dt)"
        else:
            late = int(np.count_nonzero(np.nan_to_num(series["round_trip_s"], nan=np.inf) > budget))
            late_measure = "round trip > 0.85·dt"
        extra = {k: tr[k] for k in ("held_ticks", "safe_hold_ticks", "max_late_streak", "late_arrivals", "overruns",
                                    "slip_ms", "resends", "stale", "commands") if k in tr}
        extra["rejected"] = tr["rejected"]["total"]
        extra["transport_overhead_us"] = {k: _finite(v) for k, v in tr["transport_overhead_us"].items()}
        extra["loop_period_us"] = {k: _finite(v) for k, v in tr["loop_period_us"].items()}
    return {
        "solver": summary["solver"], "rate_hz": cell.rate_hz, "control_dt_s": cell.control_dt,
        "transport": cell.transport, "duration_s": cell.duration, "ticks": n, "status": "ok", "error": None,
        "completed": bool(summary.get("completed", True)) and n == cell.ticks,
        "dropped": bool(summary["dropped"]),
        "grasp_s": _finite(summary["grasp_s"]), "settle_s": _finite(summary["settle_s"]),
        "max_position_error_m": _finite(summary["max_position_error_m"]),
        "max_orientation_error_rad": _finite(summary["max_orientation_error_rad"]),
        "rotation_rad": _finite(summary["rotation_rad"]),
        "rotation_tracked_rad": _finite(summary["rotation_tracked_rad"]),
        "gait_count": summary["gait_count"],
        "lp_failures": summary["lp_failures"], "qp_failures": summary["qp_failures"],
        "tick_compute_us": {k: _finite(compute[k]) for k in ("p50", "p99", "max")},
        "round_trip_us": rtt,
        "late_budget_us": budget * 1e6, "late_measure": late_measure,
        "late_ticks": late, "late_pct": 100.0 * late / n if n else None,
        "real_time_factor": rtf, "cell_wall_s": wall_s,
        **extra,
    }


def failed(cell: Cell, error: str, wall_s: float) -> dict:
    return {"solver": cell.solver, "rate_hz": cell.rate_hz, "control_dt_s": cell.control_dt,
            "transport": cell.transport, "duration_s": cell.duration, "ticks": 0, "status": "failed",
            "error": error, "cell_wall_s": wall_s}


# --------------------------------------------------------------------------- inproc
def run_inproc(cell: Cell, workdir: Path) -> dict:
    """One in-process cell (``run_experiment``); the real-time factor over the loop."""
    import gc

    from stack.experiment import run_experiment

    t0 = time.monotonic()
    config = write_config(workdir / "controller.toml", cell.control_dt)
    spec = build_spec(run_options(cell, config, solver=True))
    first: list[float] = []
    last = [0.0, 0.0]

    def progress(t: float, rot: float, gaits: int) -> None:
        now = time.monotonic()
        if not first:
            first[:] = [t, now]
        last[:] = [t, now]

    gc.collect()
    result = run_experiment(spec, progress=progress)
    span = last[1] - first[1] if first else 0.0
    rtf = (last[0] - first[0]) / span if span > 0 else None
    return record(cell, result.summary, result.series, rtf=rtf, wall_s=time.monotonic() - t0)


# --------------------------------------------------------------------------- services
class SweepSupervisor:
    """:class:`services.supervisor.Supervisor` (start / wait / stop by PID), except how a
    child is started: the sweep has a zenoh session open, whose native threads
    ``threading`` does not count, so the Supervisor's ``preexec_fn`` (Python code between
    fork and exec) is not safe here. Children get the parent-death signal from
    ``setpriv --pdeathsig TERM`` instead when util-linux has it (else none: every child
    also ends on its own peer / command timeouts)."""

    def __init__(self) -> None:
        from services.supervisor import Supervisor

        self._sup = Supervisor()
        self.children = self._sup.children
        self._setpriv = shutil.which("setpriv") if sys.platform.startswith("linux") else None

    def start(self, name: str, argv: list[str], **popen_kwargs) -> subprocess.Popen:
        wrapped = [self._setpriv, "--pdeathsig", "TERM", "--", *argv] if self._setpriv else argv
        p = subprocess.Popen(wrapped, stdin=subprocess.DEVNULL, start_new_session=True, cwd=ROOT, **popen_kwargs)
        self.children[name] = p  # setpriv execs the child: p.pid is the service's pid
        return p

    def wait(self, first: str, timeout_after_first: float) -> dict:
        return self._sup.wait(first, timeout_after_first)

    def stop(self, grace: float = 5.0) -> None:
        self._sup.stop(grace)


def failure_report(msg: str, sup: SweepSupervisor, workdir: Path, names) -> str:
    """``msg`` followed by the state and log tail (``workdir/<name>.log``) of each child."""
    parts = [msg]
    for name in names:
        p = sup.children.get(name)
        state = "not started" if p is None else ("running" if p.poll() is None else f"exit {p.poll()}")
        parts.append(f"--- {name} ({state}) log tail:\n{_tail(workdir / f'{name}.log')}")
    return "\n".join(parts)


def _service_argv(role: str, cell: Cell, rig: str, opts: list[str], net: list[str], extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "services.cli", role, "--rig", rig, "--mode", cell.transport, *opts, *net, *extra]


def run_services(cell: Cell, workdir: Path, *, rig: str, cell_timeout: float | None = None,
                 stall_timeout: float = 30.0, peer_timeout: float = 60.0) -> dict:
    """One lockstep / realtime cell: a fresh controller + plant pair (see the module docstring)."""
    from stack import codec
    from stack.codec import CodecError, Kind

    from services.options import NetworkOptions
    from services.transport import Node, TransportError

    t0 = time.monotonic()
    if cell_timeout is None:
        cell_timeout = 120.0 + 15.0 * cell.duration
    deadline = t0 + cell_timeout
    workdir.mkdir(parents=True, exist_ok=True)
    config = write_config(workdir / "controller.toml", cell.control_dt)
    out = workdir / "out"
    opts = run_options(cell, config, solver=False)  # the solver is set through controller/config
    port_plant = _free_port()
    port_ctrl = _free_port()
    while port_ctrl == port_plant:
        port_ctrl = _free_port()
    ep_plant, ep_ctrl = f"tcp/127.0.0.1:{port_plant}", f"tcp/127.0.0.1:{port_ctrl}"
    logs = {name: open(workdir / f"{name}.log", "w") for name in ("controller", "plant")}
    sup = SweepSupervisor()
    node = None
    samples: list[tuple[int, float, float]] = []  # (tick, sim time, plant wall clock) of plant/info replies
    confirmed = None
    error = None

    def why(msg: str) -> str:
        return failure_report(msg, sup, workdir, ("controller", "plant"))

    try:
        ctrl = sup.start("controller", _service_argv(
            "controller", cell, rig, opts, ["--connect", ep_plant, "--listen", ep_ctrl],
            ["--peer-timeout", str(peer_timeout), "--idle-timeout", "30"]),
            stdout=logs["controller"], stderr=subprocess.STDOUT)
        node = Node(rig, f"sweep-{os.getpid()}", NetworkOptions(connect=(ep_ctrl, ep_plant)))
        keys = node.keys
        present = node.presence("controller")
        while not present.alive.wait(0.2):
            if ctrl.poll() is not None:
                raise CellError(why(f"the controller exited with {ctrl.poll()} before announcing itself"))
            if time.monotonic() > min(deadline, t0 + peer_timeout):
                raise CellError(why(f"no controller token within {peer_timeout:g} s"))
        reply = node.query(keys.controller_config, {"solver": cell.solver}, timeout=5.0)
        settings = codec.decode(reply, rig, Kind.INFO).info
        if settings.get("next_solver") != cell.solver or settings.get("control_dt") != cell.control_dt:
            raise CellError(why(f"controller/config?solver={cell.solver} answered {settings}"))
        plant = sup.start("plant", _service_argv(
            "plant", cell, rig, opts, ["--listen", ep_plant],
            ["--out", str(out), "--quiet", "--peer-timeout", str(peer_timeout)]),
            stdout=logs["plant"], stderr=subprocess.STDOUT)
        last_tick, last_change = -1, time.monotonic()
        while plant.poll() is None:
            now = time.monotonic()
            if ctrl.poll() not in (None, 0):
                raise CellError(why(f"the controller exited with {ctrl.poll()} during the run"))
            if now > deadline:
                raise CellError(why(f"cell timeout ({cell_timeout:g} s)"))
            if now - last_change > stall_timeout:
                raise CellError(why(f"the plant's tick stayed at {last_tick} for {stall_timeout:g} s"))
            try:
                msg = codec.decode(node.query(keys.plant_info, timeout=1.0), rig, Kind.INFO)
            except (TransportError, CodecError):
                msg = None  # not connected yet, or the plant is finishing
            if msg is not None:
                tick = int(msg.info.get("tick", 0))
                if tick != last_tick:
                    last_tick, last_change = tick, time.monotonic()
                if 0 < tick < cell.ticks and msg.info.get("epoch") == 0:
                    samples.append((tick, msg.header.sim_time, msg.header.wall_time))
            if confirmed is None:  # the controller's own word, whether or not plant/info answered
                try:
                    info = codec.decode(node.query(keys.controller_config, timeout=1.0), rig, Kind.INFO).info
                except (TransportError, CodecError):
                    info = {}
                if info.get("epoch", -1) >= 0 and info.get("last_tick", -1) > 0:  # its first run is ticking
                    confirmed = info.get("solver") == cell.solver and info.get("epoch") == 0
            time.sleep(POLL_S)
        codes = sup.wait("plant", timeout_after_first=10.0)
        if codes.get("plant") != 0:
            raise CellError(why(f"the plant exited with {codes.get('plant')}"))
        if codes.get("controller") != 0:
            error = f"the controller exited with {codes.get('controller')} after the run"
    finally:
        sup.stop(grace=5.0)
        if node is not None:
            node.close(2.0)
        for fh in logs.values():
            fh.close()
    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / "timeseries.npz") as z:
        series = {k: z[k] for k in ("t", "tick_s", "round_trip_s", "late")}
    rtf = None
    if len(samples) >= 2 and samples[-1][2] - samples[0][2] > 0.05:
        rtf = (samples[-1][1] - samples[0][1]) / (samples[-1][2] - samples[0][2])
    row = record(cell, summary, series, rtf=rtf, wall_s=time.monotonic() - t0)
    if summary.get("solver") != cell.solver:
        raise CellError(f"the run used solver {summary.get('solver')!r}, not {cell.solver!r}")
    row["solver_confirmed"] = confirmed
    row["rtf_samples"] = len(samples)
    row["pids"] = {name: p.pid for name, p in sup.children.items()}
    if error:
        row["error"] = error
    return row


# --------------------------------------------------------------------------- sweep
def run_cell(cell: Cell, workdir: Path, rig: str = "sweep", **kwargs) -> dict:
    """One cell; a failure becomes a ``status: failed`` row (the sweep goes on)."""
    t0 = time.monotonic()
    try:
        if cell.transport == "inproc":
            return run_inproc(cell, workdir)
        return run_services(cell, workdir, rig=rig, **kwargs)
    except (CellError, OSError, ValueError, KeyError, RuntimeError) as exc:
        return failed(cell, f"{type(exc).__name__}: {exc}", time.monotonic() - t0)


def sustained(rows: list[dict]) -> dict:
    """Highest rate with < 1 % late ticks, per transport and solver (``None``: no rate
    of the sweep), plus ``"any"`` (best solver) and whether the lower rates passed too."""
    out: dict = {}
    for transport in TRANSPORTS:
        per: dict = {}
        for solver in SOLVERS:
            cells = [r for r in rows if r["transport"] == transport and r["solver"] == solver]
            if not cells:
                continue
            ok = sorted(r["rate_hz"] for r in cells if r["status"] == "ok" and r.get("completed")
                        and r["late_pct"] is not None and r["late_pct"] < 100 * SUSTAINED_LATE_FRACTION)
            best = ok[-1] if ok else None
            below = [r["rate_hz"] for r in cells if best is not None and r["rate_hz"] < best]
            per[solver] = {"rate_hz": best, "monotonic": set(below) <= set(ok),
                           "not_dropped": best is not None and not any(
                               r["dropped"] for r in cells if r["rate_hz"] == best and r["status"] == "ok")}
        if per:
            rates = [v["rate_hz"] for v in per.values() if v["rate_hz"] is not None]
            per["any"] = {"rate_hz": max(rates) if rates else None}
            out[transport] = per
    return out


def run_sweep(cells: list[Cell], *, keep: Path | None = None, json_path: Path | None = None,
              header: dict | None = None, log=print, **kwargs) -> dict:
    """Run ``cells`` one after the other; the JSON (if given) is rewritten after each cell."""
    output = {**(header or {}), "cells": [], "complete": False}
    base = Path(keep) if keep is not None else Path(tempfile.mkdtemp(prefix="fingergait-sweep-"))
    tag = f"sw{os.getpid() % 100000}"
    try:
        for i, cell in enumerate(cells):
            load0 = os.getloadavg()[0]
            busy0, own0 = cpu_snapshot()
            t0 = time.monotonic()
            row = run_cell(cell, base / cell.name, rig=f"{tag}-{i}", **kwargs)
            busy1, own1 = cpu_snapshot()
            row["load_1min_before"] = load0
            # cores used on average by processes other than the sweep and its children
            other = ((busy1 - busy0) - (own1 - own0)) / max(time.monotonic() - t0, 1e-9)
            row["other_cpu_cores"] = max(0.0, other) if math.isfinite(other) else None
            output["cells"].append(row)
            log(_progress_line(i, len(cells), row))
            if json_path is not None:
                _write_json(json_path, output)
        output["complete"] = True
    finally:
        if keep is None:
            shutil.rmtree(base, ignore_errors=True)
    output["sustained"] = sustained(output["cells"])
    return output


def _progress_line(i: int, n: int, r: dict) -> str:
    head = f"[{i + 1}/{n}] {r['solver']:9s} {r['rate_hz']:4d} Hz {r['transport']:8s}"
    if r["status"] != "ok":
        return f"{head} FAILED ({r['cell_wall_s']:.0f} s): {r['error'].splitlines()[0]}"
    return (f"{head} late {r['late_ticks']} ({_f(r['late_pct'], '.2f')} %), tick p50/p99 "
            f"{_f(r['tick_compute_us']['p50'], '.0f')}/{_f(r['tick_compute_us']['p99'], '.0f')} µs, rtt p50 "
            f"{_f((r['round_trip_us'] or {}).get('p50'), '.0f')} µs, rtf {_f(r['real_time_factor'], '.2f')}, "
            f"rot {_f(r['rotation_rad'], '.2f')} rad, gaits {r['gait_count']}, dropped {r['dropped']}, "
            f"other CPU {_f(r.get('other_cpu_cores'), '.2f')} ({r['cell_wall_s']:.0f} s)")


def _write_json(path: Path, output: dict, default=None) -> None:
    """Write ``output`` atomically (tmp file, then rename); ``default`` as in ``json.dumps``."""
    from bench.run import _clean

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_clean(output), indent=1, default=default) + "\n")
    tmp.replace(path)


# --------------------------------------------------------------------------- Markdown
def _f(v, fmt: str = ".1f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, fmt)


def _mm(v) -> str:
    return _f(None if v is None else 1e3 * v, ".1f")


def _rate(v) -> str:
    return "none (≥ 1 % at every rate)" if v is None else f"{v} Hz"


def markdown(output: dict) -> str:
    m, load = output.get("machine", {}), output.get("load", {})
    rows = output["cells"]
    order_s = {s: i for i, s in enumerate(SOLVERS)}
    order_t = {t: i for i, t in enumerate(TRANSPORTS)}
    rows = sorted(rows, key=lambda r: (order_s.get(r["solver"], 9), r["rate_hz"], order_t.get(r["transport"], 9)))
    duration = rows[0]["duration_s"] if rows else None
    out = [
        f"# Closed-loop sweep: solver × control rate × transport ({output.get('mode', '?')})",
        "",
        f"Generated by `{output.get('command', '?')}` on {m.get('date')}"
        f"{'' if output.get('complete') else ' (INCOMPLETE: interrupted)'}. Default task (cylinder, "
        f"gaits, seed 0), {_f(duration, 'g')} s simulated per cell, cells run one after the other. "
        "Wall-clock figures from a shared VM: compare rows of one run.",
        "",
        "| | |",
        "|---|---|",
        f"| CPU | {m.get('cpu')} ({m.get('cores')} cores) |",
        f"| Python / platform | {m.get('python')} / {m.get('platform')} |",
        "| packages | " + ", ".join(f"{k} {v}" for k, v in m.get("versions", {}).items()
                                   if k != "pytest-benchmark") + " |",
    ]
    if load:
        out.append(f"| load average (1 min) | before {_f(load['before_1_5_15min'][0], '.2f')}, during "
                   f"{_f(load['during_1min_min'], '.2f')}–{_f(load['during_1min_max'], '.2f')} (mean "
                   f"{_f(load['during_1min_mean'], '.2f')}) |")
    out += [f"| wall time of the sweep | {_f(output.get('wall_s'), '.0f')} s |", ""]

    sus = output.get("sustained", {})
    out += ["## Highest rate sustained with < 1 % late ticks", "",
            "| transport | " + " | ".join(s for s in SOLVERS) + " | best |",
            "|---|" + "---|" * (len(SOLVERS) + 1)]
    notes = []
    for t in TRANSPORTS:
        if t not in sus:
            continue
        cells = []
        for s in SOLVERS:
            v = sus[t].get(s)
            if v is None:
                cells.append("not run")
                continue
            txt = _rate(v["rate_hz"])
            if v["rate_hz"] is not None and not v["monotonic"]:
                txt += " ¹"
                notes.append(f"¹ {t} / {s}: a lower rate had ≥ 1 % late ticks (noise of the VM).")
            if v["rate_hz"] is not None and not v["not_dropped"]:
                txt += " (dropped)"
            cells.append(txt)
        out.append(f"| {t} | " + " | ".join(cells) + f" | {_rate(sus[t]['any']['rate_hz'])} |")
    out.append("")
    out += notes + ([""] if notes else [])
    rates = sorted({r["rate_hz"] for r in rows})
    out += ["Late ticks [%] by rate (lowest – highest over the solvers run):", "",
            "| transport | " + " | ".join(f"{r} Hz" for r in rates) + " |", "|---|" + "---|" * len(rates)]
    for t in TRANSPORTS:
        cells = []
        for rate in rates:
            v = [r["late_pct"] for r in rows if r["transport"] == t and r["rate_hz"] == rate and r["status"] == "ok"]
            cells.append("—" if not v else _f(min(v), ".2f") if len(v) == 1 else
                         f"{_f(min(v), '.2f')} – {_f(max(v), '.2f')}")
        if any(c != "—" for c in cells):
            out.append(f"| {t} | " + " | ".join(cells) + " |")
    out.append("")
    out += [
        "Late ticks: **realtime**: counted by the plant (no command within 0.85 control period "
        "of the tick's deadline: the previous command or a safe hold was applied). "
        "**lockstep** and **inproc** have no deadline (the plant waits for every command), so "
        "the count is of ticks that would have been late on the wall clock with the same "
        "window: round trip (lockstep) or controller compute (inproc) > 0.85·control_dt "
        "(3400 / 1700 / 850 / 425 µs at 250 / 500 / 1000 / 2000 Hz). rtf: real-time factor = "
        "simulated / wall time of the control loop (start-up excluded; realtime is paced by "
        "the plant, < 1 only when the plant itself falls behind).",
        "",
        "## All cells",
        "",
        "Errors after settling (grasp + lift time + 0.5 s); rotation: object yaw at the end; "
        "tick: the controller's compute per tick (inproc: every tick; services: every command "
        "received); rtt: observation published → command received at the plant; other CPU: "
        "cores used on average by processes other than the sweep and its children during the "
        "cell (the machine has 2; > 0.2 means the cell competed with foreign load).",
        "",
        "| solver | rate | transport | max pos err mm | max ori err mrad | rotation rad | gaits | "
        "dropped | tick p50 / p99 µs | rtt p50 / p99 µs | late (n, %) | rtf | other CPU | wall s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    failures = []
    for r in rows:
        head = f"| {r['solver']} | {r['rate_hz']} Hz | {r['transport']} |"
        if r["status"] != "ok":
            out.append(head + " FAILED |" + " |" * 8 + f" {_f(r.get('other_cpu_cores'), '.2f')} | "
                       f"{_f(r.get('cell_wall_s'), '.0f')} |")
            failures.append(f"- {r['solver']} {r['rate_hz']} Hz {r['transport']}: "
                            f"{r['error'].splitlines()[0]}")
            continue
        tc, rt = r["tick_compute_us"], r["round_trip_us"] or {}
        late = f"{r['late_ticks']} ({_f(r['late_pct'], '.2f')} %)"
        if r["transport"] == "realtime":
            late += f"; held {r.get('held_ticks')}, safe {r.get('safe_hold_ticks')}"
        out.append(
            head + f" {_mm(r['max_position_error_m'])} | {_mm(r['max_orientation_error_rad'])} | "
            f"{_f(r['rotation_rad'], '.2f')} | {r['gait_count']} | {'yes' if r['dropped'] else 'no'} | "
            f"{_f(tc['p50'], '.0f')} / {_f(tc['p99'], '.0f')} | {_f(rt.get('p50'), '.0f')} / "
            f"{_f(rt.get('p99'), '.0f')} | {late} | {_f(r['real_time_factor'], '.2f')} | "
            f"{_f(r.get('other_cpu_cores'), '.2f')} | {_f(r['cell_wall_s'], '.0f')} |")
    out.append("")
    if failures:
        out += ["Failed cells:", "", *failures, ""]
    out += [
        "## How",
        "",
        "`bench/sweep.py` (see its docstring and `bench/README.md`). The rate is set with a "
        "controller TOML `control_dt = …` passed as `--config` (no run option sets it). "
        "inproc: `stack.experiment.run_experiment` in the sweep process. lockstep / realtime: "
        "a fresh `fingergait controller` + `fingergait plant` pair per cell (the services fix "
        "the control period at start and the plant writes its summary only at the end of its "
        "one run); the solver is set through `controller/config?solver=NAME` before the plant "
        "starts and checked during the run, progress and the real-time factor come from "
        "`plant/info`. Note that the controller is not rate-invariant: the gait LP's rate bound "
        "σ is per tick (joint acceleration ≤ σ/T_s), so faster rates plan faster finger "
        "motions and the gait count differs between rates.",
        "",
    ]
    return "\n".join(out)


# --------------------------------------------------------------------------- main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench.sweep", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true",
                   help=f"{len(QUICK['solvers'])} solver × {len(QUICK['rates'])} rates × "
                        f"{len(QUICK['transports'])} transports × {QUICK['duration']:g} s")
    p.add_argument("--solvers", nargs="+", choices=SOLVERS, default=None)
    p.add_argument("--rates", nargs="+", type=int, default=None, metavar="HZ")
    p.add_argument("--transports", nargs="+", choices=TRANSPORTS, default=None)
    p.add_argument("--duration", type=float, default=None, help=f"simulated s per cell (default {DURATION_S:g})")
    p.add_argument("--out", type=Path, default=None,
                   help="output prefix (default bench/results/sweep for the full sweep, sweep-quick for --quick, "
                        "sweep-custom when --solvers / --rates / --transports / --duration pick a subset)")
    p.add_argument("--keep-runs", type=Path, default=None, metavar="DIR",
                   help="keep each cell's output folder and service logs under DIR (default: a temporary folder)")
    p.add_argument("--cell-timeout", type=float, default=None,
                   help="longest wall time of one service cell [s] (default 120 + 15·duration)")
    p.add_argument("--report-only", type=Path, default=None, metavar="JSON",
                   help="only rewrite the Markdown next to a JSON written by this script")
    args = p.parse_args(argv)
    for rate in args.rates or ():
        why = rate_error(rate)
        if why:
            p.error(f"--rates must be > 0 [Hz], got {rate}" if rate <= 0 else f"--rates: {why}")
    require_number(p, "--duration", args.duration, unit="s")
    require_number(p, "--cell-timeout", args.cell_timeout, unit="s")
    if args.report_only is not None:
        output = read_report_json(p, args.report_only)
        md = args.report_only.with_suffix(".md")
        md.write_text(markdown(output))
        print(f"bench.sweep: wrote {md}")
        return 0
    preset = QUICK if args.quick else {"solvers": SOLVERS, "rates": RATES_HZ, "transports": TRANSPORTS,
                                       "duration": DURATION_S}
    try:
        cells = grid(args.solvers or preset["solvers"], args.rates or preset["rates"],
                     args.transports or preset["transports"],
                     preset["duration"] if args.duration is None else args.duration)
    except ValueError as exc:
        p.error(str(exc))
    # only the full preset replaces the committed results; a subset of it goes elsewhere
    custom = any(v is not None for v in (args.solvers, args.rates, args.transports, args.duration))
    prefix = Path(args.out or RESULTS / ("sweep-quick" if args.quick else "sweep-custom" if custom else "sweep"))
    json_path, md_path = prefix.with_suffix(".json"), prefix.with_suffix(".md")
    from bench.run import LoadSampler, machine_info
    from services.signals import Terminated, install

    shown = "python -m bench.sweep " + " ".join(sys.argv[1:] if argv is None else argv)
    header = {"mode": grid_mode(cells), "command": shown.strip(),
              "grid": {"solvers": sorted({c.solver for c in cells}, key=SOLVERS.index),
                       "rates_hz": sorted({c.rate_hz for c in cells}),
                       "transports": sorted({c.transport for c in cells}, key=TRANSPORTS.index),
                       "duration_s": cells[0].duration},
              "sustained_late_fraction": SUSTAINED_LATE_FRACTION, "machine": machine_info()}
    print(f"bench.sweep: {len(cells)} cells, {cells[0].duration:g} s simulated each", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    output = {**header, "cells": [], "complete": False}
    code = 0
    install()  # SIGTERM -> Terminated: the running cell's children are stopped in its finally
    load = LoadSampler()
    try:
        with load:
            output = run_sweep(cells, keep=args.keep_runs, json_path=json_path, header=header,
                               log=lambda s: print(s, file=sys.stderr, flush=True),
                               **({"cell_timeout": args.cell_timeout} if args.cell_timeout is not None else {}))
    except (KeyboardInterrupt, Terminated) as exc:
        print(f"bench.sweep: interrupted ({type(exc).__name__}); writing the partial report", file=sys.stderr)
        if json_path.exists():
            output = json.loads(json_path.read_text())
        output["sustained"] = sustained(output.get("cells", []))
        code = 130 if isinstance(exc, KeyboardInterrupt) else 143
    output["wall_s"] = time.monotonic() - t0
    output["load"] = load.summary()
    _write_json(json_path, output)
    md_path.write_text(markdown(json.loads(json_path.read_text())))
    n_failed = sum(r["status"] != "ok" for r in output["cells"])
    print(f"bench.sweep: wrote {json_path} and {md_path} ({output['wall_s']:.0f} s, {n_failed} failed cells)",
          file=sys.stderr)
    return code or (1 if n_failed else 0)


if __name__ == "__main__":
    raise SystemExit(main())
