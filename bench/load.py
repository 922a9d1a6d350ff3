"""Load benchmark (issue 8, "Reliability"): many monitors, and a long realtime soak.

    .venv/bin/python -m bench.load                  # 10 monitors × 20 s runs (2 reps each way) + 600 s soak
    .venv/bin/python -m bench.load --quick          # 2 monitors × 2 s (1 rep each way) + 5 s soak
    .venv/bin/python -m bench.run --load [--quick]  # the same through bench/run.py (fingergait bench --load)
    .venv/bin/python -m bench.load --no-soak --monitors 5 --reps 3
    .venv/bin/python -m bench.load --report-only bench/results/load.json

Every run is a fresh realtime ``fingergait plant`` + ``fingergait controller`` pair at
500 Hz (``control_dt = 0.002`` handed as a controller TOML through ``--config``) on the
default task (cylinder, gaits, seed 0), on free loopback ports, started and stopped by PID
through :class:`bench.sweep.SweepSupervisor` (the :class:`services.supervisor.Supervisor`
with ``setpriv --pdeathsig`` instead of ``preexec_fn``, as this process has a zenoh
session open). Every wait is bounded. Runs never overlap.

**(a) monitors on / off.** The same 20 s run without and with N monitors, alternating
(ABBA…: off, on, on, off for 2 repetitions) so both conditions see the same machine
state. The monitors are real ``fingergait monitor --json --rate 0`` processes (``--rate
0``: every telemetry sample is decoded *and* printed, so each JSON line is one message
received; the heaviest monitor the CLI offers), connected to the plant (whose telemetry
carries the controller's diagnostics) and to this process (only so that their liveliness
tokens are seen here). Start order: plant (listening), monitors, wait for every monitor's
token, then the controller: the plant's clock starts at the controller's first command,
so the monitors are subscribed before tick 0. Reported per run, from the plant's
``summary.json`` ``transport`` section: loop period, round trip, late / held / safe-hold
ticks, object dropped; per monitor: lines (= messages), distinct ticks, received rate
[Hz] over the plant's ticking time, latency (plant wall clock → monitor); CPU cores used
by plant, controller, monitors and by *other* processes (machine busy time from
``/proc/stat`` minus the ones of this benchmark), and the 1-minute load average.

**(b) soak.** One realtime run of ``--soak-seconds`` (600) simulated seconds, no
monitors. Every ``--sample-seconds`` (5): VmRSS (``/proc/<pid>/status``) and CPU time
(``/proc/<pid>/stat``) of plant and controller, ``plant/info`` and ``controller/config``
replies. Reported: RSS start / end / max and slope [MB/min] after the first minute, CPU
cores, late ticks per minute (from the recorded ``late`` series), longest late streak,
held / safe-hold ticks, and the "nothing lost" checks: commands answered by the
controller (its ``run ended: N commands sent`` log line; every ``controller/config``
snapshot must have ``answered == last_tick + 1``) == ticks == commands received by the
plant, no rejected / stale message, the recorded series has tick k for every k (t_k =
k·dt), and whether and when the object was lost (``dropped``, ``first_lost_s``).

Only the ticking part of a run is reported (start-up, the plant's writing of its output
and the parsing afterwards are not timed). The figures come from a shared 2-core VM:
compare the conditions of one invocation, and read the load / other-CPU columns.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from bench.run import read_report_json, require_number
from bench.sweep import _f, _finite, _pct, _write_json

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"

#: 500 Hz.
CONTROL_DT = 0.002
FULL = {"monitors": 10, "duration": 20.0, "reps": 2, "soak": 600.0, "sample": 5.0}
QUICK = {"monitors": 2, "duration": 2.0, "reps": 1, "soak": 5.0, "sample": 1.0}
#: Sampling period of the monitor runs [s] (plant/info, /proc).
RUN_SAMPLE_S = 1.0
#: Memory slope is fitted on samples after this much ticking time [s].
SLOPE_AFTER_S = 60.0
_CLK = os.sysconf("SC_CLK_TCK")
_ENDED = re.compile(r"run ended: (\d+) commands sent, (\d+) rejected, (\d+) stale, (\d+) duplicates")


class RunError(RuntimeError):
    """A run did not complete (the message says why)."""


# --------------------------------------------------------------------------- /proc
def proc_sample(pid: int) -> tuple[float, float] | None:
    """(VmRSS [MB], CPU time user + system [s]) of ``pid``, None when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / _CLK  # utime, stime (fields 14, 15)
    m = re.search(r"^VmRSS:\s+(\d+)\s+kB", status, re.M)
    return (int(m.group(1)) / 1024.0 if m else float("nan")), cpu


def machine_busy() -> float:
    """CPU seconds the whole machine spent busy so far (minus idle and iowait)."""
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return float("nan")
    return (sum(f) - f[3] - f[4]) / _CLK


def own_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


# --------------------------------------------------------------------------- small helpers
def _ports(n: int) -> list[int]:
    from services.demo import free_port

    out: list[int] = []
    while len(out) < n:
        p = free_port()
        if p not in out:
            out.append(p)
    return out


def hold_counters(tr: dict) -> dict:
    """The plant's late-tick counters as the summary names them (``held_ticks``,
    ``safe_hold_ticks``, ...: whatever integer field mentions hold / held / safe / release,
    except settings such as ``max_held_ticks``)."""
    return {k: v for k, v in tr.items() if isinstance(v, int) and not isinstance(v, bool)
            and not k.startswith("max_") and any(w in k for w in ("hold", "held", "safe", "release"))}


def safe_hold(tr: dict):
    """The safe-hold tick count (``safe_hold_ticks``, or the first counter naming "safe")."""
    if "safe_hold_ticks" in tr:
        return tr["safe_hold_ticks"]
    for k, v in hold_counters(tr).items():
        if "safe" in k:
            return v
    return None


def _slope_mb_min(ts: list[float], rss: list[float], after: float) -> tuple[float | None, str]:
    t, r = np.asarray(ts, float), np.asarray(rss, float)
    ok = np.isfinite(r)
    t, r = t[ok], r[ok]
    late = t >= t[0] + after if t.size else t.astype(bool)
    if late.sum() >= 3:
        t, r, window = t[late], r[late], f"after the first {after:g} s"
    else:
        window = "all samples (run shorter than the first-minute cut)"
    if t.size < 2 or t[-1] - t[0] <= 0:
        return None, window
    return float(np.polyfit(t, r, 1)[0] * 60.0), window


# --------------------------------------------------------------------------- one run
def _service(role: str, rig: str, opts: list[str], extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "services.cli", role, "--rig", rig, *opts, *extra]


