"""Process faults with real processes on loopback (issue #8 "Reliability").

* the controller is killed (-9) mid-run: the realtime plant goes to the safe hold
  ``max_held_ticks`` + 1 periods after the newest command it got (and reports it), keeps
  the object in place, never applies a non-finite torque, a restarted controller joins
  (resync) and the run goes on without a drop, rotating again; in lockstep the plant
  waits for the restarted controller;
* the controller never comes back: the safe hold is released after ``--hold-time``;
* the plant is killed: the controller idles (CPU measured from /proc) and serves a new
  plant process, exiting 0 at its end of run;
* SIGSTOP of the controller: the plant keeps its rate (ticks advance), safe hold, and
  after SIGCONT the controller resyncs (tick gap); SIGSTOP of the plant: the controller
  idles and joins the resumed run;
* a frozen (SIGSTOP) monitor, or a subscriber whose callback blocks, does not stall the
  plant's loop (telemetry is DROP).

Every wait is bounded; processes are started by the tests (``spawn``) and ended by PID.
Figures (periods until the safe hold, object motion during it, CPU while idle, loop
periods) are printed (``pytest -s``); assertions are about outcomes and counts.

Realtime runs here use ``--no-gaits``: on this 2-core machine under the load of parallel
test runs, realtime *gaiting* drops the object after ~8 s even without any fault (many
late ticks: 4 of 4 plain 10 s runs at load average 3-4 dropped at 7.7-9.2 s, 2 of 2
without gaits held it, at load average 7). The fault handling is what is tested here.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.late_policy import SAFE_STATES, STATES
from services.options import NetworkOptions
from services.transport import Node, ReceiveTimeout
from stack import codec
from stack.config import TaskConfig

from .conftest import endpoint, free_port

TIMEOUT = 90.0  # [s] bound of every wait on a child
MAX_HELD = 5  # the plant's default --max-held-ticks
DT = 0.002  # control period [s]
RT = ["--no-gaits"]  # run option of the realtime runs (see the module docstring)
SAFE_HOLD_RE = re.compile(r"safe hold from tick (\d+), (\d+) periods after the last fresh command \(tick (\d+); "
                          r"newest command answers tick (\d+)\)")
BACK_RE = re.compile(r"commands back at tick (\d+) after (\d+) ticks")
TICK_JUMP_RE = re.compile(r"observation tick jumped from (\d+) to (\d+)")
PREFIX = {SAFE_HOLD_RE: "safe hold from tick", BACK_RE: "commands back at tick"}
_pause = threading.Event()  # never set: .wait(t) is a bounded pause between polls


# ---------------------------------------------------------------------- helpers
def _run_options(mode: str, duration: float) -> list[str]:
    return ["--mode", mode, "--duration", str(duration), *(RT if mode == "realtime" else [])]


def plant(spawn, rig: str, mode: str, duration: float, out: Path, *net: str, extra=()):
    return spawn("plant", ["plant", "--rig", rig, *_run_options(mode, duration), *net, "--out", str(out), "--quiet",
                           "--peer-timeout", "60", *extra])


def controller(spawn, rig: str, mode: str, duration: float, *net: str, extra=(), name="controller"):
    return spawn(name, ["controller", "--rig", rig, *_run_options(mode, duration), *net, "--peer-timeout", "60",
                        *extra])


class Probe:
    """The test's own zenoh node: ``plant/info`` and ``controller/config`` queries."""

    def __init__(self, rig: str, *endpoints: str) -> None:
        self.rig = rig
        self.node = Node(rig, "test", NetworkOptions(connect=tuple(endpoints)))

    def close(self) -> None:
        self.node.close(2.0)

    def _query(self, key: str, timeout: float) -> dict | None:
        try:
            return codec.decode(self.node.query(key, timeout=timeout), self.rig, codec.Kind.INFO).info
        except ReceiveTimeout:
            return None  # not (yet) reachable

    def wait(self, key: str, pred, timeout: float, what: str) -> dict:
        """Poll ``key`` until ``pred(info)``; fails the test after ``timeout`` [s]."""
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            info = self._query(key, timeout=min(2.0, max(deadline - time.monotonic(), 0.1)))
            if info is not None:
                last = info
                if pred(info):
                    return info
            _pause.wait(0.02)
        pytest.fail(f"{what}: not within {timeout} s; last reply {json.dumps(last)[:600]}")

    def plant_info(self, pred, timeout: float, what: str) -> dict:
        return self.wait(self.node.keys.plant_info, pred, timeout, what)

    def controller_settings(self, pred, timeout: float, what: str) -> dict:
        return self.wait(self.node.keys.controller_config, pred, timeout, what)


