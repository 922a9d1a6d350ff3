"""Tests of stack.planner (paper Sec. 4.2: LP (8), controller (9), termination)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from stack import planner as pl
from stack.solvers.problems import LinearProgram

SEED = 20170710
N_RANDOM = 200
SIGMA = 0.002  # [rad/s] (Sec. 6.2)
QDOT_MIN, QDOT_MAX = -1.0, 1.0  # [rad/s] (Sec. 6.2)
FEAS_TOL = 1e-7  # [rad/s] solution violation (HiGHS default primal feasibility tolerance)
EXACT_TOL = 1e-15


def solve(lp: LinearProgram) -> np.ndarray:
    """Solve with scipy's HiGHS as an independent check that the LP is well posed."""
    res = linprog(lp.c, A_eq=lp.a_eq[None, :], b_eq=[lp.b_eq],
                  bounds=list(zip(lp.lb, lp.ub)), method="highs")
    assert res.status == 0, res.message
    return res.x


def test_lp_box_and_equality():
    c = np.array([0.3, -0.1, 0.2])
    a = np.array([2.0, 1.0, 0.0])
    prev = np.array([0.1, -0.2, 0.999])  # aᵀprev = 0: on the plane
    g = pl.build_gait_lp(c, a, prev, QDOT_MIN, QDOT_MAX, SIGMA)
    assert not g.repaired and g.repair_stage == pl.REPAIR_NONE
    np.testing.assert_array_equal(g.lp.c, -c)
    np.testing.assert_array_equal(g.lp.a_eq, a)
    assert g.lp.b_eq == 0.0
    np.testing.assert_allclose(g.lp.lb, [0.1 - SIGMA, -0.2 - SIGMA, 0.999 - SIGMA], atol=EXACT_TOL)
    np.testing.assert_allclose(g.lp.ub, [0.1 + SIGMA, -0.2 + SIGMA, 1.0], atol=EXACT_TOL)
    assert g.lp.is_feasible()
    x = solve(g.lp)
    assert g.lp.violation(x) <= FEAS_TOL


def test_lp_per_joint_bounds():
    g = pl.build_gait_lp(np.ones(3), [0.0, 0.0, 1.0], [0.0, 0.5, 0.0], [-1, -0.4, -2], [1, 0.4, 2],
                         0.1)
    np.testing.assert_allclose(g.lp.lb, [-0.1, 0.4, -0.1])
    np.testing.assert_allclose(g.lp.ub, [0.1, 0.4, 0.1])
    assert not g.repaired


def test_lp_zero_normal_row_has_no_equality():
    g = pl.build_gait_lp([1.0, 2.0, 3.0], np.zeros(3), [0.5, 0.5, 0.5], QDOT_MIN, QDOT_MAX, SIGMA)
    assert not g.repaired
    np.testing.assert_array_equal(g.lp.a_eq, np.zeros(3))
    assert g.lp.b_eq == 0.0
    x = solve(g.lp)
    np.testing.assert_allclose(x, 0.5 + SIGMA, atol=FEAS_TOL)


def test_repair_recentres_on_projection():
    a = np.array([1.0, 0.0, 0.0])
    prev = np.array([0.5, 0.1, 0.0])  # σ-box around prev misses the plane x0 = 0
    naive = LinearProgram(np.zeros(3), a, 0.0, prev - SIGMA, prev + SIGMA)
    assert not naive.is_feasible()
    g = pl.build_gait_lp([1.0, 1.0, 1.0], a, prev, QDOT_MIN, QDOT_MAX, SIGMA)
    assert g.repaired and g.repair_stage == pl.REPAIR_RECENTRED
    np.testing.assert_allclose(g.lp.lb, [-SIGMA, 0.1 - SIGMA, -SIGMA], atol=EXACT_TOL)
    np.testing.assert_allclose(g.lp.ub, [SIGMA, 0.1 + SIGMA, SIGMA], atol=EXACT_TOL)
    assert g.lp.is_feasible()
    assert g.lp.violation(solve(g.lp)) <= FEAS_TOL


def test_repair_falls_back_to_velocity_box():
    a = np.array([1.0, 1.0, 1.0])
    prev = np.array([1.0, -1.0, 1.0])  # projection (2/3, −4/3, 2/3) is clipped off the plane
    g = pl.build_gait_lp([0.2, -0.5, 1.0], a, prev, QDOT_MIN, QDOT_MAX, SIGMA)
    assert g.repaired and g.repair_stage == pl.REPAIR_VELOCITY_BOX
    np.testing.assert_array_equal(g.lp.lb, [QDOT_MIN] * 3)
    np.testing.assert_array_equal(g.lp.ub, [QDOT_MAX] * 3)
    assert g.lp.is_feasible()
    assert g.lp.violation(solve(g.lp)) <= FEAS_TOL


