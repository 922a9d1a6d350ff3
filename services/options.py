"""Command-line options shared by ``run``, ``demo``, ``plant``, ``controller`` and ``monitor``.

Run options (what to simulate) are one table, :data:`RUN_OPTIONS`, so that a parent
process (``demo``, ``run --transport lockstep``) can hand the very same options to the
plant and controller processes (:func:`run_option_argv`); both sides then build their
half of the experiment with :func:`services.cli.build_spec`.

Network options (where to listen / connect) become a :class:`NetworkOptions`, which
:func:`services.transport.zenoh_config` turns into a zenoh configuration. This module
does not import zenoh.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

#: Default TCP port of the plant's listener on 127.0.0.1.
DEFAULT_PORT = 7447
DEFAULT_RIG = "rig0"

#: (flag, argparse keyword arguments) of every run option.
RUN_OPTIONS: tuple[tuple[str, dict], ...] = (
    ("--scenario", dict(type=Path, help="TOML scenario file (CLI options win)")),
    ("--object", dict(choices=["cylinder", "ellipsoid"])),
    ("--radius", dict(type=float, help="cylinder radius [m]")),
    ("--height", dict(type=float, help="cylinder height [m]")),
    ("--semi-axes", dict(type=float, nargs=3, metavar=("A", "B", "C"), help="ellipsoid [m]")),
    ("--mass", dict(type=float, help="object mass [kg]")),
    ("--friction", dict(type=float, help="friction coefficient")),
    ("--omega", dict(type=float, help="rotation rate about z [rad/s] (default 0.2)")),
    ("--lift", dict(type=float, help="lift height [m] (default 0.011)")),
    ("--duration", dict(type=float, help="simulated time [s] (default 40)")),
    ("--no-gaits", dict(action="store_true", help="disable finger gaiting (Fig. 5a)")),
    ("--solver", dict(choices=["proxsuite", "piqp", "exact"])),
    ("--mass-error", dict(type=float, help="controller's mass belief off by FRAC")),
    ("--disturbance", dict(type=float, help="push on the object [N]")),
    ("--disturbance-direction", dict(type=float, nargs=3, metavar=("X", "Y", "Z"),
                                     help="push direction in the world frame (normalised; default 1 0 0)")),
    ("--disturbance-at", dict(type=float, help="push start [s]")),
    ("--disturbance-duration", dict(type=float, help="push duration [s]")),
    ("--seed", dict(type=int)),
    ("--config", dict(type=Path, help="controller configuration TOML")),
)


def add_run_options(p: argparse.ArgumentParser) -> None:
    """Add the experiment options (:data:`RUN_OPTIONS`) to ``p``."""
    for flag, kwargs in RUN_OPTIONS:
        p.add_argument(flag, **kwargs)


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def run_option_argv(args: argparse.Namespace) -> list[str]:
    """The run options set in ``args`` as command-line arguments (for child processes)."""
    out: list[str] = []
    for flag, kwargs in RUN_OPTIONS:
        v = getattr(args, _dest(flag), None)
        if v is None or v is False:
            continue
        if v is True:
            out.append(flag)
        elif isinstance(v, (list, tuple)):
            out += [flag, *(repr(float(x)) if isinstance(x, float) else str(x) for x in v)]
        else:
            out += [flag, repr(v) if isinstance(v, float) else str(v)]
    return out


@dataclass(frozen=True)
class NetworkOptions:
    """Where a process listens and connects (zenoh endpoints such as ``tcp/127.0.0.1:7447``).

    Attributes:
        listen: Endpoints to listen on.
        connect: Endpoints to connect to.
        config_file: A zenoh JSON5 configuration file; it must set ``mode``,
            ``scouting.multicast.enabled`` and endpoints explicitly (``listen`` /
            ``connect`` above are added to it).
        connect_timeout: Time ``open`` waits for the connect endpoints before returning
            (connection attempts go on in the background) [s].
        lease: Link lease: a frozen peer is declared gone after this long [s].
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None
    connect_timeout: float = 1.0
    lease: float = 1.0

    @property
    def where(self) -> str:
        """Human-readable endpoint list for error messages."""
        parts = [f"listening on {', '.join(self.listen)}"] if self.listen else []
        if self.connect:
            parts.append(f"connecting to {', '.join(self.connect)}")
        if self.config_file is not None:
            parts.append(f"config {self.config_file}")
        return "; ".join(parts) or "no endpoints"


def add_network_options(p: argparse.ArgumentParser, role: str, rig_default: str | None = DEFAULT_RIG,
                        rig_help: str | None = None) -> None:
    """Add ``--rig --listen --connect --zenoh-config`` to ``p``.

    ``role`` ``"listen"`` (the plant) listens on ``tcp/127.0.0.1:7447`` by default,
    ``"connect"`` (controller, monitor, query) connects there by default."""
    p.add_argument("--rig", default=rig_default,
                   help=rig_help or f"rig name in key expressions (default {rig_default})")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447 (a plain tcp/ listener off "
                        "loopback is logged as a warning; for other machines use a TLS profile, "
                        "services/SECURITY.md)"
                        + (f" (default tcp/127.0.0.1:{DEFAULT_PORT})" if role == "listen" else ""))
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.2:7447"
                        + (f" (default tcp/127.0.0.1:{DEFAULT_PORT})" if role == "connect" else ""))
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh JSON5 config file (must set mode, scouting.multicast.enabled and endpoints)")
    p.set_defaults(network_role=role)


def network_options(args: argparse.Namespace) -> NetworkOptions:
    """:class:`NetworkOptions` from parsed arguments (loopback defaults by role)."""
    listen = tuple(args.listen or ())
    connect = tuple(args.connect or ())
    if not listen and not connect and args.zenoh_config is None:
        default = f"tcp/127.0.0.1:{DEFAULT_PORT}"
        if args.network_role == "listen":
            listen = (default,)
        else:
            connect = (default,)
    return NetworkOptions(listen=listen, connect=connect, config_file=args.zenoh_config)


def spec_fingerprint(spec) -> str:
    """Short hash of an experiment spec (dataclasses): equal on both sides when the plant
    and the controller were started with the same run options."""
    import dataclasses
    import hashlib
    import json

    text = json.dumps(dataclasses.asdict(spec), sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def check_number(name: str, value: float, *, zero_ok: bool = False, unit: str | None = None) -> None:
    """A command-line number that must be finite and > 0 (``zero_ok``: ≥ 0); else a
    ValueError naming the option (``unit``: shown in brackets)."""
    if not (math.isfinite(value) and (value >= 0 if zero_ok else value > 0)):
        raise ValueError(f"{name} must be a finite number {'>= 0' if zero_ok else '> 0'}"
                         + (f" [{unit}]" if unit else "") + f", got {value}")
