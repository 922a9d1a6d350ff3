"""Realtime late-command policy: fresh, held for a bounded number of ticks, then a safe hold
(position hold) that is released after ``hold_time``; never a non-finite torque."""

import numpy as np
import pytest

from services.late_policy import _GAIT_EVENT, STATES, LatePolicy
from stack.controller import DIAG_SIZE, GAIT_EVENTS


def diag(event: str = "") -> np.ndarray:
    d = np.zeros(DIAG_SIZE)
    d[_GAIT_EVENT] = GAIT_EVENTS[event]
    return d


Q = np.linspace(-0.5, 1.0, 12)  # joint angles [rad]
ZERO = np.zeros(12)


def test_held_then_safe_hold_then_fresh():
    p = LatePolicy(max_held_ticks=2, damping=0.1, stiffness=10.0)
    tau = np.linspace(-0.3, 0.3, 12)
    qdot = np.full(12, 2.0)
    with pytest.raises(RuntimeError):
        p.late(0, Q, qdot)
    assert p.fresh(tau, diag(), 10, qdot).state == "fresh"
    # the controller stopped answering; the fingers move on a little
    qs = [Q + 0.01 * i for i in range(4)]
    states = [p.late(k, q, qdot) for k, q in zip(range(11, 15), qs)]
    assert [a.state for a in states] == ["held", "held", "safe", "safe"]
    np.testing.assert_array_equal(states[0].tau, tau)
    # position hold about the joint angles of the first safe-hold tick (tick 13: qs[2])
    np.testing.assert_allclose(states[2].tau, tau - 0.1 * qdot)
    np.testing.assert_allclose(states[3].tau, tau + 10.0 * (qs[2] - qs[3]) - 0.1 * qdot)
    np.testing.assert_array_equal(p.q_hold, qs[2])
    assert (p.late_ticks, p.held_ticks, p.safe_hold_ticks, p.max_streak, p.max_age) == (4, 2, 2, 4, 4)
    assert (p.safe_hold_episodes, p.release_ticks, p.nonfinite_ticks) == (1, 0, 0)
    a = p.fresh(-tau, diag(), 15, qdot)
    assert a.state == "fresh" and p.streak == 0 and not p.in_safe_hold
    np.testing.assert_array_equal(a.tau, -tau)
    assert p.late(16, Q, qdot).state == "held"  # the previous command again


def test_a_new_safe_hold_holds_where_the_fingers_are_then():
    p = LatePolicy(max_held_ticks=0, stiffness=5.0, damping=0.0)
    p.fresh(ZERO, diag(), 0, ZERO)
    p.late(1, Q, ZERO)  # episode 1 about Q
    p.fresh(ZERO, diag(), 2, ZERO)
    p.late(3, Q + 0.2, ZERO)  # episode 2 about Q + 0.2
    a = p.late(4, Q, ZERO)
    np.testing.assert_allclose(a.tau, 5.0 * 0.2)
    assert p.safe_hold_episodes == 2


def test_safe_hold_is_released_after_hold_time():
    dt = 0.002
    p = LatePolicy(max_held_ticks=0, damping=0.05, stiffness=10.0, hold_time=0.1, release_time=0.04, control_dt=dt)
    tau = np.full(12, 0.2)
    qdot = np.full(12, 0.5)
    p.fresh(tau, diag(), 0, qdot)
    q_hold = Q
    q = Q - 0.01  # the fingers were pushed open by 10 mrad
    hold = tau + 10.0 * (q_hold - q)
    p.late(1, q_hold, qdot)  # first safe-hold tick: q_hold = Q
    out = {k: p.late(k, q, qdot) for k in range(2, 120)}
    elapsed = {k: (k - 1) * dt for k in out}
    for k, a in out.items():
        s = min(max((elapsed[k] - 0.1) / 0.04, 0.0), 1.0)
        np.testing.assert_allclose(a.tau, (1 - s) * hold - 0.05 * qdot, err_msg=f"tick {k}")
        assert a.state == ("safe" if s == 0 else "release" if s < 1 else "released"), (k, s, a.state)
    assert out[119].state == "released"
    np.testing.assert_allclose(out[119].tau, -0.05 * qdot)  # damping only
    # halfway through the ramp: half the hold torques
    np.testing.assert_allclose(out[61].tau, 0.5 * hold - 0.05 * qdot)  # (61 - 1)·dt = hold_time + release_time/2
    assert p.release_ticks == sum(a.state in ("release", "released") for a in out.values()) > 0
    assert p.safe_hold_ticks == 119 and p.safe_hold_episodes == 1
    # a command ends it; a later safe hold starts a new episode with a fresh hold_time
    assert p.fresh(tau, diag(), 120, qdot).state == "fresh"
    assert p.late(121, q, qdot).state == "safe" and p.safe_hold_episodes == 2


