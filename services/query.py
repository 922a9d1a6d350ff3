"""``fingergait query``: ask a rig's queryables (plant info / reset, controller settings).

Examples::

    fingergait query info                       # plant state (tick, epoch, counters, ...)
    fingergait query config --solver piqp       # the controller uses PIQP from the next run on
    fingergait query reset                      # restart the run (new epoch)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from stack import codec
from stack.codec import CodecError, Kind

from .transport import Node, TransportError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", choices=["info", "reset", "config"], help="plant info, plant reset, controller config")
    p.add_argument("--solver", choices=["proxsuite", "piqp", "exact"], help="config: solver from the next run on")
    p.add_argument("--timeout", type=float, default=5.0, help="wait for the reply [s]")


def main(args: argparse.Namespace) -> int:
    from .options import network_options

    if not (math.isfinite(args.timeout) and 0 < args.timeout <= 3600):
        raise ValueError(f"--timeout must be > 0 and <= 3600 [s], got {args.timeout}")
    node = Node(args.rig, f"query-{os.getpid()}", network_options(args))
    try:
        keys = node.keys
        key, process = {"info": (keys.plant_info, "plant"), "reset": (keys.plant_reset, "plant"),
                        "config": (keys.controller_config, "controller")}[args.what]
        params = {"solver": args.solver} if args.what == "config" and args.solver else None
        node.presence(process).wait(args.timeout, hint=node.hint(process))  # reachable and declared
        reply = node.query(key, params, timeout=args.timeout, hint=node.hint(process))
        print(json.dumps(codec.decode(reply, args.rig, Kind.INFO).info, indent=2))
        return 0
    except (TransportError, CodecError) as exc:
        print(f"fingergait query: {exc}", file=sys.stderr)
        return 1
    finally:
        node.close(1.0)
