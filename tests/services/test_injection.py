"""Bad input injected into a running lockstep plant + controller (real processes, loopback).

The test holds two zenoh sessions of its own (:class:`services.transport.Node`, loopback
endpoints that plant and controller connect to, so both links exist from the first tick):
one *captures* the real observations and commands, the other *injects* on
``plant/observation``, ``controller/command`` and ``plant/event`` while the run goes:

* invalid messages (truncated, oversized, another wire version, another rig, another kind,
  NaN/±inf in payload or header, invalid payload values, not a fingergait message), each of
  which must be dropped, counted by reason and logged (first of each reason);
* valid but out-of-date messages: real observations / commands re-sent (the same tick again:
  duplicates), older ticks re-sent after newer ones, messages of the previous epoch (the
  test resets the plant once, so epoch 0 is "older") and commands for a far future tick or
  another epoch with large torques, each of which must be dropped and counted as stale /
  duplicate.

Injection is paced by the real traffic: one small group right after each new observation
of the plant is seen. The live counters (``plant/info``, ``controller/config``) must reach
the injected numbers while the run goes, the final ones are checked exactly
(``summary.json``; the controller's last log line), and the recorded series must equal an
in-process run of the same options bit for bit: not one applied torque changed.

Counting identities (a lockstep run, from the snapshot taken before injecting):

* plant: ``stale`` grows by the injected valid commands plus the controller's
  ``duplicates`` (each duplicate observation is answered by re-sending the cached command,
  which the plant has already applied);
* controller: every valid observation is answered, a duplicate or stale, so ``stale +
  duplicates`` grows by the injected valid observations plus the plant's re-sends (0 on an
  undisturbed run: the controller answers the newest valid observation by (epoch, tick),
  so an injected old observation queued with a real one is the stale one).
"""

from __future__ import annotations

import json
import re
import struct
import time

import numpy as np

from services.options import NetworkOptions
from services.transport import Node, ReceiveTimeout
from stack import codec
from stack.codec import Event, Kind

from .conftest import assert_equals_in_process, endpoint, free_port, wait_matching

RIG = "inject-t"
OTHER_RIG = b"other-rig".ljust(codec.RIG_BYTES, b"\x00")
RUN = ["--duration", "1.0", "--solver", "piqp"]  # 500 ticks; PIQP: bitwise reproducible across processes
TIMEOUT = 90.0  # [s] bound of every wait
N_EPOCH0 = 6  # real observations and commands captured before the reset
OLDER = 5  # "older tick": this many ticks before the newest seen
FINAL = re.compile(r"run ended: (\d+) commands sent, (\d+) rejected, (\d+) stale, (\d+) duplicates")


# ---------------------------------------------------------------------- message surgery
def patched(data: bytes, offset: int, fmt: str, value) -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def payload_float(data: bytes, index: int, value: float) -> bytes:
    return patched(data, codec.HEADER_SIZE + 8 * index, "<d", value)


def huge(kind: Kind) -> bytes:
    """A header of ``kind`` with a 1 MiB payload (not the kind's size)."""
    payload = bytes(2**20)
    return struct.pack("<4sHH16sIQddI", codec.MAGIC, codec.VERSION, int(kind), RIG.encode(), 1, 0, 0.0, 0.0,
                       len(payload)) + payload


def bad_commands(cmd: bytes, obs: bytes) -> list[tuple[str, bytes]]:
    """(expected reason, bytes) of invalid commands built from a real command ``cmd``."""
    tau0, diag0 = 0, 12
    return [("truncated", cmd[:40]), ("truncated", cmd[:-8]), ("truncated", b"garbage"),
            ("size", cmd + bytes(8)), ("size", huge(Kind.COMMAND)),
            ("version", patched(cmd, 4, "<H", codec.VERSION + 1)),
            ("rig", patched(cmd, 8, "16s", OTHER_RIG)),
            ("kind", obs),  # an observation on the command key
            ("nonfinite", payload_float(cmd, tau0 + 3, float("nan"))),
            ("nonfinite", payload_float(cmd, tau0 + 11, float("-inf"))),
            ("nonfinite", payload_float(cmd, diag0 + 2, float("inf"))),  # diagnostics: NaN allowed, inf not
            ("nonfinite", patched(cmd, 36, "<d", float("nan"))),  # header sim_time
            ("magic", bytes(300))]


