"""SIGTERM as an exception, so that services shut down through their ``finally`` blocks."""

from __future__ import annotations

import signal


class Terminated(Exception):
    """The process received SIGTERM."""


def _raise(signum, frame) -> None:
    raise Terminated(f"signal {signum}")


def install() -> None:
    """Raise :class:`Terminated` in the main thread on SIGTERM (SIGINT stays KeyboardInterrupt)."""
    signal.signal(signal.SIGTERM, _raise)


#: Exit codes of an interrupted process (shell convention 128 + signal number).
EXIT_SIGINT = 130
EXIT_SIGTERM = 143
