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


# ---------------------------------------------------------------------- run comparisons
#: Wall-time fields of a summary / series: they may differ between two runs of one experiment.
WALL_SUMMARY = {"tick_us", "tick_cpu_us", "stage_us_p50"}
WALL_SERIES = {"t_kinematics", "t_quality", "t_lp", "t_qp", "tick_s", "tick_cpu_s"}


def spec_of(argv: list[str]):
    """The experiment spec the CLI builds from run options ``argv``."""
    import argparse

    from services.cli import build_spec
    from services.options import add_run_options

    p = argparse.ArgumentParser()
    add_run_options(p)
    return build_spec(p.parse_args(argv))


def same(a, b) -> bool:
    """Equality of JSON-like values with NaN equal to NaN."""
    import math

    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def assert_equals_in_process(summary: dict, series: dict, argv: list[str]):
    """Assert that a service run's ``summary`` (from summary.json) and ``series`` equal an
    in-process run of the same run options, wall-time fields aside, series bit for bit.
    Returns the in-process result."""
    import json

    import numpy as np

    from stack.experiment import run_experiment

    ref = run_experiment(spec_of(argv))
    for key, value in ref.summary.items():
        if key not in WALL_SUMMARY:
            assert same(summary[key], json.loads(json.dumps(value, default=float))), (key, summary[key], value)
    for key, value in ref.series.items():
        if key not in WALL_SERIES:
            np.testing.assert_array_equal(series[key], value, err_msg=key)
    return ref


def wait_matching(publisher, timeout: float) -> None:
    """Block until ``publisher`` has a matching subscriber, at most ``timeout`` [s]
    (zenoh's matching listener: no polling)."""
    if not publisher.wait_matching(timeout):
        raise AssertionError(f"no subscriber matched {publisher.key} within {timeout} s")
