"""``fingergait demo`` and ``fingergait run --transport lockstep|realtime``: plant and
controller as two processes on loopback.

Picks a free TCP port on 127.0.0.1, starts ``fingergait plant`` (listening there) and
``fingergait controller`` (connecting) with the same run options, waits for the plant to
finish the run, prints the summary and leaves the output folder of the plant
(``summary.json`` + ``timeseries.npz``). On completion, error, Ctrl-C or SIGTERM both
children are stopped by PID (SIGTERM, bounded wait, SIGKILL); none is left behind.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
from pathlib import Path

from .options import run_option_argv
from .outputs import print_digest
from .signals import EXIT_SIGINT, EXIT_SIGTERM, Terminated, install
from .supervisor import Supervisor


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def child_argv(role: str, args: argparse.Namespace, mode: str, endpoint: str, out: Path) -> list[str]:
    """Command line of the plant or controller child."""
    base = [sys.executable, "-m", "services.cli", role, "--rig", args.rig, "--mode", mode, *run_option_argv(args)]
    if role == "plant":
        return base + ["--listen", endpoint, "--out", str(out), "--quiet", "--peer-timeout", str(args.peer_timeout)]
    return base + ["--connect", endpoint, "--peer-timeout", str(args.peer_timeout)]


def _exit_code(codes: dict) -> int:
    """0 when both children exited with 0, else the first failure (1 if one hung)."""
    if all(c == 0 for c in codes.values()):
        return 0
    for name, c in codes.items():
        print(f"fingergait: {name} " + ("did not exit" if c is None else f"exited with {c}"), file=sys.stderr)
    failed = [c for c in codes.values() if c not in (0, None)]
    return failed[0] if failed else 1


def run_pair(args: argparse.Namespace, mode: str) -> int:
    """Run the experiment of ``args`` over zenoh in ``mode``; returns the exit code."""
    install()
    out = Path(args.out)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    summary_file = out / "summary.json"
    if summary_file.exists():
        summary_file.unlink()  # never report a previous run's summary
    sup = Supervisor()
    code = 1
    try:
        plant = sup.start("plant", child_argv("plant", args, mode, endpoint, out))
        controller = sup.start("controller", child_argv("controller", args, mode, endpoint, out))
        print(f"fingergait: plant pid {plant.pid}, controller pid {controller.pid}, rig {args.rig}, {mode} on "
              f"{endpoint}; watch with: fingergait monitor --rig {args.rig} --connect {endpoint}",
              file=sys.stderr, flush=True)
        codes = sup.wait("plant", timeout_after_first=10.0)
        code = _exit_code(codes)
    except KeyboardInterrupt:
        code = EXIT_SIGINT
        print("fingergait: interrupted, stopping plant and controller", file=sys.stderr)
    except Terminated:
        code = EXIT_SIGTERM
        print("fingergait: terminated, stopping plant and controller", file=sys.stderr)
    finally:
        sup.stop(grace=5.0)
    if code == 0:
        if not summary_file.exists():
            print(f"fingergait: the plant wrote no {summary_file}", file=sys.stderr)
            return 1
        print_digest(json.loads(summary_file.read_text()), out)
    return code
