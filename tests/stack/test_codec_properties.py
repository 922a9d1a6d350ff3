"""Property tests (hypothesis) of every decoder of external bytes.

* :func:`stack.codec.decode`, every message kind: arbitrary bytes; valid messages mutated,
  truncated, extended; each header field wrong (magic, version, kind, rig, length, times);
  NaN/±inf in every payload field; huge / negative ticks and epochs; round trips bit for bit.
* the INFO payload (UTF-8 JSON object) against a strict-JSON oracle, and its round trip.
* the controller configuration: :func:`stack.config.config_from_dict` on valid
  configurations with one bad field (the error must name it), on random nested dicts, and
  :func:`stack.config.load_config` on random TOML files.
* the MCAP readers (:func:`services.record.iter_recording`, :func:`~services.record.recording_metadata`)
  on cut, corrupted and arbitrary files, and :func:`services.replay.remap_rig`.

Only the documented error may escape: :class:`~stack.codec.CodecError`,
:class:`~stack.config.ConfigError`, :class:`~services.record.RecordingError`.

Every property runs 10,000 examples, derandomized (the same cases on every run). Each
example is **one** small ``st.binary`` draw read by :class:`Entropy`: on the 2-core CI VM
every hypothesis draw costs 0.1-0.5 ms, so strategies with dozens of draws would take
minutes for 10,000 examples. The leading choices of an example are hypothesis' bytes (which
it explores and shrinks), the rest and the bulk values (float payloads: every bit pattern
possible, edge values mixed in) come from a ``random.Random`` seeded with those bytes, so
every distinct example is a distinct case. Regressions are the ``@example``\\ s
(the ``literal`` argument bypasses the bytes) and, for stack/config.py, the plain tests at the
end (found here, fixed there by its owner).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import random
import re
import struct
import tempfile
import tomllib
import typing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from services import record
from services.record import Recording, RecordingError, iter_recording, recording_metadata
from services.replay import remap_rig
from stack import codec
from stack.codec import CodecError, Event, Kind
from stack.config import ConfigError, ControllerConfig, config_from_dict, load_config
from stack.controller import DIAG_SIZE
from stack.messages import Observation, Tactile, TorqueCommand

PROPERTY = settings(max_examples=10_000, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])
#: The one draw of every example (small: hypothesis' cost grows with the size).
BLOB = st.binary(max_size=48)
LITERAL = st.just(None)

# independent of stack.codec: the documented layout (module docstring of stack/codec.py)
HEADER = struct.Struct("<4sHH16sIQddI")
MAGIC = b"FGW\x00"
RIG_RE = re.compile(rb"[A-Za-z0-9_-]{1,16}\x00*")
OFFSET = {"magic": 0, "version": 4, "kind": 6, "rig": 8, "epoch": 24, "tick": 28, "sim_time": 36,
          "wall_time": 44, "length": 52}
FLOAT_KINDS = {Kind.OBSERVATION: codec.OBSERVATION_SIZE, Kind.COMMAND: codec.COMMAND_SIZE,
               Kind.TELEMETRY: codec.TELEMETRY_SIZE, Kind.EVENT: 1}
IN_CONTACT = slice(36, 40)  # payload floats of observation.in_contact
RIG = "rig0"
RIG_CHARS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-"
EDGES = (0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -1.7976931348623157e308,
         1.0, -1.0, 0.1, 1e-300, 1e300)
NONFINITE = (float("nan"), float("inf"), float("-inf"))
TEXT_CHARS = list("abcxyzAZ09 _-./:\"\\'{}[],\n\t\x00\x7f") + ["é", "中", "😀", "\u2028", "\ufeff"]


# ---------------------------------------------------------------------- helpers
class Entropy:
    """Deterministic choices read from the bytes of one example, continued past their end
    (and for bulk values) by a ``random.Random`` seeded with all of them: every distinct
    example is a distinct case, and the leading choices are hypothesis' own bytes."""

    def __init__(self, raw: bytes) -> None:
        self.raw = raw
        self.pos = 0
        self._py: random.Random | None = None

    @property
    def py(self) -> random.Random:
        if self._py is None:
            self._py = random.Random(self.raw + len(self.raw).to_bytes(2, "little"))
        return self._py

    def take(self, n: int) -> bytes:
        out = self.raw[self.pos:self.pos + n]
        self.pos += n
        return out + self.py.randbytes(n - len(out)) if len(out) < n else out

    def below(self, n: int) -> int:
        """An integer in [0, n)."""
        size = 1 if n <= 256 else 2 if n <= 2**16 else 4 if n <= 2**32 else 9
        return int.from_bytes(self.take(size), "little") % n

    def choice(self, seq):
        return seq[self.below(len(seq))]

    def flag(self) -> bool:
        return self.below(2) == 1

    def randbytes(self, n: int) -> bytes:
        return self.py.randbytes(n)

    def floats(self, n: int, finite: bool = True, nan_ok: bool = False) -> np.ndarray:
        """n float64: raw bit patterns, scaled normals or small integers, with edge values;
        finite, or NaN (random payload bits) allowed when ``nan_ok``."""
        style, py = self.below(3), self.py
        if style == 0:
            v = np.frombuffer(py.randbytes(8 * n), "<f8").copy()
        elif style == 1:  # a product overflowing to inf is replaced below
            v = np.array([py.gauss(0.0, 1.0) * 10.0 ** py.randrange(-300, 300) for _ in range(n)])
        else:
            v = np.array([float(py.randrange(-3, 4)) for _ in range(n)])
        for _ in range(self.below(5)):
            v[self.below(n)] = self.choice(EDGES)
        if nan_ok:
            for _ in range(self.below(4)):
                v[self.below(n)] = nan_with_bits(py.getrandbits(64))
            v[np.isinf(v)] = 0.0
        elif finite:
            v[~np.isfinite(v)] = 0.0
        return v

    def finite_float(self) -> float:
        return float(self.floats(1)[0])

    def rig(self) -> str:
        return "".join(self.choice(RIG_CHARS) for _ in range(1 + self.below(16)))

    def tick(self) -> int:
        return self.choice([0, 1, 2**64 - 1, 2**63, self.py.randrange(10**6), self.py.getrandbits(64)])

    def epoch(self) -> int:
        return self.choice([0, 1, 2**32 - 1, self.py.getrandbits(32)])

    def text(self, max_size: int) -> str:
        py = self.py
        return "".join(py.choice(TEXT_CHARS) for _ in range(py.randrange(max_size + 1)))


def nan_with_bits(x: int) -> float:
    mantissa = (x & (2**52 - 1)) or 1
    return struct.unpack("<d", struct.pack("<Q", (x >> 63 << 63) | 0x7FF0000000000000 | mantissa))[0]


