"""Helpers for tests that start real processes on loopback.

Every child is started by the test, waited for with a timeout, and killed by PID in a
finally block (:func:`spawn` fixture) so that no test leaves a process behind.
"""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Child:
    """A ``fingergait`` subprocess whose stdout and stderr lines are queued by reader threads."""

    def __init__(self, name: str, args: list[str]) -> None:
        self.name = name
        self.argv = [sys.executable, "-m", "services.cli", *args]
        self.proc = subprocess.Popen(self.argv, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.pid = self.proc.pid
        self.stdout_lines: list[str] = []
        self.stderr_lines: list[str] = []
        self.stderr_queue: queue.Queue = queue.Queue()
        self._readers = [threading.Thread(target=self._read, args=(self.proc.stdout, self.stdout_lines, None),
                                          daemon=True),
                         threading.Thread(target=self._read, args=(self.proc.stderr, self.stderr_lines,
                                                                   self.stderr_queue), daemon=True)]
        for t in self._readers:
            t.start()

    @staticmethod
    def _read(stream, lines: list, q) -> None:
        for line in stream:
            lines.append(line)
            if q is not None:
                q.put(line)

    def wait(self, timeout: float) -> int:
        """Exit code; raises ``subprocess.TimeoutExpired`` after ``timeout`` [s]."""
        code = self.proc.wait(timeout)
        for t in self._readers:
            t.join(5.0)
        return code

    def wait_for_stderr(self, text: str, timeout: float) -> str:
        """The first stderr line containing ``text`` (fails the test after ``timeout`` [s])."""
        import time

        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"{self.name}: no stderr line with {text!r} within {timeout} s:\n{self.stderr}")
            try:
                line = self.stderr_queue.get(timeout=remaining)
            except queue.Empty:
                continue
            if text in line:
                return line

    @property
    def stdout(self) -> str:
        return "".join(self.stdout_lines)

    @property
    def stderr(self) -> str:
        return "".join(self.stderr_lines)

    def kill(self) -> None:
        if self.proc.poll() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(5.0)


def process_gone(pid: int) -> bool:
    """Whether ``pid`` is no longer one of our services (gone, or reused by something else)."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        status = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    zombie = "State:\tZ" in status
    return zombie is False and b"services.cli" not in cmdline


@pytest.fixture
def spawn():
    """``spawn(name, args) -> Child``; every child is killed at the end of the test."""
    children: list[Child] = []

    def start(name: str, args: list[str]) -> Child:
        c = Child(name, args)
        children.append(c)
        return c

    try:
        yield start
    finally:
        for c in children:
            c.kill()
