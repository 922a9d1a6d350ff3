"""Zenoh transport of fingergait: the only module that imports zenoh.

Key expressions (``<rig>``: see :func:`stack.codec.check_rig`; payloads: :mod:`stack.codec`)::

    fingergait/<rig>/plant/observation        plant → controller   OBSERVATION
    fingergait/<rig>/controller/command       controller → plant   COMMAND
    fingergait/<rig>/plant/telemetry          plant → monitors     TELEMETRY (every tick, DROP)
    fingergait/<rig>/controller/telemetry     controller → any     TELEMETRY (every tick, DROP)
    fingergait/<rig>/plant/event              plant → controller   EVENT (end of run)
    fingergait/<rig>/plant/info               queryable: INFO (plant state, run, counters)
    fingergait/<rig>/plant/reset              queryable: restart the run (new epoch), INFO reply
    fingergait/<rig>/controller/config        queryable: INFO (settings); ``?solver=NAME`` switches
                                              the solver from the next run (epoch) on
    fingergait/<rig>/alive/<process>          liveliness tokens (plant, controller, monitor-<pid>)

Sessions are never opened with zenoh's defaults (which listen on all interfaces and scout
by multicast): :func:`zenoh_config` builds peer mode with explicit endpoints, multicast and
gossip scouting off, a connect timeout and a short lease (a ``--zenoh-config`` file keeps
its own lease: zenoh's default is 10 s unless it sets one; the TLS profiles set 1 s). ``tls/`` (and ``quic/``) endpoints
need their certificates in the configuration: use ``--zenoh-config`` with a profile of
:mod:`services.security` (mutual TLS and access control; ``services/SECURITY.md``); a plain
``tcp/`` listener off loopback is logged as a warning. Peers do not forward for one
another: a monitor sees the telemetry of the process it is connected to (the plant's
telemetry carries the controller's diagnostics).

Callbacks only append ``(payload bytes, arrival time)`` to a bounded :class:`Inbox`; all
work happens in the owner's loop, which waits with timeouts (:class:`ReceiveTimeout`
carries a message naming the key expression and what to check).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from stack.codec import check_rig

from .options import NetworkOptions

log = logging.getLogger(__name__)

PREFIX = "fingergait"


class TransportError(RuntimeError):
    """The transport cannot be set up or a peer is unreachable / gone."""


class ReceiveTimeout(TransportError, TimeoutError):
    """Nothing arrived in time; the message says on which key and what to check."""


# ---------------------------------------------------------------------- key expressions
class Keys:
    """Key expressions of one rig (see the module docstring)."""

    def __init__(self, rig: str) -> None:
        check_rig(rig)
        self.rig = rig
        base = f"{PREFIX}/{rig}"
        self.observation = f"{base}/plant/observation"
        self.command = f"{base}/controller/command"
        self.plant_telemetry = f"{base}/plant/telemetry"
        self.controller_telemetry = f"{base}/controller/telemetry"
        self.telemetry = f"{base}/*/telemetry"
        self.event = f"{base}/plant/event"
        self.plant_info = f"{base}/plant/info"
        self.plant_reset = f"{base}/plant/reset"
        self.controller_config = f"{base}/controller/config"
        self._alive = f"{base}/alive"

    def alive(self, process: str) -> str:
        """Liveliness key of ``process`` (``plant``, ``controller``, ``monitor-<pid>``, ``*``)."""
        return f"{self._alive}/{process}"


# ---------------------------------------------------------------------- configuration
#: Reconnection attempts: first after 0.1 s, then doubling up to 1 s.
_RETRY = "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}"


def _explicit(cfg: zenoh.Config, key: str) -> bool:
    return json.loads(cfg.get_json(key)) is not None


def zenoh_config(options: NetworkOptions) -> zenoh.Config:
    """A zenoh configuration from ``options`` that never falls back to zenoh's defaults.

    Without a config file: peer mode, ``listen``/``connect`` endpoints as given,
    multicast and gossip scouting off, connect timeout and lease from ``options``.
    With a config file (JSON5): it must set ``mode``, ``scouting.multicast.enabled`` and
    at least one endpoint (in the file or in ``options``); gossip scouting, the connect
    timeout and the retry period are filled in when the file leaves them unset. The
    file's ``listen.endpoints`` / ``connect.endpoints`` may be a list or zenoh's
    mode-dependent form (``{peer: [...], router: [...]}``): then the entry of the file's
    ``mode`` is used (none for that mode is an error). An unset ``listen.endpoints``
    (which zenoh reports as its default dict, listening on all interfaces; a dict equal
    to that default counts as unset) means no listener; ``options.listen`` /
    ``options.connect`` are added to the file's.

    Raises:
        TransportError: no endpoint at all, a config file relying on defaults, or a
            mode-dependent endpoint dict without an entry for the file's mode.
    """
    if options.config_file is not None:
        path = Path(options.config_file)
        if not path.is_file():
            raise TransportError(f"zenoh config file {path} not found")
        try:
            cfg = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh config file {path}: {exc}") from None
        missing = [k for k in ("mode", "scouting/multicast/enabled") if not _explicit(cfg, k)]
        if missing:
            raise TransportError(
                f"zenoh config file {path} leaves {', '.join(k.replace('/', '.') for k in missing)} unset; "
                "refusing zenoh's defaults (they listen on all interfaces and scout by multicast): set them "
                "explicitly, e.g. mode: \"peer\", scouting: {multicast: {enabled: false}}")
        mode = json.loads(cfg.get_json("mode"))
        file_listen = _file_endpoints(cfg, path, "listen", mode)
        file_connect = _file_endpoints(cfg, path, "connect", mode)
        if not (file_listen or file_connect or options.listen or options.connect):
            raise TransportError(f"zenoh config file {path} sets no listen/connect endpoints (and none were given "
                                 "with --listen/--connect); refusing zenoh's default listeners")
        listen = file_listen + list(options.listen)
        connect = file_connect + list(options.connect)
        fill = {"scouting/gossip/enabled": "false",
                "connect/timeout_ms": str(int(options.connect_timeout * 1000)),
                "connect/retry": _RETRY}
        for key, value in fill.items():
            if not _explicit(cfg, key):
                cfg.insert_json5(key, value)
    else:
        if not options.listen and not options.connect:
            raise TransportError("no zenoh endpoint given (--listen / --connect / --zenoh-config); "
                                 "refusing zenoh's default listeners")
        cfg = zenoh.Config()
        listen, connect = list(options.listen), list(options.connect)
        settings = {
            "mode": '"peer"',
            "scouting/multicast/enabled": "false",
            "scouting/gossip/enabled": "false",
            "connect/timeout_ms": str(int(options.connect_timeout * 1000)),
            "connect/exit_on_failure": "false",
            "connect/retry": _RETRY,
            "transport/link/tx/lease": str(int(options.lease * 1000)),
        }
        for key, value in settings.items():
            cfg.insert_json5(key, value)
    for ep in listen + connect:
        if not isinstance(ep, str) or "/" not in ep:
            raise TransportError(f"bad zenoh endpoint {ep!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    _check_tls(cfg, listen, connect)
    for ep in listen:
        if _protocol(ep) in ("tcp", "udp", "ws") and not _is_loopback(ep):
            log.warning("listening on %s without TLS: anyone who can reach it can command the rig; use a TLS "
                        "profile across machines (services/SECURITY.md)", ep)
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


def _file_endpoints(cfg: zenoh.Config, path: Path, role: str, mode: str) -> list:
    """The ``role`` (``listen`` / ``connect``) endpoints a config file sets for ``mode``:
    its list, or the ``mode`` entry of zenoh's mode-dependent form ``{peer: [...], ...}``;
    ``[]`` when the file leaves them unset (zenoh then reports its built-in default, which
    fingergait never uses). Raises :class:`TransportError` when a mode-dependent dict has
    no entry for ``mode``, or the value is neither a list nor such a dict."""
    key = f"{role}/endpoints"
    value = json.loads(cfg.get_json(key))
    if value is None:
        return []
    if isinstance(value, list):
        return list(value)
    if isinstance(value, dict):
        # an unset value reads as zenoh's default; building a Config only to read that
        # default opens no session
        if value == json.loads(zenoh.Config().get_json(key)):
            return []
        if mode not in value:
            raise TransportError(f"zenoh config file {path}: {role}.endpoints is mode-dependent "
                                 f"({', '.join(sorted(value))}) but has no entry for its mode {mode!r}: add "
                                 f"{mode}: [...] or write {role}.endpoints as a list")
        entry = value[mode]
        if not isinstance(entry, list):
            raise TransportError(f"zenoh config file {path}: {role}.endpoints.{mode} must be a list of endpoints, "
                                 f"got {entry!r}")
        return list(entry)
    raise TransportError(f"zenoh config file {path}: {role}.endpoints must be a list of endpoints (or zenoh's "
                         f"mode-dependent {{peer: [...], ...}}), got {value!r}")


#: Protocols that need certificates under ``transport.link.tls``.
_TLS_PROTOCOLS = ("tls", "quic")


def _protocol(endpoint: str) -> str:
    return endpoint.split("/", 1)[0].lower()


def _is_loopback(endpoint: str) -> bool:
    """Whether a ``PROTOCOL/HOST:PORT`` endpoint's host is a loopback address."""
    addr = endpoint.split("/", 1)[1].split("#", 1)[0].split("?", 1)[0]
    host = addr[1:addr.index("]")] if addr.startswith("[") and "]" in addr else addr.rsplit(":", 1)[0]
    return host == "localhost" or host == "::1" or host.startswith("127.")