def bad_observations(obs: bytes, cmd: bytes) -> list[tuple[str, bytes]]:
    """(expected reason, bytes) of invalid observations built from a real observation ``obs``."""
    in_contact, normal_force, object_pos = 36, 40, 56
    return [("truncated", obs[:20]), ("truncated", obs[:-1]),
            ("size", obs + bytes(16)), ("size", huge(Kind.OBSERVATION)),
            ("version", patched(obs, 4, "<H", 0)),
            ("rig", patched(obs, 8, "16s", OTHER_RIG)),
            ("kind", cmd),  # a command on the observation key
            ("nonfinite", payload_float(obs, 0, float("nan"))),
            ("nonfinite", payload_float(obs, object_pos + 1, float("inf"))),
            ("nonfinite", patched(obs, 44, "<d", float("-inf"))),  # header wall_time
            ("value", payload_float(obs, in_contact + 1, 0.5)),
            ("value", payload_float(obs, normal_force + 2, -1.0)),
            ("magic", b"\xff" * 600)]


def bad_events() -> list[tuple[str, bytes]]:
    end = codec.encode_event(Event.RUN_END, RIG, tick=1)
    return [("truncated", b"end"), ("rig", patched(end, 8, "16s", OTHER_RIG)),
            ("version", patched(end, 4, "<H", 7))]  # if accepted, the controller would quit early


# ---------------------------------------------------------------------- helpers
class Capture:
    """Real observations and commands by (epoch, tick), read from the capture session."""

    def __init__(self, node: Node) -> None:
        self.obs_inbox = node.subscribe(node.keys.observation, capacity=100_000)
        self.cmd_inbox = node.subscribe(node.keys.command, capacity=100_000)
        self.obs: dict[tuple[int, int], bytes] = {}
        self.cmd: dict[tuple[int, int], bytes] = {}

    @staticmethod
    def _key(payload: bytes, kind: Kind) -> tuple[int, int] | None:
        """(epoch, tick) of a real message (peers do not forward the injector's messages to
        this session; should one arrive anyway, anything not plausibly real is ignored)."""
        try:
            h = codec.decode(payload, RIG, kind).header
        except codec.CodecError:
            return None
        return (h.epoch, h.tick) if h.epoch in (0, 1) and h.tick < 10**6 else None

    def _drain_commands(self) -> None:
        while (item := self.cmd_inbox.get(0)) is not None:
            key = self._key(item.payload, Kind.COMMAND)
            if key is not None:
                self.cmd.setdefault(key, item.payload)

    def wait(self, timeout: float) -> None:
        """Wait up to ``timeout`` [s] for the next observation (kept)."""
        item = self.obs_inbox.get(timeout)
        key = None if item is None else self._key(item.payload, Kind.OBSERVATION)
        if key is not None:
            self.obs.setdefault(key, item.payload)

    def drain(self) -> None:
        """Everything received so far."""
        self._drain_commands()
        while (item := self.obs_inbox.get(0)) is not None:
            key = self._key(item.payload, Kind.OBSERVATION)
            if key is not None:
                self.obs.setdefault(key, item.payload)

    def next_observation(self, epoch: int, deadline: float) -> int:
        """Wait for an observation of ``epoch`` not seen before; its tick."""
        while True:
            self._drain_commands()
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"no new observation of epoch {epoch} in time (seen {sorted(self.obs)[-3:]})"
            item = self.obs_inbox.get(min(remaining, 0.05))
            if item is None:
                continue
            key = self._key(item.payload, Kind.OBSERVATION)
            if key is not None and key not in self.obs:
                self.obs[key] = item.payload
                if key[0] == epoch:
                    return key[1]

    def next_command(self, epoch: int, deadline: float) -> int:
        """Wait for a command of ``epoch`` not seen before; its tick."""
        while True:
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"no new command of epoch {epoch} in time"
            item = self.cmd_inbox.get(min(remaining, 0.05))
            if item is None:
                continue
            key = self._key(item.payload, Kind.COMMAND)
            if key is not None and key not in self.cmd:
                self.cmd[key] = item.payload
                if key[0] == epoch:
                    return key[1]

    def observation(self, epoch: int, tick: int, deadline: float) -> bytes:
        """The real observation of (epoch, tick), waiting for it (links are not ordered
        with one another: its command may have come first)."""
        while (epoch, tick) not in self.obs:
            assert time.monotonic() < deadline, f"no observation ({epoch}, {tick}) in time"
            item = self.obs_inbox.get(0.05)
            key = None if item is None else self._key(item.payload, Kind.OBSERVATION)
            if key is not None:
                self.obs.setdefault(key, item.payload)
        return self.obs[(epoch, tick)]

    def command(self, epoch: int, tick: int, deadline: float) -> bytes:
        """The real command answering (epoch, tick), waiting for it."""
        while (epoch, tick) not in self.cmd:
            assert time.monotonic() < deadline, f"no command ({epoch}, {tick}) in time"
            item = self.cmd_inbox.get(0.05)
            key = None if item is None else self._key(item.payload, Kind.COMMAND)
            if key is not None:
                self.cmd.setdefault(key, item.payload)
        return self.cmd[(epoch, tick)]

    def newest_command(self, epoch: int) -> bytes:
        self._drain_commands()
        return self.cmd[max(k for k in self.cmd if k[0] == epoch)]

    def commands(self, epoch: int) -> list[bytes]:
        self._drain_commands()
        return [v for k, v in sorted(self.cmd.items()) if k[0] == epoch]