def bits(x) -> bytes:
    return np.asarray(x, dtype=np.float64).tobytes()


def fbits(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def same_json(a, b) -> bool:
    """JSON values equal with exact types, floats bit for bit (-0.0 ≠ 0.0)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(same_json(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(same_json(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return fbits(a) == fbits(b)
    return a == b


def header_bytes(kind: int, rig_raw: bytes, epoch: int, tick: int, sim: float, wall: float, length: int,
                 magic: bytes = MAGIC, version: int = codec.VERSION) -> bytes:
    return HEADER.pack(magic, version, kind, rig_raw, epoch, tick, sim, wall, length)


def patch(data: bytes, offset: int, raw: bytes) -> bytes:
    b = bytearray(data)
    b[offset:offset + len(raw)] = raw
    return bytes(b)


def reencode(msg) -> bytes:
    """The canonical bytes of a decoded message."""
    h = msg.header
    if isinstance(msg, codec.ObservationMessage):
        return codec.encode_observation(msg.observation, h.rig, h.epoch, wall_time=h.wall_time)
    if isinstance(msg, codec.CommandMessage):
        return codec.encode_command(msg.command, msg.diag, h.rig, h.sim_time, h.epoch, wall_time=h.wall_time)
    if isinstance(msg, codec.TelemetryMessage):
        return codec.encode_telemetry(msg.diag, msg.transport, h.rig, h.tick, h.sim_time, h.epoch,
                                      wall_time=h.wall_time)
    if isinstance(msg, codec.EventMessage):
        return codec.encode_event(msg.event, h.rig, h.tick, h.sim_time, h.epoch, wall_time=h.wall_time)
    return codec.encode_info(msg.info, h.rig, h.tick, h.sim_time, h.epoch, wall_time=h.wall_time)


def canonical(data: bytes) -> bytes:
    """``data`` with -0.0 in observation.in_contact written as 0.0 (the one non-canonical
    spelling the decoder accepts: it compares the flags with == 0.0)."""
    if struct.unpack_from("<H", data, 6)[0] != Kind.OBSERVATION:
        return data
    v = np.frombuffer(data, "<f8", offset=codec.HEADER_SIZE).copy()
    v[IN_CONTACT] += 0.0  # -0.0 + 0.0 == +0.0
    return data[:codec.HEADER_SIZE] + v.tobytes()


def check_decode(data: bytes, rig: str | None = None, expect=None):
    """Decode ``data``: either CodecError with a documented reason, or a message that agrees
    with an independent parse of the header, satisfies the payload rules and re-encodes to
    the same bytes. Returns the message or the CodecError."""
    try:
        msg = codec.decode(data, rig, expect)
    except CodecError as exc:
        assert exc.reason in codec.REASONS and str(exc).startswith(exc.reason + ": ")
        return exc
    magic, version, kind, rig_raw, epoch, tick, sim, wall, length = HEADER.unpack_from(data)
    h = msg.header
    assert magic == MAGIC and version == codec.VERSION and len(data) == HEADER.size + length
    assert RIG_RE.fullmatch(rig_raw) and h.rig == rig_raw.rstrip(b"\x00").decode()
    assert rig is None or h.rig == rig
    assert (int(h.kind), h.epoch, h.tick) == (kind, epoch, tick)
    assert fbits(h.sim_time) == fbits(sim) and fbits(h.wall_time) == fbits(wall)
    assert math.isfinite(sim) and math.isfinite(wall)
    if expect is not None:
        assert h.kind in ((expect,) if isinstance(expect, Kind) else tuple(expect))
    if isinstance(msg, codec.ObservationMessage):
        o = msg.observation
        values = np.concatenate([o.q, o.qdot, o.tau, o.tactile.normal_force, o.tactile.location.ravel(),
                                 o.object_pos, o.object_quat, o.object_linvel, o.object_angvel])
        assert np.isfinite(values).all() and (o.tactile.normal_force >= 0).all()
        assert o.tactile.in_contact.dtype == bool and o.tick == tick and o.t == sim
    elif isinstance(msg, codec.CommandMessage):
        assert np.isfinite(msg.command.tau).all() and not np.isinf(msg.diag).any()
        assert msg.command.tick == tick and msg.diag.size == DIAG_SIZE
    elif isinstance(msg, codec.TelemetryMessage):
        assert not np.isinf(msg.diag).any() and all(math.isfinite(x) for x in msg.transport.values())
    elif isinstance(msg, codec.EventMessage):
        assert msg.event in set(Event)
    if isinstance(msg, codec.InfoMessage):
        assert isinstance(msg.info, dict)
        json.dumps(msg.info, allow_nan=False)  # strict JSON: no NaN / inf decoded
        assert same_json(codec.decode(reencode(msg)).info, msg.info)
    else:
        assert reencode(msg) == canonical(data)
    return msg


# ---------------------------------------------------------------------- random valid messages
def json_value(py: random.Random, depth: int = 0):
    r = py.randrange(10 if depth < 3 else 6)
    if r == 0:
        return None
    if r == 1:
        return py.random() < 0.5
    if r == 2:
        return py.choice([0, -1, 2**53 + 1, -2**80, py.randrange(-10**6, 10**6)])
    if r == 3:
        return py.choice([0.0, -0.0, 5e-324, 1.7976931348623157e308, 0.1, py.uniform(-1e6, 1e6),
                          struct.unpack("<d", struct.pack("<Q", py.getrandbits(63)))[0]
                          if py.random() < 0.5 else 1e-300])
    if r in (4, 5):
        return "".join(py.choice(TEXT_CHARS) for _ in range(py.randrange(6)))
    if r in (6, 7):
        return [json_value(py, depth + 1) for _ in range(py.randrange(4))]
    return json_object(py, depth + 1)


def json_object(py: random.Random, depth: int = 0) -> dict:
    return {"".join(py.choice(TEXT_CHARS) for _ in range(py.randrange(5))): json_value(py, depth)
            for _ in range(py.randrange(6))}


def finite_json(value):
    """``value`` with non-finite floats (from random bits) replaced by 0.0."""
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return 0.0
    return value


def valid_message(e: Entropy, kind: Kind | None = None):
    """(kind, bytes, (rig, epoch, tick, sim_time, wall_time, content)) of a valid random message."""
    kind = kind if kind is not None else e.choice(list(Kind))
    rig, epoch, tick, sim, wall = e.rig(), e.epoch(), e.tick(), e.finite_float(), e.finite_float()
    if kind == Kind.OBSERVATION:
        v = e.floats(codec.OBSERVATION_SIZE)
        f, col = {}, 0
        for name, n in codec.OBSERVATION_FIELDS:
            f[name] = v[col:col + n]
            col += n
        flags = np.array([e.py.random() < 0.5 for _ in range(4)])
        obs = Observation(tick=tick, t=sim, q=f["q"], qdot=f["qdot"], tau=f["tau"],
                          tactile=Tactile(flags, np.abs(f["normal_force"]), f["location"].reshape(4, 3)),
                          object_pos=f["object_pos"], object_quat=f["object_quat"],
                          object_linvel=f["object_linvel"], object_angvel=f["object_angvel"])
        return kind, codec.encode_observation(obs, rig, epoch, wall_time=wall), (rig, epoch, tick, sim, wall, obs)
    if kind == Kind.COMMAND:
        tau, diag = e.floats(12), e.floats(DIAG_SIZE, nan_ok=True)
        data = codec.encode_command(TorqueCommand(tick, tau), diag, rig, sim, epoch, wall_time=wall)
        return kind, data, (rig, epoch, tick, sim, wall, (tau, diag))
    if kind == Kind.TELEMETRY:
        diag = e.floats(DIAG_SIZE, nan_ok=True)
        figs = dict(zip(codec.TRANSPORT_FIELDS, e.floats(len(codec.TRANSPORT_FIELDS)).tolist()))
        data = codec.encode_telemetry(diag, figs, rig, tick, sim, epoch, wall_time=wall)
        return kind, data, (rig, epoch, tick, sim, wall, (diag, figs))
    if kind == Kind.INFO:
        info = finite_json(json_object(e.py))
        return kind, codec.encode_info(info, rig, tick, sim, epoch, wall_time=wall), (rig, epoch, tick, sim, wall, info)
    event = e.choice(list(Event))
    return kind, codec.encode_event(event, rig, tick, sim, epoch, wall_time=wall), (rig, epoch, tick, sim, wall, event)


# ---------------------------------------------------------------------- codec: arbitrary bytes
def arbitrary_message(e: Entropy) -> bytes:
    """The bytes as they are, or a plausible header (any kind code, right or wrong length,
    any rig bytes) with arbitrary or right-sized float payload."""
    mode = e.below(3)
    if mode == 0:
        return e.raw
    kind = e.choice([int(k) for k in Kind] + [0, 6, 2**16 - 1, e.below(2**16)])
    if mode == 2 and kind in FLOAT_KINDS:  # right size: the payload checks run on arbitrary floats
        payload = e.randbytes(8 * FLOAT_KINDS[kind])
    else:
        payload = e.randbytes(e.below(600))
    length = len(payload) if e.flag() else e.below(2**32)
    rig_raw = e.rig().encode() if e.flag() else e.randbytes(16)
    return header_bytes(kind, rig_raw, e.epoch(), e.tick(), e.finite_float(), e.finite_float(), length) + payload


@PROPERTY
@given(blob=st.binary(max_size=300), literal=LITERAL)
@example(blob=b"", literal=b"")
@example(blob=b"", literal=header_bytes(Kind.INFO, b"rig0", 0, 0, 0.0, 0.0, 10_000) + b"[" * 10_000)
@example(blob=b"", literal=header_bytes(Kind.INFO, b"rig0", 0, 0, 0.0, 0.0, 5006) + b'{"a":' + b"7" * 5000 + b"}")
def test_decode_of_arbitrary_bytes_raises_only_codec_error(blob, literal):
    if literal is not None:
        check_decode(literal)
        return
    e = Entropy(blob)
    data = arbitrary_message(e)
    expect = e.choice([None, None, *Kind, (Kind.EVENT, Kind.INFO)])
    check_decode(data, e.choice([None, RIG, e.rig()]), expect)


# ---------------------------------------------------------------------- codec: mutated valid messages
def mutate(e: Entropy, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(1 + e.below(4)):
        op, n = e.below(6), max(len(b), 1)
        i = e.below(n)
        if op == 0 and b:
            b[i] = e.below(256)
        elif op == 1:
            del b[i:]
        elif op == 2:
            b += e.take(1 + e.below(64))
        elif op == 3:
            b[i:i] = e.take(1 + e.below(16))
        elif op == 4:
            del b[i:i + 1 + e.below(16)]
        elif len(b) >= codec.HEADER_SIZE + 8:  # an aligned payload float64: NaN / inf / edge
            j = codec.HEADER_SIZE + 8 * e.below((len(b) - codec.HEADER_SIZE) // 8)
            value = e.choice(NONFINITE + EDGES + (nan_with_bits(e.py.getrandbits(64)),))
            b[j:j + 8] = struct.pack("<d", value)
    return bytes(b)


@PROPERTY
@given(blob=BLOB)
def test_decode_of_mutated_messages_raises_codec_error_or_decodes_canonically(blob):
    e = Entropy(blob)
    _, data, (rig, *_) = valid_message(e)
    check_decode(mutate(e, data), rig if e.flag() else None)


# ---------------------------------------------------------------------- codec: each fault, its reason
FAULTS = ("magic", "version", "kind", "rig", "other_rig", "length", "time_bits", "time_nonfinite", "tick",
          "truncate", "extend", "expect", "payload_nonfinite", "payload_value", "encode_range")


def fault_case(e: Entropy, fault: str):
    """(bytes, rig, expect, expected reasons or None for "decodes", check of the decoded message)."""
    kind, data, (rig, *_) = valid_message(e)
    payload_len = len(data) - codec.HEADER_SIZE
    if fault == "magic":
        raw = e.choice([MAGIC, b"FGW\x01", b"\x00\x00\x00\x00", e.randbytes(4)])
        return patch(data, 0, raw), None, None, None if raw == MAGIC else {"magic"}, None
    if fault == "version":
        v = e.choice([codec.VERSION, 0, codec.VERSION + 1, 2**16 - 1, e.below(2**16)])
        return patch(data, 4, struct.pack("<H", v)), None, None, None if v == codec.VERSION else {"version"}, None
    if fault == "kind":
        k = e.choice([0, 6, 99, 2**16 - 1, e.below(2**16), *[int(x) for x in Kind]])
        if k == kind:
            want = None
        elif k not in set(Kind):
            want = {"kind"}
        else:  # another known kind: the payload does not fit it (or, rarely, happens to)
            want = {"size", "value", "nonfinite", "ok"}
        return patch(data, 6, struct.pack("<H", k)), None, None, want, None
    if fault == "rig":
        raw = (e.rig().encode().ljust(16, b"\x00") if e.flag() else
               e.randbytes(16) if e.flag() else
               e.choice([b"\x00" * 16, b"a b".ljust(16, b"\0"), b"a\x00b".ljust(16, b"\0"),
                         b"\xff\xfe".ljust(16, b"\0"),
                         b"x" * 16, "é".encode().ljust(16, b"\0")]))
        return patch(data, 8, raw), None, None, None if RIG_RE.fullmatch(raw) else {"rig"}, None
    if fault == "other_rig":
        other = e.choice([rig, e.rig(), rig + "x" if len(rig) < 16 else "x"])
        return data, other, None, None if other == rig else {"rig"}, None
    if fault == "length":
        n = e.choice([payload_len, 0, payload_len + 1, max(payload_len - 1, 0), 2**32 - 1, e.below(2**32)])
        want = None if n == payload_len else {"truncated"} if n > payload_len else {"size"}
        return patch(data, 52, struct.pack("<I", n)), None, None, want, None
    if fault == "time_bits":
        which, raw = e.choice(["sim_time", "wall_time"]), e.take(8)
        want = None if math.isfinite(struct.unpack("<d", raw)[0]) else {"nonfinite"}
        return (patch(data, OFFSET[which], raw), None, None, want,
                lambda m: struct.pack("<d", getattr(m.header, which)) == raw)
    if fault == "time_nonfinite":
        value = e.choice(NONFINITE + (nan_with_bits(e.py.getrandbits(64)),))
        return patch(data, OFFSET[e.choice(["sim_time", "wall_time"])], struct.pack("<d", value)), None, None, \
            {"nonfinite"}, None
    if fault == "tick":  # huge ticks / epochs decode as they are
        tick, epoch = e.tick(), e.epoch()
        bad = patch(patch(data, 28, struct.pack("<Q", tick)), 24, struct.pack("<I", epoch))
        return bad, None, None, None, lambda m: (m.header.tick, m.header.epoch) == (tick, epoch)
    if fault == "truncate":
        return data[:e.below(len(data))], None, None, {"truncated"}, None
    if fault == "extend":
        return data + e.take(1 + e.below(40)), None, None, {"size"}, None
    if fault == "expect":
        want_kind = e.choice(list(Kind))
        return data, None, want_kind, None if want_kind == kind else {"kind"}, None
    raise AssertionError(fault)


def payload_nonfinite(e: Entropy):
    kind, data, _ = valid_message(e, e.choice([Kind.OBSERVATION, Kind.COMMAND, Kind.TELEMETRY, Kind.EVENT]))
    i = e.below(FLOAT_KINDS[kind])
    value = e.choice(NONFINITE + (nan_with_bits(e.py.getrandbits(64)),))
    got = check_decode(patch(data, codec.HEADER_SIZE + 8 * i, struct.pack("<d", value)))
    nan_allowed = (kind == Kind.COMMAND and i >= 12) or (kind == Kind.TELEMETRY and i < DIAG_SIZE)
    if nan_allowed and math.isnan(value):  # the diagnostics vector may hold NaN: kept bit for bit
        assert not isinstance(got, CodecError), got
        assert bits(got.diag[i - 12 if kind == Kind.COMMAND else i]) == struct.pack("<d", value)
    else:
        assert isinstance(got, CodecError) and got.reason == ("value" if kind == Kind.EVENT else "nonfinite"), got


def payload_value(e: Entropy):
    """Finite but invalid payload values: in_contact not 0/1, normal_force < 0, an unknown
    event code ("value"); -0.0 is a valid force and a valid "not in contact" flag."""
    what = e.choice(["in_contact", "normal_force", "event"])
    kind = Kind.EVENT if what == "event" else Kind.OBSERVATION
    _, data, _ = valid_message(e, kind)
    if what == "in_contact":
        i = 36 + e.below(4)
        value = e.choice([0.5, 2.0, -1.0, 1.0 + 2**-52, 5e-324, -0.0, 0.0, 1.0, e.py.uniform(-9, 9)])
        ok = value in (0.0, 1.0)
    elif what == "normal_force":
        i = 40 + e.below(4)
        value = e.choice([-5e-324, -1.0, -1.7976931348623157e308, -0.0, 0.0, -e.py.expovariate(1.0)])
        ok = value == 0.0
    else:
        i, value = 0, e.choice([0.0, 3.0, -1.0, 1.5, 1e300, 2**53 + 2.0, 1.0, 2.0, float(e.py.randrange(-9, 9))])
        ok = value in [float(x) for x in Event]
    got = check_decode(patch(data, codec.HEADER_SIZE + 8 * i, struct.pack("<d", value)))
    if ok:
        assert not isinstance(got, CodecError), (what, value, got)
        if what == "normal_force":
            assert bits(got.observation.tactile.normal_force[i - 40]) == struct.pack("<d", value)
        elif what == "in_contact":
            assert bool(got.observation.tactile.in_contact[i - 36]) is (value == 1.0)
    else:
        assert isinstance(got, CodecError) and got.reason == "value", (what, value, got)


def encode_range(e: Entropy):
    """Ticks must be in [0, 2^64), epochs in [0, 2^32): else CodecError("value") on encoding."""
    tick = e.choice([-1, -2**70, 2**64, 2**70, 2**64 - 1, 0, e.py.randrange(-2**62, 2**62)])
    epoch = e.choice([-1, 2**32, 0, 2**32 - 1, e.py.randrange(-2**40, 2**40)])
    kind = e.choice([Kind.COMMAND, Kind.TELEMETRY, Kind.INFO, Kind.EVENT])
    encode = {
        Kind.COMMAND: lambda: codec.encode_command(TorqueCommand(tick, np.zeros(12)), np.zeros(DIAG_SIZE), RIG, 0.0,
                                                   epoch, wall_time=1.0),
        Kind.TELEMETRY: lambda: codec.encode_telemetry(np.zeros(DIAG_SIZE), {}, RIG, tick, 0.0, epoch, wall_time=1.0),
        Kind.INFO: lambda: codec.encode_info({}, RIG, tick, 0.0, epoch, wall_time=1.0),
        Kind.EVENT: lambda: codec.encode_event(Event.RUN_END, RIG, tick, 0.0, epoch, wall_time=1.0),
    }[kind]
    if 0 <= tick < 2**64 and 0 <= epoch < 2**32:
        h = check_decode(encode()).header
        assert (h.tick, h.epoch) == (tick, epoch)
    else:
        with pytest.raises(CodecError) as exc:
            encode()
        assert exc.value.reason == "value"


@PROPERTY
@given(blob=BLOB, literal=LITERAL)
@example(blob=b"", literal=(patch(codec.encode_event(Event.RUN_END, RIG), 0, b"FGW\x01"), None, None, {"magic"}, None))
def test_each_fault_is_rejected_with_its_reason(blob, literal):
    e = Entropy(blob)
    fault = e.choice(FAULTS) if literal is None else "literal"
    if fault == "payload_nonfinite":
        return payload_nonfinite(e)
    if fault == "encode_range":
        return encode_range(e)
    if fault == "payload_value":
        return payload_value(e)
    data, rig, expect, want, check = literal if literal is not None else fault_case(e, fault)
    got = check_decode(data, rig, expect)
    if want is None:
        assert not isinstance(got, CodecError), (fault, got)
        assert check is None or check(got), fault
    elif not ("ok" in want and not isinstance(got, CodecError)):
        assert isinstance(got, CodecError) and got.reason in want, (fault, got, want)


# ---------------------------------------------------------------------- codec: round trips
@PROPERTY
@given(blob=BLOB, literal=LITERAL)
@example(blob=b"", literal=(Kind.EVENT, codec.encode_event(Event.RUN_ABORT, "a", 2**64 - 1, -0.0, 2**32 - 1,
                                                           wall_time=-0.0),
                            ("a", 2**32 - 1, 2**64 - 1, -0.0, -0.0, Event.RUN_ABORT)))
def test_round_trip_of_valid_messages_is_bit_exact(blob, literal):
    message = literal if literal is not None else valid_message(Entropy(blob))
    kind, data, (rig, epoch, tick, sim, wall, content) = message
    msg = codec.decode(data, rig, kind)
    h = msg.header
    assert (h.kind, h.rig, h.epoch, h.tick) == (kind, rig, epoch, tick)
    assert fbits(h.sim_time) == fbits(sim) and fbits(h.wall_time) == fbits(wall)
    if kind == Kind.OBSERVATION:
        o, ref = msg.observation, content
        assert (o.tick, fbits(o.t)) == (tick, fbits(sim))
        for name in ("q", "qdot", "tau", "object_pos", "object_quat", "object_linvel", "object_angvel"):
            assert bits(getattr(o, name)) == bits(getattr(ref, name)), name
        assert o.tactile.in_contact.dtype == bool
        assert np.array_equal(o.tactile.in_contact, ref.tactile.in_contact)
        assert bits(o.tactile.normal_force) == bits(ref.tactile.normal_force)
        assert o.tactile.location.shape == (4, 3) and bits(o.tactile.location) == bits(ref.tactile.location)
    elif kind == Kind.COMMAND:
        tau, diag = content
        assert msg.command.tick == tick and bits(msg.command.tau) == bits(tau) and bits(msg.diag) == bits(diag)
    elif kind == Kind.TELEMETRY:
        diag, figs = content
        assert bits(msg.diag) == bits(diag) and list(msg.transport) == list(codec.TRANSPORT_FIELDS)
        assert all(fbits(msg.transport[k]) == fbits(figs[k]) for k in figs)
    elif kind == Kind.INFO:
        assert same_json(msg.info, content)
    else:
        assert msg.event is content
    assert reencode(msg) == data


# ---------------------------------------------------------------------- INFO payload (JSON)
def strict_json_object(payload: bytes):
    """The oracle: the dict if ``payload`` is a strict UTF-8 JSON object (no NaN/Infinity, no
    number overflowing float64, unique keys), else None."""
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError:
        return None
    duplicate = False

    def pairs(items):
        nonlocal duplicate
        keys = [k for k, _ in items]
        duplicate |= len(set(keys)) != len(keys)
        return dict(items)

    try:
        value = json.loads(text, object_pairs_hook=pairs)
    except (ValueError, RecursionError):
        return None
    if duplicate or not isinstance(value, dict):
        return None
    try:
        json.dumps(value, allow_nan=False)
    except ValueError:  # NaN / Infinity / an overflowing number somewhere
        return None
    return value


def nested(depth: int, inner: str = "1") -> str:
    return "{" + '"a":[' * depth + inner + "]" * depth + "}"


def info_payload(e: Entropy):
    """(payload, the object it encodes or None)."""
    how = e.below(8)
    py = e.py
    if how == 0:  # strict JSON of a random object
        value = finite_json(json_object(py))
        return json.dumps(value, ensure_ascii=e.flag()).encode("utf-8", "surrogatepass"), value
    if how == 1:  # NaN / Infinity literals and numbers overflowing float64
        value = {"x": py.choice(NONFINITE)}
        text = json.dumps(value) if e.flag() else '{"x":' + py.choice(["1e309", "-1e999", "1E+400"]) + "}"
        return text.encode(), None
    if how == 2:  # strict JSON with a few characters changed
        text = json.dumps(finite_json(json_object(py)))
        i = py.randrange(len(text) + 1)
        return (text[:i] + e.text(3) + text[i + py.randrange(4):]).encode("utf-8", "surrogatepass"), None
    if how == 3:
        return e.text(60).encode("utf-8", "surrogatepass"), None
    if how == 4:
        return e.randbytes(e.below(200)), None
    if how == 5:  # far from the recursion limit on either side: the decoder's stack is a few frames deeper
        return nested(py.choice([0, 1, 50, 150, 3000, 20_000, py.randrange(3000, 20_000)])).encode(), None
    if how == 6:  # Python's int-string conversion limit is 4300 digits; floats overflow above 1.8e308
        n = py.choice([1, 308, 309, 400, 4300, 4301, 6000])
        return ('{"x":' + py.choice(["{n}", "-{n}", "{n}.5", "1e{n}", "0.{n}"]).format(n="9" * n) + "}").encode(), None
    key = json.dumps(e.text(4))
    return ('{"_":0,' + key + ":1," + key + ":2}").encode(), None


@PROPERTY
@given(blob=BLOB, literal=LITERAL)
@example(blob=b"", literal=b'{"a":NaN}')
@example(blob=b"", literal=b'{"a":-Infinity}')
@example(blob=b"", literal=b'{"a":1e999}')
@example(blob=b"", literal=b'{"a":1,"a":2}')
@example(blob=b"", literal=nested(20_000).encode())
@example(blob=b"", literal=b'{"a":' + b"1" * 5000 + b"}")
def test_info_payload_decodes_exactly_the_strict_json_objects(blob, literal):
    e = Entropy(blob)
    payload, value = (literal, None) if literal is not None else info_payload(e)
    rig = e.rig()
    data = header_bytes(Kind.INFO, rig.encode(), e.epoch(), e.tick(), 0.0, 0.0, len(payload)) + payload
    want = strict_json_object(payload)
    got = check_decode(data, rig, Kind.INFO)
    if want is None:
        assert isinstance(got, CodecError) and got.reason in ("value", "nonfinite"), got
    else:
        assert not isinstance(got, CodecError), got
        assert same_json(got.info, want)
        assert value is None or same_json(got.info, value)  # the round trip of what was encoded


# ---------------------------------------------------------------------- configuration
@dataclasses.dataclass(frozen=True)
class Rule:
    """What one configuration field accepts, from its type and its declared metadata
    (``stack.config.spec_field``: a Range, or valid values; a tuple's length)."""

    kind: str  #: "float", "int", "bool", "str", "tuple"
    range: object = None  #: stack.config.Range or None
    values: tuple | None = None
    optional: bool = False
    length: int | None = None
    default: object = None


def rule_of(hint, f, default) -> Rule:
    valid = f.metadata.get("valid")
    if callable(valid):
        valid = tuple(valid())
    args = typing.get_args(hint)
    optional = type(None) in args and len(args) == 2
    if optional:
        hint = next(a for a in args if a is not type(None))
    rng = valid if valid is not None and not isinstance(valid, tuple) else None
    values = valid if isinstance(valid, tuple) else None
    if typing.get_origin(hint) is tuple:
        targs = typing.get_args(hint)
        n = f.metadata.get("length") or (None if targs[-1] is Ellipsis else len(targs))
        return Rule("tuple", rng, length=n, default=default)
    return Rule({float: "float", int: "int", bool: "bool", str: "str"}[hint], rng, values, optional, default=default)


def _rules() -> dict:
    out: dict = {"": {}}
    hints = typing.get_type_hints(ControllerConfig)
    defaults = ControllerConfig()
    for f in dataclasses.fields(ControllerConfig):
        if dataclasses.is_dataclass(hints[f.name]):
            sub, sub_default = typing.get_type_hints(hints[f.name]), getattr(defaults, f.name)
            out[f.name] = {g.name: rule_of(sub[g.name], g, getattr(sub_default, g.name))
                           for g in dataclasses.fields(hints[f.name])}
        else:
            out[""][f.name] = rule_of(hints[f.name], f, getattr(defaults, f.name))
    return out


RULES = _rules()
DEFAULT = ControllerConfig()
FIELDS = [(section, name) for section in RULES for name in RULES[section]]
NAMES = sorted({n for f in RULES.values() for n in f} | set(RULES) - {""})
I64 = (-2**63, 2**63 - 1)  # valid values stay within TOML's 64-bit integers
HUGE = (10**400, -10**400)  # numbers beyond the float range (tomllib parses integers of any size)


def inside(rng, x) -> bool:
    """x in the Range (written out here: the test's own reading of the interval)."""
    if not math.isfinite(x):
        return False
    if rng is None:
        return True
    lo = x >= rng.lo if rng.lo_closed else x > rng.lo
    hi = x <= rng.hi if rng.hi_closed else x < rng.hi
    return lo and hi


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def near(py: random.Random, x: float) -> list:
    """Numbers at and around a bound x."""
    return [x, math.nextafter(x, -math.inf), math.nextafter(x, math.inf), x - py.expovariate(1.0),
            x + py.expovariate(1.0), x - 10 ** py.uniform(-5, 300), x + 10 ** py.uniform(-5, 300),
            math.floor(x) - py.randrange(3), math.ceil(x) + py.randrange(3)]


def _candidates(py: random.Random, rng, integers_only: bool) -> list:
    lo = -math.inf if rng is None else rng.lo
    hi = math.inf if rng is None else rng.hi
    out = [0, 1, -1, 0.0, -0.0, 5e-324, -5e-324, 0.5, 1e300, -1e300, 1.7976931348623157e308, I64[0], I64[1],
           py.uniform(-10, 10), py.randrange(-1000, 1000), *NONFINITE]
    for bound in (lo, hi):
        if math.isfinite(bound):
            out += near(py, bound)
    if math.isfinite(lo) and math.isfinite(hi):
        out += [py.uniform(lo, hi), (lo + hi) / 2]
    if integers_only:
        out = [int(x) for x in out if isinstance(x, int) or (math.isfinite(x) and x == int(x))]
    return [x if isinstance(x, float) else max(I64[0], min(I64[1], x)) for x in out]


_POOLS: dict = {}


def numbers(py: random.Random, rng, integers_only: bool = False) -> tuple[list, list]:
    """Candidate numbers (valid, invalid) for ``rng``: a fixed pool (bounds, their
    neighbours, extremes, non-finite) and a few fresh random ones."""
    key = (rng, integers_only)
    if key not in _POOLS:
        pool = _candidates(random.Random(0), rng, integers_only) + _candidates(random.Random(1), rng, integers_only)
        _POOLS[key] = ([x for x in pool if inside(rng, x)], [x for x in pool if not inside(rng, x)])
    valid, invalid = _POOLS[key]
    fresh = _candidates(py, rng, integers_only)[-12:] if py.random() < 0.2 else []
    return valid + [x for x in fresh if inside(rng, x)], invalid + [x for x in fresh if not inside(rng, x)]


WRONG_TYPES = ("x", "", None, True, False, [1.0], [], {"a": 1}, {}, datetime.date(2024, 1, 1))


def valid_value(py: random.Random, rule: Rule):
    if rule.optional and py.random() < 0.2:
        return None
    if rule.kind == "tuple":
        n = rule.length if rule.length is not None else py.randrange(8)
        return [valid_value(py, dataclasses.replace(rule, kind="float", optional=False,
                                                    default=rule.default[0] if rule.default else 1.0))
                for _ in range(n)]
    if rule.kind in ("float", "int"):
        if rule.values:
            return py.choice(rule.values)
        ok = numbers(py, rule.range, rule.kind == "int")[0]
        return py.choice(ok) if ok else rule.default
    if rule.kind == "bool":
        return py.random() < 0.5
    return py.choice(rule.values) if rule.values else "".join(py.choice(TEXT_CHARS) for _ in range(5))


def invalid_value(py: random.Random, rule: Rule):
    """A value that the field must reject."""
    wrong = [w for w in WRONG_TYPES if not (rule.optional and w is None)]
    if rule.kind == "tuple":
        n = rule.length
        entry = dataclasses.replace(rule, kind="float", optional=False, default=1.0)
        good = [valid_value(py, entry) for _ in range(max(n or 1, 1))]
        how = py.randrange(4 if n else 3)
        if how == 0:  # one bad entry
            good[py.randrange(len(good))] = invalid_value(py, entry)
            return good
        if how == 1:
            return py.choice(["x", 1.0, 3, None, True, {"a": 1}])
        if how == 2:
            good[py.randrange(len(good))] = py.choice(["x", None, True, [1.0]])
            return good
        k = py.choice([k for k in range(10) if k != n])
        return [valid_value(py, entry) for _ in range(k)]
    if rule.kind in ("float", "int"):
        if rule.values:
            bad = [x for x in numbers(py, None, True)[0] if x not in rule.values]
        else:
            bad = list(numbers(py, rule.range, rule.kind == "int")[1])
        if rule.kind == "int":
            bad += [1.0, 2.5, float("nan")]
        else:
            bad += list(HUGE)
        return py.choice(bad + wrong) if bad and py.random() < 0.8 else py.choice(wrong)
    if rule.kind == "bool":
        return py.choice([0, 1, 1.0, "true", [True], {"a": True}] + ([] if rule.optional else [None]))
    other = ["", "PIQP", " piqp", "piqp\x00", "planned ", "x" * 40]
    return py.choice([s for s in other if s not in (rule.values or ())] + [1, 2.5, True, ["piqp"]]
                     + ([] if rule.optional else [None]))


def effective(config: dict, section: str, name: str):
    table = config.get(section, {}) if section else config
    return table[name] if name in table else getattr(getattr(DEFAULT, section) if section else DEFAULT, name)


def valid_config(py: random.Random) -> dict:
    """A valid partial configuration (random subset of sections and fields)."""
    out: dict = {}
    for section, fields in RULES.items():
        if section and py.random() < 0.5:
            continue
        table = out.setdefault(section, {}) if section else out
        for name, rule in fields.items():
            if py.random() < 0.3:
                table[name] = valid_value(py, rule)
    # the one cross-field rule: GaitConfig.min_duration <= max_duration
    lo, hi = effective(out, "gait", "min_duration"), effective(out, "gait", "max_duration")
    if lo > hi:
        out.setdefault("gait", {}).update(min_duration=hi, max_duration=lo)
    return out


def names_field(message: str, section: str, name: str, unknown: bool = False) -> bool:
    """Whether ``message`` names ``section`` and the field ``name`` (as a word: ``I`` of the
    impedance is not the I of ``ImpedanceConfig``; an unknown key as its repr in the list)."""
    if section and not re.search(rf"(?<!\w){section}(?!\w)", message):
        return False
    if unknown:
        return repr(name) in message
    return re.search(rf"(?<!\w){re.escape(name)}(?!\w)", message) is not None


def junk(py: random.Random, depth: int = 0):
    r = py.randrange(9 if depth < 3 else 6)
    if r == 0:
        return py.choice([None, True, False, datetime.date(2020, 2, 29)])
    if r == 1:
        return py.choice([0, 1, -1, I64[0], I64[1], *HUGE, py.randrange(-100, 100)])
    if r == 2:
        return py.choice([0.0, -0.0, 0.5, 1e300, -1e-300, *NONFINITE, py.uniform(-5, 5)])
    if r in (3, 4):
        return py.choice(NAMES + ["", "x", "piqp", "achievable"])
    if r == 5:
        return py.choice([[], [1, 2, 3], [1.0] * 6, ["a"]])
    if r in (6, 7):  # keys: field names, others, and (not from TOML, but dicts may have them) non-strings
        return {py.choice(NAMES + ["", "zz", "Gait", 1, None, (1, 2)]): junk(py, depth + 1)
                for _ in range(py.randrange(5))}
    return [junk(py, depth + 1) for _ in range(py.randrange(4))]


def names_key(text: str, key) -> bool:
    if isinstance(key, str) and re.search(rf"(?<!\w){re.escape(key)}(?!\w)", text):
        return True
    return repr(key) in text


def all_keys(d) -> set:
    out = set()
    if isinstance(d, dict):
        for k, v in d.items():
            out.add(k)
            out |= all_keys(v)
    elif isinstance(d, list):
        for v in d:
            out |= all_keys(v)
    return out


def check_config_field(config: dict, section: str, name: str, unknown: bool, base) -> None:
    with pytest.raises(ConfigError) as exc:
        config_from_dict(config, base=base)
    assert names_field(str(exc.value), section, name, unknown), (config, str(exc.value))


@PROPERTY
@given(blob=BLOB, literal=LITERAL)
@example(blob=b"", literal=({"gait": {"qdot_max": float("inf")}}, "gait", "qdot_max"))
@example(blob=b"", literal=({"impedance": {"I": [1, 1, 1, 1, 1, float("nan")]}}, "impedance", "I"))
def test_config_from_dict_raises_only_config_error_naming_the_field(blob, literal):
    e = Entropy(blob)
    py = e.py
    base = DEFAULT if e.flag() else None
    if literal is not None:
        return check_config_field(literal[0], literal[1], literal[2], False, base)
    how = e.below(4)
    config = valid_config(py)
    if how == 0:  # one bad field
        section, name = e.choice(FIELDS)
        (config.setdefault(section, {}) if section else config)[name] = invalid_value(py, RULES[section][name])
        return check_config_field(config, section, name, False, base)
    if how == 1:  # one unknown key
        section = e.choice(list(RULES))
        known = set(RULES[section]) | (set(RULES) if not section else set())
        name = e.choice([k for k in ("", "x", "w3", "Solver", "gait ", "qdot_mid", "fault_", e.text(6))
                         if k not in known])
        (config.setdefault(section, {}) if section else config)[name] = junk(py)
        return check_config_field(config, section, name, True, base)
    if how == 2:  # valid: decoded as given
        cfg = config_from_dict(config, base=base)
        for key, value in config.items():
            items = value.items() if isinstance(value, dict) else [(None, value)]
            for name, v in items:
                g = getattr(getattr(cfg, key), name) if name is not None else getattr(cfg, key)
                rule = RULES[key][name] if name is not None else RULES[""][key]
                if rule.kind == "tuple":
                    assert isinstance(g, tuple) and [fbits(x) for x in g] == [fbits(float(x)) for x in v]
                elif rule.kind == "float" and v is not None:
                    assert type(g) is float and fbits(g) == fbits(float(v))
                else:
                    assert type(g) is type(v) and g == v
        return None
    # random nested junk (or not even a table): only ConfigError, and it names a key of the input
    config = ({py.choice(NAMES + ["", "x", 7]): junk(py) for _ in range(1 + py.randrange(5))} if e.below(8)
              else junk(py))
    try:
        cfg = config_from_dict(config, base=base)
    except ConfigError as exc:
        text = str(exc)
        if not isinstance(config, dict):
            assert text.startswith("config: expected a table"), text
        else:
            assert any(names_key(text, k) for k in all_keys(config)), (config, text)
    else:
        assert isinstance(cfg, ControllerConfig)
    return None


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):  # TOML has no null: None values are left out
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items() if x is not None) + "}"
    return v.isoformat()  # a date


