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
  summary and series as ``fingergait run`` except wall-time fields (``tick_us``,
  ``stage_us_p50``, the ``t_*``/``tick_s`` series).
* **realtime**: tick k starts at the deadline t₀ + k·control_dt (monotonic clock; the
  plant sleeps until the deadline, it never waits for the controller). A command is
  accepted until ``late_after`` after the deadline; otherwise :class:`LatePolicy`
  applies the previous command (if at most ``max_held_ticks`` old), else a safe hold. The clock
  starts when the command of the first tick has arrived (lockstep-style, so solver
  warm-up is not counted as lateness).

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
import time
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

from .figures import TransportFigures
from .late_policy import LatePolicy
from .options import spec_fingerprint
from .transport import Node, ReceiveTimeout, TransportError

log = logging.getLogger("fingergait.plant")

#: Default acceptance window of a realtime command after its tick's deadline [control periods].
LATE_AFTER_FRACTION = 0.85
_TICK_S = sum(n for name, n in DIAG_FIELDS[:[f for f, _ in DIAG_FIELDS].index("tick_s")])


@dataclass(frozen=True)
class PlantOptions:
    """How the plant process runs (times in [s]).

    Attributes:
        mode: ``"lockstep"`` or ``"realtime"``.
        peer_timeout: Wait for the controller at the start.
        command_timeout: Lockstep: longest wait for one command.
        resend_interval: Lockstep: re-publish the observation after this long without an answer.
        late_after: Realtime: a command is accepted until this long after its tick's
            deadline (default 0.85·control_dt: the rest of the period is for the plant step).
        max_held_ticks: Realtime: largest age of the newest command (ticks since the
            observation it answers) served as the previous command; older: safe hold.
        hold_damping: Realtime: joint damping of the safe hold [N·m·s/rad].
    """

    mode: str = "lockstep"
    peer_timeout: float = 30.0
    command_timeout: float = 5.0
    resend_interval: float = 0.5
    late_after: float | None = None
    max_held_ticks: int = 5
    hold_damping: float = 0.05

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {self.mode!r}")
        for name in ("peer_timeout", "command_timeout", "resend_interval"):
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
        self.policy = LatePolicy(options.max_held_ticks, options.hold_damping)
        self.epoch = 0
        self.controller_info: dict = {}
        self._pending_resets: list = []
        self._gone_logged = False
        self._start_epoch()
        node.announce()

    # ------------------------------------------------------------------ run state
    def _start_epoch(self) -> None:
        self.obs = self.plant.reset(self.q0)
        self.rec = Recorder(self.n)
        self.figures = TransportFigures(self.opt.mode, log)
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

    # ------------------------------------------------------------------ queries
    def info(self) -> dict:
        """State of the plant (the ``plant/info`` reply)."""
        return {"process": "plant", "rig": self.rig, "mode": self.opt.mode, "epoch": self.epoch,
                "tick": self.rec.i, "n_ticks": self.n, "t": self.obs.t, "control_dt": self.dt,
                "physics_dt": self.spec.physics_dt, "object": dataclasses.asdict(self.spec.object),
                "fingerprint": self.fingerprint, "controller_present": self.controller.alive.is_set(),
                "late_after_s": self.late_after, "transport": self.figures.telemetry()}

    def serve_queries(self) -> None:
        """Answer pending ``info`` queries; queue ``reset`` requests (done between ticks)."""
        while (req := self.info_queries.get(0)) is not None:
            req.reply(codec.encode_info(self.info(), self.rig, tick=self.rec.i, sim_time=self.obs.t,
                                        epoch=self.epoch))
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
        """Wait for the controller's liveliness token and check its settings."""
        deadline = time.monotonic() + self.opt.peer_timeout
        while not self.controller.alive.wait(0.05):
            self.serve_queries()
            if time.monotonic() > deadline:
                raise ReceiveTimeout(f"no controller (liveliness token {self.controller.key}) within "
                                     f"{self.opt.peer_timeout:g} s; {self.node.hint('controller')}")
        self._check_controller()
        deadline = time.monotonic() + 5.0
        while not self.pub_obs.matching:
            if time.monotonic() > deadline:
                raise TransportError(f"the controller does not subscribe to {self.keys.observation}")
            time.sleep(0.01)

    def _check_controller(self) -> None:
        reply = self.node.query(self.keys.controller_config, timeout=5.0, hint=self.node.hint("controller"))
        try:
            info = codec.decode(reply, self.rig, Kind.INFO).info
        except CodecError as exc:
            raise TransportError(f"invalid reply from {self.keys.controller_config}: {exc}") from None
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
        self._handshaken = True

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
                raise ReceiveTimeout(f"no command for tick {k} on {self.keys.command} within "
                                     f"{self.opt.command_timeout:g} s; {self.node.hint('controller')}")
            applied = self.policy.fresh(msg.command.tau, msg.diag, k)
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
                applied = self.policy.fresh(msg.command.tau, msg.diag, k)
            else:
                applied = self.policy.late(k, self.obs.qdot)
                self.late[k] = True
                if self.controller.gone.is_set() and not self._gone_logged:
                    self._gone_logged = True
                    log.error("the controller went away; holding (safe hold) until the end of the run")
        self.rec.record(self.obs, applied.tau, applied.diag)
        obs_tick = self.obs
        self.obs = self.plant.step(TorqueCommand(k, applied.tau))
        self._count(applied)
        t = time.monotonic()
        if self._t_prev_tick is not None:
            self.figures.period.append(t - self._t_prev_tick)
        self._t_prev_tick = t
        self.pub_tel.put(codec.encode_telemetry(applied.diag, self.figures.telemetry(), self.rig, tick=k,
                                                sim_time=obs_tick.t, epoch=self.epoch))

    def _count(self, applied) -> None:
        f, p = self.figures, self.policy
        f.late_ticks, f.held_ticks, f.safe_hold_ticks = p.late_ticks, p.held_ticks, p.safe_hold_ticks
        f.max_late_streak = p.max_streak
        f.max_command_age = p.max_age

    def _await_command(self, k: int, until: float, resend: bool):
        """The command of tick k, or ``None`` at ``until`` (monotonic [s])."""
        next_resend = time.monotonic() + self.opt.resend_interval
        while True:
            now = time.monotonic()
            wait = until - now
            if resend:
                wait = min(wait, next_resend - now)
            item = self.commands.get(wait)
            if item is None:
                now = time.monotonic()
                if now >= until:
                    return None
                if self.opt.mode == "lockstep" and self.controller.gone.is_set():
                    raise TransportError(f"the controller went away (liveliness token {self.controller.key} "
                                         f"disappeared) while the plant waited for the command of tick {k}")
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
        solver = self.controller_info.get("next_solver") or self.controller_info.get("solver")
        if solver and solver != self.spec.controller.solver:
            return dataclasses.replace(self.spec, controller=dataclasses.replace(self.spec.controller, solver=solver))
        return self.spec

    def result(self, completed: bool = True) -> RunResult:
        """Summary (with the ``transport`` section) and series of what was recorded."""
        series = self.rec.series()
        summary = summarize(self._summary_spec(), series)
        summary["transport"] = {**self.figures.summary(), "rig": self.rig, "epoch": self.epoch,
                                "late_after_us": self.late_after * 1e6, "max_held_ticks": self.opt.max_held_ticks,
                                "controller_fingerprint_matches":
                                    self.controller_info.get("fingerprint") == self.fingerprint}
        summary["completed"] = completed
        i = self.rec.i
        series = {**series, "late": self.late[:i].copy(), "round_trip_s": self.rtt[:i].copy(),
                  "answer_delay_s": self.answer_delay[:i].copy()}
        return RunResult(summary, series)


