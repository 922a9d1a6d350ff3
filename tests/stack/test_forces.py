"""Tests of stack.forces: friction pyramids, grasp map, rotation error, impedance law
(paper eq. 11), contact-force QP (eq. 12) and joint torques."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import nnls
from scipy.spatial.transform import Rotation

from stack import forces as F
from stack.solvers.problems import BoxQP

SEED = 20170709
#: Geometric identities (orthonormality, exact linear algebra) [1].
TOL_EXACT = 1e-12
#: Relative slack for cone-membership checks (edges lie ON the cone) [1].
TOL_CONE_REL = 1e-12
#: Absolute slack for cone-membership checks [N].
TOL_CONE_ABS = 1e-12
#: Rotation-error agreement with scipy over 0..3 rad [rad].
TOL_ROT = 1e-10
#: Small-angle absolute accuracy of the rotation log [rad].
TOL_ROT_SMALL = 1e-12
#: Wrench tracking of the feasible QP (α3 = 1000) [N | N·m].
TOL_WRENCH = 1e-3
#: Wrench tracking with the paper weights α = (0.01, 0.01, 1000): the α1/α2 force
#: penalty trades against small torque rows (arm 0.05 m), residual ≈ 1.6e-3·(1000/α3)
#: N·m with 3 fingers [N | N·m].
TOL_WRENCH_PAPER = 5e-3
#: "α3 large" weights used for the tracking checks (residual ∝ 1/α3).
ALPHA_TIGHT = (0.01, 0.01, 1e5)
#: Normal-force floor slack with f_min > 0 [N].
TOL_FMIN = 1e-9
#: Relative agreement of ‖Aλ − b‖² with the eq. (12a) cost.
TOL_COST_REL = 1e-9
#: Finite-difference check of dM/dp_o (M is linear in p_o) [N].
TOL_FD = 1e-8

MU = 0.8
MASS = 0.5
G0 = 9.81
RADIUS = 0.05


def rng(offset: int = 0) -> np.random.Generator:
    return np.random.default_rng(SEED + offset)


def random_unit(r: np.random.Generator, k: int) -> np.ndarray:
    v = r.normal(size=(k, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def in_cone(f: np.ndarray, n: np.ndarray, mu: float) -> bool:
    """‖f_t‖ ≤ μ |f_n| and f·n ≤ 0 (n outward)."""
    fn = float(f @ n)
    ft = np.linalg.norm(f - fn * n)
    return fn <= TOL_CONE_ABS and ft <= mu * abs(fn) * (1 + TOL_CONE_REL) + TOL_CONE_ABS


def cylinder_grasp(z0: float = 0.1):
    """4 contacts on a vertical cylinder (radius 0.05 m) at 90° spacing; outward normals
    (horizontal); the fingers press inwards."""
    th = np.deg2rad([0.0, 90.0, 180.0, 270.0])
    n = np.stack((np.cos(th), np.sin(th), np.zeros(4)), axis=1)
    p_o = np.array([0.0, 0.0, z0])
    p = p_o + RADIUS * n
    return p, n, p_o


W_LIFT = np.array([0.0, 0.0, MASS * G0, 0.0, 0.0, 0.01])


def solve_nnls(fq: F.ForceQP) -> np.ndarray:
    """Exact solve of the BoxQP (ub ∈ {0, inf}) by NNLS on the free columns."""
    qp = fq.qp
    free = np.isinf(qp.ub)
    lam = np.zeros(qp.n)
    lam[free], _ = nnls(qp.A[:, free], qp.b, maxiter=10_000)
    return lam


# ------------------------------------------------------------------------- tangents / cones
def test_tangent_basis_orthonormal_right_handed_and_deterministic():
    r = rng(1)
    normals = np.vstack(
        (
            random_unit(r, 200),
            np.eye(3),
            -np.eye(3),
            [[1e-9, 0.0, 1.0], [0.0, 1e-9, -1.0], [0.0, 0.436, 0.9], [0.0, 0.43, 0.903]],
        )
    )
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    t1, t2 = F.tangent_basis(normals)
    for k, n in enumerate(normals):
        a, b = F.tangent_basis(n)
        np.testing.assert_array_equal(a, t1[k])  # batch == single, deterministic
        np.testing.assert_array_equal(b, t2[k])
        frame = np.stack((a, b, n))
        np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=TOL_EXACT)
        np.testing.assert_allclose(np.cross(a, b), n, atol=TOL_EXACT)


def test_tangent_basis_horizontal_normal_gives_vertical_t2():
    th = np.linspace(0, 2 * np.pi, 17)
    n = np.stack((np.cos(th), np.sin(th), np.zeros_like(th)), axis=1)
    t1, t2 = F.tangent_basis(n)
    np.testing.assert_allclose(t2, np.tile([0.0, 0.0, 1.0], (17, 1)), atol=TOL_EXACT)
    np.testing.assert_allclose(t1[:, 2], 0.0, atol=TOL_EXACT)


def test_pyramid_edges_on_cone_and_unit():
    r = rng(2)
    for n in np.vstack((random_unit(r, 100), np.eye(3), -np.eye(3))):
        mu = r.uniform(0.1, 1.5)
        E = F.friction_pyramid(n, mu)
        assert E.shape == (3, 4)
        np.testing.assert_allclose(np.linalg.norm(E, axis=0), 1.0, atol=TOL_EXACT)
        for e in E.T:
            fn = e @ n
            assert fn < 0.0
            # on the cone boundary: ‖e_t‖ = μ |e_n|
            np.testing.assert_allclose(np.linalg.norm(e - fn * n), mu * abs(fn), atol=TOL_EXACT)


def test_any_nonnegative_lambda_is_inside_cone():
    r = rng(3)
    for _ in range(1000):
        n = random_unit(r, 1)[0]
        mu = r.uniform(0.05, 2.0)
        lam = r.exponential(size=4) * (r.random(4) < 0.8)  # includes zeros
        if not lam.any():
            lam[0] = 1.0
        f = F.friction_pyramid(n, mu) @ lam
        assert in_cone(f, n, mu)
        assert f @ n < 0.0


def test_pyramid_matrix_block_diagonal():
    r = rng(4)
    n = random_unit(r, 4)
    B = F.pyramid_matrix(n, MU)
    assert B.shape == (12, 16)
    for k in range(4):
        for j in range(4):
            blk = B[3 * k : 3 * k + 3, 4 * j : 4 * j + 4]
            if k == j:
                np.testing.assert_array_equal(blk, F.friction_pyramid(n[k], MU))
            else:
                assert not blk.any()


def test_friction_pyramid_validation():
    with pytest.raises(ValueError, match="mu"):
        F.friction_pyramid([1.0, 0, 0], 0.0)
    with pytest.raises(ValueError, match="n_edges"):
        F.friction_pyramid([1.0, 0, 0], 0.5, n_edges=6)
    with pytest.raises(ValueError, match="n"):
        F.friction_pyramid([np.nan, 0, 0], 0.5)
    with pytest.raises(ValueError, match="normals"):
        F.pyramid_matrix(np.zeros((4, 3)), 0.5)


# ------------------------------------------------------------------------------ grasp map
def test_grasp_map_matches_explicit_sum_and_zeroes_inactive():
    r = rng(5)
    for _ in range(50):
        p = r.normal(scale=0.1, size=(4, 3))
        p_o = r.normal(scale=0.1, size=3)
        f = r.normal(size=12)
        active = r.random(4) < 0.7
        G = F.grasp_map(p, p_o, active)
        assert G.shape == (6, 12)
        fk = f.reshape(4, 3)
        force = sum(fk[k] for k in range(4) if active[k])
        moment = sum(np.cross(p[k] - p_o, fk[k]) for k in range(4) if active[k])
        np.testing.assert_allclose(G @ f, np.concatenate((force, moment)) if active.any() else 0.0, atol=TOL_EXACT)
        for k in range(4):
            cols = G[:, 3 * k : 3 * k + 3]
            if active[k]:
                np.testing.assert_array_equal(cols[:3], np.eye(3))
            else:
                assert not cols.any()


def test_grasp_map_moment_derivative_wrt_reference_point():
    """M(p_o) = Σ_k (p_k − p_o) × f_k = −Σ_k skew(f_k)(p_k − p_o), hence
    dM/dp_o = −skew(Σ f_k)·(−I) = +skew(Σ_k f_k) (active contacts only)."""
    r = rng(6)
    p = r.normal(scale=0.1, size=(4, 3))
    p_o = r.normal(scale=0.1, size=3)
    f = r.normal(size=12)
    active = np.array([True, True, False, True])
    f_tot = f.reshape(4, 3)[active].sum(axis=0)
    skew = np.array([[0, -f_tot[2], f_tot[1]], [f_tot[2], 0, -f_tot[0]], [-f_tot[1], f_tot[0], 0]])
    h = 1e-6
    J = np.empty((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        Mp = (F.grasp_map(p, p_o + d, active) @ f)[3:]
        Mm = (F.grasp_map(p, p_o - d, active) @ f)[3:]
        J[:, i] = (Mp - Mm) / (2 * h)
    np.testing.assert_allclose(J, skew, atol=TOL_FD)


def test_grasp_map_validation():
    with pytest.raises(ValueError, match="p_o"):
        F.grasp_map(np.zeros((4, 3)), [0, 0, np.inf], np.ones(4, bool))
    with pytest.raises(ValueError, match="active"):
        F.grasp_map(np.zeros((4, 3)), np.zeros(3), np.ones(3, bool))
    with pytest.raises(ValueError, match="p "):
        F.grasp_map(np.zeros((4, 2)), np.zeros(3), np.ones(4, bool))


# -------------------------------------------------------------------------- rotation error
def test_rotation_error_matches_scipy_up_to_3_rad():
    r = rng(7)
    angles = np.concatenate((r.uniform(0.0, 3.0, 500), [2 * np.pi / 3 - 1e-9, 2 * np.pi / 3 + 1e-9, 3.0, 3.14]))
    for ang in angles:
        axis = random_unit(r, 1)[0]
        delta = ang * axis
        R_des = Rotation.random(random_state=r).as_matrix()
        R = Rotation.from_rotvec(delta).as_matrix() @ R_des
        got = F.rotation_error(R, R_des)
        ref = Rotation.from_matrix(R @ R_des.T).as_rotvec()
        np.testing.assert_allclose(got, ref, atol=TOL_ROT)
        np.testing.assert_allclose(got, delta, atol=TOL_ROT)


def test_rotation_error_small_angles():
    r = rng(8)
    R_des = Rotation.random(random_state=r).as_matrix()
    np.testing.assert_allclose(F.rotation_error(R_des, R_des), np.zeros(3), atol=TOL_ROT_SMALL)
    np.testing.assert_array_equal(F.rotation_error(np.eye(3), np.eye(3)), np.zeros(3))
    for mag in 10.0 ** np.arange(-14, -1):
        delta = mag * random_unit(r, 1)[0]
        R = Rotation.from_rotvec(delta).as_matrix() @ R_des
        np.testing.assert_allclose(F.rotation_error(R, R_des), delta, rtol=0, atol=TOL_ROT_SMALL)


def test_rotation_error_first_order():
    """R = exp(h u) R_des ⇒ rotation_error(R, R_des)/h → u (finite-difference derivative)."""
    r = rng(9)
    R_des = Rotation.random(random_state=r).as_matrix()
    u = random_unit(r, 1)[0]
    h = 1e-6
    R = Rotation.from_rotvec(h * u).as_matrix() @ R_des
    np.testing.assert_allclose(F.rotation_error(R, R_des) / h, u, atol=1e-8)


def test_rotation_error_validation():
    with pytest.raises(ValueError, match="R_des"):
        F.rotation_error(np.eye(3), np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="R "):
        F.rotation_error(np.eye(2), np.eye(3))


# ------------------------------------------------------------------------------ impedance
def test_paper_gains():
    g = F.paper_gains()
    np.testing.assert_allclose(g.K, [50, 50, 50, 10, 10, 2.5])
    np.testing.assert_allclose(g.B, [5, 5, 5, 0.1, 0.1, 0.025])
    np.testing.assert_allclose(g.I, [50, 50, 50, 1, 1, 0.25])
    np.testing.assert_array_equal(F.ImpedanceGains.paper().K, g.K)
    with pytest.raises(ValueError, match="K"):
        F.ImpedanceGains(K=-np.ones(6), B=np.ones(6), I=np.ones(6))


def test_integral_accumulates_and_resets():
    gains = F.ImpedanceGains(K=np.zeros(6), B=np.zeros(6), I=np.ones(6))
    ctl = F.ImpedanceController(gains)
    e = np.array([0.01, -0.02, 0.03, 0.1, -0.2, 0.3])
    dt = 0.002
    for i in range(1, 11):
        out = ctl.wrench(e, np.zeros(6), dt)
        np.testing.assert_allclose(ctl.integral, i * dt * e, rtol=1e-12)
        np.testing.assert_allclose(out, i * dt * e, rtol=1e-12)  # current sample included
    ctl.reset()
    np.testing.assert_array_equal(ctl.integral, np.zeros(6))


def test_integral_limit_clamps():
    gains = F.ImpedanceGains(K=np.zeros(6), B=np.zeros(6), I=np.ones(6))
    lim = np.array([1e-4, np.inf, 1e-4, 1e-3, 1e-3, 1e-3])
    ctl = F.ImpedanceController(gains, integral_limit=lim)
    e = np.array([1.0, 1.0, -1.0, 1.0, -1.0, 0.0])
    for _ in range(100):
        ctl.wrench(e, np.zeros(6), 0.002)
    np.testing.assert_allclose(ctl.integral, [1e-4, 0.2, -1e-4, 1e-3, -1e-3, 0.0])


def test_impedance_signs_restore():
    ctl = F.ImpedanceController(F.paper_gains())
    dt = 0.002
    for i in range(6):
        e = np.zeros(6)
        e[i] = 0.01
        ctl.reset()
        F_imp = ctl.wrench(e, np.zeros(6), dt)
        assert F_imp[i] > 0.0 and np.count_nonzero(F_imp) == 1
        ctl.reset()
        W = ctl.desired_wrench(e, np.zeros(6), dt, 0.0, np.zeros(3))
        assert W[i] < 0.0  # positive error → restoring (negative) finger wrench
        ctl.reset()
        e_dot = np.zeros(6)
        e_dot[i] = 0.1
        assert ctl.desired_wrench(np.zeros(6), e_dot, dt, 0.0, np.zeros(3))[i] < 0.0  # damping


def test_desired_wrench_at_rest_is_gravity_compensation():
    ctl = F.ImpedanceController()
    W = ctl.desired_wrench(np.zeros(6), np.zeros(6), 0.002, MASS, np.zeros(3))
    np.testing.assert_allclose(W, [0, 0, MASS * G0, 0, 0, 0], atol=TOL_EXACT)
    a = np.array([0.1, -0.2, 0.3])
    W = ctl.desired_wrench(np.zeros(6), np.zeros(6), 0.002, MASS, a, gravity=(0, 0, -G0))
    np.testing.assert_allclose(W[:3], MASS * (a - [0, 0, -G0]), atol=TOL_EXACT)


def test_integral_compensates_mass_underestimate():
    """Object heavier than m̂ sags (e_z < 0): the integral term adds upward force."""
    ctl = F.ImpedanceController()
    e = np.array([0.0, 0.0, -0.001, 0, 0, 0])
    W1 = ctl.desired_wrench(e, np.zeros(6), 0.002, MASS, np.zeros(3))
    for _ in range(500):
        W2 = ctl.desired_wrench(e, np.zeros(6), 0.002, MASS, np.zeros(3))
    assert W2[2] > W1[2] > MASS * G0


def test_impedance_validation():
    ctl = F.ImpedanceController()
    with pytest.raises(ValueError, match="e_dot"):
        ctl.wrench(np.zeros(6), [np.nan] * 6, 0.002)
    with pytest.raises(ValueError, match="dt"):
        ctl.wrench(np.zeros(6), np.zeros(6), -1.0)
    with pytest.raises(ValueError, match="mass_estimate"):
        ctl.desired_wrench(np.zeros(6), np.zeros(6), 0.002, np.inf, np.zeros(3))


# ------------------------------------------------------------------------------- force QP
def assert_forces_in_cones(f: np.ndarray, n: np.ndarray, active: np.ndarray, mu: float):
    for k in range(4):
        fk = f[3 * k : 3 * k + 3]
        if active[k]:
            assert in_cone(fk, n[k], mu), (k, fk)
        else:
            np.testing.assert_array_equal(fk, np.zeros(3))


def test_force_qp_feasible_four_fingers():
    p, n, p_o = cylinder_grasp()
    active = np.ones(4, bool)
    for alpha, tol in ((ALPHA_TIGHT, TOL_WRENCH), (F.PAPER_ALPHA, TOL_WRENCH_PAPER)):
        fq = F.build_force_qp(p, n, p_o, active, W_LIFT, np.zeros(12), MU, alpha=alpha)
        assert isinstance(fq.qp, BoxQP) and fq.qp.A.shape == (30, 16)
        lam = solve_nnls(fq)
        f = fq.forces(lam)
        np.testing.assert_allclose(fq.wrench(lam), W_LIFT, atol=tol)
        np.testing.assert_allclose(fq.G @ f, W_LIFT, atol=tol)
        assert_forces_in_cones(f, n, active, MU)


def test_force_qp_feasible_three_fingers():
    p, n, p_o = cylinder_grasp()
    active = np.array([True, True, True, False])
    f_prev = np.tile([0.0, 0.0, 1.0], 4)  # the breaking finger had a force before
    fq = F.build_force_qp(p, n, p_o, active, W_LIFT, f_prev, MU, alpha=ALPHA_TIGHT)
    np.testing.assert_array_equal(fq.qp.ub[12:], 0.0)
    assert np.isinf(fq.qp.ub[:12]).all()
    lam = solve_nnls(fq)
    f = fq.forces(lam)
    np.testing.assert_array_equal(f[9:], 0.0)
    np.testing.assert_allclose(fq.wrench(lam), W_LIFT, atol=TOL_WRENCH)
    assert_forces_in_cones(f, n, active, MU)
    # even a λ violating ub on the inactive finger produces no force there
    np.testing.assert_array_equal(fq.forces(np.ones(16))[9:], 0.0)


@pytest.mark.parametrize("active", [np.ones(4, bool), np.array([True, False, True, True])])
def test_force_qp_minimum_normal_force(active):
    p, n, p_o = cylinder_grasp()
    f_min = 2.0
    fq = F.build_force_qp(p, n, p_o, active, W_LIFT, np.zeros(12), MU, alpha=ALPHA_TIGHT, f_min=f_min)
    lam = solve_nnls(fq)
    f = fq.forces(lam)
    for k in range(4):
        fn = -f[3 * k : 3 * k + 3] @ n[k]
        if active[k]:
            assert fn >= f_min - TOL_FMIN
        else:
            assert fn == 0.0
    np.testing.assert_allclose(fq.wrench(lam), W_LIFT, atol=TOL_WRENCH)
    assert_forces_in_cones(f, n, active, MU)
    f0 = fq.f0.reshape(4, 3)
    np.testing.assert_allclose(f0[active], -f_min * n[active], atol=TOL_EXACT)
    np.testing.assert_array_equal(f0[~active], 0.0)


def test_force_qp_least_squares_equals_cost():
    r = rng(10)
    for _ in range(50):
        p = r.normal(scale=0.05, size=(4, 3))
        n = random_unit(r, 4)
        p_o = r.normal(scale=0.05, size=3)
        active = r.random(4) < 0.75
        W = r.normal(size=6)
        f_prev = r.normal(size=12)
        alpha = r.uniform(0.001, 10.0, 3)
        f_min = r.uniform(0.0, 1.0)
        mu = r.uniform(0.2, 1.2)
        fq = F.build_force_qp(p, n, p_o, active, W, f_prev, mu, alpha=alpha, f_min=f_min)
        lam = r.exponential(size=16)
        f = fq.forces(lam)
        G = F.grasp_map(p, p_o, active)
        cost = (
            alpha[0] * f @ f
            + alpha[1] * (f - f_prev) @ (f - f_prev)
            + alpha[2] * (W - G @ f) @ (W - G @ f)
        )
        res = fq.qp.A @ lam - fq.qp.b
        np.testing.assert_allclose(res @ res, cost, rtol=TOL_COST_REL)
        np.testing.assert_allclose(fq.qp.objective(lam) + fq.qp.b @ fq.qp.b, cost, rtol=TOL_COST_REL)


def test_force_qp_gradient_matches_finite_differences():
    """∇ of eq. (12)'s cost in λ, H λ + g (H = 2AᵀA, g = −2Aᵀb of the QP handed to the
    solvers), by central finite differences of the cost itself."""
    r = rng(11)
    h = 1e-6
    for _ in range(20):
        p = r.normal(scale=0.05, size=(4, 3))
        n = random_unit(r, 4)
        p_o = r.normal(scale=0.05, size=3)
        active = r.random(4) < 0.75
        W, f_prev = r.normal(size=6), r.normal(size=12)
        alpha = r.uniform(0.001, 10.0, 3)
        fq = F.build_force_qp(p, n, p_o, active, W, f_prev, r.uniform(0.2, 1.2), alpha=alpha,
                              f_min=r.uniform(0.0, 1.0))
        G = F.grasp_map(p, p_o, active)

        def cost(lam):
            f = fq.forces(lam)
            return (alpha[0] * f @ f + alpha[1] * (f - f_prev) @ (f - f_prev)
                    + alpha[2] * (W - G @ f) @ (W - G @ f))

        lam = r.exponential(size=16)
        grad = fq.qp.H @ lam + fq.qp.g
        fd = np.array([(cost(lam + h * e) - cost(lam - h * e)) / (2 * h) for e in np.eye(16)])
        np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(grad).max()))


def test_force_qp_paper_defaults_and_f_min_zero_is_paper():
    p, n, p_o = cylinder_grasp()
    fq = F.build_force_qp(p, n, p_o, np.ones(4, bool), W_LIFT, np.zeros(12), MU)
    assert not fq.f0.any()
    np.testing.assert_array_equal(fq.B, F.pyramid_matrix(n, MU))
    s1, s2, s3 = np.sqrt(F.PAPER_ALPHA)
    np.testing.assert_allclose(fq.qp.A[:12], s1 * fq.B, rtol=0, atol=TOL_EXACT)
    np.testing.assert_allclose(fq.qp.A[12:24], s2 * fq.B, rtol=0, atol=TOL_EXACT)
    np.testing.assert_allclose(fq.qp.A[24:], s3 * fq.G @ fq.B, rtol=0, atol=TOL_EXACT * s3)
    np.testing.assert_allclose(fq.qp.b[24:], s3 * W_LIFT, rtol=0, atol=TOL_EXACT * s3)


def test_force_qp_validation():
    p, n, p_o = cylinder_grasp()
    ok = dict(p=p, n=n, p_o=p_o, active=np.ones(4, bool), W_des=W_LIFT, f_prev=np.zeros(12), mu=MU)
    bad_values = {
        "p": np.full((4, 3), np.nan),
        "n": np.zeros((3, 3)),
        "p_o": [0.0, np.inf, 0.0],
        "active": [1, 0, 2, 1],
        "W_des": np.full(6, np.nan),
        "f_prev": np.zeros(11),
        "mu": -0.1,
    }
    for name, val in bad_values.items():
        with pytest.raises(ValueError, match=name):
            F.build_force_qp(**{**ok, name: val})
    with pytest.raises(ValueError, match="alpha"):
        F.build_force_qp(**ok, alpha=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="f_min"):
        F.build_force_qp(**ok, f_min=np.nan)
    # f_prev as (4, 3) is accepted
    F.build_force_qp(**{**ok, "f_prev": np.zeros((4, 3))})


# --------------------------------------------------------------------------- joint torques
def test_joint_torques():
    r = rng(11)
    for _ in range(20):
        J = r.normal(size=(4, 3, 3))
        f = r.normal(size=12)
        N = r.normal(size=12)
        Jh = np.zeros((12, 12))
        for k in range(4):
            Jh[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = J[k]
        np.testing.assert_allclose(F.joint_torques(J, f, N), Jh.T @ f + N, atol=TOL_EXACT)
    with pytest.raises(ValueError, match="gravity_torque"):
        F.joint_torques(J, f, np.zeros(11))


def test_force_qp_iterated_on_its_own_solution_converges_to_the_qp_without_alpha2():
    """GaitConfig.start_check_forces = "converged": eq. (12) re-solved with f_prev = its
    last solution (the controller from tick to tick, same contacts and wrench) converges
    to eq. (12) without its α2‖f − f_prev‖² term, from any start: the fixed point the
    start check judges. Random three-finger grasps (seeded), from the four-finger
    squeeze of before the gait."""
    r = rng(40)
    alpha = F.PAPER_ALPHA
    for trial in range(10):
        p, n, p_o = cylinder_grasp()
        n = n + 0.15 * r.normal(size=(4, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        p = p_o + RADIUS * n
        active = np.ones(4, bool)
        active[r.integers(4)] = False
        W = W_LIFT + np.concatenate((0.5 * r.normal(size=3), 0.01 * r.normal(size=3)))
        f_prev = (-3.0 * n).reshape(12)  # the grasp's squeeze before the gait
        target = F.build_force_qp(p, n, p_o, active, W, f_prev, MU, alpha=(alpha[0], 0.0, alpha[2]))
        f_fix = target.forces(solve_nnls(target))
        f = f_prev
        for _ in range(200):
            fq = F.build_force_qp(p, n, p_o, active, W, f, MU, alpha=alpha)
            f = fq.forces(solve_nnls(fq))
        np.testing.assert_allclose(f, f_fix, rtol=0, atol=1e-6, err_msg=f"trial {trial}")
        first = F.build_force_qp(p, n, p_o, active, W, f_prev, MU, alpha=alpha)
        assert np.abs(first.forces(solve_nnls(first)) - f_fix).max() > 1e-3  # the start tick differs
