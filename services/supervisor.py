"""Child processes of ``fingergait demo`` / ``run --transport``: started and stopped by PID.

Children run in their own session (a terminal's Ctrl-C reaches the parent only, which
stops them in order) and, on Linux, get SIGTERM if the parent dies (``PR_SET_PDEATHSIG``).
:meth:`Supervisor.stop` sends SIGTERM to each child still running, waits a bounded time,
then SIGKILLs what is left and reaps it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import subprocess
import sys
import threading
import time

log = logging.getLogger("fingergait.supervisor")

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class Supervisor:
    """A set of named child processes."""

    def __init__(self) -> None:
        self.children: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str], **popen_kwargs) -> subprocess.Popen:
        """Start ``argv`` as child ``name``."""
        # preexec_fn is only safe without other threads in this process
        pre = _die_with_parent if sys.platform.startswith("linux") and threading.active_count() == 1 else None
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=pre, **popen_kwargs)
        self.children[name] = p
        log.debug("started %s (pid %d): %s", name, p.pid, " ".join(argv))
        return p

    def wait(self, first: str, timeout_after_first: float, poll: float = 0.1) -> dict[str, int | None]:
        """Wait until child ``first`` exits (or any child fails), then up to
        ``timeout_after_first`` [s] for the others. Returns exit codes (None: still running)."""
        main = self.children[first]
        while True:
            try:
                main.wait(poll)
                break
            except subprocess.TimeoutExpired:
                pass
            failed = [p for p in self.children.values() if p.poll() not in (None, 0)]
            if failed:
                break
        deadline = time.monotonic() + timeout_after_first
        for p in self.children.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        return {name: p.poll() for name, p in self.children.items()}

    def stop(self, grace: float = 5.0) -> None:
        """SIGTERM every running child, wait up to ``grace`` [s] in total, SIGKILL the rest.
        Further SIGINT/SIGTERM are ignored meanwhile (a second Ctrl-C cannot leave children)."""
        if threading.current_thread() is not threading.main_thread():
            self._stop(grace)
            return
        saved = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self._stop(grace)
        finally:
            for s, h in saved.items():
                signal.signal(s, h)

    def _stop(self, grace: float) -> None:
        running = {n: p for n, p in self.children.items() if p.poll() is None}
        for name, p in running.items():
            log.info("stopping %s (pid %d)", name, p.pid)
            try:
                os.kill(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace
        for name, p in running.items():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s (pid %d) ignored SIGTERM for %.1f s: killing it", name, p.pid, grace)
                p.kill()
                try:
                    p.wait(2.0)
                except subprocess.TimeoutExpired:  # not reaped yet (e.g. in uninterruptible sleep)
                    log.error("%s (pid %d) still there 2 s after SIGKILL", name, p.pid)