def run_stack(workdir: Path, *, rig: str, duration: float, monitors: int = 0, sample_s: float = RUN_SAMPLE_S,
              monitor_rate: float = 0.0, peer_timeout: float = 60.0, stall_timeout: float = 30.0) -> dict:
    """One realtime plant + controller run (``duration`` simulated s) with ``monitors``
    monitors; returns the raw material of a row (see :func:`monitor_row`, :func:`soak_report`)."""
    from stack import codec
    from stack.codec import CodecError, Kind

    from bench.sweep import SweepSupervisor, failure_report, write_config
    from services.options import NetworkOptions
    from services.transport import Node, TransportError

    workdir.mkdir(parents=True, exist_ok=True)
    n_ticks = int(round(duration / CONTROL_DT))
    config = write_config(workdir / "controller.toml", CONTROL_DT)
    opts = ["--mode", "realtime", "--duration", repr(float(duration)), "--config", str(config)]
    p_plant, p_ctrl, p_bench = _ports(3)
    ep_plant, ep_ctrl, ep_bench = (f"tcp/127.0.0.1:{p}" for p in (p_plant, p_ctrl, p_bench))
    out = workdir / "out"
    files: list = []

    def logfile(name: str):
        fh = open(workdir / name, "w")
        files.append(fh)
        return fh

    sup = SweepSupervisor()
    node = None
    t_start = time.monotonic()
    finishing_timeout = 120.0 + 0.5 * duration  # the plant writes its output after the last tick
    deadline = t_start + 2 * peer_timeout + 1.5 * duration + finishing_timeout
    samples: list[dict] = []
    ctrl_snaps: list[dict] = []
    mon_procs: list = []

    def why(msg: str) -> str:
        return failure_report(msg, sup, workdir, ("plant", "controller"))

    try:
        node = Node(rig, f"load-{os.getpid()}", NetworkOptions(listen=(ep_bench,), connect=(ep_plant, ep_ctrl)))
        keys = node.keys
        plant = sup.start("plant", _service("plant", rig, opts, [
            "--listen", ep_plant, "--out", str(out), "--quiet", "--peer-timeout", str(peer_timeout)]),
            stdout=logfile("plant.log"), stderr=subprocess.STDOUT)
        present = node.presence("plant")
        while not present.alive.wait(0.2):
            if plant.poll() is not None:
                raise RunError(why(f"the plant exited with {plant.poll()} before announcing itself"))
            if time.monotonic() > t_start + peer_timeout:
                raise RunError(why(f"no plant token within {peer_timeout:g} s"))
        for i in range(monitors):
            mon_procs.append(sup.start(f"monitor{i}", _service("monitor", rig, [], [
                "--connect", ep_plant, "--connect", ep_bench, "--json", "--rate", repr(float(monitor_rate)),
                "--wait", str(2 * peer_timeout)]), stdout=logfile(f"monitor{i}.jsonl"),
                stderr=logfile(f"monitor{i}.log")))
        tokens = [node.presence(f"monitor-{p.pid}") for p in mon_procs]
        t_mon = time.monotonic()
        for p, tok in zip(mon_procs, tokens):
            while not tok.alive.wait(0.2):
                if p.poll() is not None:
                    raise RunError(why(f"monitor pid {p.pid} exited with {p.poll()} before subscribing"))
                if time.monotonic() > t_mon + peer_timeout:
                    raise RunError(why(f"monitor pid {p.pid}: no token within {peer_timeout:g} s"))
        ctrl = sup.start("controller", _service("controller", rig, opts, [
            "--connect", ep_plant, "--listen", ep_ctrl, "--peer-timeout", str(peer_timeout),
            "--idle-timeout", "30"]), stdout=logfile("controller.log"), stderr=subprocess.STDOUT)
        pids = {"plant": plant.pid, "controller": ctrl.pid, **{f"monitor{i}": p.pid for i, p in enumerate(mon_procs)}}
        last_tick, last_change = -1, time.monotonic()
        next_sample = time.monotonic()
        while plant.poll() is None:
            now = time.monotonic()
            if now > deadline:
                raise RunError(why(f"run timeout ({deadline - t_start:.0f} s)"))
            if ctrl.poll() not in (None, 0):
                raise RunError(why(f"the controller exited with {ctrl.poll()} during the run"))
            # the plant answers plant/info from its loop: a tick that stops advancing well before
            # the end is a stall; near the end the plant is writing its output (no answers)
            near_end = last_tick >= n_ticks - (2 * sample_s + 2.0) / CONTROL_DT
            if last_tick < 0 and now - t_start > 2 * peer_timeout:
                raise RunError(why(f"the plant did not start ticking within {2 * peer_timeout:g} s"))
            if last_tick >= 0 and not near_end and now - last_change > stall_timeout:
                raise RunError(why(f"the plant's tick stayed at {last_tick} for {stall_timeout:g} s"))
            if near_end and now - last_change > finishing_timeout:
                raise RunError(why(f"the plant did not exit within {finishing_timeout:g} s after tick {last_tick}"))
            if now < next_sample:
                time.sleep(min(0.05, next_sample - now))
                continue
            next_sample = now + sample_s
            s: dict = {"t": time.monotonic(), "busy": machine_busy(), "own": own_cpu(), "load1": os.getloadavg()[0],
                       "proc": {name: proc_sample(pid) for name, pid in pids.items()}, "tick": None}
            try:
                msg = codec.decode(node.query(keys.plant_info, timeout=1.0), rig, Kind.INFO)
                if msg.info.get("epoch") == 0:
                    s["tick"] = int(msg.info.get("tick", 0))
                    s["plant_transport"] = msg.info.get("transport")
            except (TransportError, CodecError):
                pass  # not up yet, or writing its output after the last tick
            try:
                info = codec.decode(node.query(keys.controller_config, timeout=1.0), rig, Kind.INFO).info
                ctrl_snaps.append({"t": s["t"], **{k: info.get(k) for k in (
                    "epoch", "last_tick", "answered", "rejected", "stale", "duplicates", "resyncs", "solver")}})
            except (TransportError, CodecError):
                pass
            samples.append(s)
            if s["tick"] is not None and s["tick"] != last_tick:
                last_tick, last_change = s["tick"], time.monotonic()
        if plant.poll() != 0:
            raise RunError(why(f"the plant exited with {plant.poll()}"))
        try:
            ctrl.wait(10.0)
        except subprocess.TimeoutExpired:
            pass
        ctrl_code = ctrl.poll()
        end_procs = {name: proc_sample(pid) for name, pid in pids.items() if name.startswith("monitor")}
    finally:
        sup.stop(grace=5.0)
        if node is not None:
            node.close(2.0)
        for fh in files:
            fh.close()
    mon_codes = [p.poll() for p in mon_procs]
    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / "timeseries.npz") as z:
        series = {k: z[k] for k in ("t", "late", "round_trip_s") if k in z.files}
    m = _ENDED.search((workdir / "controller.log").read_text(errors="replace"))
    ended = dict(zip(("answered", "rejected", "stale", "duplicates"), map(int, m.groups()))) if m else None
    return {"summary": summary, "series": series, "samples": samples, "controller_snapshots": ctrl_snaps,
            "controller_end": ended, "controller_exit": ctrl_code, "pids": pids, "n_ticks": n_ticks,
            "duration_s": duration, "sample_s": sample_s, "monitor_end_proc": end_procs, "monitor_exit": mon_codes,
            "monitor_files": [workdir / f"monitor{i}.jsonl" for i in range(monitors)],
            "run_wall_s": time.monotonic() - t_start}