def toml_file(e: Entropy) -> tuple[str, bytes]:
    how = e.choice(["valid", "junk", "mutated", "text", "bytes", "deep"])
    py = e.py
    if how == "text":
        return how, e.text(200).encode("utf-8")
    if how == "bytes":  # not necessarily UTF-8
        return how, e.randbytes(e.below(200))
    if how == "deep":  # tomllib recurses per nesting level
        n = py.choice([1, 10, 100, 5000, py.randrange(2000, 20_000)])
        text = "a = " + "[" * n + "]" * n if e.flag() else "a = " + "{b = " * n + "1" + "}" * n
        return how, (text + "\n").encode()
    if how == "valid":
        table = valid_config(py)
    else:
        table = {py.choice(NAMES + ["x"]): junk(py) for _ in range(1 + py.randrange(4))}
    text = "".join(f"{json.dumps(str(k))} = {toml_value(v)}\n" for k, v in table.items() if v is not None)
    if how == "mutated":
        i = py.randrange(len(text) + 1)
        text = text[:i] + e.text(3) + text[i + py.randrange(4):]
    return how, text.encode("utf-8")


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """Where the file decoders' examples are written: in memory (tmpfs) where there is one
    (on the CI VM an open() on disk costs ~0.7 ms, more than the parse)."""
    shm = Path("/dev/shm")
    if shm.is_dir() and os.access(shm, os.W_OK):
        with tempfile.TemporaryDirectory(dir=shm, prefix="fingergait-properties-") as d:
            yield Path(d)
    else:
        yield tmp_path_factory.mktemp("properties")


