"""A progress bar on stderr, only when stderr is a terminal (silent in pipes, logs, CI)."""

from __future__ import annotations

import sys
import time


def counter_bar(total: int, label: str, stream=None):
    """``cb(done)`` drawing ``label [####    ] done/total`` at most 5 times a second, or
    None when the stream is not a terminal."""
    stream = stream or sys.stderr
    if total <= 0 or not stream.isatty():
        return None
    last = [0.0]

    def cb(done: int) -> None:
        end = done >= total
        if not end and time.monotonic() - last[0] < 0.2:
            return
        last[0] = time.monotonic()
        bar = "#" * int(30 * min(1.0, done / total))
        stream.write(f"\r{label} [{bar:<30}] {done}/{total}")
        if end:
            stream.write("\n")
        stream.flush()

    return cb
