"""Recording a rig's zenoh traffic as MCAP (``fingergait monitor --record FILE.mcap``).

Everything published under ``fingergait/<rig>/**`` (observations, commands, telemetry,
events) is written with the official ``mcap`` writer, bytes as they arrived:

* one **channel** per key expression and message kind (topic = the key expression,
  message encoding :data:`MESSAGE_ENCODING`, channel metadata ``kind``, ``rig``,
  ``wire_version``);
* one **schema** per message kind, named ``fingergait.<kind>`` (schema encoding
  :data:`SCHEMA_ENCODING`): a JSON description of the binary layout of
  :mod:`stack.codec` — header fields with offsets and types, payload fields
  (:func:`schema_description`);
* **log_time** = receive time (the subscriber callback's clock, as wall-clock ns; made
  strictly increasing, so the file's log-time order is the order of arrival),
  **publish_time** = the header's ``wall_time`` (sender's ``time.time()``, ns),
  **sequence** = 1, 2, ... per channel;
* a metadata record ``fingergait.recording`` at the end: rig, start/end time, message
  and drop counts, wire format version, command line.

A sample whose header does not decode (not a fingergait message, another wire version)
is still recorded, on a channel of its key without schema (message encoding
:data:`RAW_ENCODING`), publish_time = log_time, and counted as undecodable.

Peers do not forward for one another: the recorder sees what the processes it has a
link with publish. To record observations *and* commands, link it with both the plant and
the controller (e.g. ``--listen`` and let both ``--connect`` to it, or ``--connect`` to
the plant and to a controller that also ``--listen``\\ s).
"""

from __future__ import annotations

import json
import os
import struct
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import mcap
import zstandard
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from stack import codec
from stack.codec import CodecError, Kind
from stack.controller import DIAG_FIELDS

#: Message encoding of every recorded fingergait message (the bytes of :mod:`stack.codec`).
MESSAGE_ENCODING = "fingergait-binary"
#: Schema encoding: a JSON object describing the binary layout (see :func:`schema_description`).
SCHEMA_ENCODING = "fingergait-layout+json"
#: Message encoding of samples whose header did not decode (recorded without schema).
RAW_ENCODING = "application/octet-stream"
#: Name of the metadata record written when the file is closed.
METADATA_NAME = "fingergait.recording"
#: Uncompressed chunk size [bytes] (~200 messages): what a killed recorder loses at most,
#: with :meth:`Recording.flush` called every second.
CHUNK_SIZE = 128 * 1024

#: Header layout of :mod:`stack.codec` (name, offset, size, type, meaning); checked
#: against ``codec.HEADER_SIZE`` at import and against real messages in the tests.
HEADER_FIELDS: tuple[tuple[str, int, int, str, str], ...] = (
    ("magic", 0, 4, "bytes[4]", 'b"FGW\\x00"'),
    ("version", 4, 2, "uint16", "wire format version"),
    ("kind", 6, 2, "uint16", "message kind (see kind_code)"),
    ("rig", 8, codec.RIG_BYTES, f"bytes[{codec.RIG_BYTES}]", "rig name, UTF-8, NUL-padded"),
    ("epoch", 24, 4, "uint32", "run counter of the plant (incremented on every reset)"),
    ("tick", 28, 8, "uint64", "control tick"),
    ("sim_time", 36, 8, "float64", "simulated time of the tick [s]"),
    ("wall_time", 44, 8, "float64", "time.time() of the sender when sending [s]"),
    ("length", 52, 4, "uint32", "payload length [bytes]"),
)
_FIELD = {name: (offset, size) for name, offset, size, _, _ in HEADER_FIELDS}
if sum(f[2] for f in HEADER_FIELDS) != codec.HEADER_SIZE:
    raise RuntimeError(f"services.record.HEADER_FIELDS ({sum(f[2] for f in HEADER_FIELDS)} bytes) is out of date with "
                       f"stack.codec's header ({codec.HEADER_SIZE} bytes)")
RIG_OFFSET = _FIELD["rig"][0]
WALL_TIME_OFFSET = _FIELD["wall_time"][0]


def _float_fields(fields) -> list[dict]:
    out, index = [], 0
    for name, n in fields:
        out.append({"name": name, "index": index, "count": n})
        index += n
    return out