def query_info(node: Node, key: str) -> dict:
    return codec.decode(node.query(key, timeout=10.0), RIG, Kind.INFO).info


# ---------------------------------------------------------------------- the test
def test_injected_bad_and_out_of_date_messages_are_dropped_counted_logged_and_change_nothing(spawn, tmp_path):
    cap_port, inj_port, plant_port = free_port(), free_port(), free_port()
    out = tmp_path / "run"
    # the test's sessions listen first (loopback only), plant and controller connect to them
    capture_node = Node(RIG, "capture", NetworkOptions(listen=(endpoint(cap_port),)))
    inject_node = Node(RIG, "injector", NetworkOptions(listen=(endpoint(inj_port),)))
    try:
        capture = Capture(capture_node)
        pub = {"observation": inject_node.publisher(inject_node.keys.observation, lockstep=True),
               "command": inject_node.publisher(inject_node.keys.command, lockstep=True),
               "event": inject_node.publisher(inject_node.keys.event, lockstep=True)}
        links = ["--connect", endpoint(cap_port), "--connect", endpoint(inj_port)]
        plant = spawn("plant", ["plant", "--rig", RIG, "--mode", "lockstep", *RUN, "--listen", endpoint(plant_port),
                                *links, "--out", str(out), "--quiet", "--peer-timeout", "60"])
        ctrl = spawn("controller", ["controller", "--rig", RIG, "--mode", "lockstep", *RUN, "--connect",
                                    endpoint(plant_port), *links, "--peer-timeout", "60"])
        deadline = time.monotonic() + TIMEOUT

        # epoch 0: a few real messages, then a reset (epoch 1): epoch 0 is now "older"
        while len([k for k in capture.obs if k[0] == 0]) < N_EPOCH0 or len(capture.commands(0)) < N_EPOCH0:
            capture.next_observation(0, deadline)
        for p in pub.values():
            wait_matching(p, TIMEOUT)
        assert query_info(inject_node, inject_node.keys.plant_reset) == {"reset": True, "epoch": 1}
        while capture.next_observation(1, deadline) < OLDER + 1:
            pass
        ctrl0 = query_info(inject_node, inject_node.keys.controller_config)
        plant0 = query_info(inject_node, inject_node.keys.plant_info)["transport"]
        assert ctrl0["epoch"] == 1 and ctrl0["rejected"] == 0 and plant0["rejected"] == 0, (ctrl0, plant0)

        # what to inject, built from real messages
        obs1 = capture.obs[(1, OLDER)]
        cmd1 = capture.command(1, OLDER, deadline)
        cmd_future = payload_float(patched(cmd1, 28, "<Q", 2**63), 0, 1e3)  # tick far ahead, large torque
        cmd_other_epoch = payload_float(patched(cmd1, 24, "<I", 7), 1, -1e3)
        bad = ([("command", r, b) for r, b in bad_commands(cmd1, obs1)]
               + [("observation", r, b) for r, b in bad_observations(obs1, cmd1)]
               + [("event", r, b) for r, b in bad_events()])
        epoch0_obs = [v for k, v in sorted(capture.obs.items()) if k[0] == 0][-2:]
        epoch0_cmd = capture.commands(0)[-2:]
        # valid but out of date; builders run at injection time (the newest real messages)
        out_of_date = ([("command", "duplicate", lambda k: capture.newest_command(1))] * 3
                       + [("command", "older", lambda k: capture.command(1, k - OLDER, deadline))] * 3
                       + [("command", "epoch0", lambda k, b=b: b) for b in epoch0_cmd]
                       + [("command", "future", lambda k: cmd_future), ("command", "epoch7", lambda k: cmd_other_epoch)]
                       + [("observation", "duplicate", lambda k: capture.obs[(1, k)])] * 3
                       + [("observation", "older", lambda k: capture.obs[(1, k - OLDER)])] * 3
                       + [("observation", "epoch0", lambda k, b=b: b) for b in epoch0_obs])
        schedule = [(topic, what, (lambda k, b=b: b)) for topic, what, b in bad] + out_of_date
        order = np.random.default_rng(8).permutation(len(schedule))  # interleave kinds (seeded)
        schedule = [schedule[i] for i in order]
        n_valid_cmd = sum(1 for t, w, _ in out_of_date if t == "command")
        n_valid_obs = sum(1 for t, w, _ in out_of_date if t == "observation")

        # inject: a group of 4 right after each new real observation (tick k) of epoch 1 (it
        # reaches the controller while it computes tick k: a duplicate of k then queues with k+1
        # and counts as stale); then twice the observation of tick k right after the command of
        # k (it may reach the controller before k+1: counted as a duplicate, answered again)
        sent = 0
        while sent < len(schedule):
            k = capture.next_observation(1, deadline)
            for topic, _, build in schedule[sent:sent + 4]:
                pub[topic].put(build(k))
            sent += 4
        for _ in range(2):
            k = capture.next_command(1, deadline)
            pub["observation"].put(capture.observation(1, k, deadline))
        n_valid_obs += 2

        # the live counters reach the injected numbers while the run goes
        want_plant_rejected = len(bad_commands(cmd1, obs1))
        want_ctrl_rejected = len(bad_observations(obs1, cmd1)) + len(bad_events())
        live = None
        while time.monotonic() < deadline:
            try:
                c = query_info(inject_node, inject_node.keys.controller_config)
                p = query_info(inject_node, inject_node.keys.plant_info)["transport"]
            except ReceiveTimeout:
                break  # the run ended meanwhile: the final numbers below decide
            live = (c, p)
            if (c["rejected"] == want_ctrl_rejected and p["rejected"] == want_plant_rejected
                    and p["stale"] >= plant0["stale"] + n_valid_cmd
                    and c["stale"] + c["duplicates"] >= ctrl0["stale"] + ctrl0["duplicates"] + n_valid_obs):
                break
            capture.wait(0.02)  # paced by the real traffic
        assert live is not None, "no counters could be queried after injecting"
        c, p = live
        assert c["rejected"] == want_ctrl_rejected and p["rejected"] == want_plant_rejected, live
        assert p["stale"] >= plant0["stale"] + n_valid_cmd, live
        assert c["stale"] + c["duplicates"] >= ctrl0["stale"] + ctrl0["duplicates"] + n_valid_obs, live

        assert plant.wait(TIMEOUT) == 0, plant.stderr
        assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr
        capture.drain()
    finally:
        capture_node.close(2.0)
        inject_node.close(2.0)

    # final counters: exact
    summary = json.loads((out / "summary.json").read_text())
    t = summary["transport"]
    assert summary["completed"] is True and t["epoch"] == 1 and t["mode"] == "lockstep"
    assert t["late_ticks"] == 0 and t["controller_fingerprint_matches"]
    want_reasons: dict[str, int] = {}
    for r, _ in bad_commands(cmd1, obs1):
        want_reasons[f"command:{r}"] = want_reasons.get(f"command:{r}", 0) + 1
    assert t["rejected"] == {"total": want_plant_rejected, **dict(sorted(want_reasons.items()))}, t["rejected"]
    final = FINAL.findall(ctrl.stderr)
    assert len(final) == 1, ctrl.stderr
    answered, rejected, stale, duplicates = map(int, final[0])
    assert rejected == want_ctrl_rejected
    resends = t["resends"]  # the plant's re-sends in epoch 1 (0 unless a real observation went unanswered)
    grown = stale + duplicates - ctrl0["stale"] - ctrl0["duplicates"]
    assert n_valid_obs <= grown <= n_valid_obs + resends, (stale, duplicates, ctrl0, resends)
    plant_grown = t["stale"] - plant0["stale"]
    dup_grown = duplicates - ctrl0["duplicates"]
    if resends == 0:
        assert plant_grown == n_valid_cmd + dup_grown, (t["stale"], plant0, duplicates, ctrl0)
    else:  # a re-send between the two snapshot queries may fall on either side of them
        assert abs(plant_grown - (n_valid_cmd + dup_grown)) <= resends, (t["stale"], plant0, duplicates, ctrl0)
    # every epoch-0 tick until the reset and every epoch-1 tick answered once, nothing else
    ticks0 = 1 + max(tick for epoch, tick in capture.obs if epoch == 0)
    assert t["commands"] == 500 and answered == ticks0 + 500, (answered, ticks0)

    # logged: the first rejection of every reason, per source
    for topic, reason, _ in bad:
        where = plant.stderr if topic == "command" else ctrl.stderr
        assert f"dropping invalid {topic} message ({reason}: " in where, (topic, reason)

    # nothing lost: the same run in this process, bit for bit
    series = dict(np.load(out / "timeseries.npz"))
    ref = assert_equals_in_process(summary, series, RUN)
    assert len(series["t"]) == len(ref.series["t"]) == 500
