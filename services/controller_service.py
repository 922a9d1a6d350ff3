"""``fingergait controller``: the dual-stage controller as a process, over zenoh.

Built from the run options exactly like the in-process run
(:func:`stack.experiment.controller_config`). For every observation it answers with a
COMMAND message carrying the torques and the diagnostics vector; it always answers the
newest valid observation (older queued ones are dropped and counted as stale, invalid
ones as rejected). A repeated
tick (the lockstep plant re-publishes while waiting) is answered with the cached command,
so the controller steps once per tick. A new epoch (plant reset) starts a new
controller, with the solver chosen through ``controller/config?solver=NAME`` if any; a
run joined again within its epoch (a rejoin after a stray, a plant that came back, see
below) keeps the solver it ran with.

Faults:

* **Joining a running task.** A run that starts at a tick ≠ 0 (this controller was
  restarted, or the plant came back after this controller forgot its run) gets a fresh
  :class:`~stack.controller.DualStageController` that :meth:`joins
  <stack.controller.DualStageController.join>` it: with ≥ 3 fingers in contact it skips
  approach and lift, holds the object where it is for ``task.resume_delay`` and resumes
  rotating. The same happens within a run when the observation tick jumps by more than
  ``resync_gap`` ticks (default 25 = 50 ms at 500 Hz: this controller was frozen or cut
  off, its integrators and gait state are stale). Each is counted as a resync.
* **A stray observation ahead of the stream** (a valid message with a far-future tick or
  another epoch: a faulty or forged publisher): it is answered like any newer one, and
  the plant's real observations then look old. After ``stale_rejoin`` (default 3) of
  them in a row that look like a live stream (the same epoch, later ticks or the same
  tick re-sent ≥ 0.1 s later; a burst of copies of an old one, or old ticks out of order,
  are only stale), with none newer in between, the service takes the stray for what it is,
  forgets the run and joins the stream at its current observation (a fresh controller,
  as above; counted in ``rejoins`` of the ``controller/config`` reply). In lockstep that
  costs the plant ``stale_rejoin`` − 1 re-sends (``resend_interval`` each), in realtime
  as many ticks.
* **The plant goes away** (its liveliness token disappears: killed, or frozen longer than
  the zenoh lease): the controller logs it, forgets the run and waits idle (blocking
  timed waits of :data:`_IDLE_WAIT`, no busy loop) for a plant to come back, up to
  ``plant_return_timeout`` (default: unbounded). A plant that starts at tick 0 starts a
  new run; one that resumes at a later tick (a frozen plant continued) is joined.
* **An event of another run** (an ``EVENT`` whose epoch is not the current run's: a
  replay onto this rig's name, a stray): ignored, counted (``ignored_events``) and
  logged (the first, then every 1000th). With no run going (none yet, or the plant went
  away) any event counts: a plant that aborts before its first observation was answered.
* **Diagnostics that cannot go on the wire.** The wire format allows NaN but not ±inf
  in the diagnostics; a valid but extreme observation (e.g. a joint angle of 1e155 rad:
  the manipulability Q overflows to −inf) is still answered, with those entries sent as
  NaN. :meth:`stack.controller.Diagnostics.to_vector` already reports them so; the
  service maps ±inf to NaN again without relying on that and counts the ticks where it
  had to in ``diag_sanitised`` (0 with this package's controller). A command or
  telemetry message that still cannot be encoded (:class:`~stack.codec.CodecError`) is counted in ``encode_errors``; the
  command then goes out with all diagnostics NaN, the telemetry of that tick is skipped
  (torques that cannot be encoded, which the controller never returns, leave the tick
  unanswered). Each is logged naming the observation (epoch, tick) that caused it, the
  first time and then every 1000th.
* **Timeouts.** ``peer_timeout``: no observation at all since the start.
  ``idle_timeout``: a plant is present (its token is there) but sends no observation
  for this long — measured from the last observation, or from the plant's return. A
  plant that is gone is waited for (``plant_return_timeout``), not timed out by
  ``idle_timeout``.

Telemetry (every answered tick, DROP) carries the controller's diagnostics and its
counters: all numeric entries of the controller's ``counters`` (``lp_fail``,
``qp_fail``, ``lp_repaired``, ``gaits``, ``gait_aborts``, ...; integer ones summed over
the controllers of one run, i.e. across resyncs, other numbers from the current one) and the service's (``rejected``,
``stale``, ``duplicates``, ``resyncs``, ``answered``, ``diag_sanitised``, ``encode_errors``,
``ignored_events``), as far as the wire format has
fields for them (:data:`stack.codec.TRANSPORT_FIELDS`); all of them are in the
``controller/config`` reply (``counters``).

It exits with 0 when the plant announces the end of the run (EVENT ``RUN_END``; with
``serve`` it forgets the run and serves the next one instead), with 1 when the plant
aborts (``RUN_ABORT``), when a timeout above expires, and with 130 / 143 on SIGINT /
SIGTERM.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import logging
import math
import numbers
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from stack import codec
from stack.codec import CodecError, Event, Kind
from stack.config import ConfigError, ControllerConfig
from stack.controller import DIAG_FIELDS, DualStageController
from stack.experiment import ExperimentSpec, controller_config, plant_config
from stack.model import HandModel
from stack.solvers import solver_libraries

from .figures import Rejections, not_on_wire, wire_fields
from .options import spec_fingerprint
from .transport import Node, ReceiveTimeout, TransportError

log = logging.getLogger("fingergait.controller")

#: Longest single wait for an observation during a run [s] (queries, events in between).
_RUN_WAIT = 0.05
#: Longest single wait while no run is going (no plant, or none yet) [s]: idle CPU stays ~0.
_IDLE_WAIT = 0.1
#: A stale observation of the same tick as the stale one before it counts toward
#: ``stale_rejoin`` only this much later [s] (a lockstep re-send, ``resend_interval``
#: 0.5 s by default; not a burst of copies).
_RESEND_MIN = 0.1
#: Repeated problems of one kind (sanitised diagnostics, encoding errors, ignored events)
#: are logged the first time and then every this many-th time (all are counted).
_LOG_EVERY = 1000
#: Epochs whose solver is remembered (a run joined again within its epoch keeps it).
_SOLVER_EPOCHS = 8
#: Name of each entry of the diagnostics vector (``Q``, ``pose_error[3]``, ...).
_DIAG_NAMES = tuple(name if n == 1 else f"{name}[{i}]" for name, n in DIAG_FIELDS for i in range(n))


def _log_now(count: int) -> bool:
    """Whether the ``count``-th occurrence of a repeated problem is logged."""
    return count == 1 or count % _LOG_EVERY == 0


@dataclass(frozen=True)
class ControllerOptions:
    """How the controller process runs (times in [s]).

    Attributes:
        mode: ``"lockstep"`` (commands reliable, BLOCK) or ``"realtime"`` (DROP).
        peer_timeout: Wait for the first observation after the start.
        idle_timeout: Longest gap between observations while a plant is present (its
            liveliness token is there).
        serve: Keep serving after the end of a run (until interrupted).
        resync_gap: An observation more than this many ticks after the last answered one
            makes a fresh controller join the running task [ticks].
        stale_rejoin: After this many observations in a row that are all older (by epoch,
            tick) than the newest one answered and look like a live stream (the same epoch,
            later ticks, or the same tick re-sent ≥ 0.1 s later: in lockstep the plant
            re-publishes an unanswered observation every ``resend_interval``), that newest
            one is taken for a stray (a faulty or forged message ahead of the plant's
            stream): the controller joins the stream again [observations].
        plant_return_timeout: How long a plant that went away is waited for (``None``:
            unbounded).
    """

    mode: str = "lockstep"
    peer_timeout: float = 30.0
    idle_timeout: float = 30.0
    serve: bool = False
    resync_gap: int = 25
    stale_rejoin: int = 3
    plant_return_timeout: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {self.mode!r}")
        for name in ("peer_timeout", "idle_timeout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0 [s], got {v}")
        if not (isinstance(self.resync_gap, int) and self.resync_gap >= 1):
            raise ValueError(f"resync_gap must be an integer >= 1 [ticks], got {self.resync_gap!r}")
        if not (isinstance(self.stale_rejoin, int) and self.stale_rejoin >= 1):
            raise ValueError(f"stale_rejoin must be an integer >= 1 [observations], got {self.stale_rejoin!r}")
        v = self.plant_return_timeout
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"plant_return_timeout must be > 0 [s] or None (unbounded), got {v}")


class ControllerService:
    """One controller process (see the module docstring)."""

    def __init__(self, spec: ExperimentSpec, options: ControllerOptions, node: Node) -> None:
        self.spec = spec
        self.opt = options
        self.node = node
        self.rig = node.rig
        self.keys = node.keys
        self.config = controller_config(spec)
        self.model = HandModel(plant_config(spec).urdf, armature=spec.armature)
        self.fingerprint = spec_fingerprint(spec)
        self.solver = self.config.solver
        self.next_solver = self.config.solver
        lockstep = options.mode == "lockstep"
        self.observations = node.subscribe(self.keys.observation, capacity=64)
        self.events = node.subscribe(self.keys.event, capacity=8)
        self.config_queries = node.serve(self.keys.controller_config)
        self.pub_cmd = node.publisher(self.keys.command, lockstep=lockstep)
        self.pub_tel = node.publisher(self.keys.controller_telemetry, telemetry=True)
        self.plant = node.presence("plant")
        self.rejected = Rejections(log)
        self.stale = 0
        self.duplicates = 0
        self.answered = 0
        self.resyncs = 0
        self.rejoins = 0
        self.diag_sanitised = 0  # answered ticks whose ±inf diagnostics were sent as NaN
        self.encode_errors = 0  # command / telemetry messages that could not be encoded
        self.ignored_events = 0  # events of another epoch than the current run's
        self._run_solvers: dict[int, str] = {}  # the solver of each recent epoch's run
        self._stale_run = 0  # observations in a row older than the newest answered (a live stream's)
        self._stale_last: tuple[int, int, float] | None = None  # (epoch, tick, arrival) of the last stale one
        self.controller: DualStageController | None = None
        self.epoch = -1
        self.last_tick = -1
        self._cached: bytes | None = None
        self._retired: Counter = Counter()  # counters of this run's controllers replaced by a resync
        self._ran = False
        node.announce()
        counters = self.counters()
        log.info("telemetry carries the counters %s; only in the controller/config reply: %s and those of the "
                 "controller (lp_fail, qp_fail, gaits, ...) not named in stack.codec.TRANSPORT_FIELDS",
                 ", ".join(wire_fields(counters)), ", ".join(not_on_wire(counters)) or "nothing")

    # ------------------------------------------------------------------ queries
    def settings(self) -> dict:
        """The ``controller/config`` reply."""
        return {"process": "controller", "rig": self.rig, "mode": self.opt.mode, "solver": self.solver,
                "next_solver": self.next_solver, "control_dt": self.config.control_dt,
                "fingerprint": self.fingerprint, "epoch": self.epoch, "last_tick": self.last_tick,
                "answered": self.answered, "rejected": self.rejected.total, "stale": self.stale,
                "duplicates": self.duplicates, "resyncs": self.resyncs, "resync_gap": self.opt.resync_gap,
                "rejoins": self.rejoins, "diag_sanitised": self.diag_sanitised,
                "encode_errors": self.encode_errors, "ignored_events": self.ignored_events,
                "running": self.controller is not None, "plant_present": self.plant.alive.is_set(),
                "counters": self.counters(), "solvers": ["proxsuite", "piqp", "exact"],
                "solver_library": solver_libraries(self.solver),
                "rejected_by_reason": dict(self.rejected.by_reason),
                "inbox_overflow": {"observation": self.observations.overflow, "event": self.events.overflow}}

    def counters(self) -> dict:
        """The telemetry counters (see the module docstring): the controller's numeric
        ``counters`` (integer ones summed over this run's controllers, i.e. across resyncs;
        other numbers, e.g. times, of the current controller), then the service's."""
        total = dict(self._retired)
        if self.controller is not None:
            for k, v in self.controller.counters.items():
                if _is_count(v):
                    total[k] = total.get(k, 0) + int(v)
                elif isinstance(v, numbers.Real):
                    total[k] = float(v)
        return {**total, "rejected": self.rejected.total, "stale": self.stale, "duplicates": self.duplicates,
                "resyncs": self.resyncs, "answered": self.answered, "diag_sanitised": self.diag_sanitised,
                "encode_errors": self.encode_errors, "ignored_events": self.ignored_events,
                "realtime": 1.0 if self.opt.mode == "realtime" else 0.0}

    def serve_queries(self) -> None:
        while (req := self.config_queries.get(0)) is not None:
            params = req.params
            unknown = set(params) - {"solver"}
            if unknown:
                req.reply_error(f"unknown parameter(s) {sorted(unknown)}; settable: solver")
                continue
            if "solver" in params:
                try:
                    ControllerConfig(solver=params["solver"])
                except ConfigError as exc:
                    req.reply_error(str(exc))
                    continue
                self.next_solver = params["solver"]
                log.info("solver %s from the next run (plant reset) on; the current run keeps %s", self.next_solver,
                         self.solver)
            req.reply(codec.encode_info(self.settings(), self.rig, tick=max(self.last_tick, 0),
                                        epoch=max(self.epoch, 0)))

    # ------------------------------------------------------------------ loop
    def run(self) -> int:
        """Serve until the end of the run; returns the exit code."""
        gc.collect()
        gc.freeze()  # long-lived objects out of the collector's way: shorter pauses in the loop
        start = time.monotonic()
        last_obs = start
        lost_since: float | None = None  # when the plant went away (None: not waiting for one)
        while True:
            self.serve_queries()
            end = self._event()
            if end is not None:
                code = self._on_event(end)
                if code is not None:
                    return code
            idle = lost_since is not None or self.controller is None
            items = self.observations.drain(_IDLE_WAIT if idle else _RUN_WAIT)
            now = time.monotonic()
            newest = self._newest_valid(items) if items else None
            if newest is not None:
                newest, arrival = newest  # only a valid observation counts as the plant's (not garbage traffic)
                last_obs = now
                if lost_since is not None:
                    log.info("observations again after %.1f s without a plant", now - lost_since)
                    lost_since = None
                self.handle(newest, arrival)
                continue
            if self.plant.gone.is_set():
                if lost_since is None:
                    end = self._event(wait=1.0)  # the end-of-run event may trail the token's removal
                    if end is not None:
                        code = self._on_event(end)
                        if code is not None:
                            return code
                    self._plant_lost()
                    lost_since = time.monotonic()
                elif (self.opt.plant_return_timeout is not None
                      and now - lost_since > self.opt.plant_return_timeout):
                    raise ReceiveTimeout(f"the plant went away and none came back within "
                                         f"{self.opt.plant_return_timeout:g} s (--plant-return-timeout); "
                                         f"{self.node.hint('plant')}")
                continue
            if lost_since is not None:  # its token is back, its observations are not (yet)
                log.info("a plant is present again (after %.1f s); waiting for its observations", now - lost_since)
                lost_since = None
                last_obs = now
                continue
            if not self._ran and now - start > self.opt.peer_timeout:
                raise ReceiveTimeout(f"no observation from plant on {self.keys.observation} within "
                                     f"{self.opt.peer_timeout:g} s; {self.node.hint('plant')}")
            if self._ran and now - last_obs > self.opt.idle_timeout:
                raise ReceiveTimeout(f"no observation from plant on {self.keys.observation} for "
                                     f"{self.opt.idle_timeout:g} s while the plant is present; "
                                     f"{self.node.hint('plant')}")

    def _on_event(self, event: Event) -> int | None:
        """Exit code for an end-of-run event, or ``None`` to go on (``serve``)."""
        if event == Event.RUN_END and self.opt.serve:
            log.info("run %d ended (%d commands sent); serving the next one", self.epoch, self.answered)
            self._forget_run()
            self._run_solvers.clear()  # that run is over: nothing resumes it
            return None
        return self._finish(event)

    def _plant_lost(self) -> None:
        was = f"run {self.epoch} at tick {self.last_tick}" if self.controller is not None else "no run"
        log.warning("the plant went away (liveliness token %s disappeared; %s); forgetting the run and waiting for a "
                    "plant (%s)", self.plant.key, was,
                    "unbounded" if self.opt.plant_return_timeout is None
                    else f"up to {self.opt.plant_return_timeout:g} s")
        self._forget_run()

    def _forget_run(self) -> None:
        """No run: the next observation starts one (tick 0) or joins one (tick > 0)."""
        self.controller = None
        self.epoch = -1
        self.last_tick = -1
        self._cached = None
        self._retired = Counter()

    def _event(self, wait: float = 0.0) -> Event | None:
        """The first valid event of the current run queued (waiting up to ``wait`` [s] for
        one), or ``None``; invalid ones are rejected, those of another epoch ignored (see
        the module docstring)."""
        item = self.events.get(wait)
        while item is not None:
            try:
                msg = codec.decode(item.payload, self.rig, Kind.EVENT)
            except CodecError as exc:
                self.rejected.add("event", exc)
            else:
                if self.controller is None or msg.header.epoch == self.epoch:
                    return msg.event
                self.ignored_events += 1
                if _log_now(self.ignored_events):
                    log.warning("ignoring event %s of epoch %d (tick %d): the current run is epoch %d (a replay onto "
                                "this rig's name, or a stray); %d such events so far", msg.event.name,
                                msg.header.epoch, msg.header.tick, self.epoch, self.ignored_events)
            item = self.events.get(0)
        return None

    def _finish(self, event: Event) -> int:
        if event == Event.RUN_END:
            log.info("run ended: %d commands sent, %d rejected, %d stale, %d duplicates", self.answered,
                     self.rejected.total, self.stale, self.duplicates)
            return 0
        log.error("the plant aborted the run")
        return 1

    def _newest_valid(self, items: list) -> codec.ObservationMessage | None:
        """The newest valid observation of ``items`` by (epoch, tick), not by arrival (an
        old observation re-sent behind a current one must not shadow it); the other valid
        ones count as stale, invalid ones as rejected. (``duplicates`` counts the repeated
        ticks answered with the cached command, see :meth:`handle`.)"""
        valid = []
        for item in items:
            try:
                valid.append((codec.decode(item.payload, self.rig, Kind.OBSERVATION), item.arrival))
            except CodecError as exc:
                self.rejected.add("observation", exc)
        if not valid:
            return None
        self.stale += len(valid) - 1
        return max(valid, key=lambda m: (m[0].header.epoch, m[0].header.tick))  # the first of equal keys

    def _streams_on(self, h, arrival: float) -> bool:
        """Whether the stale observation ``h`` looks like the next one of a live stream
        behind the newest answered: the first stale one, or one of the same epoch as the
        stale one before it with a later tick, or with the same tick re-sent at least
        :data:`_RESEND_MIN` later (lockstep re-sends). A burst of copies, or old ticks out
        of order, does not."""
        prev = self._stale_last
        self._stale_last = (h.epoch, h.tick, arrival)
        if prev is None:
            return True
        return h.epoch == prev[0] and (h.tick > prev[1] or (h.tick == prev[1] and arrival - prev[2] >= _RESEND_MIN))

    def handle(self, msg: codec.ObservationMessage, arrival: float | None = None) -> None:
        """Answer one (decoded, valid) observation that arrived at ``arrival``
        (``time.monotonic()`` [s]; default: now)."""
        h = msg.header
        if arrival is None:
            arrival = time.monotonic()
        if h.epoch > self.epoch or self.controller is None:
            self._new_run(h.epoch, h.tick)
        elif h.epoch < self.epoch or h.tick < self.last_tick:
            self.stale += 1
            if self._streams_on(h, arrival):
                self._stale_run += 1
            if self._stale_run < self.opt.stale_rejoin:
                return
            self.stale -= 1  # answered below
            self._rejoin(h)
        elif h.tick == self.last_tick:
            self.duplicates += 1
            if self._cached is not None:
                self.pub_cmd.put(self._cached)
            return
        elif h.tick - self.last_tick > self.opt.resync_gap:
            self._resync(h.tick)
        self._stale_run, self._stale_last = 0, None
        cmd, diag = self.controller.step(msg.observation)
        v = self._sanitised(diag.to_vector(), h)
        self.last_tick = h.tick
        self._cached = self._encode_command(cmd, v, h)
        if self._cached is None:
            return
        self.pub_cmd.put(self._cached)
        self.answered += 1
        try:
            tel = codec.encode_telemetry(v, wire_fields(self.counters()), self.rig, tick=h.tick, sim_time=h.sim_time,
                                         epoch=h.epoch)
        except CodecError as exc:
            self._encode_error("telemetry", exc, h, "its telemetry is skipped")
            return
        self.pub_tel.put(tel)

    def _sanitised(self, v: np.ndarray, h) -> np.ndarray:
        """The diagnostics vector ``v`` with ±inf entries as NaN (the wire format allows
        NaN, not ±inf), counted in ``diag_sanitised``; ``h``: the observation's header."""
        bad = np.isinf(v)
        if not bad.any():
            return v
        v = np.where(bad, np.nan, v)
        self.diag_sanitised += 1
        if _log_now(self.diag_sanitised):
            log.warning("observation epoch %d, tick %d: the controller's diagnostics %s are ±inf (an extreme "
                        "observation, e.g. a joint angle far out of range); answered with them as NaN (%d such ticks "
                        "so far: diag_sanitised; logged the first time and every %dth)", h.epoch, h.tick,
                        ", ".join(_DIAG_NAMES[i] for i in np.flatnonzero(bad)), self.diag_sanitised, _LOG_EVERY)
        return v

    def _encode_command(self, cmd, v: np.ndarray, h) -> bytes | None:
        """The COMMAND answering the observation of header ``h``; if it cannot be encoded,
        the same torques with all diagnostics NaN, or ``None`` (not answerable: torques that
        cannot be encoded), counted in ``encode_errors`` and logged."""
        try:
            return codec.encode_command(cmd, v, self.rig, sim_time=h.sim_time, epoch=h.epoch)
        except CodecError as exc:
            first = exc
        try:
            data = codec.encode_command(cmd, np.full_like(v, np.nan), self.rig, sim_time=h.sim_time, epoch=h.epoch)
        except CodecError as exc:
            self._encode_error("command", first, h, f"the tick is not answered ({exc})")
            return None
        self._encode_error("command", first, h, "answered with all diagnostics NaN")
        return data

    def _encode_error(self, what: str, exc: CodecError, h, outcome: str) -> None:
        self.encode_errors += 1
        if _log_now(self.encode_errors):
            log.error("observation epoch %d, tick %d: cannot encode the %s (%s); %s (%d encoding errors so far: "
                      "encode_errors; logged the first time and every %dth)", h.epoch, h.tick, what, exc, outcome,
                      self.encode_errors, _LOG_EVERY)

    def _new_run(self, epoch: int, tick: int) -> None:
        """A fresh controller for the run of ``epoch``, starting (``tick`` 0) or joining it.
        A run joined again within its epoch keeps the solver it ran with; only a new run
        (a new epoch, or tick 0) takes ``next_solver``."""
        if tick != 0 and epoch in self._run_solvers:
            self.solver = self._run_solvers[epoch]
        else:
            self.solver = self.next_solver
            self._run_solvers.pop(epoch, None)
            self._run_solvers[epoch] = self.solver
            while len(self._run_solvers) > _SOLVER_EPOCHS:
                del self._run_solvers[next(iter(self._run_solvers))]
        self.controller = DualStageController(dataclasses.replace(self.config, solver=self.solver), self.model)
        self.epoch = epoch
        self.last_tick = -1
        self._cached = None
        self._retired = Counter()
        self._ran = True
        log.info("run %d: controller with solver %s (LP %s, QP %s)", epoch, self.solver,
                 *solver_libraries(self.solver).values())
        if tick != 0:
            self.controller.join()
            self.resyncs += 1
            log.warning("joined run %d at tick %d (not from its start): resuming the running task (resync %d)",
                        epoch, tick, self.resyncs)

    def _controller_counts(self) -> dict[str, int]:
        """The integer counters of the current controller (retired when it is replaced)."""
        return {k: int(v) for k, v in self.controller.counters.items() if _is_count(v)}

    def _rejoin(self, h) -> None:
        """The observations that look old are the plant's stream: the newest answered one
        was a stray; a fresh controller joins the stream at ``h`` (the run's counters carry
        over within one epoch)."""
        self.rejoins += 1
        log.warning("%d observations in a row older than the newest answered (epoch %d, tick %d), the last at epoch "
                    "%d, tick %d: that one was a stray ahead of the plant's stream; forgetting it and joining the "
                    "stream (rejoin %d)", self._stale_run, self.epoch, self.last_tick, h.epoch, h.tick, self.rejoins)
        retired = self._retired + Counter(self._controller_counts()) if h.epoch == self.epoch else Counter()
        self._forget_run()
        self._new_run(h.epoch, h.tick)
        self._retired = retired

    def _resync(self, tick: int) -> None:
        """A fresh controller joins the running task (the observation tick jumped)."""
        gap = tick - self.last_tick
        self._retired.update(self._controller_counts())
        self.controller = DualStageController(dataclasses.replace(self.config, solver=self.solver), self.model)
        self.controller.join()
        self.resyncs += 1
        self._cached = None
        log.warning("observation tick jumped from %d to %d (%d ticks > resync gap %d: this controller was frozen or "
                    "cut off, its state is stale); a fresh controller joins the running task (resync %d)",
                    self.last_tick, tick, gap, self.opt.resync_gap, self.resyncs)


