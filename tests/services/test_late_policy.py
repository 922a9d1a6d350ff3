"""Realtime late-command policy: fresh, held for a bounded number of ticks, then safe hold."""

import numpy as np
import pytest

from services.late_policy import _GAIT_EVENT, LatePolicy
from stack.controller import DIAG_SIZE, GAIT_EVENTS


def diag(event: str = "") -> np.ndarray:
    d = np.zeros(DIAG_SIZE)
    d[_GAIT_EVENT] = GAIT_EVENTS[event]
    return d


def test_held_then_safe_hold_then_fresh():
    p = LatePolicy(max_held_ticks=2, damping=0.1)
    tau = np.linspace(-0.3, 0.3, 12)
    qdot = np.full(12, 2.0)
    with pytest.raises(RuntimeError):
        p.late(0, qdot)
    assert p.fresh(tau, diag(), 10).state == "fresh"
    states = [p.late(k, qdot) for k in range(11, 15)]  # the controller stopped answering
    assert [a.state for a in states] == ["held", "held", "safe", "safe"]
    np.testing.assert_array_equal(states[0].tau, tau)
    np.testing.assert_allclose(states[2].tau, tau - 0.1 * qdot)
    assert (p.late_ticks, p.held_ticks, p.safe_hold_ticks, p.max_streak, p.max_age) == (4, 2, 2, 4, 4)
    a = p.fresh(-tau, diag(), 15)
    assert a.state == "fresh" and p.streak == 0
    np.testing.assert_array_equal(a.tau, -tau)
    assert p.late(16, qdot).state == "held"  # the previous command again


def test_answers_just_too_late_are_a_one_tick_delay_not_a_safe_hold():
    p = LatePolicy(max_held_ticks=2)
    p.fresh(np.zeros(12), diag(), 0)
    for k in range(1, 50):
        p.remember(np.full(12, k - 1.0), diag(), k - 1)  # the command of k-1 arrives during tick k
        a = p.late(k, np.zeros(12))
        assert a.state == "held" and a.tau[0] == k - 1
    assert p.max_streak == 49 and p.max_age == 1 and p.safe_hold_ticks == 0


def test_late_arrival_becomes_the_previous_command():
    p = LatePolicy(max_held_ticks=5)
    p.fresh(np.zeros(12), diag(), 0)
    p.remember(np.ones(12), diag(), 1)  # the command of tick 1 arrived after its deadline
    np.testing.assert_array_equal(p.late(2, np.zeros(12)).tau, np.ones(12))


def test_gait_events_are_recorded_once_and_never_lost():
    p = LatePolicy()
    assert p.fresh(np.zeros(12), diag("start"), 0).diag[_GAIT_EVENT] == GAIT_EVENTS["start"]
    assert p.late(1, np.zeros(12)).diag[_GAIT_EVENT] == 0  # repeated command: no second gait start
    p.remember(np.zeros(12), diag("end"), 1)  # arrived late, superseded before being applied
    a = p.fresh(np.zeros(12), diag(), 2)
    assert a.diag[_GAIT_EVENT] == GAIT_EVENTS["end"]


def test_rejects_bad_settings():
    with pytest.raises(ValueError):
        LatePolicy(max_held_ticks=-1)
    with pytest.raises(ValueError):
        LatePolicy(damping=float("nan"))
