"""Recording (``fingergait monitor --record``) and replay (``fingergait replay``) of a rig's
zenoh traffic as MCAP.

In-process: the schema's header layout against :mod:`stack.codec`, the writer's channels /
schemas / times, the rig re-mapping, a recording cut off by a kill. Subprocesses on
loopback (free ports, every child killed by PID at the end): a plant + controller run
recorded by a monitor that both connect to, then replayed into a second recorder (same
bytes, same order per channel) and, re-mapped to another rig, into a monitor's JSON view.
"""

from __future__ import annotations

import json
import signal
import struct
from collections import Counter, defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader

from services.record import (HEADER_FIELDS, MESSAGE_ENCODING, METADATA_NAME, RAW_ENCODING, SCHEMA_ENCODING,
                             Recording, iter_recording, recording_metadata, schema_description)
from services.replay import remap_rig, restamp
from stack import codec
from stack.codec import Kind
from stack.controller import DIAG_SIZE
from stack.messages import TorqueCommand

from .conftest import Child, endpoint, free_port

TIMEOUT = 60.0  # [s] bound of every wait on a child
DURATION = 0.5  # [s] simulated: 250 ticks of 2 ms
N_TICKS = 250
STRUCT = {"uint16": "<H", "uint32": "<I", "uint64": "<Q", "float64": "<d"}


def _telemetry(tick: int, rig: str = "rec-t", wall: float = 1700000000.25) -> bytes:
    diag = np.full(DIAG_SIZE, np.nan)
    return codec.encode_telemetry(diag, {"rtt_s": 1e-3}, rig, tick=tick, sim_time=tick * 0.002, epoch=3,
                                  wall_time=wall)


# ---------------------------------------------------------------------- in process
def test_schema_describes_the_codec_layout():
    msgs = [_telemetry(7),
            codec.encode_command(TorqueCommand(5, np.arange(12.0)), np.zeros(DIAG_SIZE), "rec-t", 0.01, epoch=2,
                                 wall_time=12.5),
            codec.encode_event(codec.Event.RUN_END, "rec-t", tick=9, sim_time=0.5, wall_time=3.0)]
    for data in msgs:
        head, payload = codec.decode_header(data)
        desc = schema_description(head.kind)
        assert desc["kind"] == head.kind.name.lower() and desc["kind_code"] == int(head.kind)
        assert desc["header_size"] == codec.HEADER_SIZE and desc["payload"]["offset"] == codec.HEADER_SIZE
        fields = {f["name"]: f for f in desc["header"]}
        for name in ("version", "kind", "epoch", "tick", "sim_time", "wall_time", "length"):
            f = fields[name]
            (value,) = struct.unpack_from(STRUCT[f["type"]], data, f["offset"])
            expected = {"version": codec.VERSION, "kind": int(head.kind), "length": len(payload)}.get(
                name, getattr(head, name, None))
            assert value == expected, name
        rig = fields["rig"]
        assert data[rig["offset"]:rig["offset"] + rig["size"]].rstrip(b"\0").decode() == "rec-t"
        assert data[:4] == codec.MAGIC
        p = desc["payload"]
        assert p["count"] * 8 == len(payload)
        assert sum(f["count"] for f in p["fields"]) == p["count"]
        assert [f["index"] for f in p["fields"]] == list(np.cumsum([0] + [f["count"] for f in p["fields"]])[:-1])
    assert sum(f[2] for f in HEADER_FIELDS) == codec.HEADER_SIZE
    assert schema_description(Kind.OBSERVATION)["payload"]["count"] == codec.OBSERVATION_SIZE