def _endpoint_settings(endpoint: str) -> set[str]:
    """Keys set in an endpoint's own configuration (``tls/h:p#key=value;key=value``)."""
    if "#" not in endpoint:
        return set()
    return {item.split("=", 1)[0] for item in endpoint.split("#", 1)[1].split(";") if "=" in item}


def _check_tls(cfg: zenoh.Config, listen: list[str], connect: list[str]) -> None:
    """TLS endpoints need their certificates configured: without a CA, zenoh would trust
    the system's web CAs on connect; without a certificate, it fails late. See
    :mod:`services.security` for profiles with mutual TLS and access control."""
    def missing(ep: str, keys: tuple[str, ...]) -> list[str]:
        own = _endpoint_settings(ep)
        return [k for k in keys if k not in own and not _explicit(cfg, f"transport/link/tls/{k}")]

    hint = "write a profile with `fingergait tls-profile` and pass it with --zenoh-config (services/SECURITY.md)"
    for role, endpoints, keys in (("listen", listen, ("root_ca_certificate", "listen_certificate",
                                                      "listen_private_key")),
                                  ("connect", connect, ("root_ca_certificate",))):
        for ep in endpoints:
            if _protocol(ep) in _TLS_PROTOCOLS:
                absent = missing(ep, keys)
                if absent:
                    raise TransportError(f"{role} endpoint {ep} needs transport.link.tls."
                                         f"{', transport.link.tls.'.join(absent)}; {hint}")


