"""Wire format: exact round trips of every kind and every rejection path."""

import struct
from pathlib import Path

import numpy as np
import pytest

from stack import codec
from stack.codec import CodecError, Event, Kind
from stack.controller import DIAG_SIZE, Diagnostics
from stack.messages import MessageError, Observation, Tactile, TorqueCommand

RIG = "rig0"


def observation(tick=7, t=0.014) -> Observation:
    rng = np.random.default_rng(1)
    return Observation(
        tick=tick, t=t, q=rng.normal(size=12), qdot=rng.normal(size=12), tau=rng.normal(size=12),
        tactile=Tactile(in_contact=np.array([True, False, True, True]),
                        normal_force=np.array([1.5, 0.0, 2.25, 1e-3]), location=rng.normal(size=(4, 3))),
        object_pos=rng.normal(size=3), object_quat=np.array([1.0, 0.0, 0.0, 0.0]),
        object_linvel=rng.normal(size=3), object_angvel=rng.normal(size=3))


def diag_vector() -> np.ndarray:
    v = Diagnostics().to_vector()  # holds NaN (Q, qdot_rate, pose error before the grasp)
    assert v.size == DIAG_SIZE and np.isnan(v).any()
    return v


def same(a, b) -> bool:
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


# ------------------------------------------------------------------ round trips
def test_observation_round_trip_is_exact():
    obs = observation()
    data = codec.encode_observation(obs, RIG, epoch=3, wall_time=123.5)
    msg = codec.decode(data, RIG, Kind.OBSERVATION)
    assert isinstance(msg, codec.ObservationMessage)
    h = msg.header
    assert (h.kind, h.rig, h.epoch, h.tick, h.sim_time, h.wall_time) == (Kind.OBSERVATION, RIG, 3, 7, 0.014, 123.5)
    o = msg.observation
    assert o.tick == obs.tick and o.t == obs.t
    for name in ("q", "qdot", "tau", "object_pos", "object_quat", "object_linvel", "object_angvel"):
        assert same(getattr(o, name), getattr(obs, name)), name
    assert o.tactile.in_contact.dtype == bool and same(o.tactile.in_contact, obs.tactile.in_contact)
    assert same(o.tactile.normal_force, obs.tactile.normal_force)
    assert o.tactile.location.shape == (4, 3) and same(o.tactile.location, obs.tactile.location)
    o.q[0] = 0.0  # decoded arrays are writable copies


def test_observation_size_is_documented():
    assert codec.OBSERVATION_SIZE == 69
    assert len(codec.encode_observation(observation(), RIG)) == codec.HEADER_SIZE + 8 * 69


def test_command_round_trip_keeps_nan_diagnostics():
    tau = np.linspace(-0.5, 0.5, 12)
    diag = diag_vector()
    data = codec.encode_command(TorqueCommand(42, tau), diag, RIG, sim_time=0.084, epoch=1)
    msg = codec.decode(data, RIG, Kind.COMMAND)
    assert isinstance(msg, codec.CommandMessage)
    assert msg.header.tick == 42 and msg.command.tick == 42 and msg.header.sim_time == 0.084
    assert same(msg.command.tau, tau) and same(msg.diag, diag)


def test_telemetry_round_trip():
    diag = diag_vector()
    figs = {"rtt_s": 2.5e-4, "late_ticks": 3, "rejected": 1, "realtime": 1}
    data = codec.encode_telemetry(diag, figs, RIG, tick=9, sim_time=0.018)
    msg = codec.decode(data, RIG)
    assert isinstance(msg, codec.TelemetryMessage)
    assert same(msg.diag, diag)
    assert msg.transport == {k: float(figs.get(k, 0.0)) for k in codec.TRANSPORT_FIELDS}


def test_info_round_trip_makes_strict_json():
    info = {"solver": "piqp", "dt": 0.002, "bad": float("nan"), "arr": np.arange(3), "flag": np.bool_(True)}
    msg = codec.decode(codec.encode_info(info, RIG), RIG, Kind.INFO)
    assert msg.info == {"solver": "piqp", "dt": 0.002, "bad": None, "arr": [0, 1, 2], "flag": True}