def test_repair_when_previous_velocity_is_outside_bounds():
    # lb = max(qdot_min, prev − σ) > ub = qdot_max: the σ-box is empty
    g = pl.build_gait_lp(np.ones(3), [0.0, 0.0, 1.0], [1.5, 0.0, 0.0], QDOT_MIN, QDOT_MAX, SIGMA)
    assert g.repaired and g.repair_stage == pl.REPAIR_RECENTRED
    np.testing.assert_allclose(g.lp.lb, [1.0 - SIGMA, -SIGMA, -SIGMA])
    np.testing.assert_allclose(g.lp.ub, [1.0, SIGMA, SIGMA])
    assert g.lp.is_feasible()


def test_random_lps_always_feasible_and_unrepaired_box_is_eq8():
    rng = np.random.default_rng(SEED)
    stages = {pl.REPAIR_NONE: 0, pl.REPAIR_RECENTRED: 0, pl.REPAIR_VELOCITY_BOX: 0}
    for _ in range(N_RANDOM):
        c = rng.normal(size=3)
        a = rng.normal(size=3) * 0.05
        prev = rng.uniform(-1.05, 1.05, size=3)
        if rng.uniform() < 0.4:  # put prev near the plane so the plain LP occurs
            prev = np.clip(prev - a * (a @ prev) / (a @ a) + rng.normal(size=3) * SIGMA, -1, 1)
        sigma = rng.choice([SIGMA, 0.05])
        g = pl.build_gait_lp(c, a, prev, QDOT_MIN, QDOT_MAX, sigma)
        stages[g.repair_stage] += 1
        assert g.lp.is_feasible()
        assert g.lp.violation(solve(g.lp)) <= FEAS_TOL
        if not g.repaired:
            np.testing.assert_array_equal(g.lp.lb, np.maximum(QDOT_MIN, prev - sigma))
            np.testing.assert_array_equal(g.lp.ub, np.minimum(QDOT_MAX, prev + sigma))
    assert stages[pl.REPAIR_NONE] > 0 and stages[pl.REPAIR_RECENTRED] > 0, stages


def test_build_gait_lp_input_checks():
    ok = dict(c=np.ones(3), a=np.ones(3), qdot_prev=np.zeros(3), qdot_min=-1.0, qdot_max=1.0,
              sigma=SIGMA)
    with pytest.raises(ValueError, match="sigma"):
        pl.build_gait_lp(**{**ok, "sigma": -1.0})
    with pytest.raises(ValueError, match="qdot_min <= 0"):
        pl.build_gait_lp(**{**ok, "qdot_min": 0.1})
    with pytest.raises(ValueError, match="shape"):
        pl.build_gait_lp(**{**ok, "c": np.ones(4)})
    with pytest.raises(ValueError, match="finite"):
        pl.build_gait_lp(**{**ok, "qdot_prev": [0.0, np.inf, 0.0]})


def test_velocity_force_torque_presses_into_surface():
    n = np.array([0.0, 0.6, 0.8])  # outward normal
    J = np.eye(3)
    zeros = np.zeros(3)
    tau = pl.velocity_force_torque(zeros, zeros, J, n, 2.0, 0.5, np.zeros((3, 3)), np.eye(3))
    # force deficit 1.5 N → torque (= fingertip force for J = I) along −n
    np.testing.assert_allclose(tau, -1.5 * n, atol=EXACT_TOL)
    assert n @ (J @ tau) < 0.0
    # surplus backs off
    tau = pl.velocity_force_torque(zeros, zeros, J, n, 0.5, 2.0, np.zeros((3, 3)), np.eye(3))
    assert n @ (J @ tau) > 0.0
    # the normal is normalised
    tau2 = pl.velocity_force_torque(zeros, zeros, J, 3.0 * n, 0.5, 2.0, np.zeros((3, 3)), np.eye(3))
    np.testing.assert_allclose(tau2, tau, atol=EXACT_TOL)


