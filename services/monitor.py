"""``fingergait monitor``: watch a rig's telemetry (live line or JSON lines).

Subscribes to ``fingergait/<rig>/*/telemetry`` through a bounded inbox (the newest samples
win); the publishers use congestion control DROP, so any number of monitors, slow or
frozen, never stall the loop. Not so ``--record`` of a lockstep run: it also subscribes to
the observations and commands, which lockstep publishes with BLOCK (reliable), so a frozen
recorder can stall the loop until its zenoh lease expires. The plant's telemetry carries the diagnostics of the command
it applied plus its transport counters; the controller's (seen when the monitor is
connected to the controller too) its own counters.

View fields (SI units; JSON keys in brackets): mode [mode], breaking finger [breaking],
Q [Q], Q̇* [qdot_rate, 1/s], pose error [pos_err_m, ori_err_rad], contact normal forces
per finger [forces_n, N], contact flags per finger [in_contact; null (None) when the
diagnostics carry NaN: unknown], controller compute time [compute_us], round trip [rtt_us],
late / held / safe-hold ticks, rejected and stale messages.

``--record FILE.mcap`` subscribes to everything of the rig (``fingergait/<rig>/**``:
observations, commands, telemetry, events) instead and writes it to an MCAP file
(:mod:`services.record`) from this loop, while showing the telemetry as usual. The
subscriber only appends to a bounded inbox (``--record-buffer`` samples; when full the
oldest are dropped and counted). The file is closed properly after ``--duration``, on
Ctrl-C / SIGTERM, or (``--until-end``) ``--linger`` seconds after the plant's end-of-run
event. Peers do not forward: link the recorder with the plant *and* the controller to
get commands too (see :mod:`services.record`).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shlex
import signal
import sys
import time
from pathlib import Path

import numpy as np

from stack import codec
from stack.codec import CodecError, Kind
from stack.controller import DIAG_FIELDS, Mode

from .figures import Rejections
from .record import Recording, is_telemetry
from .transport import Node, ReceiveTimeout, TransportError

log = logging.getLogger("fingergait.monitor")


def _slices() -> dict:
    out, col = {}, 0
    for name, n in DIAG_FIELDS:
        out[name] = slice(col, col + n)
        col += n
    return out


_S = _slices()


def _num(x: float):
    """``x`` as a float, ``None`` if it is not finite (or overflows)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _int(x: float):
    """``x`` as an int, ``None`` if it is not finite (the codec lets diagnostics and
    counters carry NaN)."""
    x = float(x)
    return int(x) if math.isfinite(x) else None


def _flag(x: float):
    """A contact flag (0.0 / 1.0) as a bool, ``None`` (unknown) if it is not finite."""
    x = float(x)
    return bool(x) if math.isfinite(x) else None


def view(msg: codec.TelemetryMessage, source: str) -> dict:
    """One telemetry message from ``source`` (plant / controller) as a flat dict
    (JSON-safe: NaN → None)."""
    d = msg.diag
    err = d[_S["pose_error"]]
    forces = d[_S["forces"]].reshape(4, 3)
    mode = _int(d[_S["mode"]][0])
    h = msg.header
    t = msg.transport
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries give inf → None, not a warning
        pos, ori = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        f_norm = [float(np.linalg.norm(f)) for f in forces]
    return {
        "source": source,
        "rig": h.rig, "epoch": h.epoch, "tick": h.tick, "t": h.sim_time,
        "latency_ms": _num((time.time() - h.wall_time) * 1e3),
        "mode": (None if mode is None else Mode(mode).name.lower() if mode in Mode._value2member_map_
                 else str(mode)),
        "breaking": _int(d[_S["breaking"]][0]), "Q": _num(d[_S["Q"]][0]), "qdot_rate": _num(d[_S["qdot_rate"]][0]),
        "pos_err_m": _num(pos), "ori_err_rad": _num(ori),
        "forces_n": [_num(x) for x in f_norm],
        "in_contact": [_flag(x) for x in d[_S["in_contact"]]],
        "compute_us": _num(d[_S["tick_s"]][0] * 1e6), "rtt_us": _num(t["rtt_s"] * 1e6),
        "late_ticks": _int(t["late_ticks"]), "held_ticks": _int(t["held_ticks"]),
        "safe_hold_ticks": _int(t["safe_hold_ticks"]), "rejected": _int(t["rejected"]), "stale": _int(t["stale"]),
        "overruns": _int(t["overruns"]), "transport": "realtime" if t["realtime"] else "lockstep",
    }


