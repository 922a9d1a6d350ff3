"""Transport figures of a run over a transport: counters and latency samples.

Counted on the receiving side. ``rejected`` are messages that failed decoding
(:class:`stack.codec.CodecError`, by reason); ``stale`` are valid messages out of order
(old/duplicate tick or another run's epoch). Each rejection reason is logged once.
"""

from __future__ import annotations

import logging
from collections import Counter

import numpy as np


def percentiles_us(samples_s) -> dict:
    """``{"p50", "p99", "max"}`` of samples given in [s], in [µs] (NaN when empty)."""
    a = np.asarray(samples_s, dtype=float) * 1e6
    if a.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class Rejections:
    """Invalid messages by reason; logs the first of each reason (per source) only."""

    def __init__(self, log: logging.Logger) -> None:
        self.log = log
        self.by_reason: Counter = Counter()

    def add(self, source: str, exc: Exception) -> None:
        reason = getattr(exc, "reason", type(exc).__name__)
        key = f"{source}:{reason}"
        if self.by_reason[key] == 0:
            self.log.warning("dropping invalid %s message (%s); further ones of this kind are only counted",
                             source, exc)
        self.by_reason[key] += 1

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())

    def summary(self) -> dict:
        return {"total": self.total, **dict(sorted(self.by_reason.items()))}


class TransportFigures:
    """Per-run transport counters and samples of the plant side.

    Attributes:
        rtt: Round trips observation publish → command arrival [s].
        compute: Controller compute time of the same commands (diagnostics ``tick_s``) [s].
        period: Plant loop periods (one tick, wall clock) [s].
        late_ticks, held_ticks, safe_hold_ticks: Realtime: ticks without a command in time,
            of which with the previous command / in safe hold.
        max_late_streak: Realtime: longest run of consecutive late ticks.
        max_command_age: Realtime: largest age of the applied command on a late tick [ticks].
        late_arrivals: Commands that arrived after their tick's deadline.
        stale: Valid commands dropped as old, duplicate or of another epoch.
        overruns: Realtime: ticks that started more than one period after their deadline
            (the schedule is then re-anchored).
        slip: Realtime: total wall time lost by re-anchoring [s].
        resends: Lockstep: observations published again while waiting.
    """

    def __init__(self, mode: str, log: logging.Logger) -> None:
        self.mode = mode
        self.rejected = Rejections(log)
        self.rtt: list[float] = []
        self.compute: list[float] = []
        self.period: list[float] = []
        self.late_ticks = 0
        self.held_ticks = 0
        self.safe_hold_ticks = 0
        self.max_late_streak = 0
        self.max_command_age = 0
        self.late_arrivals = 0
        self.stale = 0
        self.overruns = 0
        self.resends = 0
        self.slip = 0.0
        self.last_rtt = 0.0

    def add_round_trip(self, rtt: float, compute: float) -> None:
        self.last_rtt = rtt
        self.rtt.append(rtt)
        self.compute.append(compute)

    def telemetry(self) -> dict:
        """Current values in the :data:`stack.codec.TRANSPORT_FIELDS` layout."""
        return {"rtt_s": self.last_rtt, "late_ticks": self.late_ticks, "held_ticks": self.held_ticks,
                "safe_hold_ticks": self.safe_hold_ticks, "rejected": self.rejected.total, "stale": self.stale,
                "overruns": self.overruns, "realtime": 1.0 if self.mode == "realtime" else 0.0}

    def summary(self) -> dict:
        """The ``transport`` section of the run summary (times in µs)."""
        compute = np.asarray(self.compute, dtype=float)
        ok = np.isfinite(compute)
        overhead = np.asarray(self.rtt, dtype=float)[ok] - compute[ok]
        return {
            "mode": self.mode,
            "round_trip_us": percentiles_us(self.rtt),
            "controller_compute_us": percentiles_us(compute[ok]),
            "transport_overhead_us": percentiles_us(overhead),
            "loop_period_us": percentiles_us(self.period),
            "commands": len(self.rtt),
            "late_ticks": self.late_ticks,
            "held_ticks": self.held_ticks,
            "safe_hold_ticks": self.safe_hold_ticks,
            "max_late_streak": self.max_late_streak,
            "max_command_age": self.max_command_age,
            "late_arrivals": self.late_arrivals,
            "stale": self.stale,
            "rejected": self.rejected.summary(),
            "overruns": self.overruns,
            "slip_ms": self.slip * 1e3,
            "resends": self.resends,
        }