def cpu_seconds(pid: int) -> float:
    """utime + stime of ``pid`` from /proc/<pid>/stat [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]


def load(out: Path) -> tuple[dict, dict]:
    return json.loads((out / "summary.json").read_text()), dict(np.load(out / "timeseries.npz"))


def wait_line(child, regex: re.Pattern, min_tick: int, timeout: float) -> tuple[int, ...]:
    """The numbers of the first stderr line of ``child`` matching ``regex`` whose first
    number (a tick) is ≥ ``min_tick`` (short safe holds happen on a loaded machine before
    the fault too: their lines are skipped). Fails the test after ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    while True:
        line = child.wait_for_stderr(PREFIX[regex], max(deadline - time.monotonic(), 0.01))
        m = regex.search(line)
        if m and int(m.group(1)) >= min_tick:
            return tuple(int(g) for g in m.groups())


def turned_after(series: dict, tick: int) -> float:
    """Object rotation about z from ``tick`` to the end of the run [rad]."""
    return float(series["object_yaw"][-1] - series["object_yaw"][tick])


# ---------------------------------------------------------------------- controller killed
def _in_safe_hold_without_controller(ticks: int):
    """plant/info predicate: controller gone, in a safe hold for at least ``ticks`` ticks
    (the hold may have started before the fault: a loaded machine has short ones)."""
    return lambda i: (not i["controller_present"] and i["command_state"] in SAFE_STATES
                      and i["safe_hold"] is not None and i["safe_hold"]["ticks"] >= ticks)


def _episode(summary: dict, tick: int) -> dict:
    """The safe-hold episode of the summary that contains ``tick``."""
    return next(h for h in summary["transport"]["safe_holds"] if h["from_tick"] <= tick < h["from_tick"] + h["ticks"])


def test_controller_killed_safe_hold_then_a_restarted_controller_resumes(spawn, tmp_path):
    rig, duration = "kill-ctrl", 10.0
    pport, c2port = free_port(), free_port()
    out = tmp_path / "run"
    pl = plant(spawn, rig, "realtime", duration, out, "--listen", endpoint(pport))
    c1 = controller(spawn, rig, "realtime", duration, "--connect", endpoint(pport))
    probe = Probe(rig, endpoint(pport), endpoint(c2port))
    try:
        k_kill = probe.plant_info(lambda i: i["tick"] >= 1000, TIMEOUT,
                                  "plant at 2 s (grasped, lifted, rotation starting)")["tick"]
        c1.kill()  # SIGKILL by PID
        t_kill = time.monotonic()
        held = probe.plant_info(_in_safe_hold_without_controller(250), TIMEOUT, "0.5 s of safe hold")
        c2 = controller(spawn, rig, "realtime", duration, "--connect", endpoint(pport), "--listen",
                        endpoint(c2port), name="controller2")
        k_back, hold_ticks = wait_line(pl, BACK_RE, held["tick"], TIMEOUT)
        t_back = time.monotonic()
        settings = probe.controller_settings(lambda s: s["resyncs"] >= 1, TIMEOUT, "resync counted")
        assert pl.wait(TIMEOUT) == 0, pl.stderr[-3000:]
        assert c2.wait(TIMEOUT) == 0, c2.stderr[-3000:]
    finally:
        probe.close()

    summary, series = load(out)
    t = summary["transport"]
    state, ctick = series["command_state"], series["command_tick"]
    hold = _episode(summary, held["tick"] - 1)  # info "tick": the next tick; its command_state: the last one
    assert hold["from_tick"] + hold["ticks"] == k_back and hold["ticks"] == hold_ticks and not hold["released"]
    # the watchdog: the safe hold starts max_held_ticks + 1 periods after the newest command
    # the plant had (the killed controller's last one, unless the hold began before the kill:
    # a controller answering late), every tick from there to the restart ran in the position
    # hold (the plant kept ticking), and the hold was reported
    k_last = hold["newest_command_tick"]
    assert hold["from_tick"] == k_last + MAX_HELD + 1 and ctick[hold["from_tick"]] == k_last
    assert (state[hold["from_tick"]:k_back] == STATES["safe"]).all()
    starts = [tuple(map(int, m.groups())) for m in SAFE_HOLD_RE.finditer(pl.stderr)]
    start = next(x for x in starts if x[0] == hold["from_tick"])
    fresh = start[2]
    assert "the controller went away at tick" in pl.stderr and "controller back at tick" in pl.stderr
    assert "joined run 0 at tick" in c2.stderr and "resync 1)" in c2.stderr
    assert settings["counters"]["resyncs"] >= 1
    assert {"lp_fail", "qp_fail", "lp_repaired", "gaits", "gait_aborts", "stale", "duplicates"} <= set(
        settings["counters"])
    assert summary["completed"] is True and summary["dropped"] is False
    assert np.isfinite(series["tau"]).all() and t["nonfinite_ticks"] == 0
    assert t["controller_joins"] >= 2 and t["release_ticks"] == 0
    # rotating again after the restart: hold resume_delay, ramp up, then ω
    remaining = (len(series["t"]) - k_back) * DT
    expected = TaskConfig().omega * (remaining - TaskConfig().resume_delay - 0.25)
    turned = turned_after(series, k_back)
    print(f"\nkill -9 controller at plant tick ≈{k_kill}: safe hold from tick {hold['from_tick']} "
          f"({hold['from_tick'] - k_kill:+d} ticks), newest command then answered tick {k_last} (last fresh one: "
          f"tick {fresh}); position hold until tick {k_back} "
          f"({hold['ticks'] * DT:.2f} s; kill→commands back {t_back - t_kill:.2f} s wall): object moved "
          f"{hold['object_moved_m'] * 1e3:.2f} mm, turned {hold['object_turned_rad'] * 1e3:.2f} mrad; after the "
          f"restart it turned {turned:.3f} rad (ω·t without the fault: {expected:.3f})")
    assert hold["object_moved_m"] < 0.005 and abs(hold["object_turned_rad"]) < 0.05
    assert expected > 0.2, f"the restart took too long to see the rotation resume ({remaining:.2f} s left)"
    assert turned > 0.5 * expected