@PROPERTY
@given(blob=BLOB, literal=LITERAL)
@example(blob=b"", literal=("junk", b'[gait]\nkv = [1, 2, "x"]\n'))
@example(blob=b"", literal=("junk", b"solver = 1979-05-27\n"))
@example(blob=b"", literal=("junk", b"[quality]\nw1 = nan\n"))
def test_load_config_of_random_toml_raises_only_config_error(scratch, blob, literal):
    how, content = literal if literal is not None else toml_file(Entropy(blob))
    path = scratch / "c.toml"
    path.write_bytes(content)
    try:
        parsed = tomllib.loads(content.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError):
        parsed = None
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        text = str(exc)
        assert how != "valid", text
        if parsed is None:
            assert text.startswith(f"{path}: invalid TOML"), text
        else:  # the error names a key of the file
            assert any(names_key(text, k) for k in all_keys(parsed)), (parsed, text)
    else:
        assert parsed is not None and isinstance(cfg, ControllerConfig)


# ---------------------------------------------------------------------- MCAP readers
def _small_recording(path: Path) -> list:
    """A closed recording of 31 messages in several chunks (small chunk size), with a raw
    sample; returns what the reader gives back."""
    old = record.CHUNK_SIZE
    record.CHUNK_SIZE = 1500
    try:
        rec = Recording(path, "prop-t", {"note": "x"})
        for k in range(30):
            if k % 3 == 0:
                data = codec.encode_command(TorqueCommand(k, np.full(12, k / 7)), np.zeros(DIAG_SIZE), "prop-t",
                                            k * 0.002, wall_time=1.7e9 + k)
                topic = "fingergait/prop-t/controller/command"
            else:
                data = codec.encode_event(Event.RUN_END, "prop-t", tick=k, wall_time=1.7e9 + k)
                topic = "fingergait/prop-t/plant/event"
            rec.write(topic, data, 1000.0 + k * 1e-3)
        rec.write("fingergait/prop-t/x", b"not a fingergait message", 1000.5)
        rec.close()
    finally:
        record.CHUNK_SIZE = old
    return list(iter_recording(path))