def test_event_round_trip():
    msg = codec.decode(codec.encode_event(Event.RUN_END, RIG, tick=5), RIG, (Kind.EVENT, Kind.INFO))
    assert isinstance(msg, codec.EventMessage) and msg.event is Event.RUN_END and msg.header.tick == 5


def test_any_rig_accepted_when_not_given():
    data = codec.encode_event(Event.RUN_END, "other-rig_2")
    assert codec.decode(data).header.rig == "other-rig_2"


# ------------------------------------------------------------------ rejections on decode
def reason(data, **kw) -> str:
    with pytest.raises(CodecError) as exc:
        codec.decode(data, **kw)
    assert str(exc.value).startswith(exc.value.reason)
    return exc.value.reason


def patch_header(data: bytes, offset: int, fmt: str, value) -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def patch_payload_float(data: bytes, index: int, value: float) -> bytes:
    return patch_header(data, codec.HEADER_SIZE + 8 * index, "<d", value)


OBS = codec.encode_observation(observation(), RIG)
CMD = codec.encode_command(TorqueCommand(1, np.zeros(12)), diag_vector(), RIG, sim_time=0.0)


def test_rejects_truncated_header_and_payload():
    assert reason(b"") == "truncated"
    assert reason(OBS[: codec.HEADER_SIZE - 1]) == "truncated"
    assert reason(OBS[:-8]) == "truncated"


def test_rejects_trailing_bytes():
    assert reason(OBS + b"\x00") == "size"


def test_rejects_wrong_payload_size_for_kind():
    short = patch_header(OBS[:-8], 52, "<I", len(OBS) - 8 - codec.HEADER_SIZE)
    assert reason(short) == "size"


def test_rejects_bad_magic():
    assert reason(b"XXXX" + OBS[4:]) == "magic"
    assert reason(b"\x00" * 200) == "magic"


def test_rejects_other_version():
    assert reason(patch_header(OBS, 4, "<H", codec.VERSION + 1)) == "version"


def test_rejects_unknown_and_unexpected_kind():
    assert reason(patch_header(OBS, 6, "<H", 99)) == "kind"
    assert reason(OBS, expect=Kind.COMMAND) == "kind"


def test_rejects_other_rig_and_malformed_rig():
    assert reason(OBS, rig="rig1") == "rig"
    assert reason(patch_header(OBS, 8, "16s", b"bad rig!")) == "rig"
    assert reason(patch_header(OBS, 8, "16s", b"\xff\xfe")) == "rig"


def test_rejects_nonfinite_observation_values():
    assert reason(patch_payload_float(OBS, 0, float("nan"))) == "nonfinite"
    assert reason(patch_payload_float(OBS, 68, float("inf"))) == "nonfinite"


def test_rejects_nonfinite_header_times():
    assert reason(patch_header(OBS, 36, "<d", float("nan"))) == "nonfinite"


def test_rejects_nan_torque_but_not_nan_diagnostics():
    assert reason(patch_payload_float(CMD, 3, float("nan"))) == "nonfinite"
    assert reason(patch_payload_float(CMD, 12 + 4, float("inf"))) == "nonfinite"
    codec.decode(patch_payload_float(CMD, 12 + 4, float("nan")))  # diagnostics may hold NaN


def test_rejects_nonfinite_telemetry_transport_figures():
    tel = codec.encode_telemetry(diag_vector(), {}, RIG, tick=0, sim_time=0.0)
    assert reason(patch_payload_float(tel, DIAG_SIZE, float("nan"))) == "nonfinite"


def test_rejects_invalid_observation_values():
    in_contact = 36  # first in_contact flag
    assert reason(patch_payload_float(OBS, in_contact, 0.5)) == "value"
    normal_force = 40
    assert reason(patch_payload_float(OBS, normal_force, -1.0)) == "value"