def schema_description(kind: Kind) -> dict:
    """The layout of one message kind (the schema data, as a dict)."""
    k = Kind(kind)
    notes = {
        Kind.OBSERVATION: "all finite; in_contact 0.0/1.0; normal_force >= 0 [N]; q [rad], qdot [rad/s], "
                          "tau [N m], location [m], object_pos [m], object_quat (w, x, y, z), velocities [m/s], "
                          "[rad/s]",
        Kind.COMMAND: "tau [N m] finite, then the controller's diagnostics vector (NaN allowed, no inf); "
                      "header sim_time = time of the observation answered",
        Kind.TELEMETRY: "the diagnostics vector (NaN allowed) then the transport figures (finite); "
                        "published every tick by plant and controller",
        Kind.INFO: "queryable replies (not published, so not normally recorded)",
        Kind.EVENT: "end of run",
    }[k]
    if k == Kind.OBSERVATION:
        payload = {"type": "float64", "count": codec.OBSERVATION_SIZE,
                   "fields": _float_fields(codec.OBSERVATION_FIELDS)}
    elif k == Kind.COMMAND:
        payload = {"type": "float64", "count": codec.COMMAND_SIZE,
                   "fields": _float_fields((("tau", 12), *DIAG_FIELDS))}
    elif k == Kind.TELEMETRY:
        payload = {"type": "float64", "count": codec.TELEMETRY_SIZE,
                   "fields": _float_fields((*DIAG_FIELDS, *((name, 1) for name in codec.TRANSPORT_FIELDS)))}
    elif k == Kind.INFO:
        payload = {"type": "utf-8 JSON object"}
    else:
        payload = {"type": "float64", "count": 1,
                   "fields": [{"name": "event", "index": 0, "count": 1,
                               "values": {e.name: int(e) for e in codec.Event}}]}
    return {
        "format": "fingergait wire format (stack/codec.py)",
        "wire_version": codec.VERSION,
        "kind": k.name.lower(),
        "kind_code": int(k),
        "byte_order": "little-endian",
        "header_size": codec.HEADER_SIZE,
        "header": [{"name": n, "offset": o, "size": s, "type": t, "meaning": m} for n, o, s, t, m in HEADER_FIELDS],
        "payload": {"offset": codec.HEADER_SIZE, **payload, "notes": notes},
    }


def schema_name(kind: Kind) -> str:
    return f"fingergait.{Kind(kind).name.lower()}"


def rig_of_topic(topic: str) -> str | None:
    """``fingergait/<rig>/...`` → ``<rig>`` (None for other topics)."""
    parts = topic.split("/")
    return parts[1] if len(parts) >= 3 and parts[0] == "fingergait" else None


def is_telemetry(topic: str) -> bool:
    """Whether ``topic`` is a telemetry key (``fingergait/<rig>/<process>/telemetry``)."""
    parts = topic.split("/")
    return len(parts) == 4 and parts[0] == "fingergait" and parts[3] == "telemetry"


class Recording:
    """An MCAP file being written (not thread-safe: one owner loop calls :meth:`write`).

    Args:
        path: The ``.mcap`` file (parent folders are created; an existing file is replaced).
        rig: Rig recorded.
        info: Extra metadata (strings) for the ``fingergait.recording`` record.
    """

    def __init__(self, path: str | Path, rig: str, info: dict | None = None) -> None:
        codec.check_rig(rig)
        self.path = Path(path)
        self.rig = rig
        self.info = {str(k): str(v) for k, v in (info or {}).items()}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")
        self._writer = Writer(self._fh, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"fingergait record (mcap-python {mcap.__version__})")
        self._schemas: dict[Kind, int] = {}
        self._channels: dict[tuple[str, Kind | None], int] = {}
        self._sequence: Counter = Counter()
        #: Messages written per (topic, kind name or "raw").
        self.counts: Counter = Counter()
        self.undecodable = 0
        self.messages = 0
        self.started_ns = time.time_ns()
        self._offset_ns = time.time_ns() - time.monotonic_ns()  # monotonic → wall clock
        self._last_log = 0
        self._closed = False

    def _channel(self, topic: str, kind: Kind | None) -> int:
        cid = self._channels.get((topic, kind))
        if cid is not None:
            return cid
        if kind is None:
            cid = self._writer.register_channel(topic, RAW_ENCODING, 0, {"kind": "raw", "rig": self.rig})
        else:
            sid = self._schemas.get(kind)
            if sid is None:
                data = json.dumps(schema_description(kind), indent=1).encode("utf-8")
                sid = self._schemas[kind] = self._writer.register_schema(schema_name(kind), SCHEMA_ENCODING, data)
            cid = self._writer.register_channel(topic, MESSAGE_ENCODING, sid, {
                "kind": kind.name.lower(), "rig": self.rig, "wire_version": str(codec.VERSION)})
        self._channels[(topic, kind)] = cid
        return cid

    def log_time(self, arrival: float) -> int:
        """Wall-clock ns of a ``time.monotonic()`` arrival, strictly after the previous one."""
        t = max(self._offset_ns + int(arrival * 1e9), self._last_log + 1)
        self._last_log = t
        return t

    def write(self, topic: str, payload: bytes, arrival: float) -> Kind | None:
        """Record one sample; returns its kind (None: undecodable header)."""
        if self._closed:
            raise ValueError(f"recording {self.path} is closed")
        log_ns = self.log_time(arrival)
        try:
            head, _ = codec.decode_header(payload)
            kind: Kind | None = head.kind
            publish_ns = int(max(0.0, min(head.wall_time * 1e9, 2**64 - 1)))  # clamped as a float: 1e300 s is inf ns
        except CodecError:
            kind, publish_ns = None, log_ns
            self.undecodable += 1
        cid = self._channel(topic, kind)
        self._sequence[cid] += 1
        self._writer.add_message(cid, log_time=log_ns, data=bytes(payload), publish_time=publish_ns,
                                 sequence=self._sequence[cid] & 0xFFFFFFFF)
        self.counts[(topic, kind.name.lower() if kind is not None else "raw")] += 1
        self.messages += 1
        return kind

    def flush(self) -> None:
        """Hand the completed chunks to the OS (a killed recorder keeps them)."""
        if not self._closed:
            self._fh.flush()

    def close(self, dropped: int = 0, extra: dict | None = None) -> dict:
        """Write the metadata record and the summary, close the file; returns the metadata."""
        meta = {"rig": self.rig, "wire_version": str(codec.VERSION), "started_ns": str(self.started_ns),
                "ended_ns": str(time.time_ns()), "messages": str(self.messages), "dropped": str(int(dropped)),
                "undecodable": str(self.undecodable), "channels": str(len(self._channels)), **self.info,
                **{str(k): str(v) for k, v in (extra or {}).items()}}
        if self._closed:
            return meta
        self._closed = True
        try:
            self._writer.add_metadata(METADATA_NAME, meta)
            self._writer.finish()
        finally:
            self._fh.close()
        return meta