def test_recording_channels_schemas_and_times(tmp_path):
    path = tmp_path / "sub" / "r.mcap"
    rec = Recording(path, "rec-t", {"note": "x"})
    t0 = 1000.0
    for k in range(5):
        rec.write("fingergait/rec-t/plant/telemetry", _telemetry(k), t0 + k * 0.001)
    rec.write("fingergait/rec-t/controller/telemetry", _telemetry(0), t0)  # same arrival time as the first
    rec.write("fingergait/rec-t/plant/event", codec.encode_event(codec.Event.RUN_END, "rec-t", wall_time=5.0), t0)
    rec.write("fingergait/rec-t/plant/junk", b"not a fingergait message", t0 + 1)
    meta = rec.close(dropped=2)
    assert meta["messages"] == "8" and meta["undecodable"] == "1" and meta["dropped"] == "2"

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"fingergait.telemetry", "fingergait.event"}
        assert all(s.encoding == SCHEMA_ENCODING for s in schemas.values())
        assert json.loads(schemas["fingergait.telemetry"].data)["payload"]["count"] == codec.TELEMETRY_SIZE
        channels = {c.topic: c for c in summary.channels.values()}
        assert len(channels) == 4
        assert channels["fingergait/rec-t/plant/junk"].message_encoding == RAW_ENCODING
        assert channels["fingergait/rec-t/plant/junk"].schema_id == 0
        tel = channels["fingergait/rec-t/plant/telemetry"]
        assert tel.message_encoding == MESSAGE_ENCODING and tel.metadata["kind"] == "telemetry"
        assert summary.statistics.channel_message_counts[tel.id] == 5
        msgs = [m for _, c, m in reader.iter_messages(log_time_order=False) if c.id == tel.id]
        assert [m.sequence for m in msgs] == [1, 2, 3, 4, 5]
        assert all(m.publish_time == int(1700000000.25 * 1e9) for m in msgs)
    got = list(iter_recording(path))
    assert [m.data for m in got][:5] == [_telemetry(k) for k in range(5)]  # log-time order = arrival order
    assert all(a.log_time < b.log_time for a, b in zip(got, got[1:]))  # strictly increasing
    assert got[-1].kind == "raw" and got[-1].publish_time == got[-1].log_time
    assert recording_metadata(path)["note"] == "x"


def test_a_header_wall_time_beyond_the_mcap_range_is_clamped_not_a_crash(tmp_path):
    """A valid message whose header wall time is finite but huge (1e300 s: inf ns) or
    negative is recorded with its publish time clamped to MCAP's uint64 ns range."""
    path = tmp_path / "r.mcap"
    rec = Recording(path, "rec-t", {})
    for k, wall in enumerate((1e300, -5.0, 1700000000.25)):
        rec.write("fingergait/rec-t/plant/telemetry", _telemetry(k, wall=wall), 1000.0 + k)
    assert rec.close(dropped=0)["messages"] == "3"
    assert [m.publish_time for m in iter_recording(path)] == [2**64 - 1, 0, int(1700000000.25 * 1e9)]


def test_remap_rewrites_only_the_rig_field_and_restamp_only_the_wall_time():
    data = _telemetry(4)
    new = remap_rig(data, "other-rig")
    assert len(new) == len(data) and new[:8] == data[:8] and new[24:] == data[24:]
    head = codec.decode(new, "other-rig", Kind.TELEMETRY).header
    assert (head.tick, head.epoch, head.wall_time) == (4, 3, 1700000000.25)
    assert remap_rig(b"junk", "other-rig") is None
    with pytest.raises(codec.CodecError):
        remap_rig(data, "bad rig/name")
    stamped = restamp(data, 42.5)
    assert codec.decode_header(stamped)[0].wall_time == 42.5
    assert stamped[:44] == data[:44] and stamped[52:] == data[52:]


def test_a_recording_that_was_never_closed_reads_up_to_where_it_breaks_off(tmp_path):
    path = tmp_path / "cut.mcap"
    rec = Recording(path, "rec-t")
    for k in range(2000):  # several chunks
        rec.write("fingergait/rec-t/plant/telemetry", _telemetry(k), 1000.0 + k * 1e-3)
    rec.flush()  # what a killed recorder leaves
    (tmp_path / "copy.mcap").write_bytes(path.read_bytes())
    rec.close()
    warnings: list[str] = []
    got = list(iter_recording(tmp_path / "copy.mcap", warnings.append))
    assert 0 < len(got) < 2000 and warnings
    assert [codec.decode_header(m.data)[0].tick for m in got] == list(range(len(got)))