def _is_count(v) -> bool:
    """An integer counter (bool counts as 0/1)."""
    return isinstance(v, numbers.Integral)


# ---------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--peer-timeout", type=float, default=30.0, help="wait for the first observation [s]")
    p.add_argument("--idle-timeout", type=float, default=30.0,
                   help="longest gap between observations while a plant is present (its liveliness token is "
                        "there) [s] (default 30); a plant that went away is waited for instead "
                        "(--plant-return-timeout)")
    p.add_argument("--plant-return-timeout", type=float, default=None,
                   help="after the plant went away (killed, or frozen longer than the zenoh lease) wait this long "
                        "for a plant to come back [s] (default: unbounded); meanwhile the controller idles")
    p.add_argument("--resync-gap", type=int, default=25,
                   help="an observation more than this many ticks after the last answered one (this controller "
                        "was frozen or cut off) makes a fresh controller join the running task [ticks] (default 25)")
    p.add_argument("--stale-rejoin", type=int, default=3,
                   help="after this many observations in a row older than the newest answered one, that one was "
                        "a stray ahead of the plant's stream: forget it and join the stream [observations] "
                        "(default 3)")
    p.add_argument("--serve", action="store_true", help="keep serving after the end of a run (next plant / reset)")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``fingergait controller`` (exit code)."""
    from .cli import build_spec
    from .options import network_options
    from .signals import EXIT_SIGINT, EXIT_SIGTERM, Terminated, install

    install()
    spec = build_spec(args)
    options = ControllerOptions(mode=args.mode, peer_timeout=args.peer_timeout, idle_timeout=args.idle_timeout,
                                serve=args.serve, resync_gap=args.resync_gap, stale_rejoin=args.stale_rejoin,
                                plant_return_timeout=args.plant_return_timeout)
    node = Node(args.rig, "controller", network_options(args))
    try:
        service = ControllerService(spec, options, node)
        log.info("controller ready: rig %s, %s, solver %s (%s)", args.rig, options.mode, service.solver,
                 node.options.where)
        return service.run()
    except (KeyboardInterrupt, Terminated) as exc:
        log.warning("interrupted (%s)", exc or "SIGINT")
        return EXIT_SIGTERM if isinstance(exc, Terminated) else EXIT_SIGINT
    except TransportError as exc:
        log.error("%s", exc)
        return 1
    finally:
        node.close(2.0)
