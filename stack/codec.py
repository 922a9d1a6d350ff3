"""Versioned binary wire format of the plant–controller messages.

Everything that goes over a transport is encoded and decoded here and nowhere else.
A message is a fixed header followed by a payload (all little-endian)::

    offset size  field      type   meaning
    0      4     magic      4s     b"FGW\\x00"
    4      2     version    u16    :data:`VERSION`
    6      2     kind       u16    :class:`Kind`
    8      16    rig        16s    rig name, UTF-8, NUL-padded (see :func:`check_rig`)
    24     4     epoch      u32    run counter of the plant (incremented on every reset)
    28     8     tick       u64    control tick
    36     8     sim_time   f64    simulated time of the tick [s]
    44     8     wall_time  f64    ``time.time()`` of the sender when sending [s]
    52     4     length     u32    payload length [bytes]
    56     ...   payload

Payloads (float64 unless noted, layout in the ``*_FIELDS`` tables below):

* ``OBSERVATION``: :data:`OBSERVATION_FIELDS` (69 values), all finite; ``in_contact`` as
  0.0 / 1.0, ``normal_force`` ≥ 0.
* ``COMMAND``: joint torques τ (12) [N·m], finite, then the controller's diagnostics vector
  (:data:`stack.controller.DIAG_FIELDS`, ``DIAG_SIZE`` values) which may hold NaN (e.g. Q
  before the grasp) but no ±inf. With it the plant records everything the in-process run
  records.
* ``TELEMETRY``: the diagnostics vector (NaN allowed) then :data:`TRANSPORT_FIELDS`
  (finite).
* ``INFO``: a UTF-8 JSON object (queryable replies: plant info, controller settings); strict
  JSON: no NaN/Infinity, no number overflowing float64, no duplicate keys.
* ``EVENT``: one value, an :class:`Event` code (e.g. end of run).

:func:`decode` checks size, magic, version, kind, rig, shapes and finiteness and raises
:class:`CodecError` whose ``reason`` names the failure. Tick order (duplicate / old ticks)
is the receiver's business.
"""

from __future__ import annotations

import enum
import json
import math
import numbers
import re
import struct
import time
from dataclasses import dataclass
from pathlib import PurePath

import numpy as np

from .controller import DIAG_SIZE
from .messages import Observation, Tactile, TorqueCommand

MAGIC = b"FGW\x00"
#: Wire format version; bump on any layout change.
VERSION = 1
RIG_BYTES = 16
_HEADER = struct.Struct("<4sHH16sIQddI")
HEADER_SIZE = _HEADER.size
_RIG_RE = re.compile(r"[A-Za-z0-9_-]+")  # used with fullmatch (``$`` would allow a final newline)

#: Failure kinds of :class:`CodecError`.
REASONS = ("truncated", "size", "magic", "version", "kind", "rig", "nonfinite", "value")