# ---------------------------------------------------------------------- subprocesses
def _stop(children) -> None:
    for c in children:
        c.kill()  # by PID, only if still running


def _per_channel(path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = defaultdict(list)
    for m in iter_recording(path):
        out[m.topic].append(m.data)
    return dict(out)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A plant + controller run (lockstep, 250 ticks) recorded by ``monitor --record
    --until-end``, which listens; plant and controller both connect to it."""
    tmp = tmp_path_factory.mktemp("record")
    rig = "rec-live"
    rec_ep, plant_ep = endpoint(free_port()), endpoint(free_port())
    path = tmp / "live.mcap"
    run = ["--rig", rig, "--duration", str(DURATION), "--solver", "exact"]
    children = []
    try:
        recorder = Child("recorder", ["monitor", "--rig", rig, "--record", str(path), "--listen", rec_ep,
                                      "--until-end", "--linger", "0.5", "--json", "--rate", "0", "--wait", "60"])
        children.append(recorder)
        recorder.wait_for_stderr("recording fingergait/rec-live/**", TIMEOUT)
        plant = Child("plant", ["plant", *run, "--listen", plant_ep, "--connect", rec_ep, "--out", str(tmp / "out"),
                                "--quiet"])
        controller = Child("controller", ["controller", *run, "--connect", plant_ep, "--connect", rec_ep])
        children += [plant, controller]
        assert plant.wait(TIMEOUT) == 0, plant.stderr
        assert controller.wait(TIMEOUT) == 0, controller.stderr
        assert recorder.wait(TIMEOUT) == 0, recorder.stderr  # stops by itself after the end-of-run event
        yield {"path": path, "rig": rig, "out": tmp / "out", "recorder": recorder, "tmp": tmp}
    finally:
        _stop(children)


def test_monitor_records_all_of_a_live_run(live):
    path = live["path"]
    summary = json.loads((live["out"] / "summary.json").read_text())
    ticks = int(np.load(live["out"] / "timeseries.npz")["t"].size)
    assert summary["completed"] and ticks == N_TICKS
    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    assert {x.name for x in s.schemas.values()} == {f"fingergait.{k}" for k in
                                                    ("observation", "command", "telemetry", "event")}
    counts = {c.topic: s.statistics.channel_message_counts.get(i, 0) for i, c in s.channels.items()}
    base = f"fingergait/{live['rig']}"
    resends = summary["transport"]["resends"]
    assert counts[f"{base}/plant/observation"] == ticks + resends
    assert counts[f"{base}/controller/command"] >= ticks  # a resent observation is answered again
    assert counts[f"{base}/plant/telemetry"] == ticks
    assert counts[f"{base}/controller/telemetry"] == ticks
    assert counts[f"{base}/plant/event"] == 1
    msgs = list(iter_recording(path))
    plant_ticks = [codec.decode(m.data, live["rig"], Kind.TELEMETRY).header.tick for m in msgs
                   if m.topic == f"{base}/plant/telemetry"]
    assert plant_ticks == list(range(ticks))
    for m in msgs:  # every message decodes; publish time is the header's wall time
        head = codec.decode(m.data, live["rig"]).header
        assert m.kind == head.kind.name.lower() and m.publish_time == int(head.wall_time * 1e9)
        assert m.log_time >= m.publish_time - 50_000_000  # received after it was sent (same clock, 50 ms slack)
    meta = recording_metadata(path)
    assert meta["dropped"] == "0" and meta["undecodable"] == "0" and meta["messages"] == str(len(msgs))
    shown = [json.loads(x) for x in live["recorder"].stdout.splitlines() if x.startswith("{")]
    assert Counter(v["source"] for v in shown) == {"plant": ticks, "controller": ticks}  # the view still works


def test_replay_reproduces_the_recording_bytes_and_order(live):
    out = live["tmp"] / "again.mcap"
    ep = endpoint(free_port())
    children = []
    try:
        replay = Child("replay", ["replay", str(live["path"]), "--listen", ep, "--as-fast-as-possible",
                                  "--wait", str(TIMEOUT)])
        recorder = Child("recorder2", ["monitor", "--rig", live["rig"], "--record", str(out), "--connect", ep,
                                       "--wait", str(TIMEOUT)])
        children += [replay, recorder]
        assert replay.wait(TIMEOUT) == 0, replay.stderr  # waits for the recorder, publishes, lingers
        recorder.proc.send_signal(signal.SIGTERM)  # flush and close on SIGTERM
        assert recorder.wait(TIMEOUT) == 0, recorder.stderr
    finally:
        _stop(children)
    assert "replayed" in replay.stderr
    assert _per_channel(out) == _per_channel(live["path"])
    assert recording_metadata(out)["dropped"] == "0"


def test_replay_remapped_to_another_rig_feeds_a_monitor(live):
    out = live["tmp"] / "remapped.mcap"
    ep = endpoint(free_port())
    children = []
    try:
        replay = Child("replay", ["replay", str(live["path"]), "--rig", "rec-other", "--listen", ep, "--speed", "4",
                                  "--restamp", "--wait", str(TIMEOUT)])
        monitor = Child("monitor", ["monitor", "--rig", "rec-other", "--connect", ep, "--record", str(out), "--json",
                                    "--rate", "0", "--until-end", "--linger", "0.5", "--wait", str(TIMEOUT)])
        children += [replay, monitor]
        assert replay.wait(TIMEOUT) == 0, replay.stderr
        assert monitor.wait(TIMEOUT) == 0, monitor.stderr
    finally:
        _stop(children)
    shown = [json.loads(x) for x in monitor.stdout.splitlines() if x.startswith("{")]
    assert Counter(v["source"] for v in shown) == {"plant": N_TICKS, "controller": N_TICKS}
    assert {v["rig"] for v in shown} == {"rec-other"}
    assert max(v["latency_ms"] for v in shown) < 5000  # restamped: not the age of the recording
    original, remapped = _per_channel(live["path"]), _per_channel(out)
    assert set(remapped) == {k.replace(f"/{live['rig']}/", "/rec-other/") for k in original}
    for topic, datas in original.items():
        again = remapped[topic.replace(f"/{live['rig']}/", "/rec-other/")]
        assert len(again) == len(datas)
        for a, b in zip(datas, again):
            assert codec.decode_header(b, "rec-other")[0].tick == codec.decode_header(a)[0].tick
            assert b[:8] == a[:8] and b[24:44] == a[24:44] and b[52:] == a[52:]  # only rig and wall time differ


@pytest.mark.parametrize("remap", [[], ["--rig", "rec-c"]])
def test_replay_refuses_keys_of_other_rigs_with_or_without_rig(tmp_path, remap):
    """A recording that holds keys outside its rig is refused before anything is
    published, whether the replay re-maps the rig or not."""
    import time

    path = tmp_path / "mixed.mcap"
    rec = Recording(path, "rec-a")
    rec.write("fingergait/rec-a/plant/telemetry", _telemetry(1, rig="rec-a"), time.monotonic())
    rec.write("fingergait/rec-b/controller/command", _telemetry(2, rig="rec-b"), time.monotonic())
    rec.close()
    replay = Child("replay", ["replay", str(path), "--listen", endpoint(free_port()), "--wait", "0", *remap])
    try:
        assert replay.wait(TIMEOUT) == 2, replay.stderr
    finally:
        replay.kill()
    assert ("topic 'fingergait/rec-b/controller/command' is not under fingergait/rec-a/ (the recorded rig): "
            "refusing to replay it") in replay.stderr, replay.stderr
    assert "replayed" not in replay.stderr and "Traceback" not in replay.stderr
