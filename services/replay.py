"""``fingergait replay FILE.mcap``: publish a recorded run again (monitors work on it).

Reads an MCAP file written by ``fingergait monitor --record`` (:mod:`services.record`)
and publishes every message again, bytes unchanged, on its key expression, in the order
recorded (log time):

* **timing**: the recorded receive times, scaled by ``--speed`` (2: twice as fast), or
  ``--as-fast-as-possible``;
* **congestion**: telemetry keys with congestion control DROP and low priority (as the
  live processes: a slow monitor never stalls the replay), observations, commands and
  events reliable with BLOCK (as the lockstep pair; a replay is not a control loop);
* **rig**: ``--rig NAME`` publishes under ``fingergait/NAME/...`` instead of the recorded
  rig. The rig is also inside every message header (``stack.codec``, bytes 8-24): it is
  re-encoded to NAME (NUL-padded) so that receivers of rig NAME accept the messages;
  nothing else changes (payloads, ticks, epochs, times). Samples that do not decode as
  fingergait messages are published unchanged. ``--restamp`` rewrites the header's
  ``wall_time`` to the replay's send time (the monitor's ``latency_ms`` then means
  something; without it, latencies show the age of the recording).

Only keys of the recorded rig (``fingergait/<recorded rig>/...``) are published, with or
without ``--rig``: a recording holding keys of other rigs (or foreign keys) is refused
before anything is published, so that a replay never feeds a rig it was not asked for.

Replaying onto a rig name that a live plant or controller uses feeds them recorded
observations / commands: use another rig name (``--rig replay0``) next to a live rig.

It listens on ``tcp/127.0.0.1:7447`` by default (like the plant, so ``fingergait monitor``
with its defaults connects), waits up to ``--wait`` seconds for a first subscriber (a
monitor, a recorder; zenoh's matching listeners: no polling), then publishes; after the
last message it keeps the session open for ``--linger`` seconds and exits. The linger is
a best-effort delay for messages still queued in zenoh, not a delivery guarantee (zenoh
reports no delivery to a publisher).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from stack import codec
from stack.codec import CodecError

from .record import (RIG_OFFSET, WALL_TIME_OFFSET, iter_recording, is_telemetry, recording_metadata,
                     rig_of_topic)
from .transport import Node, ReceiveTimeout, TransportError, wait_matching

log = logging.getLogger("fingergait.replay")


@dataclass(frozen=True)
class ReplayStats:
    messages: int
    channels: int
    wall_s: float
    recorded_s: float
    remapped: int
    passed_through: int


def remap_rig(data: bytes, rig: str) -> bytes | None:
    """``data`` with the header's rig field set to ``rig``; None if ``data`` is not a
    fingergait message (header does not decode)."""
    raw = codec.check_rig(rig)
    try:
        codec.decode_header(data)
    except CodecError:
        return None
    buf = bytearray(data)
    buf[RIG_OFFSET:RIG_OFFSET + codec.RIG_BYTES] = raw.ljust(codec.RIG_BYTES, b"\x00")
    return bytes(buf)


def restamp(data: bytes, wall_time: float) -> bytes:
    """``data`` (a fingergait message) with the header's ``wall_time`` set."""
    buf = bytearray(data)
    struct.pack_into("<d", buf, WALL_TIME_OFFSET, wall_time)
    return bytes(buf)


def recorded_rig(path: Path, topics: list[str]) -> str:
    """The rig of a recording (metadata, else the topics); raises ValueError if unclear."""
    rig = recording_metadata(path).get("rig")
    if rig:
        return rig
    rigs = sorted({r for r in map(rig_of_topic, topics) if r is not None})
    if len(rigs) != 1:
        raise ValueError(f"{path}: cannot tell the recorded rig (topics of {rigs or 'no'} rigs)")
    return rigs[0]


def _topics(path: Path, warn) -> list[str]:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # noqa: BLE001 - any broken summary: scan the messages instead
        summary = None
    if summary is not None:
        return sorted({c.topic for c in summary.channels.values()})
    return sorted({m.topic for m in iter_recording(path, warn)})