def test_controller_never_back_the_safe_hold_is_released_after_hold_time(spawn, tmp_path):
    rig, duration = "release-t", 4.0
    pport = free_port()
    out = tmp_path / "run"
    pl = plant(spawn, rig, "realtime", duration, out, "--listen", endpoint(pport),
               extra=["--hold-time", "1.0", "--hold-release", "0.5"])
    c1 = controller(spawn, rig, "realtime", duration, "--connect", endpoint(pport))
    probe = Probe(rig, endpoint(pport))
    try:
        k_kill = probe.plant_info(lambda i: i["tick"] >= 1000, TIMEOUT, "plant at 2 s")["tick"]
        c1.kill()
        probe.plant_info(_in_safe_hold_without_controller(1), TIMEOUT, "safe hold")
        pl.wait_for_stderr("releasing the grasp", TIMEOUT)
        assert pl.wait(TIMEOUT) == 0, pl.stderr[-3000:]  # the run ends on schedule without a controller
    finally:
        probe.close()
    summary, series = load(out)
    t = summary["transport"]
    state = series["command_state"]
    assert np.isfinite(series["tau"]).all()
    last = t["safe_holds"][-1]  # lasts until the end of the run
    assert last["released"] and last["from_tick"] + last["ticks"] == len(state) and t["release_ticks"] > 0
    assert not any(h["released"] for h in t["safe_holds"][:-1])
    ramp, released = state == STATES["release"], state == STATES["released"]
    assert 200 <= ramp.sum() <= 260  # 0.5 s ramp (re-anchored ticks may shift it a little)
    assert released.any() and np.flatnonzero(ramp)[-1] < np.flatnonzero(released)[0]
    assert np.flatnonzero(ramp)[0] - last["from_tick"] in (500, 501)  # after hold_time = 1 s = 500 ticks
    # released: damping only, τ = −D·q̇ with the recorded velocities
    np.testing.assert_allclose(series["tau"][released], -0.05 * series["qdot"][released], atol=1e-12)
    # during the hold the fingers stay where they were (position hold), the ramp lets go
    k0 = last["from_tick"]
    drift = np.abs(series["q"][k0:np.flatnonzero(ramp)[0]] - series["q"][k0]).max()
    print(f"\nrelease: controller killed at tick ~{k_kill}; hold from tick {k0}, {ramp.sum()} ramp ticks, "
          f"{released.sum()} released ticks; max joint drift during the hold {drift * 1e3:.2f} mrad; "
          f"dropped={summary['dropped']}")
    assert drift < 0.05


