"""The controller's state machine: the torque on the tick the approach hands over to HOLD,
QualityConfig.min_hold_time (all four fingers), the timers on the tick grid, and a gait's
start reported even when its LP fails at once, GaitConfig.abort_retry_after and
GaitConfig.start_check_forces."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stack import quality
from stack.config import ConfigError, ControllerConfig, config_from_dict
from stack.controller import FAULT_BITS, Mode
from stack.messages import Tactile
from stack.solvers.problems import Solution
from tests.stack.test_faults import Loop


def test_the_first_hold_tick_commands_the_force_law_only():
    """τ = J_hᵀ f* + N(q) on the tick the approach switches to HOLD: no approach spring."""
    loop = Loop(solver="exact")
    ctrl = loop.ctrl
    while loop.obs.t < 1.0:
        was = ctrl.mode
        cmd, diag = ctrl.step(loop.obs)
        if was == Mode.APPROACH and ctrl.mode == Mode.HOLD:
            kin = ctrl.model.kinematics(loop.obs.q)
            c = ctrl._contacts(loop.obs, kin)
            law = kin.gravity + np.einsum("kji,kj->ki", c.jacobians, diag.forces.reshape(4, 3)).reshape(12)
            np.testing.assert_allclose(cmd.tau, law, rtol=0, atol=1e-12)
            return
        loop.obs = loop.plant.step(cmd)
    pytest.fail("no hand-over to HOLD in 1 s")


def test_min_hold_time_counts_while_all_four_fingers_hold():
    """A holder that leaves during a gait aborts it; the next gait starts only
    ``min_hold_time`` after it touches again (not on that tick)."""
    loop = Loop(solver="exact")
    off0, off1, holder = 4.49, 4.89, 3

    def blank(lp, obs):
        if off0 - 1e-9 <= obs.t < off1 - 1e-9:
            tac = obs.tactile
            flags = np.array(tac.in_contact, bool)
            force = np.array(tac.normal_force, float)
            loc = np.array(tac.location, float)
            flags[holder], force[holder], loc[holder] = False, 0.0, 0.0
            return dataclasses.replace(obs, tactile=Tactile(flags, force, loc))
        return None

    loop.run(5.6, hook=blank)
    log = loop.ctrl.gait_log
    assert any(g["kind"] == "abort" and off0 <= g["end"] < off1 for g in log), log  # the blank aborted a gait
    starts = [g["start"] for g in log if g["start"] > off0]
    if loop.ctrl.mode == Mode.GAIT and loop.ctrl.gait_since > off0:
        starts.append(loop.ctrl.gait_since)
    assert starts, "no gait after the holder came back"
    assert min(starts) >= off1 + loop.ctrl.config.quality.min_hold_time - 1e-6, starts


def test_every_gait_starts_min_hold_time_after_all_four_fingers_hold_again():
    """The plant's clock adds 2 ms in floating point; every gait of a nominal run starts
    exactly min_hold_time (0.3 s: 150 ticks) after the first tick of HOLD with all four
    fingers in contact (before: 150 or 151 ticks by rounding, counted from HOLD's start
    even when a finger hopped off after it)."""
    loop = Loop(solver="exact")
    loop.run(9.5)
    dt = loop.ctrl.config.control_dt
    starts = [g["start"] for g in loop.ctrl.gait_log[1:]]
    assert len(starts) >= 3
    t = np.array([r[0] for r in loop.rows])
    four = np.array([r[1] == int(Mode.HOLD) and r[4] == 4 for r in loop.rows])
    waits = set()
    for s in starts:
        i = int(np.flatnonzero(np.isclose(t, s, rtol=0, atol=1e-9))[0])  # the start tick (GAIT on its row)
        j = i - 1
        while j > 0 and four[j - 1]:
            j -= 1
        waits.add(round((t[i] - t[j]) / dt, 6))
    assert waits == {round(loop.ctrl.config.quality.min_hold_time / dt, 6)}, waits


def test_min_duration_must_be_positive():
    with pytest.raises(ConfigError, match="min_duration"):
        config_from_dict({"gait": {"min_duration": 0.0}})


def test_a_gait_whose_lp_fails_on_its_first_tick_reports_its_start():
    """lp_fail_abort_ticks = 1 aborts a gait on its first failed LP, but not on its start
    tick: every counted gait has its 'start' event, which the run's gait_count counts."""
    cfg = config_from_dict({"solver": "exact", "fault": {"lp_fail_abort_ticks": 1}})
    ctrl, events = _run_with_failing_lp(cfg, 4.0, 4.6)
    failed = [e for t, e in events if 4.0 <= t < 4.6]
    assert "start" in failed and "abort" in failed, events  # a gait started and was aborted in the window
    starts = sum(e == "start" for _, e in events)
    assert starts == ctrl.counters["gaits"], (events, ctrl.counters["gaits"])


