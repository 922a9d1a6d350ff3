"""``fingergait controller``: the dual-stage controller as a process, over zenoh.

Built from the run options exactly like the in-process run
(:func:`stack.experiment.controller_config`). For every observation it answers with a
COMMAND message carrying the torques and the diagnostics vector; it always answers the
newest valid observation (older queued ones are dropped and counted as stale, invalid
ones as rejected). A repeated
tick (the lockstep plant re-publishes while waiting) is answered with the cached command,
so the controller steps once per tick. A new epoch (plant reset) starts a new
controller, with the solver chosen through ``controller/config?solver=NAME`` if any.

It exits with 0 when the plant announces the end of the run (EVENT ``RUN_END``), with 1
when the plant goes away or aborts first, or when no observation arrives within
``peer_timeout`` at the start / ``idle_timeout`` during a run.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import logging
import math
import time
from dataclasses import dataclass

from stack import codec
from stack.codec import CodecError, Event, Kind
from stack.config import ConfigError, ControllerConfig
from stack.controller import DualStageController
from stack.experiment import ExperimentSpec, controller_config, plant_config
from stack.model import HandModel

from .figures import Rejections
from .options import spec_fingerprint
from .transport import Node, ReceiveTimeout, TransportError

log = logging.getLogger("fingergait.controller")


@dataclass(frozen=True)
class ControllerOptions:
    """How the controller process runs (times in [s]).

    Attributes:
        mode: ``"lockstep"`` (commands reliable, BLOCK) or ``"realtime"`` (DROP).
        peer_timeout: Wait for the first observation.
        idle_timeout: Longest gap between observations during a run.
        serve: Keep serving after the end of a run (until interrupted or the plant goes away).
    """

    mode: str = "lockstep"
    peer_timeout: float = 30.0
    idle_timeout: float = 30.0
    serve: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {self.mode!r}")
        for name in ("peer_timeout", "idle_timeout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0 [s], got {v}")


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
        self.controller: DualStageController | None = None
        self.epoch = -1
        self.last_tick = -1
        self._cached: bytes | None = None
        node.announce()

    # ------------------------------------------------------------------ queries
    def settings(self) -> dict:
        """The ``controller/config`` reply."""
        return {"process": "controller", "rig": self.rig, "mode": self.opt.mode, "solver": self.solver,
                "next_solver": self.next_solver, "control_dt": self.config.control_dt,
                "fingerprint": self.fingerprint, "epoch": self.epoch, "last_tick": self.last_tick,
                "answered": self.answered, "rejected": self.rejected.total, "stale": self.stale,
                "duplicates": self.duplicates, "solvers": ["proxsuite", "piqp", "exact"]}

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
                log.info("solver %s from the next run (plant reset) on", self.next_solver)
            req.reply(codec.encode_info(self.settings(), self.rig, tick=max(self.last_tick, 0),
                                        epoch=max(self.epoch, 0)))

    # ------------------------------------------------------------------ loop
    def run(self) -> int:
        """Serve until the end of the run; returns the exit code."""
        gc.collect()
        gc.freeze()  # long-lived objects out of the collector's way: shorter pauses in the loop
        start = time.monotonic()
        last_obs = start
        while True:
            self.serve_queries()
            end = self._event()
            if end is not None:
                if end == Event.RUN_END and self.opt.serve:
                    log.info("run ended; serving the next one")
                else:
                    return self._finish(end)
            items = self.observations.drain(0.05)
            now = time.monotonic()
            if not items:
                if self.plant.gone.is_set():
                    end = self._event(wait=1.0)  # the end-of-run event may trail the token's removal
                    if end is not None:
                        return self._finish(end)
                    raise TransportError(f"the plant went away (liveliness token {self.plant.key} disappeared) "
                                         "before the end of the run")
                if self.epoch < 0 and now - start > self.opt.peer_timeout:
                    raise ReceiveTimeout(f"no observation from plant on {self.keys.observation} within "
                                         f"{self.opt.peer_timeout:g} s; {self.node.hint('plant')}")
                if self.epoch >= 0 and now - last_obs > self.opt.idle_timeout:
                    raise ReceiveTimeout(f"no observation from plant on {self.keys.observation} for "
                                         f"{self.opt.idle_timeout:g} s during the run; {self.node.hint('plant')}")
                continue
            last_obs = now
            newest = self._newest_valid(items)
            if newest is not None:
                self.handle(newest)

    def _event(self, wait: float = 0.0) -> Event | None:
        item = self.events.get(wait)
        while item is not None:
            try:
                msg = codec.decode(item.payload, self.rig, Kind.EVENT)
            except CodecError as exc:
                self.rejected.add("event", exc)
            else:
                return msg.event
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
        """The newest valid observation of ``items``; older valid ones count as stale,
        invalid ones as rejected."""
        valid = []
        for item in items:
            try:
                valid.append(codec.decode(item.payload, self.rig, Kind.OBSERVATION))
            except CodecError as exc:
                self.rejected.add("observation", exc)
        self.stale += max(0, len(valid) - 1)
        return valid[-1] if valid else None

    def handle(self, msg: codec.ObservationMessage) -> None:
        """Answer one (decoded, valid) observation."""
        h = msg.header
        if h.epoch > self.epoch or self.controller is None:
            self._new_run(h.epoch, h.tick)
        elif h.epoch < self.epoch or h.tick < self.last_tick:
            self.stale += 1
            return
        elif h.tick == self.last_tick:
            self.duplicates += 1
            if self._cached is not None:
                self.pub_cmd.put(self._cached)
            return
        cmd, diag = self.controller.step(msg.observation)
        v = diag.to_vector()
        self._cached = codec.encode_command(cmd, v, self.rig, sim_time=h.sim_time, epoch=h.epoch)
        self.pub_cmd.put(self._cached)
        self.last_tick = h.tick
        self.answered += 1
        self.pub_tel.put(codec.encode_telemetry(
            v, {"rejected": self.rejected.total, "stale": self.stale,
                "realtime": 1.0 if self.opt.mode == "realtime" else 0.0},
            self.rig, tick=h.tick, sim_time=h.sim_time, epoch=h.epoch))

    def _new_run(self, epoch: int, tick: int) -> None:
        self.solver = self.next_solver
        cfg = dataclasses.replace(self.config, solver=self.solver)
        self.controller = DualStageController(cfg, self.model)
        self.epoch = epoch
        self.last_tick = -1
        self._cached = None
        if tick != 0:
            log.warning("joined run %d at tick %d (not from its start)", epoch, tick)
        log.info("run %d: controller with solver %s", epoch, self.solver)


# ---------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--peer-timeout", type=float, default=30.0, help="wait for the first observation [s]")
    p.add_argument("--idle-timeout", type=float, default=30.0, help="longest gap between observations [s]")
    p.add_argument("--serve", action="store_true", help="keep serving after the end of a run")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``fingergait controller`` (exit code)."""
    from .cli import build_spec
    from .options import network_options
    from .signals import EXIT_SIGINT, EXIT_SIGTERM, Terminated, install

    install()
    spec = build_spec(args)
    options = ControllerOptions(mode=args.mode, peer_timeout=args.peer_timeout, idle_timeout=args.idle_timeout,
                                serve=args.serve)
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