class CodecError(ValueError):
    """A message cannot be encoded or decoded.

    Attributes:
        reason: One of :data:`REASONS` (``"truncated"``, ``"size"``, ``"magic"``,
            ``"version"``, ``"kind"``, ``"rig"``, ``"nonfinite"``, ``"value"``).
    """

    def __init__(self, reason: str, message: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown CodecError reason {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason = reason


class Kind(enum.IntEnum):
    """Message kinds."""

    OBSERVATION = 1
    COMMAND = 2
    TELEMETRY = 3
    INFO = 4
    EVENT = 5


class Event(enum.IntEnum):
    """Codes of ``EVENT`` messages."""

    RUN_END = 1  #: the plant finished the run (the controller may exit)
    RUN_ABORT = 2  #: the plant stopped before the end (error or interrupt)


#: Observation payload layout: (name, number of float64).
OBSERVATION_FIELDS: tuple[tuple[str, int], ...] = (
    ("q", 12), ("qdot", 12), ("tau", 12), ("in_contact", 4), ("normal_force", 4), ("location", 12),
    ("object_pos", 3), ("object_quat", 4), ("object_linvel", 3), ("object_angvel", 3),
)
OBSERVATION_SIZE = sum(n for _, n in OBSERVATION_FIELDS)
COMMAND_SIZE = 12 + DIAG_SIZE
#: Transport figures at the end of a telemetry payload (all finite):
#: ``rtt_s`` round trip of this tick's command [s] (0 when none arrived in time);
#: ``late_ticks`` / ``held_ticks`` / ``safe_hold_ticks`` ticks run without a fresh command /
#: with the previous command / in safe hold; ``rejected`` invalid messages dropped;
#: ``stale`` valid but out-of-order messages dropped; ``overruns`` deadlines missed by the
#: sender's loop; ``realtime`` 1 for realtime mode, 0 for lockstep.
TRANSPORT_FIELDS: tuple[str, ...] = ("rtt_s", "late_ticks", "held_ticks", "safe_hold_ticks", "rejected",
                                     "stale", "overruns", "realtime")
TELEMETRY_SIZE = DIAG_SIZE + len(TRANSPORT_FIELDS)


def check_rig(rig: str) -> bytes:
    """The rig name as header bytes; raises :class:`CodecError` (reason ``"rig"``) unless it
    is 1–16 bytes of ``[A-Za-z0-9_-]`` (it is also part of key expressions)."""
    if not isinstance(rig, str) or not _RIG_RE.fullmatch(rig):
        raise CodecError("rig", f"rig name must match [A-Za-z0-9_-]+, got {rig!r}")
    raw = rig.encode("utf-8")
    if len(raw) > RIG_BYTES:
        raise CodecError("rig", f"rig name must be at most {RIG_BYTES} bytes, got {len(raw)}")
    return raw


@dataclass(frozen=True)
class Header:
    """Decoded message header (see the module docstring)."""

    kind: Kind
    rig: str
    epoch: int
    tick: int
    sim_time: float
    wall_time: float


@dataclass(frozen=True)
class ObservationMessage:
    header: Header
    observation: Observation


@dataclass(frozen=True)
class CommandMessage:
    header: Header
    command: TorqueCommand
    #: Controller diagnostics vector (``DIAG_SIZE``,), NaN allowed.
    diag: np.ndarray


@dataclass(frozen=True)
class TelemetryMessage:
    header: Header
    #: Controller diagnostics vector (``DIAG_SIZE``,), NaN allowed.
    diag: np.ndarray
    #: :data:`TRANSPORT_FIELDS` → value.
    transport: dict


@dataclass(frozen=True)
class InfoMessage:
    header: Header
    info: dict


@dataclass(frozen=True)
class EventMessage:
    header: Header
    event: Event


Message = ObservationMessage | CommandMessage | TelemetryMessage | InfoMessage | EventMessage


# ------------------------------------------------------------------------ encoding
def _pack(kind: Kind, rig: str, epoch: int, tick: int, sim_time: float, payload: bytes,
          wall_time: float | None) -> bytes:
    rig_raw = check_rig(rig)
    if not (_is_integer(tick) and 0 <= tick < 2**64):
        raise CodecError("value", f"tick must be an integer in [0, 2^64), got {tick!r}")
    if not (_is_integer(epoch) and 0 <= epoch < 2**32):
        raise CodecError("value", f"epoch must be an integer in [0, 2^32), got {epoch!r}")
    if not _is_real(sim_time):
        raise CodecError("value", f"sim_time must be a number [s], got {sim_time!r}")
    if not math.isfinite(sim_time):
        raise CodecError("nonfinite", f"sim_time must be finite, got {sim_time}")
    if not (wall_time is None or _is_real(wall_time)):
        raise CodecError("value", f"wall_time must be a number [s] or None, got {wall_time!r}")
    wall = time.time() if wall_time is None else float(wall_time)
    if not math.isfinite(wall):  # decode_header rejects it: never put an undecodable message on the wire
        raise CodecError("nonfinite", f"wall_time must be finite, got {wall}")
    head = _HEADER.pack(MAGIC, VERSION, int(kind), rig_raw, int(epoch), int(tick), float(sim_time), wall,
                        len(payload))
    return head + payload


def _is_integer(x) -> bool:
    """An integer, not a bool (``True`` is no tick number)."""
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _is_real(x) -> bool:
    """A real number, not a bool."""
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


def _flags(name: str, x) -> np.ndarray:
    """Contact flags (4,) as 0/1 floats; raises :class:`CodecError` (``"value"``) unless
    each is a bool or exactly 0 or 1 (0.5, 2 or NaN are no flag)."""
    if not Tactile.are_flags(x):
        raise CodecError("value", f"{name}: contact flags must be booleans or 0/1, got {np.asarray(x).tolist()!r}")
    return np.asarray(x, dtype=np.float64)


def _floats(name: str, parts: list, size: int) -> np.ndarray:
    v = np.hstack([np.asarray(p, dtype=np.float64).ravel() for p in parts])
    if v.size != size:
        raise CodecError("size", f"{name}: expected {size} values, got {v.size}")
    return v


def _require_finite(name: str, v: np.ndarray, allow_nan: bool = False) -> None:
    bad = np.isinf(v) if allow_nan else ~np.isfinite(v)
    if bad.any():
        what = "±inf" if allow_nan else "NaN/±inf"
        raise CodecError("nonfinite", f"{name}: {what} at index {int(np.flatnonzero(bad)[0])}")


def encode_observation(obs: Observation, rig: str, epoch: int = 0, wall_time: float | None = None) -> bytes:
    """Observation → bytes (raises :class:`CodecError` on non-finite values, wrong shapes,
    contact flags other than booleans or 0/1 and negative normal forces: what the decoder
    refuses is never put on the wire)."""
    tac = obs.tactile
    parts = [obs.q, obs.qdot, obs.tau, _flags("observation.in_contact", tac.in_contact), tac.normal_force, tac.location,
             obs.object_pos, obs.object_quat, obs.object_linvel, obs.object_angvel]
    for (name, n), p in zip(OBSERVATION_FIELDS, parts):
        if np.size(p) != n:
            raise CodecError("size", f"observation.{name}: expected {n} values, got {np.size(p)}")
    v = _floats("observation", parts, OBSERVATION_SIZE)
    _require_finite("observation", v)
    if (np.asarray(tac.normal_force, dtype=np.float64) < 0).any():
        raise CodecError("value", "observation.normal_force must be >= 0 [N]")
    return _pack(Kind.OBSERVATION, rig, epoch, obs.tick, obs.t, v.tobytes(), wall_time)


def encode_command(cmd: TorqueCommand, diag: np.ndarray, rig: str, sim_time: float, epoch: int = 0,
                   wall_time: float | None = None) -> bytes:
    """Torque command (12,) [N·m] + diagnostics vector (``DIAG_SIZE``,) → bytes.

    ``sim_time`` is the time of the observation answered [s]."""
    tau = np.asarray(cmd.tau, dtype=np.float64)
    if tau.size != 12:
        raise CodecError("size", f"command.tau: expected 12 values, got {tau.size}")
    if np.size(diag) != DIAG_SIZE:
        raise CodecError("size", f"command.diag: expected {DIAG_SIZE} values, got {np.size(diag)}")
    v = _floats("command", [tau, diag], COMMAND_SIZE)
    _require_finite("command.tau", v[:12])
    _require_finite("command.diag", v[12:], allow_nan=True)
    return _pack(Kind.COMMAND, rig, epoch, cmd.tick, sim_time, v.tobytes(), wall_time)


def encode_telemetry(diag: np.ndarray, transport: dict, rig: str, tick: int, sim_time: float, epoch: int = 0,
                     wall_time: float | None = None) -> bytes:
    """Diagnostics vector + transport figures (:data:`TRANSPORT_FIELDS`, missing ones 0) → bytes."""
    unknown = set(transport) - set(TRANSPORT_FIELDS)
    if unknown:
        raise CodecError("value", f"telemetry: unknown transport field(s) {sorted(unknown)}")
    if np.size(diag) != DIAG_SIZE:
        raise CodecError("size", f"telemetry.diag: expected {DIAG_SIZE} values, got {np.size(diag)}")
    bad = {k: v for k, v in transport.items() if not _is_real(v)}
    if bad:
        raise CodecError("value", f"telemetry: transport figures must be numbers, got {bad!r}")
    figs = np.array([float(transport.get(k, 0.0)) for k in TRANSPORT_FIELDS])
    v = _floats("telemetry", [diag, figs], TELEMETRY_SIZE)
    _require_finite("telemetry.diag", v[:DIAG_SIZE], allow_nan=True)
    _require_finite("telemetry.transport", v[DIAG_SIZE:])
    return _pack(Kind.TELEMETRY, rig, epoch, tick, sim_time, v.tobytes(), wall_time)


def encode_info(info: dict, rig: str, tick: int = 0, sim_time: float = 0.0, epoch: int = 0,
                wall_time: float | None = None) -> bytes:
    """A JSON object (strict JSON: NaN/inf become null) → bytes."""
    if not isinstance(info, dict):
        raise CodecError("value", f"info must be a dict, got {type(info).__name__}")
    text = json.dumps(_json_safe(info), allow_nan=False, separators=(",", ":"))
    return _pack(Kind.INFO, rig, epoch, tick, sim_time, text.encode("utf-8"), wall_time)


def encode_event(event: Event, rig: str, tick: int = 0, sim_time: float = 0.0, epoch: int = 0,
                 wall_time: float | None = None) -> bytes:
    """An :class:`Event` → bytes."""
    code = Event(event)
    return _pack(Kind.EVENT, rig, epoch, tick, sim_time, np.array([float(code)]).tobytes(), wall_time)


def _json_safe(x):
    """``x`` as strict JSON values (NaN/inf: null, a Path or an Enum: its text); raises
    :class:`CodecError` (``"value"``) on any other type and on keys that collide as text."""
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if not isinstance(k, (str, int, np.integer, enum.Enum)) or isinstance(k, (bool, np.bool_)):
                raise CodecError("value", f"info: key {k!r} is not a string or an integer")
            key = str(k)
            if key in out:
                raise CodecError("value", f"info: keys collide as text: {key!r}")
            out[key] = _json_safe(v)
        return out
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if x is None or isinstance(x, str):
        return x
    if isinstance(x, (PurePath, enum.Enum)):
        return str(x)
    raise CodecError("value", f"info: {type(x).__name__} {x!r} has no JSON form")


# ------------------------------------------------------------------------ decoding
def decode_header(data: bytes, rig: str | None = None) -> tuple[Header, memoryview]:
    """Header and payload view; checks size, magic, version, kind, rig and length."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise CodecError("value", f"a message is bytes, got {type(data).__name__}")
    buf = memoryview(data).cast("B")
    if len(buf) < HEADER_SIZE:
        raise CodecError("truncated", f"{len(buf)} bytes, shorter than the {HEADER_SIZE}-byte header")
    magic, version, kind, rig_raw, epoch, tick, sim_time, wall_time, length = _HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise CodecError("magic", f"bad magic {magic!r} (expected {MAGIC!r}): not a fingergait message")
    if version != VERSION:
        raise CodecError("version", f"wire format version {version}, this build speaks {VERSION}")
    try:
        k = Kind(kind)
    except ValueError:
        raise CodecError("kind", f"unknown message kind {kind}") from None
    try:
        name = rig_raw.rstrip(b"\x00").decode("utf-8")
        check_rig(name)
    except (UnicodeDecodeError, CodecError):
        raise CodecError("rig", f"malformed rig name {rig_raw!r}") from None
    if rig is not None and name != rig:
        raise CodecError("rig", f"message for rig {name!r}, expected {rig!r}")
    have = len(buf) - HEADER_SIZE
    if have < length:
        raise CodecError("truncated", f"payload of {have} bytes, header says {length}")
    if have > length:
        raise CodecError("size", f"{have - length} trailing bytes after the {length}-byte payload")
    if not (math.isfinite(sim_time) and math.isfinite(wall_time)):
        raise CodecError("nonfinite", "sim_time / wall_time in the header must be finite")
    return Header(k, name, epoch, tick, sim_time, wall_time), buf[HEADER_SIZE:]


def _payload_floats(head: Header, payload: memoryview, size: int) -> np.ndarray:
    if len(payload) != 8 * size:
        raise CodecError("size", f"{head.kind.name.lower()} payload: expected {8 * size} bytes "
                                 f"({size} float64), got {len(payload)}")
    return np.frombuffer(payload, dtype="<f8").astype(np.float64)  # a writable copy


def _observation(head: Header, payload: memoryview) -> ObservationMessage:
    v = _payload_floats(head, payload, OBSERVATION_SIZE)
    _require_finite("observation", v)
    f = {}
    col = 0
    for name, n in OBSERVATION_FIELDS:
        f[name] = v[col:col + n]
        col += n
    flags = f["in_contact"]
    if not ((flags == 0.0) | (flags == 1.0)).all():
        raise CodecError("value", f"observation.in_contact must be 0 or 1, got {flags.tolist()}")
    if (f["normal_force"] < 0).any():
        raise CodecError("value", f"observation.normal_force must be >= 0 [N], got {f['normal_force'].tolist()}")
    # shapes follow from the payload size, finiteness is checked above: this is a valid Observation
    obs = Observation(
        tick=head.tick, t=head.sim_time, q=f["q"], qdot=f["qdot"], tau=f["tau"],
        tactile=Tactile(in_contact=flags > 0.5, normal_force=f["normal_force"],
                        location=f["location"].reshape(4, 3)),
        object_pos=f["object_pos"], object_quat=f["object_quat"], object_linvel=f["object_linvel"],
        object_angvel=f["object_angvel"])
    return ObservationMessage(head, obs)


def _command(head: Header, payload: memoryview) -> CommandMessage:
    v = _payload_floats(head, payload, COMMAND_SIZE)
    _require_finite("command.tau", v[:12])
    _require_finite("command.diag", v[12:], allow_nan=True)
    return CommandMessage(head, TorqueCommand(head.tick, v[:12]), v[12:])


def _telemetry(head: Header, payload: memoryview) -> TelemetryMessage:
    v = _payload_floats(head, payload, TELEMETRY_SIZE)
    _require_finite("telemetry.diag", v[:DIAG_SIZE], allow_nan=True)
    _require_finite("telemetry.transport", v[DIAG_SIZE:])
    return TelemetryMessage(head, v[:DIAG_SIZE], dict(zip(TRANSPORT_FIELDS, v[DIAG_SIZE:].tolist())))


def _json_constant(name: str):
    raise CodecError("nonfinite", f"info payload: {name} is not strict JSON (the encoder writes null)")


def _json_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise CodecError("nonfinite", f"info payload: number {text[:40]} overflows float64")
    return x


def _json_object(pairs: list) -> dict:
    out = {}
    for key, value in pairs:
        if key in out:  # json.loads would keep the last one silently
            raise CodecError("value", f"info payload: duplicate key {key[:40]!r}")
        out[key] = value
    return out


def _info(head: Header, payload: memoryview) -> InfoMessage:
    try:
        info = json.loads(bytes(payload).decode("utf-8"), parse_constant=_json_constant, parse_float=_json_float,
                          object_pairs_hook=_json_object)
    except CodecError:
        raise
    # ValueError: not UTF-8, not JSON (JSONDecodeError), an integer beyond Python's digit limit;
    # RecursionError: nested deeper than the parser's stack
    except (ValueError, RecursionError) as exc:
        raise CodecError("value", f"info payload is not UTF-8 JSON: {type(exc).__name__}: {str(exc)[:200]}") from None
    if not isinstance(info, dict):
        raise CodecError("value", f"info payload must be a JSON object, got {type(info).__name__}")
    return InfoMessage(head, info)


def _event(head: Header, payload: memoryview) -> EventMessage:
    v = _payload_floats(head, payload, 1)
    try:
        code = Event(int(v[0])) if math.isfinite(v[0]) and v[0] == int(v[0]) else None
    except ValueError:
        code = None
    if code is None:
        raise CodecError("value", f"unknown event code {v[0]}")
    return EventMessage(head, code)


_DECODERS = {Kind.OBSERVATION: _observation, Kind.COMMAND: _command, Kind.TELEMETRY: _telemetry,
             Kind.INFO: _info, Kind.EVENT: _event}


def decode(data: bytes, rig: str | None = None, expect: Kind | tuple[Kind, ...] | None = None) -> Message:
    """Decode and validate one message.

    Args:
        data: The bytes received.
        rig: Expected rig name (``None``: any).
        expect: Expected kind(s) (``None``: any).

    Raises:
        CodecError: with ``reason`` naming the failure.
    """
    head, payload = decode_header(data, rig)
    if expect is not None:
        allowed = (expect,) if isinstance(expect, Kind) else tuple(expect)
        if head.kind not in allowed:
            raise CodecError("kind", f"got a {head.kind.name.lower()} message, expected "
                                     f"{' or '.join(k.name.lower() for k in allowed)}")
    return _DECODERS[head.kind](head, payload)
