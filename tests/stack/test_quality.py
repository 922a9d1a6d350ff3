"""Tests of stack.quality (paper Sec. 3, eqs. 1, 2, 3, 6, 7 and the c weighting)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from stack import quality as qm

SEED = 20170709
N_RANDOM = 200
# Q_o is piecewise linear in p_free, so central differences are exact up to rounding.
FD_STEP_P = 1e-7  # [m]
GRAD_ABS_TOL = 1e-7  # [m²/m]
# Skip configurations whose projected free point is within this distance of an edge line
# (a kink of Q_o: the two one-sided gradients differ there).
DEGENERACY_MARGIN = 1e-6  # [m]
VALUE_ABS_TOL = 1e-12  # [m²] hand-computed / ConvexHull values
FD_STEP_Q = 1e-6  # [rad]
RATE_ABS_TOL = 1e-9  # [1/s] per unit-norm q̇
JAC_ABS_TOL = 1e-8  # [m/rad]

DEG = np.pi / 180.0
# Sec. 6.1 joint limits (J1, J2, J3) [rad]
Q_MIN = np.array([-10.0, -45.0, -10.0]) * DEG
Q_MAX = np.array([135.0, 45.0, 170.0]) * DEG


# --------------------------------------------------------------------------------------
# Independent geometry helpers (not using the module's internals)
# --------------------------------------------------------------------------------------


def _plane_coords(p_static, pts):
    """2-D coordinates of pts projected onto the plane of p_static (independent basis)."""
    origin = p_static.mean(axis=0)
    # Orthonormal basis from SVD of the centred triangle.
    _, _, vt = np.linalg.svd(p_static - origin)
    basis = vt[:2]
    return (np.atleast_2d(pts) - origin) @ basis.T


def hull_q_o(p_static, p_free):
    pts2 = _plane_coords(p_static, np.vstack([p_static, p_free]))
    return 2.0 * ConvexHull(pts2).volume  # 2-D "volume" is the area


def edge_line_distances(p_static, p_free):
    """Distances of proj(p_free) to the three (infinite) edge lines, and the number of
    edge lines it is strictly beyond."""
    pts2 = _plane_coords(p_static, np.vstack([p_static, p_free]))
    v, x = pts2[:3], pts2[3]
    centroid = v.mean(axis=0)
    dists, beyond = [], 0
    for i in range(3):
        a, b = v[i], v[(i + 1) % 3]
        e = b - a
        nrm = np.array([-e[1], e[0]]) / np.linalg.norm(e)
        s_x = (x - a) @ nrm
        s_c = (centroid - a) @ nrm
        dists.append(abs(s_x))
        beyond += int(s_x * s_c < 0)
    return np.array(dists), beyond


def random_triangle(rng, scale=1.0):
    while True:
        p = rng.normal(size=(3, 3)) * scale + rng.normal(size=3)
        u, w = p[1] - p[0], p[2] - p[0]
        if np.linalg.norm(np.cross(u, w)) > 0.05 * scale**2:
            return p


def fd_gradient(f, x, h):
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (f(x + e) - f(x - e)) / (2.0 * h)
    return g


# --------------------------------------------------------------------------------------
# Smooth test finger: yaw q1 about z, then two pitch joints q2, q3 (planar in the
# yaw-rotated x-z plane). Returns fingertip position and its analytic Jacobian.
# --------------------------------------------------------------------------------------

L0, L1, L2 = 0.02, 0.045, 0.035  # [m]


def finger_fk(q, base):
    q1, q2, q3 = q
    r = L0 + L1 * np.cos(q2) + L2 * np.cos(q2 + q3)
    h = L1 * np.sin(q2) + L2 * np.sin(q2 + q3)
    return base + np.array([r * np.cos(q1), r * np.sin(q1), h])


def finger_jac(q):
    q1, q2, q3 = q
    r = L0 + L1 * np.cos(q2) + L2 * np.cos(q2 + q3)
    dr2 = -L1 * np.sin(q2) - L2 * np.sin(q2 + q3)
    dr3 = -L2 * np.sin(q2 + q3)
    dh2 = L1 * np.cos(q2) + L2 * np.cos(q2 + q3)
    dh3 = L2 * np.cos(q2 + q3)
    c1, s1 = np.cos(q1), np.sin(q1)
    return np.array([
        [-r * s1, dr2 * c1, dr3 * c1],
        [r * c1, dr2 * s1, dr3 * s1],
        [0.0, dh2, dh3],
    ])


# --------------------------------------------------------------------------------------
# Manipulability (eq. 1, text after eq. 3)
# --------------------------------------------------------------------------------------


def test_hand_manipulability_values():
    mid = 0.5 * (Q_MIN + Q_MAX)
    assert qm.hand_manipulability(np.tile(mid, (4, 1)), Q_MIN, Q_MAX) == 0.0
    # every joint at its upper limit: 12 terms of 0.5² times −½
    assert qm.hand_manipulability(np.tile(Q_MAX, (4, 1)), Q_MIN, Q_MAX) == pytest.approx(-1.5)
    # (3,) limits broadcast like (4, 3) limits
    rng = np.random.default_rng(SEED)
    q = rng.uniform(Q_MIN, Q_MAX, size=(4, 3))
    assert qm.hand_manipulability(q, Q_MIN, Q_MAX) == pytest.approx(
        qm.hand_manipulability(q, np.tile(Q_MIN, (4, 1)), np.tile(Q_MAX, (4, 1))), abs=1e-15)


def test_finger_manipulability_has_no_half():
    mid = 0.5 * (Q_MIN + Q_MAX)
    assert qm.finger_manipulability(mid, Q_MIN, Q_MAX) == 0.0
    assert qm.finger_manipulability(Q_MAX, Q_MIN, Q_MAX) == pytest.approx(-0.75)
    rng = np.random.default_rng(SEED + 1)
    q = rng.uniform(Q_MIN, Q_MAX, size=(4, 3))
    total = sum(qm.finger_manipulability(q[k], Q_MIN, Q_MAX) for k in range(4))
    assert total == pytest.approx(2.0 * qm.hand_manipulability(q, Q_MIN, Q_MAX), abs=1e-14)


# --------------------------------------------------------------------------------------
# Object quality (eq. 2)
# --------------------------------------------------------------------------------------

SQUARE = np.array([[0.0, 0.0, 0.3], [1.0, 0.0, 0.3], [1.0, 1.0, 0.3]])


def test_object_quality_unit_square():
    assert qm.object_quality(SQUARE, [0.0, 1.0, 0.3]) == pytest.approx(2.0, abs=VALUE_ABS_TOL)


def test_object_quality_projects_free_point():
    for z in (-4.0, 0.3, 5.3):
        assert qm.object_quality(SQUARE, [0.0, 1.0, z]) == pytest.approx(2.0, abs=VALUE_ABS_TOL)


def test_object_quality_inside_triangle_is_triangle():
    p_free = [0.7, 0.3, 2.0]  # projection (0.7, 0.3) is inside the triangle
    assert qm.object_quality(SQUARE, p_free) == pytest.approx(1.0, abs=VALUE_ABS_TOL)
    np.testing.assert_array_equal(qm.object_quality_gradient(SQUARE, p_free), np.zeros(3))


def test_object_quality_vertex_region_swallows_vertex():
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    # beyond both edges at the origin: hull = triangle (1,0), (0,1), (-1,-1): 2·area = 3
    assert qm.object_quality(tri, [-1.0, -1.0, 0.7]) == pytest.approx(3.0, abs=VALUE_ABS_TOL)
    # gradient = ‖p_b − p_a‖ · unit normal of (1,0)-(0,1) pointing towards x = (-1, -1, 0)
    np.testing.assert_allclose(qm.object_quality_gradient(tri, [-1.0, -1.0, 0.7]),
                               [-1.0, -1.0, 0.0], atol=1e-15)


def test_object_quality_tilted_plane():
    p_static = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    m = np.array([-1.0, 0.0, 1.0]) / np.sqrt(2.0)  # plane normal
    corner = p_static[1] + p_static[2] - p_static[0]  # completes a parallelogram
    for t in (0.0, 0.4, -2.0):
        q_o = qm.object_quality(p_static, corner + t * m)
        assert q_o == pytest.approx(2.0 * np.sqrt(2.0), abs=VALUE_ABS_TOL)
    # inside: the triangle alone, 2·area = ‖(1,0,1) × (0,1,0)‖ = √2
    inside = p_static.mean(axis=0) + 0.3 * m
    assert qm.object_quality(p_static, inside) == pytest.approx(np.sqrt(2.0), abs=VALUE_ABS_TOL)


def test_object_quality_gradient_unit_square_hand_computed():
    # x = (0, 1) beyond edge (1,1)→(0,0): ‖edge‖ = √2, outward normal (−1, 1)/√2
    np.testing.assert_allclose(qm.object_quality_gradient(SQUARE, [0.0, 1.0, 0.3]),
                               [-1.0, 1.0, 0.0], atol=1e-15)


def test_object_quality_permutation_invariance():
    rng = np.random.default_rng(SEED + 2)
    for _ in range(50):
        p_static = random_triangle(rng)
        p_free = p_static.mean(axis=0) + 2.0 * rng.normal(size=3)
        q0 = qm.object_quality(p_static, p_free)
        g0 = qm.object_quality_gradient(p_static, p_free)
        for perm in itertools.permutations(range(3)):
            assert qm.object_quality(p_static[list(perm)], p_free) == pytest.approx(q0, abs=1e-12)
            np.testing.assert_allclose(
                qm.object_quality_gradient(p_static[list(perm)], p_free), g0, atol=1e-12)


def test_object_quality_matches_convex_hull_random():
    rng = np.random.default_rng(SEED + 3)
    for _ in range(N_RANDOM):
        p_static = random_triangle(rng)
        p_free = p_static.mean(axis=0) + 1.5 * rng.normal(size=3)
        expected = hull_q_o(p_static, p_free)
        assert qm.object_quality(p_static, p_free) == pytest.approx(expected, rel=1e-10, abs=1e-12)


def test_object_quality_degenerate_static_contacts_raise():
    collinear = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    coincident = np.zeros((3, 3))
    for p_static in (collinear, coincident):
        with pytest.raises(ValueError, match="collinear"):
            qm.object_quality(p_static, [1.0, 0.0, 0.0])
        with pytest.raises(ValueError, match="collinear"):
            qm.object_quality_gradient(p_static, [1.0, 0.0, 0.0])


def test_object_quality_input_checks():
    with pytest.raises(ValueError, match="shape"):
        qm.object_quality(np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        qm.object_quality(SQUARE, np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        qm.object_quality(SQUARE, [np.nan, 0.0, 0.0])


# --------------------------------------------------------------------------------------
# Gradient of Q_o (eq. 6) against finite differences
# --------------------------------------------------------------------------------------


def test_object_quality_gradient_matches_finite_differences():
    rng = np.random.default_rng(SEED + 4)
    regions = {0: 0, 1: 0, 2: 0}  # inside / beyond one edge / beyond two edges
    checked = 0
    for _ in range(50 * N_RANDOM):  # bounded: skipped samples are redrawn
        if checked == N_RANDOM:
            break
        p_static = random_triangle(rng)
        spread = rng.choice([0.3, 1.5])  # mix of inside and outside projections
        p_free = p_static.mean(axis=0) + spread * rng.normal(size=3)
        dists, beyond = edge_line_distances(p_static, p_free)
        if dists.min() < DEGENERACY_MARGIN:
            continue
        g = qm.object_quality_gradient(p_static, p_free)
        g_fd = fd_gradient(lambda x: qm.object_quality(p_static, x), p_free, FD_STEP_P)
        np.testing.assert_allclose(g, g_fd, rtol=0.0, atol=GRAD_ABS_TOL)
        # in-plane: no component along the plane normal
        m = np.cross(p_static[1] - p_static[0], p_static[2] - p_static[0])
        assert abs(g @ m) <= 1e-12 * np.linalg.norm(m) * max(1.0, np.linalg.norm(g))
        regions[beyond] += 1
        checked += 1
    assert checked == N_RANDOM
    assert min(regions.values()) >= 20, regions


def test_gradient_at_kink_is_a_subgradient():
    # On an edge line the one-sided gradient returned must under-estimate changes (Q_o is
    # convex in the projected point): Q_o(x + Δ) ≥ Q_o(x) + gᵀΔ for all Δ.
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    rng = np.random.default_rng(SEED + 5)
    for x in ([0.5, 0.0, 0.0], [-0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.5, 0.0]):
        g = qm.object_quality_gradient(tri, x)
        q0 = qm.object_quality(tri, x)
        for _ in range(50):
            d = 0.1 * rng.normal(size=3)
            assert qm.object_quality(tri, np.add(x, d)) >= q0 + g @ d - 1e-12


# --------------------------------------------------------------------------------------
# Overall quality (eq. 3)
# --------------------------------------------------------------------------------------


def test_grasp_quality_combines_terms():
    rng = np.random.default_rng(SEED + 6)
    q = rng.uniform(Q_MIN, Q_MAX, size=(4, 3))
    p = np.vstack([SQUARE, [[0.0, 1.0, 0.8]]])
    gq = qm.grasp_quality(q, Q_MIN, Q_MAX, p, 3)
    assert gq.Q_o == pytest.approx(2.0)
    assert gq.Q_h == pytest.approx(qm.hand_manipulability(q, Q_MIN, Q_MAX))
    assert gq.Q == pytest.approx(0.99 * gq.Q_o + 0.01 * gq.Q_h)
    assert gq.free == 3
    assert qm.quality(q, Q_MIN, Q_MAX, p, 3, w1=0.5, w2=2.0) == pytest.approx(
        0.5 * gq.Q_o + 2.0 * gq.Q_h)
    # free finger 0: static are rows 1, 2, 3
    assert qm.grasp_quality(q, Q_MIN, Q_MAX, p, 0).Q_o == pytest.approx(
        qm.object_quality(p[1:], p[0]))
    with pytest.raises(ValueError):
        qm.quality(q, Q_MIN, Q_MAX, p, 4)
    with pytest.raises(ValueError):
        qm.quality(q, Q_MIN, Q_MAX, p, 0, w1=-1.0)


# --------------------------------------------------------------------------------------
# Joint-limit weighting c (eq. 7)
# --------------------------------------------------------------------------------------


def test_default_q_thres_is_quarter_range():
    np.testing.assert_allclose(qm.default_q_thres(Q_MIN, Q_MAX), 0.25 * (Q_MAX - Q_MIN))


def test_joint_limit_weights_inside_and_continuity():
    thres = qm.default_q_thres(Q_MIN, Q_MAX)
    mid = 0.5 * (Q_MIN + Q_MAX)
    np.testing.assert_array_equal(qm.joint_limit_weights(mid, Q_MIN, Q_MAX, thres), np.ones(3))
    for sign in (-1.0, 1.0):
        at = mid + sign * thres
        np.testing.assert_allclose(qm.joint_limit_weights(at, Q_MIN, Q_MAX, thres), 1.0, atol=1e-12)
        just_out = mid + sign * (thres + 1e-9)
        np.testing.assert_allclose(qm.joint_limit_weights(just_out, Q_MIN, Q_MAX, thres), 1.0,
                                   atol=1e-8)
        just_in = mid + sign * (thres - 1e-9)
        np.testing.assert_array_equal(qm.joint_limit_weights(just_in, Q_MIN, Q_MAX, thres),
                                      np.ones(3))


def test_joint_limit_weights_growth_and_guard():
    thres = qm.default_q_thres(Q_MIN, Q_MAX)
    rng_ = Q_MAX - Q_MIN
    # approaching each limit, c increases monotonically and matches the formula
    fr = np.linspace(0.24, 1e-4, 50)  # distance to the limit as a fraction of the range
    for lower in (True, False):
        prev = np.ones(3)
        for f in fr:
            q = Q_MIN + f * rng_ if lower else Q_MAX - f * rng_
            c = qm.joint_limit_weights(q, Q_MIN, Q_MAX, thres)
            np.testing.assert_allclose(c, np.log(0.25 / f) + 1.0, rtol=1e-12)
            assert (c > prev).all()
            prev = c
    # at and beyond the limit: finite cap ln(0.25 / 1e-6) + 1
    cap = np.log(0.25 / 1e-6) + 1.0
    for q in (Q_MIN, Q_MIN - 0.2, Q_MAX, Q_MAX + 0.2):
        np.testing.assert_allclose(qm.joint_limit_weights(q, Q_MIN, Q_MAX, thres), cap, rtol=1e-12)
    # default q_thres is used with None
    q = Q_MIN + 0.01 * rng_
    np.testing.assert_array_equal(qm.joint_limit_weights(q, Q_MIN, Q_MAX),
                                  qm.joint_limit_weights(q, Q_MIN, Q_MAX, thres))
    with pytest.raises(ValueError, match="q_thres"):
        qm.joint_limit_weights(q, Q_MIN, Q_MAX, 0.5 * rng_)
    with pytest.raises(ValueError, match="q_thres"):
        qm.joint_limit_weights(q, Q_MIN, Q_MAX, -0.1)


# --------------------------------------------------------------------------------------
# Quality rate (eq. 7) against finite differences of Q along a test finger
# --------------------------------------------------------------------------------------


def test_test_finger_jacobian_matches_finite_differences():
    rng = np.random.default_rng(SEED + 7)
    base = np.zeros(3)
    for _ in range(N_RANDOM):
        q = rng.uniform(Q_MIN, Q_MAX)
        jac_fd = np.column_stack([
            (finger_fk(q + h, base) - finger_fk(q - h, base)) / (2 * FD_STEP_Q)
            for h in FD_STEP_Q * np.eye(3)
        ])
        np.testing.assert_allclose(finger_jac(q), jac_fd, rtol=0.0, atol=JAC_ABS_TOL)


def test_quality_rate_matches_finite_differences():
    rng = np.random.default_rng(SEED + 8)
    thres = qm.default_q_thres(Q_MIN, Q_MAX)
    mid = 0.5 * (Q_MIN + Q_MAX)
    w1, w2 = qm.W1_DEFAULT, qm.W2_DEFAULT
    checked, outside = 0, 0
    for _ in range(50 * N_RANDOM):  # bounded: skipped samples are redrawn
        if checked == N_RANDOM:
            break
        free = int(rng.integers(4))
        q = rng.uniform(Q_MIN, Q_MAX, size=(4, 3))
        q[free] = mid + 0.9 * thres * rng.uniform(-1.0, 1.0, size=3)  # c weights = 1
        p_static = random_triangle(rng, scale=0.04)
        target = p_static.mean(axis=0) + 0.05 * rng.normal(size=3)
        base = target - finger_fk(q[free], np.zeros(3))
        qdot = rng.normal(size=3)
        qdot /= np.linalg.norm(qdot)
        p_free = finger_fk(q[free], base)
        J = finger_jac(q[free])
        # skip near the kinks of Q_o (fingertip moves ≤ ‖J‖ h during the FD)
        dists, beyond = edge_line_distances(p_static, p_free)
        if dists.min() < max(DEGENERACY_MARGIN, 10 * FD_STEP_Q * np.linalg.norm(J, 2)):
            continue

        def total_q(hq):
            qq = q.copy()
            qq[free] = q[free] + hq * qdot
            p = np.insert(p_static, free, finger_fk(qq[free], base), axis=0)
            return qm.quality(qq, Q_MIN, Q_MAX, p, free, w1=w1, w2=w2)

        rate_fd = (total_q(FD_STEP_Q) - total_q(-FD_STEP_Q)) / (2 * FD_STEP_Q)
        c = qm.quality_rate_coefficients(p_static, p_free, J, q[free], Q_MIN, Q_MAX, thres,
                                         w1, w2)
        assert c @ qdot == pytest.approx(rate_fd, abs=RATE_ABS_TOL)
        outside += int(beyond > 0)
        checked += 1
    assert checked == N_RANDOM
    assert outside >= 50  # the object term is actually exercised


def test_quality_rate_coefficients_apply_weights():
    rng_ = Q_MAX - Q_MIN
    q = Q_MIN + 0.02 * rng_  # outer quarter: weights > 1
    J = np.eye(3) * 0.05
    p_free = np.array([0.0, 1.0, 0.5])
    thres = qm.default_q_thres(Q_MIN, Q_MAX)
    c = qm.quality_rate_coefficients(SQUARE, p_free, J, q, Q_MIN, Q_MAX, thres, 0.99, 0.01)
    cw = qm.joint_limit_weights(q, Q_MIN, Q_MAX, thres)
    expected = (0.99 * J.T @ qm.object_quality_gradient(SQUARE, p_free)
                + 0.01 * cw * (0.5 * (Q_MIN + Q_MAX) - q) / rng_**2)
    np.testing.assert_allclose(c, expected, rtol=1e-14)
    assert (cw > 1.0).all()


# --------------------------------------------------------------------------------------
# Breaking-finger selection (Sec. 3)
# --------------------------------------------------------------------------------------

UNIT_SQUARE_4 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])


def test_remaining_quality():
    for k in range(4):
        assert qm.remaining_quality(UNIT_SQUARE_4, k) == pytest.approx(1.0)
    p = UNIT_SQUARE_4.copy()
    p[3] = [2.0, 0.0, 0.0]  # collinear with 0, 1
    assert qm.remaining_quality(p, 2) == pytest.approx(0.0)


def test_select_finger_nearest_limits_with_equal_areas():
    mid = 0.5 * (Q_MIN + Q_MAX)
    q = np.tile(mid, (4, 1))
    q[2] = Q_MAX - 0.01 * (Q_MAX - Q_MIN)
    q[1] = mid + 0.1 * (Q_MAX - Q_MIN)
    assert qm.select_breaking_finger(q, Q_MIN, Q_MAX, UNIT_SQUARE_4, 0.99, 0.01) == 2


def test_select_finger_leaving_largest_triangle_with_equal_manipulability():
    q = np.tile(0.5 * (Q_MIN + Q_MAX), (4, 1))
    big = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])
    p = np.insert(big, 1, big.mean(axis=0) + [0.0, 0.0, 0.01], axis=0)
    assert qm.select_breaking_finger(q, Q_MIN, Q_MAX, p, 0.99, 0.01) == 1


def test_select_finger_keeps_current_and_uses_documented_score():
    rng = np.random.default_rng(SEED + 9)
    for _ in range(50):
        q = rng.uniform(Q_MIN, Q_MAX, size=(4, 3))
        p = 0.05 * rng.normal(size=(4, 3))
        w1, w2 = rng.uniform(0.01, 1.0, size=2)
        score = [w1 * qm.remaining_quality(p, k) - w2 * qm.finger_manipulability(q[k], Q_MIN, Q_MAX)
                 for k in range(4)]
        assert qm.select_breaking_finger(q, Q_MIN, Q_MAX, p, w1, w2) == int(np.argmax(score))
        cur = int(rng.integers(4))
        assert qm.select_breaking_finger(q, Q_MIN, Q_MAX, p, w1, w2, current=cur) == cur
    with pytest.raises(ValueError):
        qm.select_breaking_finger(q, Q_MIN, Q_MAX, p, current=7)


def test_select_finger_skips_excluded_fingers():
    rng = np.random.default_rng(SEED + 10)
    for _ in range(50):
        q = rng.uniform(Q_MIN, Q_MAX, size=(4, 3))
        p = 0.05 * rng.normal(size=(4, 3))
        score = np.array([0.99 * qm.remaining_quality(p, k) - 0.06 * qm.finger_manipulability(q[k], Q_MIN, Q_MAX)
                          for k in range(4)])
        exclude = [int(k) for k in rng.choice(4, size=int(rng.integers(1, 4)), replace=False)]
        allowed = [k for k in range(4) if k not in exclude]
        want = allowed[int(np.argmax(score[allowed]))]
        for check in (True, False):
            assert qm.select_breaking_finger(q, Q_MIN, Q_MAX, p, 0.99, 0.06, exclude=exclude, check=check) == want
            assert qm.select_breaking_finger(q, Q_MIN, Q_MAX, p, 0.99, 0.06, exclude=range(4), check=check) == -1
    with pytest.raises(ValueError, match="exclude must be in 0..3, got 4"):
        qm.select_breaking_finger(q, Q_MIN, Q_MAX, p, exclude=[4])


def test_quality_rate_on_the_hand_model_matches_finite_differences():
    """Eq. (7) as the controller composes it: the hand model's kinematics, the breaking
    finger's contact point on its fingertip sphere (tip − r n, n fixed in the tip frame)
    and that point's Jacobian from the contact estimate; ``c·q̇`` is the derivative of eq.
    (3)'s Q along q̇ (joints within q_thres of mid-range: c weights 1), three static
    contacts fixed."""
    from stack.controller import _contact_kernel
    from stack.model import HandModel

    model = HandModel()
    rng = np.random.default_rng(SEED + 20)
    thres = qm.default_q_thres(model.q_min[:3], model.q_max[:3])
    mid = 0.5 * (model.q_min + model.q_max)
    r = 0.012  # fingertip radius [m]
    checked = 0
    for _ in range(20 * 40):
        if checked == 40:
            break
        b = int(rng.integers(4))
        q = rng.uniform(model.q_min, model.q_max)
        q[3 * b:3 * b + 3] = mid[3 * b:3 * b + 3] + 0.9 * thres * rng.uniform(-1.0, 1.0, size=3)
        loc = rng.normal(size=(4, 3))
        loc /= np.linalg.norm(loc, axis=1, keepdims=True)

        def contacts(qq):
            kin = model.kinematics(qq)
            return _contact_kernel(kin.tip_rotations, loc, np.ones(4, bool), np.ones(4), 0.1,
                                   np.full((4, 3), np.nan), kin.tip_positions, np.zeros(3), r,
                                   kin.tip_jacobians, kin.tip_angular_jacobians)

        points, _, jac, _, _ = contacts(q)
        others = [k for k in range(4) if k != b]
        dists, _ = edge_line_distances(points[others], points[b])
        if dists.min() < 1e-4 or qm.object_quality(points[others], points[b]) <= 0:  # kinks, degenerate
            continue
        qdot = rng.normal(size=3)
        qdot /= np.linalg.norm(qdot)

        def total(h):
            qq = q.copy()
            qq[3 * b:3 * b + 3] += h * qdot
            p = points.copy()
            p[b] = contacts(qq)[0][b]
            return qm.quality(qq.reshape(4, 3), model.q_min.reshape(4, 3), model.q_max.reshape(4, 3), p, b)

        fd = (total(FD_STEP_Q) - total(-FD_STEP_Q)) / (2 * FD_STEP_Q)
        c = qm.quality_rate_coefficients(points[others], points[b], jac[b], q[3 * b:3 * b + 3],
                                         model.q_min[3 * b:3 * b + 3], model.q_max[3 * b:3 * b + 3], thres,
                                         qm.W1_DEFAULT, qm.W2_DEFAULT)
        assert c @ qdot == pytest.approx(fd, abs=RATE_ABS_TOL)
        checked += 1
    assert checked == 40