def test_rejects_bad_info_and_event_payloads():
    info = codec.encode_info({"a": 1}, RIG)
    payload = b"[1, 2]"
    not_object = patch_header(info[: codec.HEADER_SIZE], 52, "<I", len(payload)) + payload
    assert reason(not_object) == "value"
    garbage = patch_header(info[: codec.HEADER_SIZE], 52, "<I", 2) + b"\xff\x00"
    assert reason(garbage) == "value"
    assert reason(patch_payload_float(codec.encode_event(Event.RUN_END, RIG), 0, 17.0)) == "value"
    assert reason(patch_payload_float(codec.encode_event(Event.RUN_END, RIG), 0, float("nan"))) == "value"


def test_rejects_info_payloads_that_are_not_strict_json_objects():
    """Found by tests/stack/test_codec_properties.py: NaN / Infinity literals, numbers
    overflowing float64 and duplicate keys decoded silently; nesting deeper than the
    parser's stack and integers beyond Python's 4300-digit limit raised RecursionError /
    ValueError instead of CodecError."""
    head = codec.encode_info({}, RIG)[: codec.HEADER_SIZE]
    cases = {b'{"a": NaN}': "nonfinite", b'{"a": -Infinity}': "nonfinite", b'{"a": 1e999}': "nonfinite",
             b'{"a": 1, "a": 2}': "value", b"[" * 5000: "value", b'{"a": ' + b"7" * 5000 + b"}": "value"}
    for payload, why in cases.items():
        assert reason(patch_header(head, 52, "<I", len(payload)) + payload) == why, payload[:20]


def test_codec_error_is_a_value_error_with_known_reason():
    assert issubclass(CodecError, ValueError)
    with pytest.raises(ValueError):
        CodecError("nonsense", "x")


# ------------------------------------------------------------------ rejections on encode
def test_encode_rejects_bad_rig_names():
    for rig in ("", "a/b", "x" * 17, "rig 0", "*"):
        with pytest.raises(CodecError) as exc:
            codec.encode_event(Event.RUN_END, rig)
        assert exc.value.reason == "rig"


def test_encode_rejects_nonfinite_and_wrong_shapes():
    bad = observation()
    bad.q[2] = np.nan
    with pytest.raises(CodecError, match="nonfinite"):
        codec.encode_observation(bad, RIG)
    with pytest.raises(CodecError, match="size"):
        codec.encode_command(TorqueCommand(0, np.zeros(11)), diag_vector(), RIG, 0.0)
    with pytest.raises(CodecError, match="size"):
        codec.encode_command(TorqueCommand(0, np.zeros(12)), np.zeros(3), RIG, 0.0)
    with pytest.raises(CodecError, match="nonfinite"):
        codec.encode_command(TorqueCommand(0, np.full(12, np.inf)), diag_vector(), RIG, 0.0)
    with pytest.raises(CodecError, match="value"):
        codec.encode_telemetry(diag_vector(), {"nope": 1.0}, RIG, 0, 0.0)
    with pytest.raises(CodecError, match="value"):
        codec.encode_event(Event.RUN_END, RIG, tick=-1)


def test_encode_rejects_nonfinite_wall_time():
    """Found by the round-trip property: a non-finite ``wall_time`` was encoded into a
    message that ``decode`` rejects."""
    for wall in (float("nan"), float("inf"), float("-inf")):
        with pytest.raises(CodecError) as exc:
            codec.encode_event(Event.RUN_END, RIG, wall_time=wall)
        assert exc.value.reason == "nonfinite" and "wall_time" in str(exc.value)


def test_rig_names_with_a_final_newline_are_refused():
    for rig in ("rig0\n", "\nrig0", "rig0\r"):
        with pytest.raises(CodecError) as exc:
            codec.check_rig(rig)
        assert exc.value.reason == "rig"


