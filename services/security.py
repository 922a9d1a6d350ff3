"""TLS profiles: zenoh configurations with mutual TLS and access control, one per role.

``fingergait tls-profile`` writes a JSON5 file that ``--zenoh-config`` accepts (see
``services/SECURITY.md`` for the whole procedure, certificates included)::

    fingergait tls-profile --role plant --ca ca.pem --cert plant.pem --key plant.key \\
        --listen tls/0.0.0.0:7447 --out plant.json5
    fingergait plant --zenoh-config plant.json5

Every profile: peer mode, multicast and gossip scouting off, only the ``tls`` protocol
(``transport.link.protocols``: a plain ``tcp/`` endpoint cannot be added by mistake),
mutual TLS (``enable_mtls``: a peer without a certificate signed by the CA cannot open a
session), server names verified on connect, and a default-deny access control list:

* **plant** (:func:`plant_acl`): the subject whose certificate common name is the
  controller's (``--controller-cn``, default ``controller``) may publish on
  ``fingergait/<rig>/controller/command``, declare the liveliness token
  ``alive/controller``, serve ``controller/config`` and reset the plant. Readers (every
  certificate of the CA, or only ``--reader-cn`` names and the controller) may subscribe to
  anything of the rig, receive what the plant publishes, query ``plant/info`` and declare
  ``alive/monitor-*`` / ``alive/query-*`` tokens. Everything else is denied, in both
  directions (a ``delete`` on the command key too).
* **controller** and **monitor** (:func:`peer_acl`): only sessions whose certificate
  common name is the plant's (``--peer-cn``, default ``plant``, repeatable) exchange
  anything of the rig with this process.

zenoh matches ``cert_common_names`` against the certificate the remote end presented in
the TLS handshake (the client certificate on the plant's side, the server certificate on
the controller's side). This module does not import zenoh.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from stack.codec import check_rig

from .options import DEFAULT_PORT, DEFAULT_RIG

ROLES = ("plant", "controller", "monitor")
PREFIX = "fingergait"

#: Every message kind zenoh 1.10's access control knows (``AclMessage``).
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query")


class ProfileError(ValueError):
    """A profile cannot be built from these arguments (missing file, bad role, ...)."""


def _rule(rule_id: str, messages, keys, flows=("ingress", "egress")) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": list(flows), "messages": list(messages),
            "key_exprs": list(keys)}


def _subject(subject_id: str, common_names) -> dict:
    """A subject; ``common_names`` ``None``: every peer (the lists zenoh leaves out match all)."""
    subject = {"id": subject_id}
    if common_names is not None:
        subject["cert_common_names"] = sorted(set(common_names))
    return subject


def _names(names, what: str) -> list[str]:
    out = list(names)
    for n in out:
        if not n or not isinstance(n, str):
            raise ProfileError(f"{what}: empty certificate common name")
    return out


def plant_acl(rig: str, controller_cns=("controller",), reader_cns=None) -> dict:
    """Access control of the plant (default deny; see the module docstring).

    Args:
        rig: Rig name (key expressions ``fingergait/<rig>/...``).
        controller_cns: Certificate common names allowed to drive the plant.
        reader_cns: Common names allowed to read (monitors, ``fingergait query info``);
            ``None``: every peer that passed mutual TLS. The controller always reads.
    """
    check_rig(rig)
    ctrl = _names(controller_cns, "controller")
    if not ctrl:
        raise ProfileError("the plant's profile needs at least one controller common name")
    base = f"{PREFIX}/{rig}"
    rules = [
        # readers: declarations and liveliness in both directions, the plant's outputs
        _rule("rig-declarations", ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
              [f"{base}/**"]),
        _rule("plant-outputs", ["put", "declare_queryable", "reply", "liveliness_token"],
              [f"{base}/plant/**", f"{base}/alive/plant"], flows=["egress"]),
        _rule("plant-info", ["query"], [f"{base}/plant/info"], flows=["ingress"]),
        _rule("reader-tokens", ["liveliness_token"], [f"{base}/alive/monitor-$*", f"{base}/alive/query-$*"],
              flows=["ingress"]),
        # the controller only
        _rule("command", ["put"], [f"{base}/controller/command", f"{base}/controller/telemetry"],
              flows=["ingress"]),
        _rule("controller-config", ["declare_queryable", "query", "reply"], [f"{base}/controller/config"]),
        _rule("controller-token", ["liveliness_token"], [f"{base}/alive/controller"], flows=["ingress"]),
        _rule("plant-reset", ["query"], [f"{base}/plant/reset"], flows=["ingress"]),
    ]
    readers = None if reader_cns is None else _names(reader_cns, "reader") + ctrl
    subjects = [_subject("controller", ctrl), _subject("readers", readers)]
    policies = [
        {"id": "readers", "rules": ["rig-declarations", "plant-outputs", "plant-info", "reader-tokens"],
         "subjects": ["readers"]},
        {"id": "controller", "rules": ["command", "controller-config", "controller-token", "plant-reset"],
         "subjects": ["controller"]},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def peer_acl(rig: str, peer_cns=("plant",)) -> dict:
    """Access control of a controller or monitor: only ``peer_cns`` exchange anything of
    the rig with it (default deny)."""
    check_rig(rig)
    peers = _names(peer_cns, "peer")
    if not peers:
        raise ProfileError("at least one peer common name (--peer-cn) is needed")
    return {"enabled": True, "default_permission": "deny",
            "rules": [_rule("rig", ALL_MESSAGES, [f"{PREFIX}/{rig}/**"])],
            "subjects": [_subject("peers", peers)],
            "policies": [{"id": "peers", "rules": ["rig"], "subjects": ["peers"]}]}


def _file(path, what: str) -> str:
    p = Path(path).expanduser().resolve()
    if not p.is_file():
        raise ProfileError(f"{what} {path} not found")
    text = p.read_text(errors="replace")
    marker = "PRIVATE KEY-----" if what == "private key" else "CERTIFICATE-----"
    if "-----BEGIN " not in text or marker not in text:
        raise ProfileError(f"{what} {path} is not a PEM file (expected '-----BEGIN ...{marker}')")
    return str(p)


def _check_endpoints(endpoints, what: str) -> list[str]:
    out = list(endpoints)
    for ep in out:
        if not isinstance(ep, str) or not ep.startswith("tls/") or len(ep) <= 4:
            raise ProfileError(f"{what} endpoint {ep!r}: a TLS profile takes tls/HOST:PORT endpoints only")
    return out


def profile(role: str, ca, cert, key, listen=(), connect=(), rig: str = DEFAULT_RIG,
            controller_cns=("controller",), reader_cns=None, peer_cns=("plant",), lease_ms: int = 1000,
            connect_timeout_ms: int = 1000) -> dict:
    """The zenoh configuration (a dict) of ``role`` with mutual TLS and access control.

    Defaults: the plant listens on ``tls/127.0.0.1:7447``, the others connect there.

    Raises:
        ProfileError: unknown role, a certificate or key file missing or not PEM, a
            non-TLS endpoint.
    """
    if role not in ROLES:
        raise ProfileError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    listen = _check_endpoints(listen, "listen")
    connect = _check_endpoints(connect, "connect")
    if not listen and not connect:
        default = f"tls/127.0.0.1:{DEFAULT_PORT}"
        listen, connect = ([default], []) if role == "plant" else ([], [default])
    ca, cert, key = _file(ca, "CA certificate"), _file(cert, "certificate"), _file(key, "private key")
    acl = plant_acl(rig, controller_cns, reader_cns) if role == "plant" else peer_acl(rig, peer_cns)
    return {
        "mode": "peer",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect, "timeout_ms": int(connect_timeout_ms), "exit_on_failure": False,
                    "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {
            "protocols": ["tls"],
            "tx": {"lease": int(lease_ms)},
            "tls": {"root_ca_certificate": ca, "listen_certificate": cert, "listen_private_key": key,
                    "connect_certificate": cert, "connect_private_key": key, "enable_mtls": True,
                    "verify_name_on_connect": True},
        }},
        "access_control": acl,
    }


def write_profile(path, config: dict, comment: str = "") -> Path:
    """Write ``config`` as JSON5 (``.json5``/``.json`` file, a comment header)."""
    path = Path(path)
    if path.suffix not in (".json5", ".json"):
        raise ProfileError(f"{path}: zenoh reads configuration files by extension: use .json5")
    header = "" if path.suffix == ".json" else "".join(f"// {line}\n" for line in comment.splitlines())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + json.dumps(config, indent=2) + "\n")
    return path


# ---------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--role", choices=ROLES, required=True)
    p.add_argument("--ca", type=Path, required=True, help="CA certificate (PEM) that signed every peer's certificate")
    p.add_argument("--cert", type=Path, required=True, help="this process's certificate (PEM, signed by --ca)")
    p.add_argument("--key", type=Path, required=True, help="this process's private key (PEM)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"tls/HOST:PORT to listen on (repeatable; plant default tls/127.0.0.1:{DEFAULT_PORT})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"tls/HOST:PORT to connect to (repeatable; default tls/127.0.0.1:{DEFAULT_PORT}); HOST "
                        "must be a name or IP in the peer certificate's subjectAltName")
    p.add_argument("--rig", default=DEFAULT_RIG, help=f"rig the access control covers (default {DEFAULT_RIG})")
    p.add_argument("--controller-cn", action="append", metavar="CN",
                   help="plant: certificate common name allowed to command the rig (repeatable; default controller)")
    p.add_argument("--reader-cn", action="append", metavar="CN",
                   help="plant: common names allowed to read telemetry (repeatable; default: every certificate "
                        "of the CA)")
    p.add_argument("--peer-cn", action="append", metavar="CN",
                   help="controller / monitor: common name of the plant (repeatable; default plant)")
    p.add_argument("--out", type=Path, required=True, help="file to write (.json5)")


def main(args: argparse.Namespace) -> int:
    """Entry point of ``fingergait tls-profile``."""
    try:
        cfg = profile(args.role, args.ca, args.cert, args.key, args.listen, args.connect, rig=args.rig,
                      controller_cns=args.controller_cn or ("controller",), reader_cns=args.reader_cn,
                      peer_cns=args.peer_cn or ("plant",))
        comment = (f"fingergait {args.role} profile for rig {args.rig}: mutual TLS + access control.\n"
                   f"Use: fingergait {args.role} --rig {args.rig} --zenoh-config {args.out.name}\n"
                   "Written by `fingergait tls-profile`; see services/SECURITY.md.")
        path = write_profile(args.out, cfg, comment)
    except ProfileError as exc:
        print(f"fingergait tls-profile: {exc}", file=sys.stderr)
        return 2
    eps = cfg["listen"]["endpoints"] + cfg["connect"]["endpoints"]
    print(f"wrote {path}: {args.role}, rig {args.rig}, {', '.join(eps)}")
    return 0