# ---------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/<rig>-<mode>)")
    p.add_argument("--quiet", action="store_true", help="do not print the summary")
    p.add_argument("--peer-timeout", type=float, default=30.0, help="wait for the controller [s] (default 30)")
    p.add_argument("--command-timeout", type=float, default=5.0, help="lockstep: wait for one command [s]")
    p.add_argument("--late-after", type=float, help="realtime: accept a command until this long after its "
                                                    "tick's deadline [s] (default 0.85 control period)")
    p.add_argument("--max-held-ticks", type=int, default=5, help="realtime: a late tick gets the previous command "
                                                                 "if it is at most this many ticks old, else the "
                                                                 "safe hold")
    p.add_argument("--hold-damping", type=float, default=0.05, help="safe hold joint damping [N·m·s/rad]")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``fingergait plant`` (exit code)."""
    from .cli import build_spec
    from .options import network_options
    from .outputs import print_digest, write_run
    from .signals import EXIT_SIGINT, EXIT_SIGTERM, Terminated, install

    install()
    spec = build_spec(args)
    options = PlantOptions(mode=args.mode, peer_timeout=args.peer_timeout, command_timeout=args.command_timeout,
                           late_after=args.late_after, max_held_ticks=args.max_held_ticks,
                           hold_damping=args.hold_damping)
    out = args.out if args.out is not None else Path(f"runs/{args.rig}-{args.mode}")
    node = Node(args.rig, "plant", network_options(args))
    service = None
    code = 1
    try:
        service = PlantService(spec, options, node)
        log.info("plant ready: rig %s, %s, %d ticks of %.1f ms (%s)", args.rig, options.mode, service.n,
                 service.dt * 1e3, node.options.where)
        result = service.run()
        write_run(out, result.summary, result.series)
        if not args.quiet:
            print_digest(result.summary, out)
        service.wait_controller_gone(2.0)
        code = 0
    except (KeyboardInterrupt, Terminated) as exc:
        code = EXIT_SIGTERM if isinstance(exc, Terminated) else EXIT_SIGINT
        log.warning("interrupted (%s)", exc or "SIGINT")
        _abort(service, out)
    except TransportError as exc:
        log.error("%s", exc)
        _abort(service, out)
    finally:
        node.close(2.0)
    return code


def _abort(service: PlantService | None, out) -> None:
    """Tell the controller and write what was recorded (``completed: false``)."""
    from .outputs import write_run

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
        write_run(out, result.summary, result.series)
        print(f"wrote the partial run ({service.rec.i} ticks) to {out}", file=sys.stderr)
