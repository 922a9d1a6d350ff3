"""``fingergait plant``: the MuJoCo plant as a process, talking to a controller over zenoh.

The plant is built from the run options exactly like the in-process run
(:func:`stack.experiment.plant_config`, :func:`~stack.experiment.start_configuration`),
records with the same :class:`~stack.experiment.Recorder` (observation, applied torques,
the diagnostics vector carried by each command) and writes the same output folder, with
a ``transport`` section added to the summary (:class:`services.figures.TransportFigures`).

Modes:

* **lockstep**: publish observation k, wait (``command_timeout``) for the command of tick
  k, step. Observations are re-published every ``resend_interval`` while waiting (the
  controller answers a repeated tick with its cached command). Deterministic: same
  summary and series as ``fingergait run`` except timing fields (``tick_us``,
  ``tick_cpu_us``, ``stage_us_p50``, the ``t_*``/``tick_s``/``tick_cpu_s`` series). When the controller's liveliness
  token disappears the plant does not abort at once: the physics is paused anyway, so
  it keeps re-publishing and waits up to ``command_timeout`` for a (restarted)
  controller to answer (which then joins the running task, see
  :mod:`services.controller_service`).
* **realtime**: tick k starts at the deadline t₀ + k·control_dt (monotonic clock; the
  plant sleeps until the deadline, it never waits for the controller). A command is
  accepted until ``late_after`` after the deadline; otherwise :class:`LatePolicy`
  applies the previous command (if at most ``max_held_ticks`` old), else a **safe hold**:
  a joint position hold τ = τ_last + K·(q_hold − q) − D·q̇, released after ``hold_time``
  (the torques ramp to −D·q̇ over ``hold_release``: an unsupervised hand must not squeeze
  forever; the object may then drop). The clock starts when the command of the first
  tick has arrived (lockstep-style, so solver warm-up is not counted as lateness).

Watchdog: in realtime mode the deadline schedule itself is the watchdog on the tick
counter (a liveliness token alone misses a hung controller: zenoh's threads keep it
alive). The plant logs one line when a safe hold starts (tick, periods since the last
fresh command), when it releases and when commands come back (with how far the object
moved meanwhile), and when the controller's token disappears or appears again (a
rejoined controller's settings are checked in the background, a mismatch aborts the
run). When safe holds are frequent (more than 10 within 10 s, as on a loaded machine)
only those lasting ≥ 50 ticks are logged one by one, the others are summed up every
10 s. Counters (safe-hold episodes and ticks, release ticks, most periods without a
command, controller joins, non-finite torques replaced) are in ``plant/info``, the
telemetry (those the wire format has fields for) and the summary's ``transport``
section, which also lists the safe holds (``safe_holds``, up to 1000); the series
``command_state`` has the state of every tick (:data:`services.late_policy.STATES`) and
``command_tick`` the tick of the observation that the newest command (applied or held
on) answers.

Every tick the plant publishes telemetry (DROP): the applied diagnostics and the
transport counters. Queries: ``plant/info`` (state) and ``plant/reset`` (restart the run
from the start configuration with a new epoch at the next tick).
"""


from __future__ import annotations

import argparse
import dataclasses
import gc
import logging
import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stack import codec
from stack.codec import CodecError, Event, Kind
from stack.controller import DIAG_FIELDS
from stack.experiment import (ExperimentSpec, Recorder, RunResult, n_ticks, plant_config, start_configuration,
                              summarize)
from stack.messages import TorqueCommand
from stack.model import HandModel
from stack.plant import Plant

from .figures import TransportFigures, not_on_wire
from .late_policy import SAFE_STATES, STATES, Applied, LatePolicy
from .options import spec_fingerprint
from .transport import Node, ReceiveTimeout, TransportError

log = logging.getLogger("fingergait.plant")