class Replay:
    """Publish a recording (see the module docstring).

    Args:
        node: Zenoh node (its rig is the rig published as).
        path: MCAP file.
        speed: Time scale (2: twice as fast); ``None``: as fast as possible.
        restamp_wall: Rewrite the headers' ``wall_time`` to the send time.
    """

    def __init__(self, node: Node, path: Path, speed: float | None, restamp_wall: bool = False) -> None:
        if speed is not None and not (speed > 0 and speed < float("inf")):
            raise ValueError(f"--speed must be > 0, got {speed}")
        self.node = node
        self.path = Path(path)
        self.speed = speed
        self.restamp = restamp_wall
        topics = _topics(self.path, log.warning)
        if not topics:
            raise ValueError(f"{self.path}: no messages recorded")
        self.source_rig = recorded_rig(self.path, topics)
        self.rig = node.rig
        self.remap = self.rig != self.source_rig
        self.topics = {t: self._target(t) for t in topics}
        self.publishers = {}
        for topic, target in self.topics.items():
            if is_telemetry(target):
                self.publishers[topic] = node.publisher(target, telemetry=True)  # DROP, low priority
            else:
                self.publishers[topic] = node.publisher(target, lockstep=True)  # reliable, BLOCK
        node.announce()

    def _target(self, topic: str) -> str:
        """The key ``topic`` is published on; a ValueError for a topic outside the recorded
        rig (with or without ``--rig``: see the module docstring)."""
        if rig_of_topic(topic) != self.source_rig:
            raise ValueError(f"{self.path}: topic {topic!r} is not under fingergait/{self.source_rig}/ (the recorded "
                             "rig): refusing to replay it (a replay publishes the keys of one rig only)")
        if not self.remap:
            return topic
        return f"fingergait/{self.rig}/" + topic.split("/", 2)[2]

    def wait_for_subscriber(self, timeout: float) -> None:
        """Return once any subscriber matches one of the keys; ReceiveTimeout after ``timeout`` [s]."""
        if not wait_matching(list(self.publishers.values()), timeout):
            raise ReceiveTimeout(
                f"no subscriber to fingergait/{self.rig}/** within {timeout:g} s; start e.g. "
                f"`fingergait monitor --rig {self.rig}` linked with this process "
                f"({self.node.options.where}), or --wait 0 to publish anyway")

    def run(self) -> ReplayStats:
        """Publish everything once; returns the figures."""
        start = time.monotonic()
        first = last = None
        n = remapped = passed = 0
        for m in iter_recording(self.path, log.warning):
            if first is None:
                first = m.log_time
            last = m.log_time
            if self.speed is not None:
                due = start + (m.log_time - first) / 1e9 / self.speed
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            data = m.data
            fingergait = m.kind != "raw"
            if self.remap:
                new = remap_rig(data, self.rig)
                if new is None:
                    passed += 1
                    fingergait = False
                else:
                    data = new
                    remapped += 1
            if self.restamp and fingergait:
                data = restamp(data, time.time())
            self.publishers[m.topic].put(data)
            n += 1
        recorded_s = 0.0 if first is None else (last - first) / 1e9
        return ReplayStats(n, len(self.publishers), time.monotonic() - start, recorded_s, remapped, passed)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, metavar="FILE.mcap", help="recording of `fingergait monitor --record`")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument("--speed", type=float, default=1.0, help="time scale (default 1: real time; 2: twice as fast)")
    timing.add_argument("--as-fast-as-possible", action="store_true", help="no pauses between messages")
    p.add_argument("--restamp", action="store_true", help="rewrite the headers' wall_time to the send time")
    p.add_argument("--wait", type=float, default=30.0,
                   help="wait this long for a first subscriber before publishing [s] (0: do not wait; default 30)")
    p.add_argument("--linger", type=float, default=0.5,
                   help="keep the session open this long after the last message [s] (default 0.5): a best-effort "
                        "delay for messages still queued in zenoh, not a delivery guarantee")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``fingergait replay`` (exit code)."""
    from .options import check_number, network_options
    from .signals import EXIT_SIGINT, EXIT_SIGTERM, Terminated, install

    for name, v in (("--wait", args.wait), ("--linger", args.linger)):
        if not (math.isfinite(v) and 0 <= v <= 3600):
            raise ValueError(f"{name} must be >= 0 and <= 3600 [s], got {v}")
    if not args.as_fast_as_possible:
        check_number("--speed", args.speed)
    install()
    path = Path(args.file)
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found")
    rig = args.rig
    if rig is None:
        rig = recorded_rig(path, _topics(path, log.warning))
    codec.check_rig(rig)
    node = Node(rig, f"replay-{os.getpid()}", network_options(args))
    try:
        replay = Replay(node, path, None if args.as_fast_as_possible else args.speed, args.restamp)
        how = "as fast as possible" if replay.speed is None else f"at {replay.speed:g}x"
        log.info("replaying %s (rig %s%s, %d keys) %s (%s)", path, replay.source_rig,
                 f" as {rig}" if replay.remap else "", len(replay.topics), how, node.options.where)
        if args.wait > 0:
            replay.wait_for_subscriber(args.wait)
        stats = replay.run()
        if args.linger > 0:
            time.sleep(args.linger)  # best-effort delay (documented in --linger): zenoh reports no delivery
        log.info("replayed %d messages on %d keys: %.2f s recorded in %.2f s%s", stats.messages, stats.channels,
                 stats.recorded_s, stats.wall_s,
                 f" ({stats.passed_through} not fingergait messages, passed unchanged)" if stats.passed_through else "")
        return 0
    except (KeyboardInterrupt, Terminated) as exc:
        log.warning("interrupted (%s)", exc or "SIGINT")
        return EXIT_SIGTERM if isinstance(exc, Terminated) else EXIT_SIGINT
    except TransportError as exc:
        print(f"fingergait replay: {exc}", file=sys.stderr)
        return 1
    finally:
        node.close(2.0)