def ticking_window(raw: dict) -> list[dict]:
    """The samples taken while the plant was ticking (0 < tick < n)."""
    return [s for s in raw["samples"] if s["tick"] is not None and 0 < s["tick"] < raw["n_ticks"]]


def cpu_usage(raw: dict) -> dict:
    """Cores used on average over the ticking window, per process, by all monitors, by
    this process and by every other process of the machine."""
    win = ticking_window(raw)
    if len(win) < 2:
        return {}
    a, b = win[0], win[-1]
    dt = b["t"] - a["t"]
    out: dict = {}
    ours = b["own"] - a["own"]
    for name in a["proc"]:
        pa, pb = a["proc"][name], b["proc"][name]
        if pa is not None and pb is not None:
            out[name] = (pb[1] - pa[1]) / dt
            ours += pb[1] - pa[1]
    mons = [v for k, v in out.items() if k.startswith("monitor")]
    res = {"plant": out.get("plant"), "controller": out.get("controller"),
           "monitors_total": sum(mons) if mons else 0.0, "monitor_max": max(mons) if mons else None,
           "bench": (b["own"] - a["own"]) / dt, "window_s": dt}
    other = ((b["busy"] - a["busy"]) - ours) / dt
    res["other"] = max(0.0, other) if math.isfinite(other) else None
    res["machine"] = (b["busy"] - a["busy"]) / dt if math.isfinite(b["busy"] - a["busy"]) else None
    return res


def load_during(raw: dict) -> dict:
    win = ticking_window(raw) or raw["samples"]
    loads = [s["load1"] for s in win]
    return {"first": loads[0] if loads else None, "last": loads[-1] if loads else None,
            "mean": float(np.mean(loads)) if loads else None, "max": max(loads) if loads else None}


def monitor_stats(raw: dict, n_ticks: int, ticking_s: float) -> list[dict]:
    """Per monitor: lines (= telemetry messages received with ``--rate 0``), distinct plant
    ticks, received rate over the plant's ticking time, latency."""
    out = []
    for i, path in enumerate(raw["monitor_files"]):
        lines, bad, ticks, lat = 0, 0, [], []
        with open(path, errors="replace") as fh:
            for text in fh:
                try:
                    v = json.loads(text)
                except ValueError:
                    bad += 1
                    continue
                lines += 1
                if v.get("source") == "plant" and v.get("epoch") == 0:
                    ticks.append(v["tick"])
                if v.get("latency_ms") is not None:
                    lat.append(v["latency_ms"])
        uniq = len(set(ticks))
        out.append({"monitor": i, "pid": raw["pids"].get(f"monitor{i}"), "exit": raw["monitor_exit"][i],
                    "lines": lines, "bad_lines": bad, "plant_ticks": uniq,
                    "first_tick": min(ticks) if ticks else None, "last_tick": max(ticks) if ticks else None,
                    "received_fraction": uniq / n_ticks if n_ticks else None,
                    "rate_hz": lines / ticking_s if ticking_s > 0 else None,
                    "latency_ms": _pct(lat)})
    return out


def _transport(summary: dict) -> dict:
    return summary.get("transport") or {}


def _ticking_s(raw: dict) -> float:
    """The plant's ticking wall time: n·dt on the realtime schedule plus re-anchoring slip."""
    tr = _transport(raw["summary"])
    return raw["n_ticks"] * CONTROL_DT + float(tr.get("slip_ms") or 0.0) / 1e3


def monitor_row(raw: dict, monitors: int, rep: int, order: int) -> dict:
    """A row of part (a)."""
    s, tr = raw["summary"], _transport(raw["summary"])
    n = len(raw["series"]["t"])
    late = int(tr.get("late_ticks", 0))
    mons = monitor_stats(raw, raw["n_ticks"], _ticking_s(raw))
    rates = [m["rate_hz"] for m in mons if m["rate_hz"] is not None]
    return {
        "status": "ok", "error": None, "monitors": monitors, "rep": rep, "order": order,
        "ticks": n, "completed": bool(s.get("completed", True)) and n == raw["n_ticks"],
        "loop_period_us": {k: _finite(v) for k, v in tr.get("loop_period_us", {}).items()},
        "round_trip_us": {k: _finite(v) for k, v in tr.get("round_trip_us", {}).items()},
        "late_ticks": late, "late_pct": 100.0 * late / n if n else None,
        "safe_hold_ticks": safe_hold(tr), "hold_counters": hold_counters(tr),
        "max_late_streak": tr.get("max_late_streak"), "overruns": tr.get("overruns"), "slip_ms": tr.get("slip_ms"),
        "late_arrivals": tr.get("late_arrivals"), "stale": tr.get("stale"),
        "rejected": (tr.get("rejected") or {}).get("total"), "commands": tr.get("commands"),
        "controller_joins": tr.get("controller_joins"), "nonfinite_ticks": tr.get("nonfinite_ticks"),
        "controller_end": raw["controller_end"],
        "plant_rate_hz": n / _ticking_s(raw) if n else None,
        "real_time_factor": raw["n_ticks"] * CONTROL_DT / _ticking_s(raw),
        "dropped": bool(s.get("dropped")), "first_lost_s": s.get("first_lost_s"),
        "load_1min": load_during(raw), "cpu_cores": cpu_usage(raw),
        "monitor_stats": mons,
        "monitor_rate_hz": {"min": min(rates) if rates else None, "max": max(rates) if rates else None,
                            "mean": float(np.mean(rates)) if rates else None},
        "monitors_all_received": all(m["plant_ticks"] > 0 for m in mons),
        "controller_exit": raw["controller_exit"], "run_wall_s": raw["run_wall_s"],
    }


# --------------------------------------------------------------------------- (a)
def schedule(reps: int) -> list[bool]:
    """Run order (True: with monitors): ABBA ABBA … so both conditions see the same drift."""
    out: list[bool] = []
    for r in range(reps):
        out += [False, True] if r % 2 == 0 else [True, False]
    return out


def run_monitors(base: Path, *, monitors: int, duration: float, reps: int, tag: str, log=print,
                 monitor_rate: float = 0.0) -> dict:
    rows = []
    done = {False: 0, True: 0}
    for i, with_mon in enumerate(schedule(reps)):
        n = monitors if with_mon else 0
        rep = done[with_mon]
        done[with_mon] += 1
        name = f"{'on' if with_mon else 'off'}{rep}"
        t0 = time.monotonic()
        try:
            raw = run_stack(base / name, rig=f"{tag}-m{i}", duration=duration, monitors=n,
                            monitor_rate=monitor_rate, sample_s=min(RUN_SAMPLE_S, max(0.1, duration / 10)))
            row = monitor_row(raw, n, rep, i)
        except (RunError, OSError, ValueError, KeyError, RuntimeError) as exc:
            row = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "monitors": n, "rep": rep,
                   "order": i, "run_wall_s": time.monotonic() - t0}
        rows.append(row)
        log(_progress(i, 2 * reps, row))
    return {"runs": rows, "conditions": conditions(rows, monitors)}