def test_lockstep_plant_waits_for_a_restarted_controller(spawn, tmp_path):
    rig, duration = "kill-ls", 3.0
    pport = free_port()
    out = tmp_path / "run"
    pl = plant(spawn, rig, "lockstep", duration, out, "--listen", endpoint(pport), extra=["--command-timeout", "60"])
    c1 = controller(spawn, rig, "lockstep", duration, "--connect", endpoint(pport))
    probe = Probe(rig, endpoint(pport))
    try:
        probe.plant_info(lambda i: i["tick"] >= 800, TIMEOUT, "plant at 1.6 s")
        c1.kill()
        pl.wait_for_stderr("the controller went away at tick", TIMEOUT)
        a = probe.plant_info(lambda i: not i["controller_present"], TIMEOUT, "plant sees the controller gone")
        b = probe.plant_info(lambda i: i["transport"]["resends"] >= a["transport"]["resends"] + 2, TIMEOUT,
                             "plant re-publishes while waiting")
        assert b["tick"] == a["tick"]  # paused: nothing to hold in lockstep
        c2 = controller(spawn, rig, "lockstep", duration, "--connect", endpoint(pport), name="controller2")
        assert pl.wait(TIMEOUT) == 0, pl.stderr[-3000:]
        assert c2.wait(TIMEOUT) == 0, c2.stderr[-3000:]
    finally:
        probe.close()
    summary, series = load(out)
    assert summary["completed"] and summary["dropped"] is False and len(series["t"]) == 1500
    assert summary["transport"]["controller_joins"] >= 2 and summary["transport"]["late_ticks"] == 0
    assert f"joined run 0 at tick {a['tick']}" in c2.stderr


# ---------------------------------------------------------------------- plant killed
def test_plant_killed_controller_idles_then_serves_a_new_plant(spawn, tmp_path):
    rig = "kill-plant"
    cport, p1port, p2port = free_port(), free_port(), free_port()
    ctrl = controller(spawn, rig, "lockstep", 1.5, "--listen", endpoint(cport))
    p1 = plant(spawn, rig, "lockstep", 20.0, tmp_path / "p1", "--connect", endpoint(cport), "--listen",
               endpoint(p1port))
    probe = Probe(rig, endpoint(cport), endpoint(p1port), endpoint(p2port))
    try:
        probe.plant_info(lambda i: i["tick"] >= 300, TIMEOUT, "first plant running")
        p1.kill()
        ctrl.wait_for_stderr("the plant went away", TIMEOUT)
        idle = probe.controller_settings(lambda s: not s["running"], TIMEOUT, "controller forgot the run")
        cpu0, wall0 = cpu_seconds(ctrl.pid), time.monotonic()
        with pytest.raises(subprocess.TimeoutExpired):
            ctrl.proc.wait(2.5)  # the measurement window; the controller must keep waiting
        cpu = (cpu_seconds(ctrl.pid) - cpu0) / (time.monotonic() - wall0)
        print(f"\ncontroller CPU while waiting for a plant: {cpu * 100:.2f} % of wall time")
        assert cpu < 0.10 and idle["plant_present"] is False
        out2 = tmp_path / "p2"
        p2 = plant(spawn, rig, "lockstep", 1.5, out2, "--connect", endpoint(cport), "--listen", endpoint(p2port))
        assert p2.wait(TIMEOUT) == 0, p2.stderr[-3000:]
        assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr[-3000:]
    finally:
        probe.close()
    summary, series = load(out2)
    assert summary["completed"] and summary["dropped"] is False and len(series["t"]) == 750
    assert ctrl.stderr.count("run 0: controller with solver") == 2 and "joined run" not in ctrl.stderr
    assert "run ended" in ctrl.stderr


