"""Transport figures of a run over a transport: counters and latency samples.

Counted on the receiving side. ``rejected`` are messages that failed decoding
(:class:`stack.codec.CodecError`, by reason); ``stale`` are valid messages out of order
(old/duplicate tick or another run's epoch). Each rejection reason is logged once.

Telemetry messages carry only the counters that have a field in the wire format
(:data:`stack.codec.TRANSPORT_FIELDS`); :meth:`TransportFigures.counters` has them all (the
``plant/info`` reply and the summary).
"""

from __future__ import annotations

import logging
from array import array
from collections import Counter

import numpy as np

from stack.codec import TRANSPORT_FIELDS

from .late_policy import LatePolicy


def percentiles_us(samples_s) -> dict:
    """``{"p50", "p99", "max"}`` of samples given in [s], in [µs] (NaN when empty)."""
    a = np.asarray(samples_s, dtype=float) * 1e6
    if a.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def wire_fields(counters: dict) -> dict:
    """The entries of ``counters`` that a telemetry message can carry (those named in
    :data:`stack.codec.TRANSPORT_FIELDS`); see :func:`not_on_wire` for the rest."""
    return {k: v for k, v in counters.items() if k in TRANSPORT_FIELDS}


def not_on_wire(counters: dict) -> list[str]:
    """Names of ``counters`` that telemetry cannot carry (no field in the wire format)."""
    return sorted(set(counters) - set(TRANSPORT_FIELDS))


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


def _from_policy(name: str) -> property:
    return property(lambda self: getattr(self.policy, name), doc=f"``LatePolicy.{name}`` of this run.")


class TransportFigures:
    """Per-run transport counters and samples of the plant side (the late-command
    counters are read from the run's :class:`~services.late_policy.LatePolicy`).

    Attributes:
        rtt: Round trips observation publish → command arrival [s].
        compute: Controller compute time of the same commands (diagnostics ``tick_s``) [s].
        period: Plant loop periods (one tick, wall clock) [s].
        late_ticks, held_ticks, safe_hold_ticks: Realtime: ticks without a command in time,
            of which with the previous command / in safe hold (position hold or release).
        release_ticks: Realtime: safe-hold ticks after ``hold_time`` (release ramp or released).
        safe_hold_episodes: Realtime: safe holds started (each ends with a command).
        nonfinite_ticks: Ticks whose torques were not finite (damping only was applied).
        controller_joins: Times the controller's liveliness token appeared (1 for an
            undisturbed run; each restart or reconnection adds one).
        safe_holds: Realtime: one dict per finished safe-hold episode (``from_tick``,
            ``ticks``, ``periods_after_fresh``, ``newest_command_tick``, ``released``,
            ``object_moved_m`` [m], ``object_turned_rad`` [rad]).
        max_late_streak: Realtime: longest run of consecutive late ticks.
        max_command_age: Realtime: largest age of the applied command on a late tick, i.e.
            the most control periods without a command [ticks].
        late_arrivals: Commands that arrived after their tick's deadline.
        stale: Valid commands dropped as old, duplicate or of another epoch.
        overruns: Realtime: ticks that started more than one period after their deadline
            (the schedule is then re-anchored).
        slip: Realtime: total wall time lost by re-anchoring [s].
        resends: Lockstep: observations published again while waiting.
    """

    def __init__(self, mode: str, log: logging.Logger, policy: LatePolicy) -> None:
        self.mode = mode
        self.policy = policy
        self.rejected = Rejections(log)
        # per-tick samples as packed float64 (8 B each; a list of floats costs 32 B per
        # sample: 3.7 MB/min of growth in the 10-minute soak)
        self.rtt = array("d")
        self.compute = array("d")
        self.period = array("d")
        self.controller_joins = 0
        self.safe_holds: list[dict] = []
        self.late_arrivals = 0
        self.stale = 0
        self.overruns = 0
        self.resends = 0
        self.slip = 0.0
        self.last_rtt = 0.0

    # the late-command counters are the policy's own (read live, never copied)
    late_ticks = _from_policy("late_ticks")
    held_ticks = _from_policy("held_ticks")
    safe_hold_ticks = _from_policy("safe_hold_ticks")
    release_ticks = _from_policy("release_ticks")
    safe_hold_episodes = _from_policy("safe_hold_episodes")
    nonfinite_ticks = _from_policy("nonfinite_ticks")
    max_late_streak = _from_policy("max_streak")
    max_command_age = _from_policy("max_age")

    def add_round_trip(self, rtt: float, compute: float) -> None:
        self.last_rtt = rtt
        self.rtt.append(rtt)
        self.compute.append(compute)

    def counters(self) -> dict:
        """All current counters (numbers; ``plant/info`` and :meth:`telemetry`)."""
        return {"rtt_s": self.last_rtt, "late_ticks": self.late_ticks, "held_ticks": self.held_ticks,
                "safe_hold_ticks": self.safe_hold_ticks, "release_ticks": self.release_ticks,
                "safe_hold_episodes": self.safe_hold_episodes, "nonfinite_ticks": self.nonfinite_ticks,
                "max_command_age": self.max_command_age, "max_late_streak": self.max_late_streak,
                "controller_joins": self.controller_joins, "late_arrivals": self.late_arrivals,
                "rejected": self.rejected.total, "stale": self.stale, "overruns": self.overruns,
                "resends": self.resends, "realtime": 1.0 if self.mode == "realtime" else 0.0}

    def telemetry(self) -> dict:
        """The counters that telemetry carries (:func:`wire_fields`)."""
        return wire_fields(self.counters())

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
            "release_ticks": self.release_ticks,
            "safe_hold_episodes": self.safe_hold_episodes,
            "nonfinite_ticks": self.nonfinite_ticks,
            "controller_joins": self.controller_joins,
            "safe_holds": list(self.safe_holds),
            "max_late_streak": self.max_late_streak,
            "max_command_age": self.max_command_age,
            "late_arrivals": self.late_arrivals,
            "stale": self.stale,
            "rejected": self.rejected.summary(),
            "overruns": self.overruns,
            "slip_ms": self.slip * 1e3,
            "resends": self.resends,
        }