# ---------------------------------------------------------------------- reading
@dataclass(frozen=True)
class Recorded:
    """One recorded message."""

    topic: str
    kind: str  #: ``observation`` / ``command`` / ``telemetry`` / ``event`` / ``info`` / ``raw``
    log_time: int  #: receive time [ns since the epoch]
    publish_time: int  #: header wall time [ns since the epoch]
    sequence: int
    data: bytes


class RecordingError(ValueError):
    """The file is not an MCAP file (it does not start with the MCAP magic)."""


#: What the mcap reader raises on a cut-off or corrupt file (bad lengths, offsets, opcodes,
#: strings, compressed data, CRCs; ``OSError``: a seek to a corrupt offset; ``MemoryError``: a
#: corrupt size field inside a compressed chunk).
_BROKEN = (McapError, EOFError, OSError, ValueError, OverflowError, KeyError, IndexError, struct.error,
           zstandard.ZstdError, RuntimeError, MemoryError)


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def _reader(path, fh) -> tuple[SeekingReader, int]:
    """A seeking reader that validates chunk CRCs and never believes a record longer than
    the file (a corrupt length would otherwise be allocated); RecordingError if ``fh`` is
    not an MCAP file."""
    size = os.fstat(fh.fileno()).st_size
    try:
        return SeekingReader(fh, validate_crcs=True, record_size_limit=size), size
    except _BROKEN as exc:
        raise RecordingError(f"{path}: not an MCAP file ({_why(exc)})") from None


def iter_recording(path: str | Path, warn=None) -> Iterator[Recorded]:
    """The messages of an MCAP file in log-time order.

    A file without a readable summary (the recorder was killed) is read front to back up to
    where it breaks off; so is a corrupt file (chunk CRCs are checked: a corrupt chunk is where
    the file breaks off, its messages are never returned altered); ``warn(text)`` is told so.

    Raises:
        RecordingError: the file is not an MCAP file (nothing else is raised for its content).
    """
    with open(path, "rb") as fh:
        reader, size = _reader(path, fh)
        try:
            summary = reader.get_summary()
        except _BROKEN as exc:
            summary, why = None, _why(exc)
        else:
            why = "no summary section"
        count = 0
        if summary is not None:
            try:
                for _, channel, message in reader.iter_messages(log_time_order=True):
                    count += 1
                    yield _recorded(channel, message)
                return
            except _BROKEN as exc:
                if count > 0:
                    if warn is not None:
                        warn(f"{path}: breaks off after {count} messages ({_why(exc)})")
                    return
                why = f"unreadable summary ({_why(exc)})"
        if warn is not None:
            warn(f"{path}: {why} (recording not closed properly?); reading it front to back")
        fh.seek(0)
        try:
            for _, channel, message in NonSeekingReader(fh, validate_crcs=True,
                                                        record_size_limit=size).iter_messages(log_time_order=False):
                count += 1
                yield _recorded(channel, message)
        except _BROKEN as exc:
            if warn is not None:
                warn(f"{path}: breaks off after {count} messages ({_why(exc)})")


def _recorded(channel, message) -> Recorded:
    return Recorded(channel.topic, channel.metadata.get("kind", "raw"), message.log_time, message.publish_time,
                    message.sequence, bytes(message.data))


def recording_metadata(path: str | Path) -> dict:
    """The ``fingergait.recording`` metadata record ({} if absent, or unreadable: a killed
    recorder writes none; without a readable summary the file is scanned front to back).

    Raises:
        RecordingError: the file is not an MCAP file.
    """
    with open(path, "rb") as fh:
        reader, size = _reader(path, fh)
        try:
            summary = reader.get_summary()
            if summary is not None:
                for record in reader.iter_metadata():
                    if record.name == METADATA_NAME:
                        return dict(record.metadata)
                return {}
        except _BROKEN:
            pass  # no footer / corrupt summary: scan the records
        fh.seek(0)
        try:
            for record in StreamReader(fh, emit_chunks=True, record_size_limit=size).records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    return dict(record.metadata)
        except _BROKEN:
            pass  # breaks off before any metadata record
    return {}