@pytest.fixture(scope="module")
def recording(scratch):
    path = scratch / "good.mcap"
    messages = _small_recording(path)
    assert len(messages) == 31 and recording_metadata(path)["messages"] == "31"
    return path.read_bytes(), messages


def broken_file(e: Entropy, good: bytes) -> tuple[str, bytes]:
    how = e.choice(["cut", "mutate", "mutate", "bytes"])
    if how == "cut":
        return how, good[:e.below(len(good))]
    if how == "bytes":
        return how, (b"\x89MCAP0\r\n" if e.flag() else b"") + e.randbytes(e.below(300))
    b = bytearray(good)
    for _ in range(1 + e.below(3)):
        op, i = e.below(4), e.below(len(b))
        if op == 0:
            b[i] = e.below(256)
        elif op == 1:
            b[i:i + 8] = e.take(8)
        elif op == 2:
            b[i:i] = e.take(1 + e.below(16))
        else:
            del b[i:i + 1 + e.below(64)]
    return how, bytes(b)


@PROPERTY
@given(blob=BLOB, literal=LITERAL)
@example(blob=b"", literal=("cut", 0.6))  # a killed recorder: no footer, no metadata (recording_metadata raised)
@example(blob=b"", literal=("bytes", b"\x89MCAP0\r\n"))
@example(blob=b"", literal=("bytes", b"garbage"))
def test_mcap_readers_raise_only_recording_error(scratch, recording, blob, literal):
    good, messages = recording
    if literal is None:
        how, content = broken_file(Entropy(blob), good)
    else:
        how, content = literal[0], good[:int(len(good) * literal[1])] if literal[0] == "cut" else literal[1]
    path = scratch / "fuzz.mcap"
    path.write_bytes(content)
    warnings: list[str] = []
    try:
        got = list(iter_recording(path, warnings.append))
    except RecordingError as exc:
        assert content[:8] != good[:8] and "not an MCAP file" in str(exc)
        got = None
    try:
        meta = recording_metadata(path)
    except RecordingError:
        assert got is None  # both readers agree on what is not an MCAP file
        return
    assert got is not None and isinstance(meta, dict)
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items())
    if how == "cut":  # a killed recorder: what is read is a prefix of the recording, in order
        assert got == messages[:len(got)] and (len(got) == len(messages) or warnings)
    else:  # chunk CRCs are checked: message bytes are never returned altered
        datas = {m.data for m in messages}
        assert all(m.data in datas for m in got)