def test_encode_refuses_what_the_decoder_refuses():
    """Negative normal forces and contact flags that are no flag (0.5, 2, NaN) are refused
    when encoding (before: encoded, then dropped by every receiver, or turned into True)."""
    bad = observation()
    bad.tactile.normal_force[1] = -1.0
    with pytest.raises(CodecError, match="normal_force") as exc:
        codec.encode_observation(bad, RIG)
    assert exc.value.reason == "value"
    with pytest.raises(MessageError, match="negative"):
        bad.validate()
    for flags in ([0.5, 0, 1, 1], [2, 0, 1, 1], [np.nan, 0, 1, 1], ["yes", 0, 1, 1]):
        obs = observation()
        obs = Observation(obs.tick, obs.t, obs.q, obs.qdot, obs.tau,
                          Tactile(np.array(flags, dtype=object if isinstance(flags[0], str) else float),
                                  obs.tactile.normal_force, obs.tactile.location),
                          obs.object_pos, obs.object_quat, obs.object_linvel, obs.object_angvel)
        with pytest.raises(CodecError, match="contact flags") as exc:
            codec.encode_observation(obs, RIG)
        assert exc.value.reason == "value"
        with pytest.raises(MessageError, match="in_contact"):
            obs.validate()
    ok = observation()
    ok = Observation(ok.tick, ok.t, ok.q, ok.qdot, ok.tau,
                     Tactile(np.array([1, 0, 1, 1]), ok.tactile.normal_force, ok.tactile.location),
                     ok.object_pos, ok.object_quat, ok.object_linvel, ok.object_angvel)
    msg = codec.decode(codec.encode_observation(ok.validate(), RIG))  # 0/1 integers are flags
    assert msg.observation.tactile.in_contact.tolist() == [True, False, True, True]


def test_info_refuses_colliding_keys_and_values_without_a_json_form():
    with pytest.raises(CodecError, match="collide") as exc:
        codec.encode_info({1: "int key", "1": "str key"}, RIG)
    assert exc.value.reason == "value"
    for value in ({1, 2}, object, object()):
        with pytest.raises(CodecError, match="no JSON form"):
            codec.encode_info({"x": value}, RIG)
    with pytest.raises(CodecError, match="key"):
        codec.encode_info({(1, 2): 0}, RIG)
    info = codec.decode(codec.encode_info({"path": Path("/tmp/x"), "kind": Kind.INFO, 3: "three"}, RIG)).info
    assert info == {"path": "/tmp/x", "kind": 4, "3": "three"}  # an IntEnum is its integer


def test_argument_types_are_codec_errors():
    """Wrong argument types are CodecError (reason ``value``), which every service catches,
    not TypeError / a bare ValueError; a bool is no tick."""
    cases = [
        lambda: codec.encode_telemetry(diag_vector(), {"rtt_s": "abc"}, RIG, 0, 0.0),
        lambda: codec.encode_telemetry(diag_vector(), {"rtt_s": None}, RIG, 0, 0.0),
        lambda: codec.encode_event(Event.RUN_END, RIG, sim_time=None),
        lambda: codec.encode_event(Event.RUN_END, RIG, wall_time="now"),
        lambda: codec.encode_event(Event.RUN_END, RIG, tick=True),
        lambda: codec.decode("text"),
    ]
    for case in cases:
        with pytest.raises(CodecError) as exc:
            case()
        assert exc.value.reason == "value"


def test_infinite_diagnostics_are_reported_as_unknown():
    """Eq. 1's Q_h overflows to −inf for an absurd but finite joint angle: the diagnostics
    vector carries NaN there (the wire format refuses inf in diagnostics)."""
    d = Diagnostics(Q=-np.inf, Q_h=-np.inf, Q_o=1.0)
    v = d.to_vector()
    assert np.isnan(v[2]) and np.isnan(v[4]) and v[3] == 1.0 and not np.isinf(v).any()
    codec.decode(codec.encode_command(TorqueCommand(0, np.zeros(12)), v, RIG, 0.0))