def line(v: dict) -> str:
    """The one-line terminal view of :func:`view`'s dict."""
    f = lambda x, fmt: "—" if x is None else format(x, fmt)  # noqa: E731
    pos_mm = None if v["pos_err_m"] is None else v["pos_err_m"] * 1e3
    forces = " ".join(f(x, "4.1f") for x in v["forces_n"])
    return (f"{v['rig']} {v['source']:<10} {v['transport']:<8} t={v['t']:7.2f}s  {f(v['mode'], '<8')} "
            f"brk={f(v['breaking'], '>2')}  Q={f(v['Q'], '.5f')}  Q̇*={f(v['qdot_rate'], '+.2e')}  "
            f"err={f(pos_mm, '.2f')}mm/{f(v['ori_err_rad'], '.3f')}rad  "
            f"F=[{forces}]N  ctrl={f(v['compute_us'], '4.0f')}µs  rtt={f(v['rtt_us'], '5.0f')}µs  "
            f"late={f(v['late_ticks'], 'd')} hold={f(v['safe_hold_ticks'], 'd')} rej={f(v['rejected'], 'd')} "
            f"stale={f(v['stale'], 'd')}")


class Monitor:
    """Receive and show telemetry (and, with ``recording``, record everything of the rig).

    Args:
        node: Zenoh node of the rig.
        as_json: JSON lines instead of the refreshed line.
        rate: Output rate [Hz] per source (0: every sample).
        recording: Record all of ``fingergait/<rig>/**`` into this MCAP file.
        buffer: Inbox capacity when recording [samples].
        until_end: Recording: stop ``linger`` [s] after the plant's end-of-run event.
    """

    def __init__(self, node: Node, as_json: bool, rate: float, out=sys.stdout, recording: Recording | None = None,
                 buffer: int = 8192, until_end: bool = False, linger: float = 1.0) -> None:
        self.node = node
        self.as_json = as_json
        self.period = 1.0 / rate if rate > 0 else 0.0
        self.out = out
        isatty = getattr(out, "isatty", None)
        self._tty = bool(isatty()) if isatty is not None else False
        self.recording = recording
        self.until_end = until_end
        self.linger = linger
        self.key = f"fingergait/{node.rig}/**" if recording is not None else node.keys.telemetry
        self.inbox = node.subscribe(self.key, capacity=buffer if recording is not None else 256)
        self.rejected = Rejections(log)
        self.received = 0
        self.samples = 0
        self.shown = 0
        self.stop_requested = False
        self._ended: float | None = None
        self._last_shown: dict[str, float] = {}
        node.announce()

    def request_stop(self, *_) -> None:
        """Stop at the next turn of the loop (signal-handler safe: only sets a flag)."""
        self.stop_requested = True

    @property
    def dropped(self) -> int:
        """Samples dropped because the inbox was full."""
        return self.inbox.overflow

    def run(self, duration: float | None, wait_timeout: float) -> int:
        """Show telemetry for ``duration`` [s] (None: until interrupted); exit code 1 if
        nothing arrived within ``wait_timeout`` [s]."""
        start = time.monotonic()
        end = start + duration if duration is not None else math.inf
        what = "message" if self.recording is not None else "telemetry"
        next_flush = start + 1.0
        while not self.stop_requested:
            now = time.monotonic()
            if now >= end:
                break
            if self.recording is not None and now >= next_flush:
                self.recording.flush()
                next_flush = now + 1.0
            item = self.inbox.get(min(0.1, end - now))
            if item is not None:
                self._handle(item)
                if self._ended is not None:
                    end = min(end, time.monotonic() + self.linger)
                    self._ended = None
            # checked whatever arrived: samples that are all rejected do not count as telemetry
            if self._count == 0 and time.monotonic() - start > wait_timeout:
                rejected = (f" ({self.rejected.total} rejected: {dict(self.rejected.by_reason)})"
                            if self.rejected.total else "")
                raise ReceiveTimeout(f"no {what} on {self.key} within {wait_timeout:g} s{rejected}; "
                                     f"{self.node.hint('plant')}")
        if self.recording is not None:  # what the callbacks queued before the stop
            for item in self.inbox.drain(0):
                self._handle(item)
        if not self.as_json and self._tty:
            self.out.write("\n")
        self.out.flush()
        if self._count == 0:
            print(f"fingergait monitor: no {what} on {self.key}; {self.node.hint('plant')}", file=sys.stderr)
            return 1
        return 0

    @property
    def _count(self) -> int:
        """What ``--wait`` waits for: any sample when recording, else valid telemetry."""
        return self.samples if self.recording is not None else self.received

    def _handle(self, item) -> None:
        self.samples += 1
        if self.recording is not None:
            kind = self.recording.write(item.key, item.payload, item.arrival)
            if kind == Kind.EVENT and self.until_end and "/plant/" in item.key:
                self._ended = item.arrival
            if kind != Kind.TELEMETRY or not is_telemetry(item.key):
                return
        try:
            msg = codec.decode(item.payload, self.node.rig, Kind.TELEMETRY)
        except CodecError as exc:
            self.rejected.add("telemetry", exc)
            return
        self.received += 1
        source = "plant" if "/plant/" in item.key else "controller"
        if self.period and item.arrival - self._last_shown.get(source, -math.inf) < self.period:
            return
        self._last_shown[source] = item.arrival
        self._show(view(msg, source))

    def _show(self, v: dict) -> None:
        self.shown += 1
        if self.as_json:
            self.out.write(json.dumps(v, allow_nan=False) + "\n")
            self.out.flush()
        elif self._tty:
            self.out.write("\r" + line(v) + "\x1b[K")
            self.out.flush()
        else:  # a pipe or a file: one plain line per shown sample, no terminal control codes
            self.out.write(line(v) + "\n")
            self.out.flush()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="JSON lines instead of a live line")
    p.add_argument("--duration", type=float, help="stop after this long [s] (default: until Ctrl-C)")
    p.add_argument("--rate", type=float, default=10.0, help="output rate per source [Hz] (0: every sample)")
    p.add_argument("--wait", type=float, default=30.0, help="give up if no telemetry (--record: no message at all) arrives within "
                                                      "this long [s] (default 30)")
    p.add_argument("--record", type=Path, metavar="FILE.mcap",
                   help="record everything of the rig (fingergait/<rig>/**) into this MCAP file")
    p.add_argument("--record-buffer", type=int, default=8192, metavar="N",
                   help="--record: samples queued between the subscriber and the writer (oldest dropped "
                        "and counted when full; default 8192)")
    p.add_argument("--until-end", action="store_true",
                   help="--record: stop --linger s after the plant's end-of-run event")
    p.add_argument("--linger", type=float, default=1.0,
                   help="--until-end: keep recording this long after the event [s] (default 1)")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``fingergait monitor`` (exit code)."""
    from .options import check_number, network_options
    from .signals import Terminated, install

    record = getattr(args, "record", None)
    if args.duration is not None:
        check_number("--duration", args.duration, unit="s")
    check_number("--rate", args.rate, zero_ok=True, unit="Hz")
    check_number("--wait", args.wait, unit="s")
    check_number("--linger", args.linger, zero_ok=True, unit="s")
    if record is None and getattr(args, "until_end", False):
        raise ValueError("--until-end needs --record (the end-of-run event is not telemetry)")
    if record is not None and args.record_buffer < 1:
        raise ValueError(f"--record-buffer must be >= 1, got {args.record_buffer}")
    install()
    node = Node(args.rig, f"monitor-{os.getpid()}", network_options(args))
    recording = None
    monitor = None
    try:
        if record is not None:
            recording = Recording(record, args.rig, {"command": shlex.join(["fingergait", *sys.argv[1:]]),
                                                     "endpoints": node.options.where})
            monitor = Monitor(node, args.json, args.rate, recording=recording, buffer=args.record_buffer,
                              until_end=args.until_end, linger=args.linger)
            for sig in (signal.SIGINT, signal.SIGTERM):  # never interrupt the writer mid-record
                signal.signal(sig, monitor.request_stop)
            log.info("recording %s to %s (%s)", monitor.key, record, node.options.where)
        else:
            monitor = Monitor(node, args.json, args.rate)
        return monitor.run(args.duration, args.wait)
    except (KeyboardInterrupt, Terminated):
        return 0
    except (TransportError, OSError) as exc:  # OSError: BrokenPipeError, or the file cannot be written
        print(f"fingergait monitor: {exc}", file=sys.stderr)
        return 1
    finally:
        if recording is not None:
            for sig in (signal.SIGINT, signal.SIGTERM):  # the file is closed whatever comes now
                signal.signal(sig, signal.SIG_IGN)
            dropped = monitor.dropped if monitor is not None else 0
            meta = recording.close(dropped=dropped)
            log.info("recorded %s messages on %s channels to %s (%s dropped: inbox full, %s undecodable)",
                     meta["messages"], meta["channels"], recording.path, dropped, meta["undecodable"])
            if dropped:
                log.warning("%d samples were dropped (the writer fell behind): raise --record-buffer", dropped)
        node.close(1.0)