def test_never_applies_a_non_finite_torque():
    p = LatePolicy(max_held_ticks=1, damping=0.1)
    qdot = np.full(12, 1.0)
    bad = np.zeros(12)
    bad[3] = np.nan
    a = p.fresh(bad, diag(), 0, qdot)  # a non-finite command: damping only
    assert a.nonfinite and a.state == "fresh"
    np.testing.assert_allclose(a.tau, -0.1 * qdot)
    p.fresh(np.ones(12), diag(), 1, qdot)
    p.late(3, Q, qdot)  # first safe-hold tick
    q_nan = Q.copy()
    q_nan[0] = np.inf  # a broken joint reading
    qdot_nan = qdot.copy()
    qdot_nan[5] = np.nan
    a = p.late(4, q_nan, qdot_nan)
    assert a.nonfinite and a.state == "safe"
    expected = -0.1 * qdot_nan
    expected[5] = 0.0  # non-finite velocity taken as 0
    np.testing.assert_array_equal(a.tau, expected)
    assert np.isfinite(a.tau).all() and p.nonfinite_ticks == 2
    a = p.late(5, Q, qdot)  # readings fine again: the position hold
    assert not a.nonfinite and np.isfinite(a.tau).all() and p.nonfinite_ticks == 2
    assert STATES[a.state] == 2


def test_answers_just_too_late_are_a_one_tick_delay_not_a_safe_hold():
    p = LatePolicy(max_held_ticks=2)
    p.fresh(np.zeros(12), diag(), 0, ZERO)
    for k in range(1, 50):
        p.remember(np.full(12, k - 1.0), diag(), k - 1)  # the command of k-1 arrives during tick k
        a = p.late(k, Q, ZERO)
        assert a.state == "held" and a.tau[0] == k - 1
    assert p.max_streak == 49 and p.max_age == 1 and p.safe_hold_ticks == 0


def test_late_arrival_becomes_the_previous_command():
    p = LatePolicy(max_held_ticks=5)
    p.fresh(np.zeros(12), diag(), 0, ZERO)
    p.remember(np.ones(12), diag(), 1)  # the command of tick 1 arrived after its deadline
    np.testing.assert_array_equal(p.late(2, Q, ZERO).tau, np.ones(12))


def test_a_late_command_young_enough_ends_the_safe_hold():
    p = LatePolicy(max_held_ticks=2)
    p.fresh(np.zeros(12), diag(), 0, ZERO)
    assert p.late(3, Q, ZERO).state == "safe"
    p.remember(np.ones(12), diag(), 2)  # the command of tick 2 arrives during tick 4
    a = p.late(4, Q, ZERO)
    assert a.state == "held" and not p.in_safe_hold
    np.testing.assert_array_equal(a.tau, np.ones(12))


def test_gait_events_are_recorded_once_and_never_lost():
    p = LatePolicy()
    assert p.fresh(np.zeros(12), diag("start"), 0, ZERO).diag[_GAIT_EVENT] == GAIT_EVENTS["start"]
    assert p.late(1, Q, ZERO).diag[_GAIT_EVENT] == 0  # repeated command: no second gait start
    p.remember(np.zeros(12), diag("end"), 1)  # arrived late, superseded before being applied
    a = p.fresh(np.zeros(12), diag(), 2, ZERO)
    assert a.diag[_GAIT_EVENT] == GAIT_EVENTS["end"]


def test_rejects_bad_settings():
    with pytest.raises(ValueError):
        LatePolicy(max_held_ticks=-1)
    with pytest.raises(ValueError):
        LatePolicy(damping=float("nan"))
    with pytest.raises(ValueError):
        LatePolicy(stiffness=-1.0)
    for bad in (0.0, float("inf")):
        with pytest.raises(ValueError):
            LatePolicy(hold_time=bad)
        with pytest.raises(ValueError):
            LatePolicy(release_time=bad)
