"""``fingergait monitor``: watch a rig's telemetry (live line or JSON lines).

Subscribes to ``fingergait/<rig>/*/telemetry`` through a bounded inbox (the newest samples
win); the publishers use congestion control DROP, so any number of monitors, slow or
frozen, never stall the loop. The plant's telemetry carries the diagnostics of the command
it applied plus its transport counters; the controller's (seen when the monitor is
connected to the controller too) its own counters.

View fields (SI units; JSON keys in brackets): mode [mode], breaking finger [breaking],
Q [Q], Q̇* [qdot_rate, 1/s], pose error [pos_err_m, ori_err_rad], contact normal forces
per finger [forces_n, N], controller compute time [compute_us], round trip [rtt_us],
late / held / safe-hold ticks, rejected and stale messages.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time

import numpy as np

from stack import codec
from stack.codec import CodecError, Kind
from stack.controller import DIAG_FIELDS, Mode

from .figures import Rejections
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
    return float(x) if math.isfinite(x) else None


def view(msg: codec.TelemetryMessage, source: str) -> dict:
    """One telemetry message from ``source`` (plant / controller) as a flat dict
    (JSON-safe: NaN → None)."""
    d = msg.diag
    err = d[_S["pose_error"]]
    forces = d[_S["forces"]].reshape(4, 3)
    mode = int(d[_S["mode"]][0])
    h = msg.header
    t = msg.transport
    return {
        "source": source,
        "rig": h.rig, "epoch": h.epoch, "tick": h.tick, "t": h.sim_time, "latency_ms": (time.time() - h.wall_time) * 1e3,
        "mode": Mode(mode).name.lower() if mode in Mode._value2member_map_ else str(mode),
        "breaking": int(d[_S["breaking"]][0]), "Q": _num(d[_S["Q"]][0]), "qdot_rate": _num(d[_S["qdot_rate"]][0]),
        "pos_err_m": _num(float(np.linalg.norm(err[:3]))), "ori_err_rad": _num(float(np.linalg.norm(err[3:]))),
        "forces_n": [_num(float(np.linalg.norm(f))) for f in forces],
        "in_contact": [bool(x) for x in d[_S["in_contact"]]],
        "compute_us": _num(d[_S["tick_s"]][0] * 1e6), "rtt_us": t["rtt_s"] * 1e6,
        "late_ticks": int(t["late_ticks"]), "held_ticks": int(t["held_ticks"]),
        "safe_hold_ticks": int(t["safe_hold_ticks"]), "rejected": int(t["rejected"]), "stale": int(t["stale"]),
        "overruns": int(t["overruns"]), "transport": "realtime" if t["realtime"] else "lockstep",
    }


def line(v: dict) -> str:
    """The one-line terminal view of :func:`view`'s dict."""
    f = lambda x, fmt: "—" if x is None else format(x, fmt)  # noqa: E731
    pos_mm = None if v["pos_err_m"] is None else v["pos_err_m"] * 1e3
    forces = " ".join(f(x, "4.1f") for x in v["forces_n"])
    return (f"{v['rig']} {v['source']:<10} {v['transport']:<8} t={v['t']:7.2f}s  {v['mode']:<8} "
            f"brk={v['breaking']:>2}  Q={f(v['Q'], '.5f')}  Q̇*={f(v['qdot_rate'], '+.2e')}  "
            f"err={f(pos_mm, '.2f')}mm/{f(v['ori_err_rad'], '.3f')}rad  "
            f"F=[{forces}]N  ctrl={f(v['compute_us'], '4.0f')}µs  rtt={v['rtt_us']:5.0f}µs  "
            f"late={v['late_ticks']} hold={v['safe_hold_ticks']} rej={v['rejected']} stale={v['stale']}")


class Monitor:
    """Receive and show telemetry.

    Args:
        node: Zenoh node of the rig.
        as_json: JSON lines instead of the refreshed line.
        rate: Output rate [Hz] per source (0: every sample).
    """

    def __init__(self, node: Node, as_json: bool, rate: float, out=sys.stdout) -> None:
        self.node = node
        self.as_json = as_json
        self.period = 1.0 / rate if rate > 0 else 0.0
        self.out = out
        self.inbox = node.subscribe(node.keys.telemetry, capacity=256)
        self.rejected = Rejections(log)
        self.received = 0
        self.shown = 0
        self._last_shown: dict[str, float] = {}
        node.announce()

    def run(self, duration: float | None, wait_timeout: float) -> int:
        """Show telemetry for ``duration`` [s] (None: until interrupted); exit code 1 if
        nothing arrived within ``wait_timeout`` [s]."""
        start = time.monotonic()
        end = start + duration if duration is not None else math.inf
        while True:
            now = time.monotonic()
            if now >= end:
                break
            item = self.inbox.get(min(0.1, end - now))
            if item is None:
                if self.received == 0 and now - start > wait_timeout:
                    raise ReceiveTimeout(f"no telemetry on {self.node.keys.telemetry} within {wait_timeout:g} s; "
                                         f"{self.node.hint('plant')}")
                continue
            try:
                msg = codec.decode(item.payload, self.node.rig, Kind.TELEMETRY)
            except CodecError as exc:
                self.rejected.add("telemetry", exc)
                continue
            self.received += 1
            source = "plant" if "/plant/" in item.key else "controller"
            if self.period and item.arrival - self._last_shown.get(source, -math.inf) < self.period:
                continue
            self._last_shown[source] = item.arrival
            self._show(view(msg, source))
        if not self.as_json:
            self.out.write("\n")
        self.out.flush()
        if self.received == 0:
            print(f"fingergait monitor: no telemetry on {self.node.keys.telemetry}; {self.node.hint('plant')}",
                  file=sys.stderr)
            return 1
        return 0

    def _show(self, v: dict) -> None:
        self.shown += 1
        if self.as_json:
            self.out.write(json.dumps(v, allow_nan=False) + "\n")
            self.out.flush()
        else:
            self.out.write("\r" + line(v) + "\x1b[K")
            self.out.flush()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="JSON lines instead of a live line")
    p.add_argument("--duration", type=float, help="stop after this long [s] (default: until Ctrl-C)")
    p.add_argument("--rate", type=float, default=10.0, help="output rate per source [Hz] (0: every sample)")
    p.add_argument("--wait", type=float, default=30.0, help="give up if no telemetry arrives within this long [s]")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``fingergait monitor`` (exit code)."""
    from .options import network_options
    from .signals import Terminated, install

    install()
    node = Node(args.rig, f"monitor-{os.getpid()}", network_options(args))
    try:
        return Monitor(node, args.json, args.rate).run(args.duration, args.wait)
    except (KeyboardInterrupt, Terminated):
        return 0
    except (TransportError, BrokenPipeError) as exc:
        print(f"fingergait monitor: {exc}", file=sys.stderr)
        return 1
    finally:
        node.close(1.0)
