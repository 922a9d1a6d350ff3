"""Diagnostics.to_vector: every field at its DIAG_FIELDS offset."""

from __future__ import annotations

import numpy as np

from stack.controller import DIAG_FIELDS, DIAG_SIZE, GAIT_EVENTS, DesiredMotion, Diagnostics, Mode


def _fields(v: np.ndarray) -> dict[str, np.ndarray]:
    out, i = {}, 0
    for name, n in DIAG_FIELDS:
        out[name] = v[i:i + n]
        i += n
    return out


def _distinct(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(1.0, 2.0, n)


def test_every_field_lands_at_its_offset():
    rng = np.random.default_rng(7)
    pos, yaw = _distinct(rng, 3), 0.37
    d = Diagnostics(
        mode=Mode.GAIT, breaking=2, Q=0.11, Q_o=0.12, Q_h=-0.13, qdot_rate=0.14,
        qdot_des=_distinct(rng, 3), lp_status="solved", qp_status="max_iter", lp_repaired=True,
        pose_error=_distinct(rng, 6), forces=_distinct(rng, 12), in_contact=np.array([1, 0, 1, 1], bool),
        desired=DesiredMotion(pos, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), yaw),
        times={"kinematics": 1e-4, "quality": 2e-5, "lp": 3e-5, "qp": 4e-5, "total": 5e-4, "cpu": 4.5e-4},
        gait_event="abort", faults=5,
    )
    v = d.to_vector()
    assert v.shape == (DIAG_SIZE,) and v.dtype == np.float64
    f = _fields(v)
    scalars = {"mode": Mode.GAIT, "breaking": 2, "Q": 0.11, "Q_o": 0.12, "Q_h": -0.13, "qdot_rate": 0.14,
               "lp_ok": 1.0, "qp_ok": 0.0, "lp_repaired": 1.0, "gait_event": GAIT_EVENTS["abort"],
               "manipulating": 1.0, "des_yaw": yaw, "t_kinematics": 1e-4, "t_quality": 2e-5, "t_lp": 3e-5,
               "t_qp": 4e-5, "tick_s": 5e-4, "tick_cpu_s": 4.5e-4, "faults": 5.0}
    for name, value in scalars.items():
        assert f[name][0] == value, name
    np.testing.assert_array_equal(f["qdot_des"], d.qdot_des)
    np.testing.assert_array_equal(f["pose_error"], d.pose_error)
    np.testing.assert_array_equal(f["des_pos"], pos)
    np.testing.assert_array_equal(f["forces"], d.forces)
    np.testing.assert_array_equal(f["in_contact"], [1.0, 0.0, 1.0, 1.0])


def test_before_manipulation_the_desired_pose_is_nan_and_missing_times_are_zero():
    f = _fields(Diagnostics().to_vector())
    assert np.isnan(f["des_pos"]).all() and np.isnan(f["des_yaw"]).all()
    assert f["manipulating"][0] == 0.0 and f["mode"][0] == Mode.APPROACH and f["breaking"][0] == -1
    for name in ("t_kinematics", "t_quality", "t_lp", "t_qp", "tick_s", "tick_cpu_s"):
        assert f[name][0] == 0.0, name


def test_infinities_are_reported_as_nan():
    f = _fields(Diagnostics(Q=-np.inf, Q_h=np.inf, Q_o=1.0).to_vector())
    assert np.isnan(f["Q"][0]) and np.isnan(f["Q_h"][0]) and f["Q_o"][0] == 1.0