@PROPERTY
@given(blob=st.binary(max_size=200))
def test_remap_rig_of_arbitrary_bytes(blob):
    e = Entropy(blob)
    data = e.raw if e.flag() else valid_message(e)[1]
    rig = e.rig()
    out = remap_rig(data, rig)
    try:
        codec.decode_header(data)
    except CodecError:
        assert out is None
        return
    assert out is not None and len(out) == len(data)
    assert codec.decode_header(out, rig)[0].rig == rig
    assert out[:8] == data[:8] and out[24:] == data[24:]


# ---------------------------------------------------------------------- regressions found by these properties
# (in stack/config.py, fixed there meanwhile by its owner; the properties above cover them too)
def test_config_number_beyond_float_range_raises_config_error_naming_it(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[quality]\nw1 = " + "9" * 400 + "\n")  # tomllib parses integers of any size
    with pytest.raises(ConfigError, match=r"quality\.w1: .*beyond the float range"):
        load_config(path)


def test_config_file_not_utf8_or_nested_too_deep_raises_config_error(tmp_path):
    path = tmp_path / "c.toml"
    path.write_bytes(b"solver = \"\xff\"\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(path)
    path.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(path)


def test_config_non_string_keys_and_non_tables_raise_config_error():
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['x', 1\]"):
        config_from_dict({1: 2, "solver": "exact", "x": 3})
    with pytest.raises(ConfigError, match="config: expected a table"):
        config_from_dict([1, 2])  # type: ignore[arg-type]