def _check_acl_rig(cfg: zenoh.Config, rig: str, options: NetworkOptions) -> None:
    """An access control list that covers fingergait key expressions of other rigs only
    (a profile written for another ``--rig``) would silently drop everything."""
    acl = json.loads(cfg.get_json("access_control"))
    if not (isinstance(acl, dict) and acl.get("enabled") and acl.get("default_permission") == "deny"):
        return
    keys = [k for r in acl.get("rules") or [] for k in r.get("key_exprs") or []]
    ours = [k for k in keys if k.startswith(f"{PREFIX}/")]
    if ours and len(ours) == len(keys) and not any(k.startswith(f"{PREFIX}/{rig}/") for k in ours):
        rigs = sorted({k.split("/")[1] for k in ours})
        raise TransportError(f"the access control of {options.config_file} covers rig {', '.join(rigs)}, not {rig}: "
                             f"start with --rig {rigs[0]} or write the profile with --rig {rig}")


def loopback(port: int, role: str) -> NetworkOptions:
    """Loopback options: ``role`` ``"listen"`` listens on ``tcp/127.0.0.1:port``,
    ``"connect"`` connects to it."""
    ep = (f"tcp/127.0.0.1:{int(port)}",)
    if role == "listen":
        return NetworkOptions(listen=ep)
    if role == "connect":
        return NetworkOptions(connect=ep)
    raise ValueError(f"role must be 'listen' or 'connect', got {role!r}")