def _med(vals):
    vals = [v for v in vals if _finite(v) is not None]
    return float(np.median(vals)) if vals else None


#: (label, getter) of the aggregated metrics of part (a).
METRICS = (
    ("period_p50_us", lambda r: r["loop_period_us"].get("p50")),
    ("period_p99_us", lambda r: r["loop_period_us"].get("p99")),
    ("period_max_us", lambda r: r["loop_period_us"].get("max")),
    ("rtt_p50_us", lambda r: r["round_trip_us"].get("p50")),
    ("rtt_p99_us", lambda r: r["round_trip_us"].get("p99")),
    ("late_ticks", lambda r: r["late_ticks"]),
    ("late_pct", lambda r: r["late_pct"]),
    ("safe_hold_ticks", lambda r: r["safe_hold_ticks"]),
    ("load_1min_mean", lambda r: r["load_1min"]["mean"]),
    ("other_cpu_cores", lambda r: r["cpu_cores"].get("other")),
    ("plant_cpu_cores", lambda r: r["cpu_cores"].get("plant")),
    ("controller_cpu_cores", lambda r: r["cpu_cores"].get("controller")),
    ("monitors_cpu_cores", lambda r: r["cpu_cores"].get("monitors_total")),
)


def conditions(rows: list[dict], monitors: int) -> dict:
    """Median over the repetitions of each condition, and the ratio with / without."""
    out: dict = {}
    for label, n in (("without", 0), ("with", monitors)):
        ok = [r for r in rows if r["monitors"] == n and r["status"] == "ok"]
        agg = {"monitors": n, "runs": len(ok), "failed": sum(r["monitors"] == n and r["status"] != "ok" for r in rows),
               "dropped": [r["dropped"] for r in ok]}
        for key, get in METRICS:
            vals = [get(r) for r in ok]
            agg[key] = _med(vals)
            agg[key + "_all"] = vals
        out[label] = agg
    ratio = {}
    for key in ("period_p50_us", "period_p99_us", "period_max_us", "rtt_p50_us", "rtt_p99_us", "late_pct"):
        a, b = out["with"][key], out["without"][key]
        ratio[key] = a / b if a is not None and b else None
    out["ratio_with_over_without"] = ratio
    return out


def _progress(i: int, n: int, r: dict) -> str:
    head = f"[{i + 1}/{n}] {r['monitors']:2d} monitors rep {r['rep']}"
    if r["status"] != "ok":
        return f"{head} FAILED ({r['run_wall_s']:.0f} s): {r['error'].splitlines()[0]}"
    per, rt = r["loop_period_us"], r["round_trip_us"]
    return (f"{head}: period p50/p99/max {_f(per.get('p50'), '.0f')}/{_f(per.get('p99'), '.0f')}/"
            f"{_f(per.get('max'), '.0f')} µs, rtt p50/p99 {_f(rt.get('p50'), '.0f')}/{_f(rt.get('p99'), '.0f')} µs, "
            f"late {r['late_ticks']} ({_f(r['late_pct'], '.2f')} %), safe hold {r['safe_hold_ticks']}, "
            f"monitor rate {_f(r['monitor_rate_hz']['min'], '.0f')}–{_f(r['monitor_rate_hz']['max'], '.0f')} Hz, "
            f"other CPU {_f(r['cpu_cores'].get('other'), '.2f')}, load {_f(r['load_1min']['mean'], '.2f')}")


