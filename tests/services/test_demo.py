"""`fingergait demo` runs both processes and leaves none behind, on completion and on SIGTERM."""

from __future__ import annotations

import json
import re
import signal

import time

import pytest

from services.options import NetworkOptions
from services.transport import Node
from stack import codec

from .conftest import process_gone

TIMEOUT = 90.0  # [s]
PIDS = re.compile(r"plant pid (\d+), controller pid (\d+), rig \S+, \w+ on (\S+);")


def child_pids(demo) -> tuple[int, int]:
    return started(demo)[:2]


def started(demo) -> tuple[int, int, str]:
    """Plant PID, controller PID and endpoint announced by the demo."""
    line = demo.wait_for_stderr("controller pid", TIMEOUT)
    m = PIDS.search(line)
    assert m, line
    return int(m.group(1)), int(m.group(2)), m.group(3)


def wait_for_tick(rig: str, ep: str, tick: int) -> None:
    """Return once the plant's telemetry reports ``tick`` (bounded)."""
    node = Node(rig, "test", NetworkOptions(connect=(ep,)))
    try:
        inbox = node.subscribe(node.keys.plant_telemetry, capacity=4)
        deadline = time.monotonic() + TIMEOUT
        while True:
            item = inbox.recv(max(0.0, deadline - time.monotonic()), "telemetry", "demo did not run")
            if codec.decode(item.payload, rig, codec.Kind.TELEMETRY).header.tick >= tick:
                return
    finally:
        node.close(2.0)


def test_demo_completes_prints_the_summary_and_exits_cleanly(spawn, tmp_path):
    out = tmp_path / "demo"
    demo = spawn("demo", ["demo", "--duration", "1.0", "--solver", "exact", "--out", str(out), "--rig", "demo-t"])
    plant_pid, ctrl_pid = child_pids(demo)
    assert demo.wait(TIMEOUT) == 0, demo.stderr
    assert process_gone(plant_pid) and process_gone(ctrl_pid)
    printed = json.loads(demo.stdout[: demo.stdout.rindex("}") + 1])
    assert printed["solver"] == "exact" and printed["duration_s"] == 1.0
    assert printed["transport"]["mode"] == "lockstep" and printed["transport"]["late_ticks"] == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and (out / "timeseries.npz").is_file()


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_demo_stops_both_children_on_a_signal(spawn, tmp_path, sig, code, word):
    out = tmp_path / "demo"
    demo = spawn("demo", ["demo", "--duration", "60", "--out", str(out), "--rig", "demo-sig"])
    plant_pid, ctrl_pid, ep = started(demo)
    wait_for_tick("demo-sig", ep, 50)  # the loop is running
    demo.proc.send_signal(sig)
    assert demo.wait(15.0) == code, demo.stderr
    assert process_gone(plant_pid) and process_gone(ctrl_pid)
    assert f"{word}, stopping plant and controller" in demo.stderr
    partial = json.loads((out / "summary.json").read_text())  # the plant wrote what it recorded
    assert partial["completed"] is False


def test_run_transport_lockstep_is_the_demo(spawn, tmp_path):
    out = tmp_path / "run"
    run = spawn("run", ["run", "--transport", "lockstep", "--duration", "0.5", "--solver", "exact", "--out", str(out),
                        "--rig", "run-t"])
    plant_pid, ctrl_pid = child_pids(run)
    assert run.wait(TIMEOUT) == 0, run.stderr
    assert process_gone(plant_pid) and process_gone(ctrl_pid)
    assert json.loads((out / "summary.json").read_text())["transport"]["mode"] == "lockstep"