# ---------------------------------------------------------------------- receiving
@dataclass(frozen=True)
class Received:
    """One sample: its payload and when the callback saw it (``time.monotonic()`` [s])."""

    payload: bytes
    arrival: float
    key: str


class Inbox:
    """Bounded FIFO between zenoh callback threads (which only append) and one consumer.

    When full, the oldest item is dropped (counted in :attr:`overflow`): a callback never
    waits for the consumer (pushes of concurrent callbacks are serialised by a lock, so
    the bound and the count hold with several links delivering at once).

    Args:
        capacity: Maximum number of items kept.
        key: Key expression (for error messages).
    """

    def __init__(self, capacity: int, key: str) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self.key = key
        self.overflow = 0
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._push_lock = threading.Lock()  # callbacks of several links: one check-drop-append at a time

    def push(self, item) -> None:
        """Append (callback side; only waits for another callback's push, never for the consumer)."""
        with self._push_lock:
            if self._q.qsize() >= self.capacity:
                try:
                    self._q.get_nowait()
                    self.overflow += 1
                except queue.Empty:  # the consumer took it meanwhile: nothing to drop
                    pass
            self._q.put(item)

    def get(self, timeout: float):
        """The oldest item, or ``None`` after ``timeout`` [s] (0: do not wait)."""
        try:
            if timeout <= 0:
                return self._q.get_nowait()
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self, timeout: float) -> list:
        """Everything queued, oldest first, waiting up to ``timeout`` [s] for the first
        item (empty list after the timeout)."""
        item = self.get(timeout)
        items = []
        while item is not None:
            items.append(item)
            item = self.get(0)
        return items

    def recv(self, timeout: float, what: str, hint: str = ""):
        """The oldest item; raises :class:`ReceiveTimeout` after ``timeout`` [s]."""
        item = self.get(timeout)
        if item is None:
            raise ReceiveTimeout(f"no {what} on {self.key} within {timeout:g} s" + (f"; {hint}" if hint else ""))
        return item


class Request:
    """A query received by a queryable, answered by the owner's loop."""

    def __init__(self, query) -> None:
        self._query = query  # built in the callback: nothing else happens there

    @property
    def key(self) -> str:
        return str(self._query.key_expr)

    @property
    def params(self) -> dict[str, str]:
        """Selector parameters (``key?a=1;b=2`` → ``{"a": "1", "b": "2"}``)."""
        text = str(self._query.parameters)
        return dict(p.split("=", 1) if "=" in p else (p, "") for p in text.split(";") if p)

    def reply(self, payload: bytes) -> None:
        """Send ``payload`` and finish the query."""
        try:
            self._query.reply(self.key, payload)
        finally:
            self._query.drop()

    def reply_error(self, text: str) -> None:
        """Answer with an error and finish the query."""
        try:
            self._query.reply_err(text.encode("utf-8"))
        finally:
            self._query.drop()


