"""Plant and controller as real processes over zenoh in lockstep equal the in-process run,
and malformed messages injected meanwhile are dropped and counted, not a crash."""

from __future__ import annotations

import json

import numpy as np

from services.options import NetworkOptions
from services.transport import Node
from stack import codec
from stack.controller import Diagnostics
from stack.messages import TorqueCommand

from .conftest import assert_equals_in_process, endpoint, free_port, wait_matching

RIG = "lockstep-t"
# grasp ≈ 0.24 s, lift 1 s: APPROACH, HOLD and the lift are covered. PIQP, not the default
# ProxQP: ProxQP 0.8.0 is not bitwise reproducible between processes (two in-process
# `fingergait run --duration 2` differ from tick 113 on, the first QP, by 1e-11 N), PIQP and
# the exact solver are.
RUN = ["--duration", "2.0", "--solver", "piqp"]
TIMEOUT = 90.0  # [s] bound of every wait on a child


def malformed_commands() -> list[bytes]:
    """One message per rejection reason the plant must survive (all count as rejected)."""
    good = codec.encode_command(TorqueCommand(0, np.zeros(12)), Diagnostics().to_vector(), RIG, sim_time=0.0)
    nan_tau = bytearray(good)
    nan_tau[codec.HEADER_SIZE:codec.HEADER_SIZE + 8] = np.array([np.nan]).tobytes()
    other_version = bytearray(good)
    other_version[4:6] = (codec.VERSION + 1).to_bytes(2, "little")
    wrong_rig = codec.encode_command(TorqueCommand(0, np.zeros(12)), Diagnostics().to_vector(), "other", 0.0)
    return [b"garbage", good[:40], good[:-8], bytes(nan_tau), bytes(other_version), wrong_rig, b"\x00" * 300]


def test_lockstep_over_zenoh_equals_in_process_and_survives_malformed_messages(spawn, tmp_path):
    port_plant, port_ctrl = free_port(), free_port()
    out = tmp_path / "lockstep"
    plant = spawn("plant", ["plant", "--rig", RIG, "--mode", "lockstep", *RUN, "--listen", endpoint(port_plant),
                            "--out", str(out), "--quiet", "--peer-timeout", "60"])
    ctrl = spawn("controller", ["controller", "--rig", RIG, "--mode", "lockstep", *RUN, "--connect",
                                endpoint(port_plant), "--listen", endpoint(port_ctrl), "--peer-timeout", "60"])
    bad_commands = malformed_commands()
    stale_command = codec.encode_command(TorqueCommand(10**9, np.zeros(12)), Diagnostics().to_vector(), RIG, 0.0)
    node = Node(RIG, "test", NetworkOptions(connect=(endpoint(port_plant), endpoint(port_ctrl))))
    try:
        telemetry = node.subscribe(node.keys.plant_telemetry, capacity=4)
        pub_cmd = node.publisher(node.keys.command, lockstep=True)
        pub_obs = node.publisher(node.keys.observation, lockstep=True)
        node.announce()
        # the run is going once the plant publishes telemetry
        first = telemetry.recv(TIMEOUT, "telemetry", "plant did not start")
        assert codec.decode(first.payload, RIG, codec.Kind.TELEMETRY).header.epoch == 0
        # the test's publishers must know the subscribers before injecting (declarations
        # propagate asynchronously); bounded wait on the matching status
        wait_matching(pub_cmd, TIMEOUT)
        wait_matching(pub_obs, TIMEOUT)
        for payload in bad_commands:
            pub_cmd.put(payload)
        pub_cmd.put(stale_command)
        for payload in (b"nonsense", bad_commands[1]):
            pub_obs.put(payload)  # to the controller (and nobody else): dropped, counted
        assert plant.wait(TIMEOUT) == 0, plant.stderr
        assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr
    finally:
        node.close(2.0)

    summary = json.loads((out / "summary.json").read_text())
    series = dict(np.load(out / "timeseries.npz"))
    t = summary["transport"]
    assert summary["completed"] is True
    assert t["mode"] == "lockstep" and t["commands"] >= 1000
    assert t["rejected"]["total"] == len(bad_commands), t["rejected"]
    assert {k.split(":")[1] for k in t["rejected"] if ":" in k} >= {"truncated", "magic", "nonfinite", "version",
                                                                       "rig"}
    assert t["stale"] >= 1
    assert t["late_ticks"] == 0 and t["controller_fingerprint_matches"]
    assert "dropping invalid observation message" in ctrl.stderr

    # the same experiment in this process
    ref = assert_equals_in_process(summary, series, RUN)
    assert len(series["t"]) == len(ref.series["t"]) == 1000