# ---------------------------------------------------------------------- frozen peers
def test_frozen_controller_plant_keeps_its_rate_then_the_controller_resyncs(spawn, tmp_path):
    rig, duration = "stop-ctrl", 7.0
    pport, cport = free_port(), free_port()
    out = tmp_path / "run"
    pl = plant(spawn, rig, "realtime", duration, out, "--listen", endpoint(pport))
    ctrl = controller(spawn, rig, "realtime", duration, "--connect", endpoint(pport), "--listen", endpoint(cport))
    probe = Probe(rig, endpoint(pport), endpoint(cport))
    try:
        probe.plant_info(lambda i: i["tick"] >= 1400, TIMEOUT, "plant at 2.8 s")
        before = probe.controller_settings(lambda s: s["running"], TIMEOUT, "controller running")
        os.kill(ctrl.pid, signal.SIGSTOP)
        try:
            a = probe.plant_info(lambda i: True, TIMEOUT, "plant info")
            t_a = time.monotonic()
            # well below the zenoh lease (1 s): the link stays up, the tick gap rule must catch it
            b = probe.plant_info(lambda i: i["command_state"] == "safe" and i["tick"] >= a["tick"] + 200, TIMEOUT,
                                 "plant ticks on in safe hold while the controller is frozen")
            rate = (b["tick"] - a["tick"]) / (time.monotonic() - t_a)
            assert proc_state(ctrl.pid) == "T"
        finally:
            os.kill(ctrl.pid, signal.SIGCONT)
        after = probe.controller_settings(lambda s: s["resyncs"] > before["resyncs"], TIMEOUT, "resync counted")
        k_back, _ = wait_line(pl, BACK_RE, b["tick"], TIMEOUT)
        assert pl.wait(TIMEOUT) == 0, pl.stderr[-3000:]
        assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr[-3000:]
    finally:
        probe.close()
    summary, series = load(out)
    t = summary["transport"]
    hold = _episode(summary, b["tick"] - 1)
    jumps = [tuple(map(int, m.groups())) for m in TICK_JUMP_RE.finditer(ctrl.stderr)]
    after_freeze = [(x, y) for x, y in jumps if x >= before["last_tick"]]
    print(f"\nSIGSTOP controller: the plant ran {rate:.0f} ticks/s while it was frozen; safe hold from tick "
          f"{hold['from_tick']} for {hold['ticks'] * DT:.2f} s, object moved {hold['object_moved_m'] * 1e3:.2f} mm, "
          f"turned {hold['object_turned_rad'] * 1e3:.2f} mrad; after SIGCONT tick jumps {after_freeze}; "
          f"{len(t['safe_holds'])} safe holds in the run, {len(jumps)} tick-gap resyncs")
    assert after_freeze and after["resyncs"] > before["resyncs"] and "joined run" not in ctrl.stderr
    assert hold["from_tick"] + hold["ticks"] == k_back
    assert summary["completed"] and summary["dropped"] is False and len(series["t"]) == 3500
    assert np.isfinite(series["tau"]).all()


def test_frozen_plant_controller_idles_then_joins_the_resumed_run(spawn, tmp_path):
    rig, duration = "stop-plant", 5.0
    pport = free_port()
    out = tmp_path / "run"
    pl = plant(spawn, rig, "realtime", duration, out, "--listen", endpoint(pport))
    ctrl = controller(spawn, rig, "realtime", duration, "--connect", endpoint(pport))
    probe = Probe(rig, endpoint(pport))
    try:
        a = probe.plant_info(lambda i: i["tick"] >= 1000, TIMEOUT, "plant at 2 s")
        os.kill(pl.pid, signal.SIGSTOP)
        try:
            ctrl.wait_for_stderr("the plant went away", TIMEOUT)  # after the zenoh lease
            cpu0, wall0 = cpu_seconds(ctrl.pid), time.monotonic()
            with pytest.raises(subprocess.TimeoutExpired):
                ctrl.proc.wait(2.0)
            cpu = (cpu_seconds(ctrl.pid) - cpu0) / (time.monotonic() - wall0)
            assert proc_state(pl.pid) == "T"
        finally:
            os.kill(pl.pid, signal.SIGCONT)
        line = ctrl.wait_for_stderr("joined run 0 at tick", TIMEOUT)
        assert pl.wait(TIMEOUT) == 0, pl.stderr[-3000:]
        assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr[-3000:]
    finally:
        probe.close()
    summary, series = load(out)
    joined = int(re.search(r"joined run 0 at tick (\d+)", line).group(1))
    print(f"\nSIGSTOP plant: controller CPU while it waited {cpu * 100:.2f} %; {line.strip()}; "
          f"plant overruns {summary['transport']['overruns']}, slip {summary['transport']['slip_ms']:.0f} ms")
    # The run resumed, not restarted: the controller joins at the tick the plant was frozen
    # at or later. Equal is possible: the plant may not have stepped between the probe's
    # info reply and the SIGSTOP (seen once: 1005 and 1005).
    assert cpu < 0.10 and joined >= a["tick"]
    assert summary["completed"] and summary["dropped"] is False and len(series["t"]) == 2500
    assert summary["transport"]["overruns"] >= 1  # the schedule was re-anchored after the freeze
    assert np.isfinite(series["tau"]).all()