def test_a_gait_does_not_end_on_a_tick_whose_lp_failed():
    """The fallback q̇_des of a failed LP (the previous command clipped) is no optimum: its
    rate is not compared with δ. With the previous command zeroed its rate is 0 < δ, and
    the gait still runs on that tick (and the next, whose LP solves)."""
    cfg = config_from_dict({"solver": "exact", "fault": {"lp_fail_abort_ticks": 5}})
    loop = Loop(config=cfg)
    ctrl = loop.ctrl
    failing = _failing_lp(ctrl)
    tested = 0
    while loop.obs.t < 6.0 and tested < 3:
        old = (ctrl.mode == Mode.GAIT and ctrl.breaking >= 0
               and loop.obs.t - ctrl.gait_since >= cfg.gait.min_duration + 0.01)
        if old:
            failing["on"] = True
            ctrl.qdot_des_prev = np.zeros(3)
        cmd, diag = ctrl.step(loop.obs)
        if old:
            assert diag.faults & FAULT_BITS["lp_fail"] and diag.qdot_rate == 0.0
            assert diag.gait_event == "" and ctrl.mode == Mode.GAIT, (loop.obs.t, diag.gait_event)
            tested += 1
            failing["on"] = False
        loop.obs = loop.plant.step(cmd)
        if old:  # the next tick: its LP solves, the gait goes on unless that rate ends it
            cmd, diag = ctrl.step(loop.obs)
            assert not diag.faults & FAULT_BITS["lp_fail"]
            loop.obs = loop.plant.step(cmd)
    assert tested == 3


def _starts_with_failing_lp(monkeypatch, abort_retry_after: float) -> list[dict]:
    """Gaits with the LP failing from 4.0 to 5.5 s (each aborted after two failed ticks)
    and a breaking-finger choice that always prefers finger 1 unless it is excluded:
    the gait log of a 6 s run."""
    orig = quality.select_breaking_finger

    def prefer_1(*args, exclude=(), **kwargs):
        return 1 if 1 not in exclude else orig(*args, exclude=exclude, **kwargs)

    monkeypatch.setattr(quality, "select_breaking_finger", prefer_1)
    cfg = config_from_dict({"solver": "exact", "fault": {"lp_fail_abort_ticks": 2},
                            "gait": {"abort_retry_after": abort_retry_after}})
    ctrl, _ = _run_with_failing_lp(cfg, 4.0, 5.5)
    return ctrl.gait_log


def test_an_aborted_finger_does_not_start_again_for_abort_retry_after(monkeypatch):
    """GaitConfig.abort_retry_after: after its gait is aborted a finger may not start one
    for that long (another finger gaits); with 0 the same start is made again and again."""
    log = _starts_with_failing_lp(monkeypatch, 0.0)
    aborted = [g for g in log if g["kind"] == "abort"]
    assert len(aborted) >= 3 and {g["finger"] for g in aborted} == {1}, log

    wait = 1.0
    log = _starts_with_failing_lp(monkeypatch, wait)
    aborted = [g for g in log if g["kind"] == "abort"]
    assert len(aborted) >= 3 and len({g["finger"] for g in aborted}) >= 3, log
    for a in aborted:
        again = [g["start"] for g in log if g["finger"] == a["finger"] and g["start"] > a["end"]]
        assert not again or min(again) >= a["end"] + wait - 1e-9, (a, log)


def test_abort_retry_after_must_not_be_negative():
    with pytest.raises(ConfigError, match="abort_retry_after"):
        config_from_dict({"gait": {"abort_retry_after": -0.1}})