class Presence:
    """Whether a process's liveliness token is present (updated by a callback)."""

    def __init__(self, key: str) -> None:
        self.key = key
        self.alive = threading.Event()
        self.gone = threading.Event()
        self.seen = False

    def _on_sample(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.seen = True
            self.gone.clear()
            self.alive.set()
        else:
            self.alive.clear()
            if self.seen:
                self.gone.set()

    def wait(self, timeout: float, hint: str = "") -> None:
        """Return once present; raises :class:`ReceiveTimeout` after ``timeout`` [s]."""
        if not self.alive.wait(timeout):
            raise ReceiveTimeout(f"no liveliness token {self.key} within {timeout:g} s" + (f"; {hint}" if hint else ""))


# ---------------------------------------------------------------------- publishing
class Publisher:
    """A declared publisher: ``put(bytes)``.

    Args:
        lockstep: ``True``: reliable with congestion control BLOCK and interactive
            priority (the lockstep pair only); ``False``: DROP, so a slow or frozen
            subscriber can never stall the sender.
    """

    def __init__(self, session: zenoh.Session, key: str, lockstep: bool, telemetry: bool = False) -> None:
        self.key = key
        cc = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP
        prio = zenoh.Priority.DATA_LOW if telemetry else zenoh.Priority.INTERACTIVE_HIGH
        self._pub = session.declare_publisher(key, congestion_control=cc, priority=prio, express=not telemetry)

    def put(self, payload: bytes) -> None:
        try:
            self._pub.put(payload)
        except zenoh.ZError as exc:
            raise TransportError(f"publishing on {self.key}: {exc}") from None

    @property
    def matching(self) -> bool:
        """Whether a subscriber matches (``matching_status`` is an object: read ``.matching``)."""
        return bool(self._pub.matching_status.matching)

    def wait_matching(self, timeout: float) -> bool:
        """Wait until a subscriber matches, at most ``timeout`` [s]; returns whether one does."""
        return wait_matching([self], timeout)

    def _on_matching(self, matched: threading.Event):
        """Declare a matching listener that sets ``matched`` when a subscriber matches;
        returns it (undeclare it when done)."""
        def on_status(status) -> None:
            if status.matching:
                matched.set()

        try:
            return self._pub.declare_matching_listener(zenoh.handlers.Callback(on_status))
        except zenoh.ZError as exc:
            raise TransportError(f"matching listener on {self.key}: {exc}") from None


def wait_matching(publishers: list[Publisher], timeout: float) -> bool:
    """Wait until a subscriber matches any of ``publishers``, at most ``timeout`` [s]
    (zenoh matching listeners set an event: no polling); returns whether one does."""
    matched = threading.Event()
    listeners = []
    try:
        for pub in publishers:
            listeners.append(pub._on_matching(matched))
        if any(pub.matching for pub in publishers):  # matched before the listeners were declared
            return True
        return matched.wait(timeout) or any(pub.matching for pub in publishers)
    finally:
        for listener in listeners:
            try:
                listener.undeclare()
            except zenoh.ZError as exc:
                log.debug("zenoh undeclare of a matching listener: %s", exc)


# ---------------------------------------------------------------------- node
class Node:
    """One process's zenoh session for one rig.

    Args:
        rig: Rig name.
        process: Process name for the liveliness token (``plant``, ``controller``, ...).
        options: Endpoints (see :func:`zenoh_config`).
    """

    def __init__(self, rig: str, process: str, options: NetworkOptions) -> None:
        self.keys = Keys(rig)
        self.rig = rig
        self.process = process
        self.options = options
        cfg = zenoh_config(options)
        _check_acl_rig(cfg, rig, options)
        try:
            self.session = zenoh.open(cfg)
        except zenoh.ZError as exc:
            raise TransportError(f"cannot open a zenoh session ({options.where}): {exc}") from None
        self._entities: list = []
        self._token = None
        self._closed = False

    def announce(self) -> None:
        """Declare this process's liveliness token ``alive/<process>``. Call it after all
        subscribers and queryables are declared: peers take the token as "ready"."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.process))

    # -- declarations
    def publisher(self, key: str, lockstep: bool = False, telemetry: bool = False) -> Publisher:
        pub = Publisher(self.session, key, lockstep, telemetry)
        self._entities.append(pub._pub)
        return pub

    def subscribe(self, key: str, capacity: int = 64) -> Inbox:
        """Samples on ``key`` as :class:`Received` items in a bounded :class:`Inbox`."""
        inbox = Inbox(capacity, key)

        def on_sample(sample) -> None:
            inbox.push(Received(sample.payload.to_bytes(), time.monotonic(), str(sample.key_expr)))

        self._entities.append(self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample)))
        return inbox

    def serve(self, key: str, capacity: int = 16) -> Inbox:
        """Queries on ``key`` as :class:`Request` items (answer them from the owner's loop)."""
        inbox = Inbox(capacity, key)
        self._entities.append(self.session.declare_queryable(
            key, zenoh.handlers.Callback(lambda q: inbox.push(Request(q)))))
        return inbox

    def presence(self, process: str) -> Presence:
        """Track the liveliness token of ``process``."""
        p = Presence(self.keys.alive(process))
        self._entities.append(self.session.liveliness().declare_subscriber(
            p.key, zenoh.handlers.Callback(p._on_sample), history=True))
        return p

    def query(self, key: str, params: dict | None = None, timeout: float = 2.0, hint: str = "") -> bytes:
        """The first reply payload to a query on ``key?params``.

        Raises:
            ReceiveTimeout: no reply within ``timeout`` [s]: no queryable reachable, or one
                that did not answer in time (zenoh then delivers an error reply
                ``Timeout``); the message ends with ``hint``.
            TransportError: the queryable answered with an error.
        """
        selector = key + ("?" + ";".join(f"{k}={v}" for k, v in params.items()) if params else "")
        tail = f"; {hint}" if hint else ""
        start = time.monotonic()
        for reply in self.session.get(selector, timeout=timeout):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            text = reply.err.payload.to_bytes().decode("utf-8", "replace")
            if text == "Timeout" or time.monotonic() - start >= timeout:
                raise ReceiveTimeout(f"no reply to {selector} within {timeout:g} s (a queryable matched but did not "
                                     f"answer in time: zenoh says {text!r})" + tail)
            raise TransportError(f"query {selector}: {text}")
        raise ReceiveTimeout(f"no reply to {selector} (none within {timeout:g} s, or no queryable reachable)" + tail)

    # -- help texts
    def hint(self, process: str) -> str:
        """What to check when ``process`` does not answer."""
        cmd = f"`fingergait {process} --rig {self.rig}`"
        if self.options.connect:
            return f"is {cmd} running and reachable at {', '.join(self.options.connect)}?"
        if self.options.listen:
            return f"is {cmd} running and connected to {', '.join(self.options.listen)} (where this process listens)?"
        return f"is {cmd} running (zenoh config {self.options.config_file})?"

    # -- shutdown
    def close(self, timeout: float = 2.0) -> bool:
        """Undeclare everything and close the session, waiting at most ``timeout`` [s]
        (closing with a frozen peer can take 10 s). Returns whether it finished."""
        if self._closed:
            return True
        self._closed = True
        done = threading.Event()

        def _close() -> None:
            try:
                for e in ([self._token] if self._token is not None else []) + self._entities[::-1]:
                    try:
                        e.undeclare()
                    except zenoh.ZError as exc:
                        log.debug("zenoh undeclare: %s", exc)
                try:
                    self.session.close()
                except zenoh.ZError as exc:
                    log.debug("zenoh close: %s", exc)
            finally:
                done.set()

        threading.Thread(target=_close, name="zenoh-close", daemon=True).start()
        if not done.wait(timeout):
            log.warning("zenoh session did not close within %.1f s; leaving it to process exit", timeout)
            return False
        return True
