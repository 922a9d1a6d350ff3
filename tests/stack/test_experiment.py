"""Summary figures of :mod:`stack.experiment` computed from synthetic series, where the
expected value is known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from stack.config import ConfigError
from stack.controller import GAIT_EVENTS
from stack.experiment import (RECOVERED_ORIENTATION_RAD, RECOVERED_POSITION_M, ExperimentSpec, _gaits,
                              breaking_finger_gains, direction_label, plant_config, push_recovery)
from stack.model import HandModel


def _series(n: int = 12) -> tuple[dict, np.ndarray, np.ndarray]:
    model = HandModel(plant_config(ExperimentSpec()).urdf)
    lo, hi = model.q_min.reshape(4, 3), model.q_max.reshape(4, 3)
    mid = 0.5 * (lo + hi)
    q = np.repeat(mid[None], n, axis=0)  # (n, 4, 3), every joint at mid-range
    s = {"q": q.reshape(n, 12), "breaking": np.full(n, -1), "Q_o": np.full(n, 1e-3),
         "gait_event": np.zeros(n, int)}
    return s, lo, hi


def _own_term(q_finger, lo, hi):
    r = (q_finger - 0.5 * (lo + hi)) / (hi - lo)
    return -0.5 * float(r @ r)


def test_breaking_finger_gains_by_construction():
    s, lo, hi = _series()
    q = s["q"].reshape(-1, 4, 3)
    spec = ExperimentSpec()
    w1, w2 = spec.controller.quality.w1, spec.controller.quality.w2
    # gait 1 (ticks 1..4, finger 2): from a quarter of its range off mid-range back to mid,
    # while Q_o drops by 1e-5 and a holder (finger 0) moves away from mid-range
    q[1, 2] += 0.25 * (hi[2] - lo[2])
    q[4, 0] += 0.3 * (hi[0] - lo[0])
    s["breaking"][2:5] = 2
    s["gait_event"][1], s["gait_event"][4] = GAIT_EVENTS["start"], GAIT_EVENTS["end"]
    s["Q_o"][4] = 1e-3 - 1e-5
    # gait 2 (ticks 6..8, finger 1): leaves mid-range, Q_o rises by 2e-4
    q[8, 1, 0] += 0.1 * (hi[1, 0] - lo[1, 0])
    s["breaking"][7:9] = 1
    s["gait_event"][6], s["gait_event"][8] = GAIT_EVENTS["start"], GAIT_EVENTS["end"]
    s["Q_o"][8] = 1e-3 + 2e-4
    # gait 3 aborted: not counted
    s["breaking"][10:11] = 3
    s["gait_event"][9], s["gait_event"][10] = GAIT_EVENTS["start"], GAIT_EVENTS["abort"]
    g = breaking_finger_gains(spec, s, _gaits(s))
    d1 = 0.0 - _own_term(q[1, 2], lo[2], hi[2])
    d2 = _own_term(q[8, 1], lo[1], hi[1]) - 0.0
    assert d1 > 0 > d2
    np.testing.assert_allclose(g.manipulability, [d1, d2], rtol=1e-12)
    # the holder's move in gait 1 (which the whole-hand Q_h would include) is left out
    np.testing.assert_allclose(g.quality, [w1 * -1e-5 + w2 * d1, w1 * 2e-4 + w2 * d2], rtol=1e-12)


def test_breaking_finger_gains_without_gaits_are_empty():
    s, _, _ = _series()
    g = breaking_finger_gains(ExperimentSpec(), s, _gaits(s))
    assert g.manipulability.shape == (0,) and g.quality.shape == (0,)


def _push_series():
    """10 s at 100 Hz: errors 2 mm / 5 mrad, a push 3-4 s raising the position error to
    20 mm at 4.2 s, back under 5 mm from 5.5 s on except one blip to 6 mm at 6.0 s."""
    t = np.arange(1000) * 0.01
    pos = np.full(t.size, 0.002)
    ori = np.full(t.size, 0.005)
    peak = (t >= 3.0) & (t < 5.5)
    pos[peak] = 0.02 - 0.012 * np.abs(t[peak] - 4.2)
    pos[np.isclose(t, 6.0)] = 0.006
    ori[np.isclose(t, 4.5)] = 0.03
    return t, pos, ori


def test_push_recovery_by_construction():
    t, pos, ori = _push_series()
    r = push_recovery(t, pos, ori, start=3.0, duration=1.0)
    assert r["push_s"] == [3.0, 4.0]
    assert r["max_position_error_m"] == 0.02  # at 4.2 s
    assert r["max_orientation_error_rad"] == 0.03
    assert r["recovered"]
    # the last tick outside is the blip at 6.0 s: recovered from 6.01 s, 2.01 s after the push
    np.testing.assert_allclose(r["recovery_s"], 2.01, atol=1e-9)
    # within from 5.45 s (pos = 5 mm exactly) but only for 0.55 s before the blip: the first
    # recovery lasting RECOVERED_HOLD_S (1 s) is the same, and there is no later excursion
    np.testing.assert_allclose(r["first_recovery_s"], 2.01, atol=1e-9)
    assert r["excursion_s"] is None
    assert RECOVERED_POSITION_M == 0.005 and RECOVERED_ORIENTATION_RAD == 0.02


def test_push_recovery_with_a_later_excursion():
    t, pos, ori = _push_series()
    ori[(t >= 8.0) & (t < 8.5)] = 0.05  # an excursion 4 s after the push
    r = push_recovery(t, pos, ori, start=3.0, duration=1.0)
    np.testing.assert_allclose(r["first_recovery_s"], 2.01, atol=1e-9)  # 6.01 s: inside until 8.0 s
    np.testing.assert_allclose(r["excursion_s"], 8.0, atol=1e-9)
    np.testing.assert_allclose(r["recovery_s"], 4.5, atol=1e-9)  # for good from 8.5 s
    ori[t >= 8.0] = 0.05  # ... that lasts to the end: first recovery, no recovery for good
    r = push_recovery(t, pos, ori, start=3.0, duration=1.0)
    assert not r["recovered"] and r["recovery_s"] is None
    np.testing.assert_allclose(r["first_recovery_s"], 2.01, atol=1e-9)
    np.testing.assert_allclose(r["excursion_s"], 8.0, atol=1e-9)


def test_push_recovery_never_outside_and_not_recovered():
    t, pos, ori = _push_series()
    calm = push_recovery(t, np.full(t.size, 0.001), np.full(t.size, 0.001), start=3.0, duration=1.0)
    assert calm["recovered"] and calm["recovery_s"] == 0.0
    assert calm["first_recovery_s"] == 0.0 and calm["excursion_s"] is None
    pos[-1] = 0.01  # outside at the last tick: not recovered
    r = push_recovery(t, pos, ori, start=3.0, duration=1.0)
    assert not r["recovered"] and r["recovery_s"] is None
    assert r["first_recovery_s"] is not None  # it was back for more than 1 s before that
    # a push lasting past the end of the run has no recovery either
    late = push_recovery(t, np.full(t.size, 0.001), np.full(t.size, 0.001), start=9.5, duration=1.0)
    assert not late["recovered"] and late["max_position_error_m"] == 0.001


def test_push_direction_reaches_the_plant_normalised():
    spec = ExperimentSpec(disturbance_n=2.0, disturbance_direction=(0.0, 3.0, -4.0))
    assert plant_config(spec).disturbance.force == pytest.approx((0.0, 1.2, -1.6), abs=1e-15)
    # the default is the former push along +x, exactly
    assert plant_config(ExperimentSpec(disturbance_n=2.0)).disturbance.force == (2.0, 0.0, 0.0)


@pytest.mark.parametrize("direction, message", [
    ((0.0, 0.0, 0.0), "non-zero vector"),
    ((float("nan"), 1.0, 0.0), "disturbance_direction"),
    ((1.0, 0.0), "must have 3 entries"),
])
def test_bad_push_direction_is_refused(direction, message):
    with pytest.raises(ConfigError, match=message):
        ExperimentSpec(disturbance_n=1.0, disturbance_direction=direction)


def test_direction_label():
    assert direction_label(None) == "+x"
    assert direction_label([0.0, -2.0, 0.0]) == "-y"
    assert direction_label((0.0, 0.0, 0.5)) == "+z"
    assert direction_label((1.0, 1.0, 0.0)) == "(0.71, 0.71, 0)"
    with pytest.raises(ValueError, match="non-zero 3-vector"):
        direction_label((0.0, 0.0, 0.0))


def test_sliding_contact_by_construction():
    from stack.controller import Mode
    from stack.experiment import sliding_contact

    g, h = int(Mode.GAIT), int(Mode.HOLD)
    # ticks:         0  1  2  3  4  5  6  7  8  9 10
    mode = np.array([h, g, g, g, g, g, h, g, g, g, h])
    breaking = np.array([-1, 2, 2, 2, 2, 2, -1, 0, 0, 1, -1])
    force = np.ones((11, 4))
    force[[2, 3, 5], 2] = 0.0  # finger 2 off for 2 ticks, touches, off for 1 (end of its gait)
    force[[8, 9], 0] = 0.0  # finger 0 off at tick 8; tick 9 is finger 1's gait (finger 1 touches)
    force[0, 2] = force[6, 2] = 0.0  # not gait ticks: not counted
    out = sliding_contact(mode, breaking, force, 0.002)
    assert out["contact_fraction"] == pytest.approx(4 / 8)
    assert out["separations"] == 3
    assert out["separation_s_p50"] == pytest.approx(0.002)
    assert out["separation_s_max"] == pytest.approx(0.004)
    # a gap across two consecutive gaits of different fingers counts once in each
    force[9, 1] = 0.0
    assert sliding_contact(mode, breaking, force, 0.002)["separations"] == 4
    none = sliding_contact(np.full(5, h), np.full(5, -1), np.ones((5, 4)), 0.002)
    assert none["separations"] == 0 and np.isnan(none["contact_fraction"]) and none["separation_s_p50"] is None
