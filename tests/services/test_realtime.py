"""A realtime run over zenoh holds the object and reports late ticks; a monitor process
watching it sees the telemetry as JSON lines."""

from __future__ import annotations

import json

import numpy as np

from services.late_policy import STATES

from .conftest import endpoint, free_port

RIG = "realtime-t"
RUN = ["--duration", "2.5"]  # [s] simulated = wall time in realtime mode
TIMEOUT = 90.0  # [s]


def test_realtime_run_holds_the_object_and_a_monitor_sees_it(spawn, tmp_path):
    port = free_port()
    out = tmp_path / "realtime"
    plant = spawn("plant", ["plant", "--rig", RIG, "--mode", "realtime", *RUN, "--listen", endpoint(port),
                            "--out", str(out), "--quiet", "--peer-timeout", "60"])
    monitor = spawn("monitor", ["monitor", "--rig", RIG, "--connect", endpoint(port), "--json", "--rate", "20",
                                "--duration", "60", "--wait", "60"])
    live = spawn("monitor-live", ["monitor", "--rig", RIG, "--connect", endpoint(port), "--duration", "60",
                                  "--wait", "60"])  # a second monitor, live-line view
    ctrl = spawn("controller", ["controller", "--rig", RIG, "--mode", "realtime", *RUN, "--connect", endpoint(port),
                                "--peer-timeout", "60"])
    assert plant.wait(TIMEOUT) == 0, plant.stderr
    assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr
    monitor.kill()  # they would watch for 60 s; what they printed so far is enough
    live.kill()

    summary = json.loads((out / "summary.json").read_text())
    series = np.load(out / "timeseries.npz")
    t = summary["transport"]
    assert summary["completed"] and not summary["dropped"]
    assert len(series["t"]) == 1250
    # late ticks are counted and reported consistently (how many depends on the machine)
    assert t["mode"] == "realtime"
    assert t["late_ticks"] == int(series["late"].sum()) == t["held_ticks"] + t["safe_hold_ticks"]
    assert t["rejected"]["total"] == 0
    assert t["round_trip_us"]["p50"] > 0 and t["commands"] >= len(series["t"]) - t["late_ticks"]
    assert np.isnan(series["round_trip_s"][series["late"]]).all()
    # the per-tick command state agrees with the counters; no fault, so no release
    state = series["command_state"]
    assert ((state != STATES["fresh"]) == series["late"]).all()
    assert (state == STATES["held"]).sum() == t["held_ticks"] and t["release_ticks"] == 0
    assert t["safe_hold_episodes"] == len(t["safe_holds"]) and sum(h["ticks"] for h in t["safe_holds"]) == t[
        "safe_hold_ticks"]
    assert t["controller_joins"] == 1 and t["nonfinite_ticks"] == 0 and np.isfinite(series["tau"]).all()

    lines = [json.loads(line) for line in monitor.stdout.splitlines() if line.strip()]
    assert len(lines) >= 10, monitor.stderr
    plant_lines = [v for v in lines if v["source"] == "plant"]
    assert plant_lines and all(v["rig"] == RIG and v["transport"] == "realtime" for v in plant_lines)
    assert {"mode", "breaking", "Q", "qdot_rate", "pos_err_m", "forces_n", "compute_us", "rtt_us", "late_ticks",
            "rejected"} <= set(plant_lines[-1])
    ticks = [v["tick"] for v in plant_lines]
    assert ticks == sorted(ticks) and ticks[-1] > ticks[0]
    assert any(v["mode"] == "hold" for v in plant_lines)
    # into a pipe: one plain line per shown sample (a terminal gets one refreshed line)
    assert "\x1b[K" not in live.stdout
    frames = [f for f in live.stdout.splitlines() if f.strip()]
    assert frames and all(f.startswith(f"{RIG} plant") for f in frames), live.stdout[-500:]
    assert "rtt=" in frames[-1] and "late=" in frames[-1]