def _run_with_failing_lp(cfg: ControllerConfig, t0: float, t1: float, until: float = 6.0):
    """A closed loop to ``until`` [s] whose gait LP reports ``max_iter`` from ``t0`` to
    ``t1`` [s]: the controller and its gait events (t [s], event)."""
    loop = Loop(config=cfg)
    ctrl = loop.ctrl
    failing = _failing_lp(ctrl)
    events = []
    while loop.obs.t < until:
        failing["on"] = t0 <= loop.obs.t < t1
        cmd, diag = ctrl.step(loop.obs)
        if diag.gait_event:
            events.append((loop.obs.t, diag.gait_event))
        loop.obs = loop.plant.step(cmd)
    return ctrl, events


def _failing_lp(ctrl) -> dict:
    """Make ``ctrl``'s gait LP report ``max_iter`` while the returned switch's ``"on"`` is
    true (instance attribute: this controller only)."""
    solve = ctrl.lp_solver.solve
    failing = {"on": False}

    def lp(problem):
        sol = solve(problem)
        return Solution(None, "max_iter", sol.solver) if failing["on"] else sol

    ctrl.lp_solver.solve = lp
    return failing


def test_the_converged_start_check_solves_on_start_ticks_only_and_leaves_the_run_as_it_was():
    """GaitConfig.start_check_forces = "converged" solves its force QP (eq. 12 without
    α2) with a solver object of its own, once per gait start: where it takes back no
    start (the nominal cylinder, 6 s), every command is the same bit for bit as with
    "first_tick" (the controller's warm-started solver sees the same sequence)."""
    loops = {}
    calls = []
    for mode in ("first_tick", "converged"):
        cfg = config_from_dict({"solver": "piqp", "gait": {"start_check_forces": mode}})
        loop = Loop(config=cfg)
        if mode == "converged":
            check = loop.ctrl._check_qp_solver
            assert check is not None and check is not loop.ctrl.qp_solver
            solve = check.solve

            def counted(problem, solve=solve, loop=loop):
                calls.append(loop.obs.t)
                return solve(problem)

            check.solve = counted
        else:
            assert loop.ctrl._check_qp_solver is None
        loop.run(6.0)
        loops[mode] = loop
    a, b = loops["first_tick"], loops["converged"]
    starts = [t for t, e in b.events if e == "start"]
    assert len(starts) >= 1 and b.ctrl.counters["gait_deferrals"] == 0
    assert calls == starts
    np.testing.assert_array_equal(np.array(a.taus), np.array(b.taus))


def test_a_start_whose_converged_forces_overload_the_holders_is_taken_back():
    """The converged check decides: with every converged force set judged overloaded (and
    every start tick's passing, as it does on the nominal cylinder), no gait starts in 6 s
    and each start is taken back on the tick its check ran (fault bit ``gait_deferred``)."""
    cfg = config_from_dict({"solver": "piqp", "gait": {"start_check_forces": "converged"}})
    loop = Loop(config=cfg)
    ctrl = loop.ctrl
    checked, judged = [], []
    solve, overloaded = ctrl._check_qp_solver.solve, ctrl._holders_overloaded

    def counted(problem):
        checked.append(loop.obs.t)
        return solve(problem)

    def judge(kin, c, forces):
        converged = len(checked) > len(judged)  # the call right after a check solve
        if converged:
            judged.append(loop.obs.t)
        return converged or overloaded(kin, c, forces)

    ctrl._check_qp_solver.solve, ctrl._holders_overloaded = counted, judge
    deferred = []
    loop.run(6.0)
    for t, _mode, _z, faults, *_ in loop.rows:
        if faults & FAULT_BITS["gait_deferred"]:
            deferred.append(t)
    assert len(checked) >= 2 and judged == checked and deferred == checked
    assert ctrl.counters["gaits"] == 0 and ctrl.counters["gait_deferrals"] == len(checked)
    assert not [e for _, e in loop.events if e == "start"]
    assert min(np.diff(checked)) > 0  # one check per tick at most


def test_start_check_forces_must_be_a_known_choice():
    with pytest.raises(ConfigError, match="start_check_forces"):
        config_from_dict({"gait": {"start_check_forces": "fixed"}})