def test_velocity_force_torque_general_case():
    rng = np.random.default_rng(SEED + 1)
    qd_des, qd_act = rng.normal(size=3), rng.normal(size=3)
    J = rng.normal(size=(3, 3)) * 0.05
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    Kv, Kf = np.diag([0.1, 0.1, 0.1]), np.diag([1.0, 2.0, 3.0])
    tau = pl.velocity_force_torque(qd_des, qd_act, J, n, 3.0, 1.0, Kv, Kf)
    expected = Kv @ (qd_des - qd_act) + Kf @ J.T @ (-n) * 2.0
    np.testing.assert_allclose(tau, expected, rtol=1e-13, atol=EXACT_TOL)
    with pytest.raises(ValueError):
        pl.velocity_force_torque(qd_des, qd_act, J, np.zeros(3), 3.0, 1.0, Kv, Kf)
    with pytest.raises(ValueError):
        pl.velocity_force_torque(qd_des, qd_act, J, n, [3.0], 1.0, Kv, Kf)


def test_should_terminate():
    assert pl.should_terminate(0.5e-5, 1e-5)
    assert pl.should_terminate(-1.0, 1e-5)
    assert not pl.should_terminate(2e-5, 1e-5)
    assert not pl.should_terminate(1e-5, 1e-5)
    with pytest.raises(ValueError):
        pl.should_terminate(np.nan, 1e-5)
    for delta in (0.0, -1e-5):
        with pytest.raises(ValueError, match="delta"):
            pl.should_terminate(-1.0, delta)


def test_clearance_term_acts_only_below_h_on():
    c = np.array([0.01, -0.004, 0.002])
    grad = np.array([0.3, -0.8, 0.5])
    leaning = pl.Clearance(-0.2, grad)
    assert pl.clearance_coefficients(c, pl.Clearance(0.1, grad), 0.1, 0.0) is c  # clear of the surface
    assert pl.clearance_coefficients(c, pl.Clearance(0.0, grad), 0.1, 0.0) is c  # at the threshold
    assert pl.clearance_coefficients(c, leaning, 0.0, 0.0) is c  # weight 0: the paper's objective
    np.testing.assert_allclose(pl.clearance_coefficients(c, leaning, 0.1, 0.0), c + 0.1 * 0.2 * grad, rtol=1e-15)
    np.testing.assert_allclose(pl.clearance_coefficients(c, leaning, 0.1, 0.3), c + 0.1 * 0.5 * grad, rtol=1e-15)


def test_the_clearance_term_turns_the_planned_motion_away_from_the_surface():
    """With the link leaning in, the LP's optimum raises h faster than eq. (7)'s alone, and
    still honours (8b)-(8d)."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        c = rng.normal(scale=0.012, size=3)
        a = rng.normal(scale=0.05, size=3)
        grad = rng.normal(size=3)
        prev = rng.uniform(-0.5, 0.5, 3)
        cl = pl.Clearance(-0.3, grad)
        plain = solve(pl.build_gait_lp(c, a, prev, QDOT_MIN, QDOT_MAX, SIGMA).lp)
        glp = pl.build_gait_lp(pl.clearance_coefficients(c, cl, 0.1, 0.0), a, prev, QDOT_MIN, QDOT_MAX, SIGMA)
        turned = solve(glp.lp)
        assert grad @ turned >= grad @ plain - 1e-9
        assert abs(a @ turned) <= FEAS_TOL and (turned >= glp.lp.lb - FEAS_TOL).all() and (turned <= glp.lp.ub + FEAS_TOL).all()


def test_distal_clearance_values_and_input_checks():
    rng = np.random.default_rng(4)
    for _ in range(20):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        axis, Jw, n = rng.normal(size=3), rng.normal(size=(3, 3)), rng.normal(size=3)
        cl = pl.distal_clearance(R, axis, Jw, n)
        d = R @ axis
        assert cl.h == pytest.approx(d @ n, rel=1e-14, abs=1e-15)
        np.testing.assert_allclose(cl.gradient, Jw.T @ np.cross(d, n), rtol=1e-13, atol=1e-15)
    good = (np.eye(3), np.array([0.0, 0.0, 1.0]), np.eye(3), np.array([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="tip_rotation"):
        pl.distal_clearance(np.eye(2), *good[1:])
    with pytest.raises(ValueError, match="distal_axis"):
        pl.distal_clearance(good[0], np.zeros(2), *good[2:])
    with pytest.raises(ValueError, match="angular_jacobian"):
        pl.distal_clearance(*good[:2], np.full((3, 3), np.nan), good[3])
    with pytest.raises(ValueError, match="normal"):
        pl.distal_clearance(*good[:3], np.array([np.inf, 0.0, 0.0]))