#: Default acceptance window of a realtime command after its tick's deadline [control periods].
LATE_AFTER_FRACTION = 0.85
#: Longest single wait for a lockstep command between answering info queries [s].
_WAIT_SLICE = 0.1
#: Safe-hold log lines: when more than _HOLD_LOG_BURST holds started within _HOLD_LOG_WINDOW [s]
#: (a loaded machine: many holds of a few ticks), a hold is logged only once it has lasted
#: _HOLD_LOG_DELAY ticks; the others are summed up in one line per window.
_HOLD_LOG_BURST = 10
_HOLD_LOG_WINDOW = 10.0
_HOLD_LOG_DELAY = 50
#: Safe-hold episodes listed in the summary (the counters count all).
_MAX_EPISODES = 1000
_TICK_S = sum(n for name, n in DIAG_FIELDS[:[f for f, _ in DIAG_FIELDS].index("tick_s")])


@dataclass(frozen=True)
class PlantOptions:
    """How the plant process runs (times in [s]).

    Attributes:
        mode: ``"lockstep"`` or ``"realtime"``.
        peer_timeout: Wait for the controller at the start (its liveliness token, then its
            subscription to the observations).
        command_timeout: Lockstep: longest wait for one command.
        resend_interval: Lockstep: re-publish the observation after this long without an answer.
        late_after: Realtime: a command is accepted until this long after its tick's
            deadline (default 0.85·control_dt: the rest of the period is for the plant step).
        max_held_ticks: Realtime: largest age of the newest command (ticks since the
            observation it answers) served as the previous command; older: safe hold.
        hold_damping: Realtime: joint damping D of the safe hold [N·m·s/rad].
        hold_stiffness: Realtime: joint stiffness K of the safe hold [N·m/rad].
        hold_time: Realtime: longest continuous safe hold before the release [s].
        hold_release: Realtime: duration of the release ramp to damping only [s].
    """

    mode: str = "lockstep"
    peer_timeout: float = 30.0
    command_timeout: float = 5.0
    resend_interval: float = 0.5
    late_after: float | None = None
    max_held_ticks: int = 5
    hold_damping: float = 0.05
    hold_stiffness: float = 10.0
    hold_time: float = 10.0
    hold_release: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {self.mode!r}")
        for name in ("hold_damping", "hold_stiffness"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in ("peer_timeout", "command_timeout", "resend_interval", "hold_time", "hold_release"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0 [s], got {v}")
        if self.late_after is not None and not (math.isfinite(self.late_after) and self.late_after > 0):
            raise ValueError(f"late_after must be > 0 [s], got {self.late_after}")


class PlantService:
    """One plant process (see the module docstring).

    Args:
        spec: The experiment (from the run options).
        options: Mode and timeouts.
        node: The zenoh node (rig and endpoints).
    """

    def __init__(self, spec: ExperimentSpec, options: PlantOptions, node: Node) -> None:
        self.spec = spec
        self.opt = options
        self.node = node
        self.rig = node.rig
        self.keys = node.keys
        cfg = plant_config(spec)
        self.plant = Plant(cfg)
        self.q0 = start_configuration(spec, HandModel(cfg.urdf, armature=spec.armature))
        self.n = n_ticks(spec)
        self.dt = spec.controller.control_dt
        self.late_after = options.late_after if options.late_after is not None else LATE_AFTER_FRACTION * self.dt
        self.fingerprint = spec_fingerprint(spec)
        lockstep = options.mode == "lockstep"
        self.pub_obs = node.publisher(self.keys.observation, lockstep=lockstep)
        self.pub_tel = node.publisher(self.keys.plant_telemetry, telemetry=True)
        self.pub_event = node.publisher(self.keys.event, lockstep=True)
        self.commands = node.subscribe(self.keys.command, capacity=64)
        self.info_queries = node.serve(self.keys.plant_info)
        self.reset_queries = node.serve(self.keys.plant_reset)
        self.controller = node.presence("controller")
        self.policy = LatePolicy(options.max_held_ticks, options.hold_damping, options.hold_stiffness,
                                 options.hold_time, options.hold_release, self.dt)
        self.epoch = 0
        self.controller_info: dict = {}
        self._pending_resets: list = []
        self._controller_alive = False
        self._check_thread: threading.Thread | None = None
        self._check_error: TransportError | None = None
        self._start_epoch()
        node.announce()
        log.info("telemetry carries %s; also in plant/info and the summary: %s",
                 ", ".join(self.figures.telemetry()), ", ".join(not_on_wire(self.figures.counters())))

    # ------------------------------------------------------------------ run state
    def _start_epoch(self) -> None:
        self.obs = self.plant.reset(self.q0)
        self.rec = Recorder(self.n)
        self.figures = TransportFigures(self.opt.mode, log, self.policy)
        self.policy.reset()
        self.late = np.zeros(self.n, bool)
        self.rtt = np.full(self.n, np.nan)
        self.answer_delay = np.full(self.n, np.nan)
        self._pub_wall: dict[int, float] = {}
        self._started = False
        self._k0 = 0
        self._t0 = 0.0
        self._pub_time: dict[int, float] = {}
        self._last_cmd_tick = -1
        self._t_prev_tick: float | None = None
        self._handshaken = False
        self.state = np.zeros(self.n, np.int8)
        self.command_tick = np.full(self.n, -1, np.int64)
        self._prev_state = "fresh"
        self._hold: dict | None = None
        self._logged_holds: deque = deque(maxlen=_HOLD_LOG_BURST)  # when the last safe holds were logged
        self._unlogged_holds = 0
        self._unlogged_since = time.monotonic()
        self._gone_at: int | None = None
        self.figures.controller_joins = int(self._controller_alive)

    # ------------------------------------------------------------------ queries
    def info(self) -> dict:
        """State of the plant (the ``plant/info`` reply)."""
        return {"process": "plant", "rig": self.rig, "mode": self.opt.mode, "epoch": self.epoch,
                "tick": self.rec.i, "n_ticks": self.n, "t": self.obs.t, "control_dt": self.dt,
                "physics_dt": self.spec.physics_dt, "object": dataclasses.asdict(self.spec.object),
                "fingerprint": self.fingerprint, "controller_present": self.controller.alive.is_set(),
                "late_after_s": self.late_after, "command_state": self._prev_state,
                "safe_hold": self._hold_info(), "transport": self.figures.counters(),
                "rejected_by_reason": dict(self.figures.rejected.by_reason),
                "inbox_overflow": {"command": self.commands.overflow}}

    def _hold_info(self) -> dict | None:
        """The safe hold in progress (``None``: none)."""
        if self._hold is None:
            return None
        return {"from_tick": self._hold["from_tick"], "ticks": self.rec.i - self._hold["from_tick"],
                "release_fraction": self.policy.release_fraction(self.rec.i)}

    def _serve_info(self) -> None:
        while (req := self.info_queries.get(0)) is not None:
            req.reply(codec.encode_info(self.info(), self.rig, tick=self.rec.i, sim_time=self.obs.t,
                                        epoch=self.epoch))

    def serve_queries(self) -> None:
        """Answer pending ``info`` queries; queue ``reset`` requests (done between ticks)."""
        self._serve_info()
        while (req := self.reset_queries.get(0)) is not None:
            self._pending_resets.append(req)

    def _apply_resets(self) -> None:
        if not self._pending_resets:
            return
        self.epoch += 1
        log.info("reset requested: restarting the run (epoch %d)", self.epoch)
        self._start_epoch()
        for req in self._pending_resets:
            req.reply(codec.encode_info({"reset": True, "epoch": self.epoch}, self.rig, epoch=self.epoch))
        self._pending_resets.clear()

    # ------------------------------------------------------------------ handshake
    def wait_for_controller(self) -> None:
        """Wait for the controller's liveliness token, check its settings, then wait for its
        subscription to the observations (each wait at most ``peer_timeout`` [s])."""
        deadline = time.monotonic() + self.opt.peer_timeout
        while not self.controller.alive.wait(0.05):
            self.serve_queries()
            if time.monotonic() > deadline:
                raise ReceiveTimeout(f"no controller (liveliness token {self.controller.key}) within "
                                     f"{self.opt.peer_timeout:g} s; {self.node.hint('controller')}")
        self._check_controller()
        self._watch_controller()
        if not self.pub_obs.wait_matching(self.opt.peer_timeout):
            raise ReceiveTimeout(f"the controller's liveliness token is there, but nothing subscribes to "
                                 f"{self.keys.observation} within {self.opt.peer_timeout:g} s (--peer-timeout); "
                                 f"{self.node.hint('controller')}")

    def _check_controller(self) -> None:
        self._verify_controller(self._query_controller())
        self._handshaken = True

    def _query_controller(self) -> dict:
        reply = self.node.query(self.keys.controller_config, timeout=5.0, hint=self.node.hint("controller"))
        try:
            return codec.decode(reply, self.rig, Kind.INFO).info
        except CodecError as exc:
            raise TransportError(f"invalid reply from {self.keys.controller_config}: {exc}") from None

    def _verify_controller(self, info: dict) -> None:
        """Raises :class:`TransportError` when the controller's settings do not fit."""
        if info.get("mode") != self.opt.mode:
            raise TransportError(f"the controller runs in {info.get('mode')!r} mode, this plant in "
                                 f"{self.opt.mode!r}: start both with the same --mode")
        if info.get("control_dt") != self.dt:
            raise TransportError(f"control period mismatch: controller {info.get('control_dt')} s, "
                                 f"plant {self.dt} s: start both with the same run options")
        if info.get("fingerprint") != self.fingerprint:
            log.warning("the controller was started with other run options (fingerprint %s, plant %s)",
                        info.get("fingerprint"), self.fingerprint)
        self.controller_info = info

    def _check_rejoined(self) -> None:
        """Background thread: query and verify a controller that (re)appeared during the
        run (the loop must not block on the query). A mismatch is raised by the loop
        (:meth:`_raise_check_error`); an unanswered query only logs (the controller may be
        gone again: the late policy handles that)."""
        try:
            self._verify_controller(self._query_controller())
        except ReceiveTimeout as exc:
            log.warning("could not check the settings of the rejoined controller: %s", exc)
        except TransportError as exc:
            self._check_error = exc

    def _raise_check_error(self) -> None:
        if self._check_error is not None:
            exc, self._check_error = self._check_error, None
            raise TransportError(f"rejoined controller: {exc}")

    def _watch_controller(self) -> None:
        """Count and log the controller's liveliness token appearing / disappearing."""
        alive = self.controller.alive.is_set()
        if alive == self._controller_alive:
            return
        self._controller_alive = alive
        k = self.rec.i
        if alive:
            self.figures.controller_joins += 1
            if self._gone_at is not None or self.figures.controller_joins > 1:
                log.warning("controller back at tick %d (join %d of this run); checking its settings", k,
                            self.figures.controller_joins)
                if self._check_thread is None or not self._check_thread.is_alive():
                    self._check_thread = threading.Thread(target=self._check_rejoined, name="controller-check",
                                                          daemon=True)
                    self._check_thread.start()
            self._gone_at = None
            return
        self._gone_at = k
        if self.opt.mode == "lockstep":
            log.warning("the controller went away at tick %d (liveliness token %s disappeared); re-publishing "
                        "and waiting up to %g s (command timeout) for a controller to resume", k, self.controller.key,
                        self.opt.command_timeout)
        else:
            log.warning("the controller went away at tick %d (liveliness token %s disappeared); holding the last "
                        "command, then the safe hold", k, self.controller.key)

    # ------------------------------------------------------------------ loop
    def run(self) -> RunResult:
        """Run until ``n_ticks`` are recorded (restarting on reset) and return the result."""
        self.wait_for_controller()
        gc.collect()
        gc.freeze()  # long-lived objects out of the collector's way: shorter pauses in the loop
        while self.rec.i < self.n:
            self.serve_queries()
            self._apply_resets()
            if not self._handshaken:
                self._check_controller()
            self._watch_controller()
            self._raise_check_error()
            self._tick()
        self.end(Event.RUN_END)
        return self.result()

    def end(self, event: Event) -> None:
        """Tell the controller the run is over."""
        self.pub_event.put(codec.encode_event(event, self.rig, tick=self.rec.i, sim_time=self.obs.t,
                                              epoch=self.epoch))

    def wait_controller_gone(self, timeout: float) -> bool:
        """After :meth:`end`: wait until the controller's token disappears."""
        return self.controller.gone.wait(timeout) or not self.controller.alive.is_set()

    def _publish_observation(self) -> None:
        k = self.rec.i
        self._pub_time[k] = time.monotonic()
        self._pub_time.pop(k - 200, None)
        wall = time.time()
        self._pub_wall[k] = wall
        self._pub_wall.pop(k - 200, None)
        self.pub_obs.put(codec.encode_observation(self.obs, self.rig, epoch=self.epoch, wall_time=wall))

    def _tick(self) -> None:
        k = self.rec.i
        now = time.monotonic()
        if self.opt.mode == "lockstep" or not self._started:
            self._publish_observation()
            msg = self._await_command(k, now + self.opt.command_timeout, resend=True)
            if msg is None:
                gone = (f" (the controller went away at tick {self._gone_at} and none came back)"
                        if self._gone_at is not None else "")
                raise ReceiveTimeout(f"no command for tick {k} on {self.keys.command} within "
                                     f"{self.opt.command_timeout:g} s{gone}; {self.node.hint('controller')}")
            applied = self.policy.fresh(msg.command.tau, msg.diag, k, self.obs.qdot)
            if not self._started:
                self._started = True
                self._k0 = k
                self._t0 = time.monotonic()
        else:
            deadline = self._t0 + (k - self._k0) * self.dt
            if now < deadline:
                time.sleep(deadline - now)
            elif now - deadline > self.dt:
                # more than a period behind (the plant itself stalled): re-anchor the schedule
                # instead of bursting through ticks whose windows have passed
                self.figures.overruns += 1
                self.figures.slip += now - deadline
                self._t0 += now - deadline
                deadline = now
            self._publish_observation()
            msg = self._await_command(k, deadline + self.late_after, resend=False)
            if msg is not None:
                applied = self.policy.fresh(msg.command.tau, msg.diag, k, self.obs.qdot)
            else:
                applied = self.policy.late(k, self.obs.q, self.obs.qdot)
                self.late[k] = True
        self._report(k, applied)
        self.state[k] = STATES[applied.state]
        self.command_tick[k] = self.policy.tick
        self.rec.record(self.obs, applied.tau, applied.diag)
        obs_tick = self.obs
        self.obs = self.plant.step(TorqueCommand(k, applied.tau))
        t = time.monotonic()
        if self._t_prev_tick is not None:
            self.figures.period.append(t - self._t_prev_tick)
        self._t_prev_tick = t
        self.pub_tel.put(codec.encode_telemetry(applied.diag, self.figures.telemetry(), self.rig, tick=k,
                                                sim_time=obs_tick.t, epoch=self.epoch))

    def _report(self, k: int, applied: Applied) -> None:
        """Log the transitions of the command state (before tick k is recorded)."""
        prev, new = self._prev_state, applied.state
        self._prev_state = new
        if applied.nonfinite and self.policy.nonfinite_ticks == 1:
            log.error("tick %d: the %s torques are not finite; applying damping only (further such ticks are only "
                      "counted: nonfinite_ticks)", k, new)
        if new in SAFE_STATES and prev not in SAFE_STATES:
            p = self.policy
            self._hold = {"from_tick": k, "periods_after_fresh": k - p.last_fresh_tick,
                          "newest_command_tick": p.tick, "last_fresh_tick": p.last_fresh_tick, "released": False,
                          "object_pos": self.obs.object_pos.copy(), "yaw": self.rec.rotation, "logged": False}
            now = time.monotonic()
            if not (len(self._logged_holds) == _HOLD_LOG_BURST and now - self._logged_holds[0] < _HOLD_LOG_WINDOW):
                self._log_hold_start("")
        elif new in SAFE_STATES and not self._hold["logged"] and k - self._hold["from_tick"] >= _HOLD_LOG_DELAY:
            self._log_hold_start(f" (logged {_HOLD_LOG_DELAY} ticks late: frequent short safe holds)")
        if new == "release" and prev == "safe":
            self._hold["released"] = True
            log.warning("safe hold for %g s without a command: releasing the grasp from tick %d over %g s "
                        "(damping only afterwards; the object may drop)", self.opt.hold_time, k, self.opt.hold_release)
        elif prev in SAFE_STATES and new not in SAFE_STATES:
            logged = self._hold["logged"]
            ep = self._close_hold(k)
            if logged:
                log.warning("commands back at tick %d after %d ticks (%.3f s) of safe hold; the object moved %.2f mm "
                            "and turned %.2f mrad meanwhile", k, ep["ticks"], ep["ticks"] * self.dt,
                            ep["object_moved_m"] * 1e3, ep["object_turned_rad"] * 1e3)
            else:
                self._unlogged_holds += 1
        now = time.monotonic()
        if self._unlogged_holds and now - self._unlogged_since >= _HOLD_LOG_WINDOW:
            log.warning("%d more safe holds shorter than %d ticks in the last %.0f s (not logged one by one; all in "
                        "the summary's transport.safe_holds)", self._unlogged_holds, _HOLD_LOG_DELAY,
                        now - self._unlogged_since)
            self._unlogged_holds, self._unlogged_since = 0, now

    def _log_hold_start(self, note: str) -> None:
        h = self._hold
        h["logged"] = True
        self._logged_holds.append(time.monotonic())
        log.warning("safe hold from tick %d, %d periods after the last fresh command (tick %d; newest command answers "
                    "tick %d)%s: position hold K=%g N·m/rad, D=%g N·m·s/rad, released after %g s", h["from_tick"],
                    h["periods_after_fresh"], h["last_fresh_tick"], h["newest_command_tick"], note,
                    self.opt.hold_stiffness, self.opt.hold_damping, self.opt.hold_time)

    def _close_hold(self, k: int) -> dict:
        """End the current safe-hold episode at tick k (exclusive) and record it."""
        h, self._hold = self._hold, None
        ep = {"from_tick": h["from_tick"], "ticks": k - h["from_tick"], "periods_after_fresh": h["periods_after_fresh"],
              "newest_command_tick": h["newest_command_tick"], "released": h["released"],
              "object_moved_m": float(np.linalg.norm(self.obs.object_pos - h["object_pos"])),
              "object_turned_rad": float(self.rec.rotation - h["yaw"])}
        if len(self.figures.safe_holds) < _MAX_EPISODES:
            self.figures.safe_holds.append(ep)
        return ep

    def _await_command(self, k: int, until: float, resend: bool):
        """The command of tick k, or ``None`` at ``until`` (monotonic [s])."""
        next_resend = time.monotonic() + self.opt.resend_interval
        while True:
            now = time.monotonic()
            wait = until - now
            if resend:
                wait = min(wait, next_resend - now, _WAIT_SLICE)
            item = self.commands.get(wait)
            if item is None:
                now = time.monotonic()
                if now >= until:
                    return None
                if resend:  # lockstep (or the first realtime tick): the physics waits; stay responsive
                    self._serve_info()
                    self._watch_controller()
                if resend and now >= next_resend:
                    self.figures.resends += 1
                    self.pub_obs.put(codec.encode_observation(self.obs, self.rig, epoch=self.epoch))
                    next_resend = now + self.opt.resend_interval
                continue
            try:
                msg = codec.decode(item.payload, self.rig, Kind.COMMAND)
            except CodecError as exc:
                self.figures.rejected.add("command", exc)
                continue
            h = msg.header
            if h.epoch != self.epoch or h.tick > k or h.tick <= self._last_cmd_tick:
                self.figures.stale += 1
                continue
            sent = self._pub_time.get(h.tick)
            if sent is not None:
                self.figures.add_round_trip(item.arrival - sent, float(msg.diag[_TICK_S]))
            self._last_cmd_tick = h.tick
            if h.tick == k:
                self.rtt[k] = item.arrival - sent if sent is not None else np.nan
                self.answer_delay[k] = h.wall_time - self._pub_wall.get(k, np.nan)
                return msg
            # an older tick's command arriving after its deadline: the newest "previous" command
            self.figures.late_arrivals += 1
            self.policy.remember(msg.command.tau, msg.diag, h.tick)

    # ------------------------------------------------------------------ result
    def _summary_spec(self) -> ExperimentSpec:
        """The spec with the solver the controller runs this epoch with: the one in use if
        its settings were read during this epoch's run (a rejoin check), else the one it
        starts the next run with (the handshake before the run)."""
        info = self.controller_info
        if info.get("running") and info.get("epoch") == self.epoch:
            solver = info.get("solver")
        else:
            solver = info.get("next_solver") or info.get("solver")
        if solver and solver != self.spec.controller.solver:
            return dataclasses.replace(self.spec, controller=dataclasses.replace(self.spec.controller, solver=solver))
        return self.spec

    def result(self, completed: bool = True) -> RunResult:
        """Summary (with the ``transport`` section) and series of what was recorded."""
        if self._hold is not None:
            self._close_hold(self.rec.i)  # a safe hold lasting until the end of the run
        if self._unlogged_holds:
            log.warning("%d more safe holds shorter than %d ticks (not logged one by one)", self._unlogged_holds,
                        _HOLD_LOG_DELAY)
            self._unlogged_holds = 0
        series = self.rec.series()
        summary = summarize(self._summary_spec(), series)
        summary["transport"] = {**self.figures.summary(), "command_inbox_overflow": self.commands.overflow,
                                "rig": self.rig, "epoch": self.epoch,
                                "late_after_us": self.late_after * 1e6, "max_held_ticks": self.opt.max_held_ticks,
                                "safe_hold_settings": {"stiffness": self.opt.hold_stiffness,
                                                       "damping": self.opt.hold_damping,
                                                       "hold_time_s": self.opt.hold_time,
                                                       "release_s": self.opt.hold_release},
                                "controller_fingerprint_matches":
                                    self.controller_info.get("fingerprint") == self.fingerprint}
        summary["completed"] = completed
        i = self.rec.i
        series = {**series, "late": self.late[:i].copy(), "round_trip_s": self.rtt[:i].copy(),
                  "answer_delay_s": self.answer_delay[:i].copy(), "command_state": self.state[:i].copy(),
                  "command_tick": self.command_tick[:i].copy()}
        return RunResult(summary, series)


# ---------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/<rig>-<mode>)")
    p.add_argument("--quiet", action="store_true", help="do not print the summary")
    p.add_argument("--peer-timeout", type=float, default=30.0, help="wait for the controller [s] (default 30)")
    p.add_argument("--command-timeout", type=float, default=5.0,
                   help="lockstep: wait for one command [s] (also how long a vanished controller is waited for "
                        "to come back)")
    p.add_argument("--late-after", type=float, help="realtime: accept a command until this long after its "
                                                    "tick's deadline [s] (default 0.85 control period)")
    p.add_argument("--max-held-ticks", type=int, default=5, help="realtime: a late tick gets the previous command "
                                                                 "if it is at most this many ticks old, else the "
                                                                 "safe hold")
    g = p.add_argument_group(
        "safe hold (realtime)",
        "When the newest command is more than --max-held-ticks old (the controller stopped answering, hung or "
        "was killed) the plant holds the joints where they are: tau = tau_last + K (q_hold - q) - D qdot, "
        "q_hold the joint angles at the first tick of the hold. After --hold-time seconds of continuous safe hold "
        "the torques ramp linearly over --hold-release seconds to -D qdot (an unsupervised hand must not squeeze "
        "forever; the object may then drop). The next command ends the hold. Non-finite torques are never "
        "applied (damping only, counted as nonfinite_ticks).")
    g.add_argument("--hold-stiffness", type=float, default=10.0, help="safe hold joint stiffness K [N·m/rad] "
                                                                      "(default 10)")
    g.add_argument("--hold-damping", type=float, default=0.05, help="safe hold joint damping D [N·m·s/rad] "
                                                                    "(default 0.05)")
    g.add_argument("--hold-time", type=float, default=10.0, help="longest continuous safe hold before the release "
                                                                 "[s] (default 10)")
    g.add_argument("--hold-release", type=float, default=1.0, help="duration of the release ramp [s] (default 1)")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``fingergait plant`` (exit code)."""
    from .cli import build_spec
    from .options import network_options
    from .outputs import check_output_folder, print_digest
    from .signals import EXIT_SIGINT, EXIT_SIGTERM, Terminated, install

    install()
    spec = build_spec(args)
    options = PlantOptions(mode=args.mode, peer_timeout=args.peer_timeout, command_timeout=args.command_timeout,
                           late_after=args.late_after, max_held_ticks=args.max_held_ticks,
                           hold_damping=args.hold_damping, hold_stiffness=args.hold_stiffness,
                           hold_time=args.hold_time, hold_release=args.hold_release)
    out = args.out if args.out is not None else Path(f"runs/{args.rig}-{args.mode}")
    check_output_folder(out)  # before anything runs, not when the run is over
    node = Node(args.rig, "plant", network_options(args))
    service = None
    code = 1
    try:
        service = PlantService(spec, options, node)
        log.info("plant ready: rig %s, %s, %d ticks of %.1f ms (%s)", args.rig, options.mode, service.n,
                 service.dt * 1e3, node.options.where)
        result = service.run()
        if _write(out, result, "the run"):
            if not args.quiet:
                print_digest(result.summary, out)
            code = 0
        service.wait_controller_gone(2.0)
    except (KeyboardInterrupt, Terminated) as exc:
        code = EXIT_SIGTERM if isinstance(exc, Terminated) else EXIT_SIGINT
        log.warning("interrupted (%s)", exc or "SIGINT")
        _abort(service, out)
    except (TransportError, CodecError) as exc:  # CodecError: e.g. a non-finite observation to publish
        log.error("%s", exc)
        _abort(service, out)
    finally:
        node.close(2.0)
    return code


def _write(out: Path, result: RunResult, what: str) -> bool:
    """Write ``result`` into the output folder ``out``; an error (full disk, a file in the
    way) is logged naming ``--out``. Returns whether it was written."""
    from .outputs import write_run

    try:
        write_run(out, result.summary, result.series)
    except OSError as exc:
        log.error("--out %s: cannot write %s: %s", out, what, exc)
        return False
    return True


def _abort(service: PlantService | None, out) -> None:
    """Tell the controller and write what was recorded (``completed: false``)."""
    if service is None:
        return
    try:
        service.end(Event.RUN_ABORT)
    except TransportError as exc:
        log.debug("could not publish the abort event: %s", exc)
    if service.rec.i >= 2:
        try:
            result = service.result(completed=False)
        except (ValueError, IndexError) as exc:
            log.warning("no summary of the partial run: %s", exc)
            return
        if _write(out, result, f"the partial run ({service.rec.i} ticks)"):
            print(f"wrote the partial run ({service.rec.i} ticks) to {out}", file=sys.stderr)