def _socket_rx_queue(pid: int) -> int:
    """Bytes waiting in the receive queues of ``pid``'s TCP sockets (/proc/net/tcp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    total = 0
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes:
            total += int(f[4].split(":")[1], 16)
    return total


def test_frozen_monitor_or_blocked_subscriber_does_not_stall_the_plant(spawn, tmp_path):
    """Three runs side by side: alone; with a SIGSTOPped ``monitor --json`` (zenoh drops
    its link after the 1 s lease); with a subscriber in this process whose callback blocks
    for the whole run (its session stays alive: sustained back-pressure)."""
    duration = 3.0
    figures = {}
    for case in ("alone", "frozen-monitor", "blocked-subscriber"):
        rig, pport = f"mon-{case[:7]}", free_port()
        out = tmp_path / case
        pl = plant(spawn, rig, "realtime", duration, out, "--listen", endpoint(pport))
        mon, sub_node, release = None, None, threading.Event()
        calls = []
        if case == "frozen-monitor":
            mon = spawn("monitor", ["monitor", "--rig", rig, "--connect", endpoint(pport), "--json", "--rate", "0",
                                    "--duration", "120", "--wait", "60"])
        elif case == "blocked-subscriber":
            sub_node = Node(rig, "blocked", NetworkOptions(connect=(endpoint(pport),)))
            inbox = sub_node.subscribe(sub_node.keys.plant_telemetry, capacity=4)

            def blocking_push(item) -> None:  # runs on a zenoh thread: stalls this link's receive path
                calls.append(item)
                release.wait(TIMEOUT)

            inbox.push = blocking_push
        try:
            ctrl = controller(spawn, rig, "realtime", duration, "--connect", endpoint(pport))
            rx = 0
            if mon is not None:
                deadline = time.monotonic() + TIMEOUT
                while not mon.stdout_lines:  # the monitor receives telemetry: freeze it
                    assert time.monotonic() < deadline and mon.proc.poll() is None, mon.stderr
                    _pause.wait(0.01)
                os.kill(mon.pid, signal.SIGSTOP)
            # while the run goes: the largest backlog in the stalled subscriber's sockets
            stalled = mon.pid if mon is not None else os.getpid() if sub_node is not None else None
            deadline = time.monotonic() + TIMEOUT
            while pl.proc.poll() is None and time.monotonic() < deadline:
                if stalled is not None:
                    rx = max(rx, _socket_rx_queue(stalled))
                _pause.wait(0.1)
            assert pl.wait(TIMEOUT) == 0, pl.stderr[-3000:]
            assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr[-3000:]
            if mon is not None:
                assert proc_state(mon.pid) == "T"  # frozen all along
                mon.kill()
            if sub_node is not None:
                assert len(calls) == 1  # the callback got one sample and blocked for the whole run
            if stalled is not None:
                assert rx > 0  # the subscriber really was stalled: data piled up in its socket
        finally:
            release.set()
            if sub_node is not None:
                sub_node.close(2.0)
        summary, series = load(out)
        t = summary["transport"]
        assert summary["completed"] and len(series["t"]) == 1500
        figures[case] = (t["loop_period_us"], t["late_ticks"], t["overruns"], t["slip_ms"], rx)
    print()
    for case, (period, late, overruns, slip, rx) in figures.items():
        print(f"{case:>18}: loop period p50 {period['p50']:.0f} µs, p99 {period['p99']:.0f} µs, max "
              f"{period['max']:.0f} µs; late {late}, overruns {overruns}, slip {slip:.1f} ms; "
              f"subscriber socket backlog {rx} B")
    for case in ("frozen-monitor", "blocked-subscriber"):
        period, late, overruns, slip, rx = figures[case]
        # a put blocked by the stalled subscriber would stall the loop for seconds (BLOCK waits up to 5 s)
        assert period["p50"] < 1.5 * DT * 1e6, case