# --------------------------------------------------------------------------- (b)
def soak_report(raw: dict) -> dict:
    s, tr, series = raw["summary"], _transport(raw["summary"]), raw["series"]
    n_expected = raw["n_ticks"]
    t = np.asarray(series["t"], float)
    n = len(t)
    win = ticking_window(raw)
    t0 = win[0]["t"] if win else (raw["samples"][0]["t"] if raw["samples"] else 0.0)
    memory, cpu, trace = {}, {}, {}
    for name in ("plant", "controller"):
        pts = [(x["t"] - t0, *x["proc"][name]) for x in win if x["proc"].get(name) is not None]
        if not pts:
            memory[name] = None
            continue
        ts, rss, cs = map(list, zip(*pts))
        slope, window = _slope_mb_min(ts, rss, SLOPE_AFTER_S)
        memory[name] = {"start_mb": rss[0], "end_mb": rss[-1], "max_mb": max(rss), "growth_mb": rss[-1] - rss[0],
                        "slope_mb_per_min": slope, "slope_window": window, "samples": len(rss)}
        cores = np.diff(cs) / np.diff(ts) if len(ts) >= 2 else np.array([])
        cpu[name] = {"mean_cores": float((cs[-1] - cs[0]) / (ts[-1] - ts[0])) if len(ts) >= 2 else None,
                     "max_cores_per_sample": float(cores.max()) if cores.size else None}
        trace[name] = [[round(a, 2), round(b, 2), round(c, 3)] for a, b, c in zip(ts, rss, cs)]
    late = np.asarray(series.get("late", np.zeros(n, bool)), bool)
    minute = (np.floor(t / 60.0)).astype(int) if n else np.zeros(0, int)
    per_min = np.bincount(minute, weights=late.astype(float), minlength=int(minute.max()) + 1 if n else 0) if n \
        else np.zeros(0)
    ticks_min = np.bincount(minute, minlength=per_min.size) if n else np.zeros(0)
    k = np.arange(n)
    t_err = float(np.max(np.abs(t - t[0] - k * CONTROL_DT))) if n else None
    steps = np.diff(t)
    snaps = [x for x in raw["controller_snapshots"] if x.get("epoch") == 0 and x.get("last_tick") is not None
             and x.get("answered") is not None]
    # observations the controller never saw up to a snapshot: ticks so far minus answered,
    # skipped (stale: it answers the newest of a queued batch) and duplicates
    unseen = [x["last_tick"] + 1 - x["answered"] - (x.get("stale") or 0) - (x.get("duplicates") or 0) for x in snaps]
    ended = raw["controller_end"] or {}
    rejected_plant = (tr.get("rejected") or {}).get("total")
    answered = ended.get("answered")
    skipped = ended.get("stale", 0) + ended.get("duplicates", 0) if ended else None
    lost = {
        "ticks_expected": n_expected, "ticks_recorded": n,
        "controller_answered": answered,
        "controller_answered_source": "controller log 'run ended: N commands sent'" if ended else None,
        "controller_skipped_stale": skipped,
        "unanswered_at_end": n_expected - answered - skipped if ended else None,
        "commands_not_received": answered - tr["commands"] if ended and tr.get("commands") is not None else None,
        "controller_snapshots": len(snaps),
        # an observation lost in transit stays unseen in every later snapshot; queued ones
        # (in flight at the snapshot) do not: no loss before the last snapshot with 0 unseen
        "unseen_at_snapshots": {"max": max(unseen) if unseen else None, "last": unseen[-1] if unseen else None,
                                "zero": sum(u == 0 for u in unseen)},
        "verified_up_to_tick": max((x["last_tick"] for x, u in zip(snaps, unseen) if u == 0), default=None),
        "unseen_trace_tick_n": [[x["last_tick"], u] for x, u in zip(snaps, unseen)],
        "lost_in_transit_at_most": n_expected - answered - skipped if ended else None,
        "controller_last_snapshot": snaps[-1] if snaps else None,
        "controller_rejected": ended.get("rejected"), "controller_stale": ended.get("stale"),
        "controller_duplicates": ended.get("duplicates"),
        "plant_commands_received": tr.get("commands"), "plant_rejected": rejected_plant,
        "controller_joins": tr.get("controller_joins"), "nonfinite_ticks": tr.get("nonfinite_ticks"),
        "plant_stale": tr.get("stale"), "late_arrivals": tr.get("late_arrivals"),
        "series_finite_t": bool(np.isfinite(t).all()),
        "series_max_t_error_s": t_err,
        "series_step_min_s": float(steps.min()) if steps.size else None,
        "series_step_max_s": float(steps.max()) if steps.size else None,
    }
    lost["no_gaps"] = bool(n == n_expected and lost["series_finite_t"] and t_err is not None and t_err < 1e-6)
    lost["answered_equals_ticks"] = answered == n_expected if answered is not None else None
    lost["received_equals_ticks"] = tr.get("commands") == n_expected if tr.get("commands") is not None else None
    lost["no_rejected"] = (rejected_plant == 0 and ended.get("rejected", 0) == 0) if rejected_plant is not None \
        else None
    # strict: every tick's observation answered and every answer received, nothing rejected
    lost["nothing_lost"] = bool(lost["no_gaps"] and lost["answered_equals_ticks"] and lost["received_equals_ticks"]
                                and lost["no_rejected"])
    # what realtime allows by design: observations skipped as stale (the controller answers
    # the newest of a queued batch) and the end of the run: messages are delivered in order,
    # so what the end cuts off (observations still queued when the end-of-run event came,
    # answers arriving after the plant's last window) belongs to the trailing late ticks
    trailing = int(np.argmin(late[::-1])) if n and not late.all() else n
    lost["trailing_late_ticks"] = trailing
    lost["nothing_lost_but_skips_and_end"] = bool(
        lost["no_gaps"] and lost["no_rejected"] and lost["unanswered_at_end"] is not None
        and lost["commands_not_received"] is not None
        and 0 <= lost["unanswered_at_end"] <= trailing and 0 <= lost["commands_not_received"] <= trailing)
    late_n = int(tr.get("late_ticks", 0))
    return {
        "status": "ok", "error": None, "duration_s": raw["duration_s"], "ticks": n,
        "completed": bool(s.get("completed", True)) and n == n_expected,
        "sample_period_s": (win[1]["t"] - win[0]["t"]) if len(win) >= 2 else None, "samples": len(win),
        "memory": memory, "cpu": cpu,
        "late_ticks": late_n, "late_pct": 100.0 * late_n / n if n else None,
        "late_per_minute": [int(x) for x in per_min], "ticks_per_minute": [int(x) for x in ticks_min],
        "max_late_streak": tr.get("max_late_streak"), "max_command_age": tr.get("max_command_age"),
        "safe_hold_ticks": safe_hold(tr), "hold_counters": hold_counters(tr),
        "overruns": tr.get("overruns"), "slip_ms": tr.get("slip_ms"),
        "real_time_factor": raw["n_ticks"] * CONTROL_DT / _ticking_s(raw),
        "safe_hold_episodes": (tr.get("safe_holds") or [])[:20],
        "controller_joins": tr.get("controller_joins"), "nonfinite_ticks": tr.get("nonfinite_ticks"),
        "loop_period_us": {k: _finite(v) for k, v in tr.get("loop_period_us", {}).items()},
        "round_trip_us": {k: _finite(v) for k, v in tr.get("round_trip_us", {}).items()},
        "lost": lost,
        "dropped": bool(s.get("dropped")), "first_lost_s": s.get("first_lost_s"),
        "tracking_lost_s": s.get("tracking_lost_s"), "rotation_rad": _finite(s.get("rotation_rad")),
        "rotation_tracked_rad": _finite(s.get("rotation_tracked_rad")), "gait_count": s.get("gait_count"),
        "time_in_mode_s": s.get("time_in_mode_s"),
        "load_1min": load_during(raw), "cpu_cores": cpu_usage(raw),
        "controller_exit": raw["controller_exit"], "run_wall_s": raw["run_wall_s"],
        "trace_t_rss_mb_cpu_s": trace,
    }


def run_soak(base: Path, *, duration: float, sample_s: float, tag: str, log=print) -> dict:
    t0 = time.monotonic()
    log(f"soak: {duration:g} s realtime, sampling every {sample_s:g} s")
    try:
        raw = run_stack(base / "soak", rig=f"{tag}-soak", duration=duration, sample_s=sample_s)
        rep = soak_report(raw)
    except (RunError, OSError, ValueError, KeyError, RuntimeError) as exc:
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "duration_s": duration,
                "run_wall_s": time.monotonic() - t0}
    m = rep["memory"].get("plant") or {}
    log(f"soak: late {rep['late_ticks']} ({_f(rep['late_pct'], '.3f')} %), max streak {rep['max_late_streak']}, "
        f"safe hold {rep['safe_hold_ticks']}, plant RSS {_f(m.get('start_mb'))}→{_f(m.get('end_mb'))} MB "
        f"(slope {_f(m.get('slope_mb_per_min'), '.2f')} MB/min), nothing lost {rep['lost']['nothing_lost']}, "
        f"dropped {rep['dropped']} (first lost {rep['first_lost_s']})")
    return rep


# --------------------------------------------------------------------------- Markdown
def _every(items: list, step: float) -> list:
    """About every ``step``-th item, and the last one."""
    k = max(1, int(round(step)))
    out = items[::k]
    return out + ([items[-1]] if items and out[-1] is not items[-1] else [])


def _yn(v) -> str:
    return "—" if v is None else ("yes" if v else "**no**")


def markdown(output: dict) -> str:
    m, load, st = output.get("machine", {}), output.get("load", {}), output.get("settings", {})
    mon = output.get("monitors") or {}
    soak = output.get("soak")
    out = [
        f"# Load benchmark: monitors on / off, realtime soak ({output.get('mode', '?')})",
        "",
        f"Generated by `{output.get('command', '?')}` on {m.get('date')}"
        f"{'' if output.get('complete') else ' (INCOMPLETE: interrupted)'}. Realtime plant + controller at "
        f"{1 / CONTROL_DT:g} Hz on loopback, default task (cylinder, gaits, seed 0). Runs one after the other, "
        "never two at once. Shared 2-core VM: other processes (test suites of other sessions) ran meanwhile; "
        "read the load and *other CPU* columns, compare conditions of this run only.",
        "",
        "| | |",
        "|---|---|",
        f"| CPU | {m.get('cpu')} ({m.get('cores')} cores) |",
        f"| Python / platform | {m.get('python')} / {m.get('platform')} |",
        "| packages | " + ", ".join(f"{k} {v}" for k, v in m.get("versions", {}).items()
                                   if k != "pytest-benchmark") + " |",
    ]
    if load:
        out.append(f"| load average (1 / 5 / 15 min) | before " + " / ".join(_f(x, ".2f") for x in
                                                                      load["before_1_5_15min"])
                   + ", after " + " / ".join(_f(x, ".2f") for x in load["after_1_5_15min"])
                   + f"; 1 min during {_f(load['during_1min_min'], '.2f')}–{_f(load['during_1min_max'], '.2f')} "
                   f"(mean {_f(load['during_1min_mean'], '.2f')}) |")
    out += [f"| wall time | {_f(output.get('wall_s'), '.0f')} s |", ""]

    if mon:
        runs = mon.get("runs", [])
        cond = mon.get("conditions", {})
        n_mon = st.get("monitors")
        out += [
            f"## (a) {n_mon} monitors vs none",
            "",
            f"{st.get('duration_s'):g} s simulated per run ({int(round(st.get('duration_s', 0) / CONTROL_DT))} "
            f"ticks), {st.get('reps')} repetitions per condition, order {' '.join(st.get('order', []))}. "
            f"Monitors: {st.get('monitor_kind')}, connected to the plant. Figures from the plant's summary "
            "(`transport`): period = wall time between the ends of two ticks; round trip = observation published → "
            "command received; late = no command within 0.85 period of the deadline (then held command or safe "
            "hold). rtf = n·dt / ticking wall time (< 1: the plant itself fell more than a period behind and "
            "re-anchored its schedule). CPU in cores (of 2) over the ticking window; *other* = the machine's busy "
            "time minus this benchmark's processes.",
            "",
            "| # | monitors | period p50 / p99 / max µs | rtt p50 / p99 µs | late (n, %) | held / safe hold | "
            "max streak | rtf | dropped | monitor rate Hz (min–max) | CPU plant / ctrl / monitors / other | "
            "load 1 min |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in runs:
            head = f"| {r['order'] + 1} | {r['monitors']} |"
            if r["status"] != "ok":
                out.append(head + f" FAILED: {r['error'].splitlines()[0][:120]} |" + " |" * 9)
                continue
            p, rt, c = r["loop_period_us"], r["round_trip_us"], r["cpu_cores"]
            held = r["hold_counters"].get("held_ticks")
            mr = r["monitor_rate_hz"]
            out.append(
                head + f" {_f(p.get('p50'), '.0f')} / {_f(p.get('p99'), '.0f')} / {_f(p.get('max'), '.0f')} | "
                f"{_f(rt.get('p50'), '.0f')} / {_f(rt.get('p99'), '.0f')} | {r['late_ticks']} "
                f"({_f(r['late_pct'], '.2f')} %) | {held if held is not None else '—'} / "
                f"{_f(r['safe_hold_ticks'], 'd') if r['safe_hold_ticks'] is not None else '—'} | "
                f"{r['max_late_streak']} | {_f(r.get('real_time_factor'), '.2f')} | "
                f"{'yes' if r['dropped'] else 'no'} | "
                + (f"{_f(mr['min'], '.0f')}–{_f(mr['max'], '.0f')} | " if r["monitors"] else "— | ")
                + f"{_f(c.get('plant'), '.2f')} / {_f(c.get('controller'), '.2f')} / "
                f"{_f(c.get('monitors_total'), '.2f')} / {_f(c.get('other'), '.2f')} | "
                f"{_f(r['load_1min']['mean'], '.2f')} |")
        out += ["", "Median over the repetitions, and the ratio with / without monitors:", "",
                "| condition | runs | period p50 / p99 / max µs | rtt p50 / p99 µs | late % | safe hold | "
                "other CPU | load 1 min |", "|---|---|---|---|---|---|---|---|"]
        for label in ("without", "with"):
            a = cond.get(label)
            if not a:
                continue
            failed = f" ({a['failed']} failed)" if a["failed"] else ""
            out.append(f"| {label} ({a['monitors']}) | {a['runs']}{failed} | "
                       f"{_f(a['period_p50_us'], '.0f')} / {_f(a['period_p99_us'], '.0f')} / "
                       f"{_f(a['period_max_us'], '.0f')} | {_f(a['rtt_p50_us'], '.0f')} / "
                       f"{_f(a['rtt_p99_us'], '.0f')} | "
                       f"{_f(a['late_pct'], '.2f')} | {_f(a['safe_hold_ticks'], '.0f')} | "
                       f"{_f(a['other_cpu_cores'], '.2f')} | {_f(a['load_1min_mean'], '.2f')} |")
        ratio = cond.get("ratio_with_over_without", {})
        out.append("| **ratio with / without** | | " + " / ".join(_f(ratio.get(k), '.2f') for k in (
            "period_p50_us", "period_p99_us", "period_max_us")) + " | " + " / ".join(
            _f(ratio.get(k), '.2f') for k in ("rtt_p50_us", "rtt_p99_us")) + f" | {_f(ratio.get('late_pct'), '.2f')} |"
            " | | |")
        out.append("")
        mon_rows = [r for r in runs if r["status"] == "ok" and r["monitors"]]
        if mon_rows:
            out += ["Per monitor (runs with monitors): lines = telemetry messages decoded and printed; ticks = "
                    "distinct plant ticks; rate over the plant's ticking time (the plant publishes "
                    f"{1 / CONTROL_DT:g} Hz); latency = plant wall clock at publish → monitor.", "",
                    "| run | monitor | lines | ticks (of n) | first / last tick | rate Hz | "
                    "latency p50 / p99 / max ms |",
                    "|---|---|---|---|---|---|---|"]
            for r in mon_rows:
                for ms in r["monitor_stats"]:
                    lat = ms["latency_ms"]
                    out.append(f"| {r['order'] + 1} | {ms['monitor']} | {ms['lines']} | {ms['plant_ticks']} "
                               f"({_f(100 * ms['received_fraction'], '.1f')} %) | {ms['first_tick']} / "
                               f"{ms['last_tick']} | {_f(ms['rate_hz'], '.0f')} | {_f(lat['p50'], '.2f')} / "
                               f"{_f(lat['p99'], '.2f')} / {_f(lat['max'], '.1f')} |")
            out.append("")
    if soak:
        out += [f"## (b) Soak: {_f(soak.get('duration_s'), 'g')} s realtime", ""]
        if soak["status"] != "ok":
            out += [f"FAILED: {soak['error']}", ""]
        else:
            lost = soak["lost"]
            p, rt = soak["loop_period_us"], soak["round_trip_us"]
            out += [
                f"One run, {soak['ticks']} ticks, no monitors; /proc sampled every "
                f"{_f(soak['sample_period_s'], '.1f')} s ({soak['samples']} samples while ticking). Slope: "
                "least-squares fit of RSS over time, " + next(iter(v["slope_window"] for v in soak["memory"].values()
                                                                 if v), "—") + ".",
                "",
                "| process | RSS start / end / max MB | growth MB | slope MB/min | CPU mean cores (max per sample) |",
                "|---|---|---|---|---|",
            ]
            for name in ("plant", "controller"):
                mm, cc = soak["memory"].get(name), soak["cpu"].get(name) or {}
                if not mm:
                    out.append(f"| {name} | — | — | — | — |")
                    continue
                out.append(f"| {name} | {_f(mm['start_mb'])} / {_f(mm['end_mb'])} / {_f(mm['max_mb'])} | "
                           f"{_f(mm['growth_mb'], '+.1f')} | {_f(mm['slope_mb_per_min'], '+.2f')} | "
                           f"{_f(cc.get('mean_cores'), '.2f')} ({_f(cc.get('max_cores_per_sample'), '.2f')}) |")
            c = soak["cpu_cores"]
            out += [
                "",
                "| | |",
                "|---|---|",
                f"| loop period p50 / p99 / max | {_f(p.get('p50'), '.0f')} / {_f(p.get('p99'), '.0f')} / "
                f"{_f(p.get('max'), '.0f')} µs |",
                f"| round trip p50 / p99 / max | {_f(rt.get('p50'), '.0f')} / {_f(rt.get('p99'), '.0f')} / "
                f"{_f(rt.get('max'), '.0f')} µs |",
                f"| late ticks | {soak['late_ticks']} ({_f(soak['late_pct'], '.3f')} %) |",
                f"| late ticks per minute | {', '.join(str(x) for x in soak['late_per_minute'])} |",
                f"| max late streak / max command age | {soak['max_late_streak']} / {soak['max_command_age']} ticks |",
                "| hold counters | " + ", ".join(f"{k} {v}" for k, v in soak["hold_counters"].items()) + " |",
                f"| overruns (re-anchored) / slip / real-time factor | {soak['overruns']} / "
                f"{_f(soak['slip_ms'], '.1f')} ms / {_f(soak.get('real_time_factor'), '.3f')} |",
                f"| safe-hold episodes (first ones: from tick, ticks) | "
                + (", ".join(f"{e.get('from_tick')} ({e.get('ticks')})"
                             for e in soak.get("safe_hold_episodes", [])[:10])
                   or "none") + " |",
                f"| other CPU / load 1 min (mean, max) | {_f(c.get('other'), '.2f')} cores / "
                f"{_f(soak['load_1min']['mean'], '.2f')}, {_f(soak['load_1min']['max'], '.2f')} |",
                "",
                "Nothing lost:",
                "",
                "| check | value | ok |",
                "|---|---|---|",
                f"| ticks recorded / expected | {lost['ticks_recorded']} / {lost['ticks_expected']} | "
                f"{_yn(lost['ticks_recorded'] == lost['ticks_expected'])} |",
                f"| series: tick k at t = k·dt for every k (max error) | {_f(lost['series_max_t_error_s'], '.1e')} s, "
                f"step {_f(lost['series_step_min_s'], '.6f')}–{_f(lost['series_step_max_s'], '.6f')} s | "
                f"{_yn(lost['no_gaps'])} |",
                f"| commands answered by the controller ({lost['controller_answered_source'] or 'not found'}) "
                f"+ observations skipped as stale + unanswered at the end = ticks | {lost['controller_answered']} + "
                f"{lost['controller_skipped_stale']} + {lost['unanswered_at_end']} = {lost['ticks_expected']} | "
                f"{_yn(lost['answered_equals_ticks'])} (answered = ticks) |",
                f"| commands received by the plant (incl. {lost['late_arrivals']} after their deadline); "
                f"answered but not received | {lost['plant_commands_received']}; {lost['commands_not_received']} | "
                f"{_yn(lost['received_equals_ticks'])} (received = ticks) |",
                f"| observations lost in transit: none up to tick (last of {lost['controller_snapshots']} "
                f"controller/config snapshots with tick + 1 − answered − stale − duplicates = 0; "
                f"{lost['unseen_at_snapshots']['zero']} such); at most over the run | "
                f"{lost['verified_up_to_tick']} of {lost['ticks_expected']}; ≤ {lost['lost_in_transit_at_most']} | "
                f"{_yn(lost['verified_up_to_tick'] is not None)} |",
                *([f"| observations never seen, at snapshots about every minute (tick: n) | " + ", ".join(
                    f"{t}: {u}" for t, u in _every(lost["unseen_trace_tick_n"],
                                                   60.0 / (soak["sample_period_s"] or 5.0))) + " | |"]
                  if lost.get("unseen_trace_tick_n") else []),
                f"| rejected (plant / controller), stale (plant / controller), duplicates | "
                f"{lost['plant_rejected']} / {lost['controller_rejected']}, {lost['plant_stale']} / "
                f"{lost['controller_stale']}, {lost['controller_duplicates']} | {_yn(lost['no_rejected'])} |",
                f"| controller joins / non-finite ticks | {lost.get('controller_joins')} / "
                f"{lost.get('nonfinite_ticks')} | |",
                f"| **nothing lost** (strict: every observation answered, every answer received) | | "
                f"{_yn(lost['nothing_lost'])} |",
                f"| **nothing lost except realtime skips and the end of the run** (no gap, nothing rejected; "
                f"unanswered at the end and answered-not-received each ≤ the {lost['trailing_late_ticks']} late "
                f"ticks the run ended with: in-order delivery puts what the end cuts off there) | | "
                f"{_yn(lost['nothing_lost_but_skips_and_end'])} |",
                "",
                "Accounting: in realtime the controller answers the newest of the observations queued since its "
                "last answer; the older ones count as *stale* (skipped by design). An observation it never saw "
                "(ticks − answered − stale − duplicates) was dropped on the way (DROP congestion control) or by "
                "the controller's bounded inbox during a stall (64 samples; when full the oldest is dropped, "
                "a count the controller does not report); an "
                "answer the plant never counted was dropped on the way or arrived after the plant's last window. "
                "No counter of the services tells these apart. Late answers that do arrive are counted by the "
                "plant (`late_arrivals`) and may be applied as the held command.",
                "",
                f"Grasp over the run: dropped **{'yes' if soak['dropped'] else 'no'}**, first lost "
                f"{_f(soak['first_lost_s'], '.2f')} s, tracking lost {_f(soak['tracking_lost_s'], '.2f')} s, "
                f"rotation {_f(soak['rotation_rad'], '.2f')} rad (tracked {_f(soak['rotation_tracked_rad'], '.2f')}), "
                f"{soak['gait_count']} gaits; time in mode: "
                + ", ".join(f"{k} {_f(v, '.1f')} s" for k, v in (soak.get("time_in_mode_s") or {}).items() if v) + ".",
                "",
            ]
    out += ["## How", "", "`bench/load.py` (see its docstring). `python -m bench.load [--quick]` or "
            "`fingergait bench --load [--quick]`.", ""]
    return "\n".join(out)


# --------------------------------------------------------------------------- main
def command_line(argv=None) -> str:
    """The command recorded in the report: ``python -m bench.load`` and the arguments
    (``argv``, default ``sys.argv[1:]``)."""
    return ("python -m bench.load " + " ".join(sys.argv[1:] if argv is None else argv)).strip()


def load_mode(quick: bool, settings: dict, no_soak: bool, no_monitors: bool) -> str:
    """The report's title word: the preset (``"quick"`` / ``"full"``) when ``settings``
    (:data:`FULL`'s keys) are its values and both parts run, else ``"custom: ..."``."""
    preset, name = (QUICK, "quick") if quick else (FULL, "full")
    if settings == preset and not (no_soak or no_monitors):
        return name
    parts = [f"{k} {v:g}" for k, v in settings.items() if v != preset[k]]
    parts += ["no soak"] * no_soak + ["no monitors"] * no_monitors
    return f"custom ({name} but {', '.join(parts)})"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench.load", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true",
                   help=f"smoke version: {QUICK['monitors']} monitors, {QUICK['duration']:g} s runs, "
                        f"{QUICK['reps']} rep, {QUICK['soak']:g} s soak")
    p.add_argument("--monitors", type=int, default=None,
                   help=f"monitors in the 'with' condition (default {FULL['monitors']})")
    p.add_argument("--duration", type=float, default=None,
                   help=f"simulated s per monitor run (default {FULL['duration']:g})")
    p.add_argument("--reps", type=int, default=None, help=f"repetitions per condition (default {FULL['reps']})")
    p.add_argument("--monitor-rate", type=float, default=0.0,
                   help="the monitors' --rate [Hz] (default 0: every sample printed, lines = messages)")
    p.add_argument("--soak-seconds", type=float, default=None,
                   help=f"simulated s of the soak (default {FULL['soak']:g})")
    p.add_argument("--sample-seconds", type=float, default=None,
                   help=f"soak sampling period [s] (default {FULL['sample']:g})")
    p.add_argument("--no-soak", action="store_true", help="skip the soak")
    p.add_argument("--no-monitors", action="store_true", help="skip part (a)")
    p.add_argument("--out", type=Path, default=None, help="output prefix (default bench/results/load, or load-quick)")
    p.add_argument("--keep-runs", type=Path, default=None, metavar="DIR",
                   help="keep the runs' output folders and logs under DIR (default: a temporary folder)")
    p.add_argument("--report-only", type=Path, default=None, metavar="JSON",
                   help="only rewrite the Markdown next to a JSON written by this script")
    args = p.parse_args(argv)
    if args.report_only is not None:
        output = read_report_json(p, args.report_only)
        md = args.report_only.with_suffix(".md")
        md.write_text(markdown(output))
        print(f"bench.load: wrote {md}")
        return 0
    preset = QUICK if args.quick else FULL
    n_mon = preset["monitors"] if args.monitors is None else args.monitors
    duration = preset["duration"] if args.duration is None else args.duration
    reps = preset["reps"] if args.reps is None else args.reps
    soak_s = preset["soak"] if args.soak_seconds is None else args.soak_seconds
    sample_s = preset["sample"] if args.sample_seconds is None else args.sample_seconds
    if args.no_soak and args.no_monitors:
        p.error("nothing to run: --no-soak and --no-monitors skip both parts")
    for name, v, lo in (("--monitors", n_mon, 1), ("--reps", reps, 1)):
        if v < lo:
            p.error(f"{name} must be >= {lo}, got {v}")
    for name, v in (("--duration", duration), ("--soak-seconds", soak_s), ("--sample-seconds", sample_s)):
        require_number(p, name, v, unit="s")
    require_number(p, "--monitor-rate", args.monitor_rate, zero_ok=True, unit="Hz", note=" (0: every sample)")
    prefix = Path(args.out or RESULTS / ("load-quick" if args.quick else "load"))
    json_path, md_path = prefix.with_suffix(".json"), prefix.with_suffix(".md")

    from bench.run import LoadSampler, machine_info
    from services.signals import Terminated, install

    machine = machine_info()
    for pkg in ("eclipse-zenoh",):
        try:
            machine["versions"][pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            machine["versions"][pkg] = None
    shown = command_line(argv)
    output: dict = {
        "mode": load_mode(args.quick, {"monitors": n_mon, "duration": duration, "reps": reps, "soak": soak_s,
                                       "sample": sample_s}, args.no_soak, args.no_monitors),
        "command": shown, "machine": machine,
        "settings": {"monitors": n_mon, "duration_s": duration, "reps": reps,
                     "soak_s": None if args.no_soak else soak_s,
                     "soak_sample_s": sample_s, "run_sample_s": RUN_SAMPLE_S, "control_dt_s": CONTROL_DT,
                     "monitor_kind": f"`fingergait monitor --json --rate {args.monitor_rate:g}` processes"
                     + (" (every sample printed: one line per message)" if args.monitor_rate == 0 else ""),
                     "order": ["on" if x else "off" for x in schedule(reps)]},
        "monitors": None, "soak": None, "complete": False,
    }
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    tag = f"ld{os.getpid() % 100000}"
    base = Path(args.keep_runs) if args.keep_runs is not None else Path(tempfile.mkdtemp(prefix="fingergait-load-"))
    t0 = time.monotonic()
    code = 0
    install()  # SIGTERM -> Terminated: the running run's children are stopped in its finally
    load = LoadSampler()
    try:
        with load:
            if not args.no_monitors:
                output["monitors"] = run_monitors(base, monitors=n_mon, duration=duration, reps=reps, tag=tag,
                                                  log=log, monitor_rate=args.monitor_rate)
                _write_json(json_path, output, default=str)
            if not args.no_soak:
                output["soak"] = run_soak(base, duration=soak_s, sample_s=sample_s, tag=tag, log=log)
        output["complete"] = True
    except (KeyboardInterrupt, Terminated) as exc:
        log(f"bench.load: interrupted ({type(exc).__name__}); writing the partial report")
        code = 130 if isinstance(exc, KeyboardInterrupt) else 143
    finally:
        if args.keep_runs is None:
            import shutil

            shutil.rmtree(base, ignore_errors=True)
    output["wall_s"] = time.monotonic() - t0
    output["load"] = load.summary() if hasattr(load, "after") else None
    _write_json(json_path, output, default=str)
    md_path.write_text(markdown(json.loads(json_path.read_text())))
    failed = sum(r["status"] != "ok" for r in (output["monitors"] or {}).get("runs", [])) + \
        (1 if output["soak"] and output["soak"]["status"] != "ok" else 0)
    log(f"bench.load: wrote {json_path} and {md_path} ({output['wall_s']:.0f} s, {failed} failed runs)")
    return code or (1 if failed else 0)


if __name__ == "__main__":
    raise SystemExit(main())
