"""Exact reference backends against independent dense references.

- Gait LP (paper eq. 8), :class:`ExactLP`: against ``scipy.optimize.linprog`` (HiGHS).
- Force QP (paper eq. 12), :class:`ExactQP`: against ``scipy.optimize.lsq_linear`` (BVLS).

This module also holds the seeded instance generators shared with ``test_backends.py``
and ``bench/solver_timing.py`` (streams shaped like the controller's per-tick problems).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog, lsq_linear, nnls

from stack.solvers.exact import MAX_LP_VARIABLES, ExactLP, ExactQP
from stack.solvers.problems import BoxQP, LinearProgram, ProblemError

#: Random instances per check.
N_INSTANCES = 1000
#: |objective(exact) − objective(HiGHS)| for the LP [units of cᵀx].
LP_OBJ_TOL = 1e-9
#: Largest constraint violation of the exact LP solution [units of x].
LP_FEAS_TOL = 1e-9
#: |obj(exact) − obj(BVLS)| / max(|obj|, ‖b‖²) for the QP (‖b‖² is the cost scale) [1].
QP_OBJ_RTOL = 1e-9
#: max |f(exact) − f(BVLS)| over the 12 contact-force components, f = Bλ [N].
QP_FORCE_TOL = 1e-6
#: HiGHS feasibility tolerances for the LP reference (its default 1e-7 is too loose).
HIGHS_TOL = 1e-10

SEED_LP = 8_2017
SEED_QP = 12_2017


# ----------------------------------------------------------------------------------------
# instance generators (gait LP, eq. 8)
# ----------------------------------------------------------------------------------------
#: Joint-velocity bounds of the breaking finger [rad/s] and σ range of (8d) [rad/s].
QDOT_MAX = 1.0
SIGMA_RANGE = (0.002, 0.5)
#: Probability that an entry of the equality row a_eq is exactly zero.
P_ZERO_A = 0.15


def _on_plane(a: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Project ``y`` on ``aᵀx = 0`` and shrink it into ``[−QDOT_MAX, QDOT_MAX]ⁿ``."""
    aa = float(a @ a)
    if aa > 0.0:
        y = y - a * (float(a @ y) / aa)
    m = float(np.max(np.abs(y), initial=0.0)) / QDOT_MAX
    return y / m if m > 1.0 else y


def gait_lp(c, a, x_prev, sigma: float) -> LinearProgram:
    """LP of eq. (8): ``min cᵀx, aᵀx = 0, box = [−1, 1]ⁿ ∩ [x_prev − σ, x_prev + σ]``."""
    lb = np.maximum(-QDOT_MAX, x_prev - sigma)
    ub = np.minimum(QDOT_MAX, x_prev + sigma)
    return LinearProgram(c=c, a_eq=a, b_eq=0.0, lb=lb, ub=ub)


def _random_a(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=n)
    return np.where(rng.random(n) < P_ZERO_A, 0.0, a)


def random_gait_lp(rng: np.random.Generator, n: int = 3) -> LinearProgram:
    """An independent random gait LP (feasible: x_prev lies on the plane, in the box)."""
    a = _random_a(rng, n)
    x_prev = _on_plane(a, rng.uniform(-QDOT_MAX, QDOT_MAX, n))
    return gait_lp(rng.normal(size=n), a, x_prev, rng.uniform(*SIGMA_RANGE))


def gait_lp_stream(seed: int, count: int, p_jump: float = 0.02):
    """``count`` slowly varying gait LPs, like consecutive control ticks.

    Each tick: c and a_eq drift by 2 % (zero entries stay zero), σ drifts by 5 %, and the
    box centre x_prev moves half-way toward the box corner favoured by −c (where the
    previous optimum was) and back onto the new plane. With probability ``p_jump`` all
    data are redrawn (a contact switch / new gait phase).
    """
    rng = np.random.default_rng(seed)
    c = rng.normal(size=3)
    a = _random_a(rng, 3)
    x = _on_plane(a, rng.uniform(-QDOT_MAX, QDOT_MAX, 3))
    sigma = rng.uniform(*SIGMA_RANGE)
    for _ in range(count):
        if rng.random() < p_jump:
            c = rng.normal(size=3)
            a = _random_a(rng, 3)
            x = _on_plane(a, rng.uniform(-QDOT_MAX, QDOT_MAX, 3))
            sigma = rng.uniform(*SIGMA_RANGE)
        else:
            c = c + 0.02 * rng.normal(size=3)
            a = np.where(a == 0.0, 0.0, a + 0.02 * rng.normal(size=3))
            sigma = float(np.clip(sigma * math.exp(0.05 * rng.normal()), *SIGMA_RANGE))
            x = _on_plane(a, x)
        problem = gait_lp(c, a, x, sigma)
        yield problem
        corner = np.where(c > 0.0, problem.lb, problem.ub)
        x = x + 0.5 * (corner - x)


def lp_vertices(problem: LinearProgram, tol: float = 1e-12) -> np.ndarray:
    """All vertices of box ∩ plane by brute force (numpy, independent of ExactLP), (k, n)."""
    n = problem.n
    a, b, lb, ub = problem.a_eq, problem.b_eq, problem.lb, problem.ub
    corners = np.array(
        [[ub[i] if (k >> i) & 1 else lb[i] for i in range(n)] for k in range(2**n)]
    )
    out = [v for v in corners if abs(a @ v - b) <= tol]
    for j in range(n):
        if a[j] == 0.0:
            continue
        for v in corners[(corners[:, j] == lb[j])]:
            xj = (b - a @ v + a[j] * v[j]) / a[j]
            if lb[j] - tol <= xj <= ub[j] + tol:
                w = v.copy()
                w[j] = min(max(xj, lb[j]), ub[j])
                out.append(w)
    return np.array(out).reshape(-1, n)


def infeasible_lp(rng: np.random.Generator) -> LinearProgram:
    """A box lying strictly on one side of the plane ``aᵀx = 0``."""
    a = rng.normal(size=3)
    lo = rng.uniform(0.05, 0.5, 3)
    hi = lo + rng.uniform(0.01, 0.5, 3)
    lb, ub = np.where(a > 0, lo, -hi), np.where(a > 0, hi, -lo)  # aᵢxᵢ > 0 on the box
    return LinearProgram(c=rng.normal(size=3), a_eq=a, b_eq=0.0, lb=lb, ub=ub)


# ----------------------------------------------------------------------------------------
# instance generators (force QP, eq. 12)
# ----------------------------------------------------------------------------------------
N_CONTACTS = 4
N_EDGES = 4
#: Paper Sec. 6.2 weights (α1, α2, α3) of eq. (12a).
ALPHA = (0.01, 0.01, 1000.0)
GRAVITY = 9.81


def _skew(p: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _tangents(nrm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    seed = np.array([1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(nrm, seed)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(nrm, t1)


def force_qp(points, normals, mu, active, w_des, f_prev) -> tuple[BoxQP, np.ndarray]:
    """Force QP of eq. (12) in the pyramid coefficients λ (16,) and its pyramid matrix B.

    ``min α1‖Bλ‖² + α2‖Bλ − f_prev‖² + α3‖G Bλ − W_des‖²``, ``λ ≥ 0``: pyramid edges
    ``(−n + μ t)/√(1+μ²)`` (eq. 12d), ``A`` of shape (12 + 12 + 6, 16); an inactive contact
    (breaking finger, eq. 12e) has zero B block and G columns and ``ub = 0``.
    """
    B = np.zeros((3 * N_CONTACTS, N_EDGES * N_CONTACTS))
    G = np.zeros((6, 3 * N_CONTACTS))
    for i in range(N_CONTACTS):
        if not active[i]:
            continue
        nrm = normals[i]
        t1, t2 = _tangents(nrm)
        for k, t in enumerate((t1, -t1, t2, -t2)):
            B[3 * i : 3 * i + 3, N_EDGES * i + k] = (-nrm + mu * t) / math.sqrt(1 + mu * mu)
        G[:3, 3 * i : 3 * i + 3] = np.eye(3)
        G[3:, 3 * i : 3 * i + 3] = _skew(points[i])
    s1, s2, s3 = np.sqrt(ALPHA)
    A = np.vstack([s1 * B, s2 * B, s3 * (G @ B)])
    b = np.concatenate([np.zeros(3 * N_CONTACTS), s2 * f_prev, s3 * w_des])
    ub = np.repeat(np.where(active, np.inf, 0.0), N_EDGES)
    return BoxQP(A=A, b=b, lb=np.zeros(N_EDGES * N_CONTACTS), ub=ub), B


class _Grasp:
    """State of a 4-finger grasp of a sphere-like object (radius 3-5 cm)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.redraw()

    def redraw(self) -> None:
        rng = self.rng
        d = rng.normal(size=(N_CONTACTS, 3))
        self.normals = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.radius = rng.uniform(0.03, 0.05)
        self.mu = rng.uniform(0.3, 1.0)
        self.mass = rng.uniform(0.05, 0.5)
        self.w_extra = np.concatenate([0.3 * rng.normal(size=3), 0.01 * rng.normal(size=3)])
        self.active = np.ones(N_CONTACTS, dtype=bool)
        if rng.random() < 0.5:  # a breaking finger
            self.active[rng.integers(N_CONTACTS)] = False
        if rng.random() < 0.05:  # and a lost contact
            self.active[rng.integers(N_CONTACTS)] = False
        self.f_prev = rng.normal(scale=1.0, size=3 * N_CONTACTS)

    def drift(self) -> None:
        rng = self.rng
        d = self.normals + 0.005 * rng.normal(size=self.normals.shape)
        self.normals = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.w_extra = self.w_extra + np.concatenate(
            [0.02 * rng.normal(size=3), 0.001 * rng.normal(size=3)]
        )
        if rng.random() < 0.01:  # finger switch of the gait
            self.active[:] = True
            self.active[rng.integers(N_CONTACTS)] = False

    def problem(self) -> tuple[BoxQP, np.ndarray]:
        w = self.w_extra.copy()
        w[2] += self.mass * GRAVITY
        return force_qp(
            self.radius * self.normals, self.normals, self.mu, self.active, w, self.f_prev
        )


def random_force_qp(rng: np.random.Generator) -> tuple[BoxQP, np.ndarray]:
    """An independent random force QP and its pyramid matrix B (forces f = Bλ)."""
    return _Grasp(rng).problem()


def _nnls_forces(problem: BoxQP, B: np.ndarray) -> np.ndarray:
    free = np.isposinf(problem.ub)
    lam = np.zeros(problem.n)
    if free.any():
        lam[free] = nnls(problem.A[:, free], problem.b)[0]
    return B @ lam


def force_qp_stream(seed: int, count: int, p_jump: float = 0.02):
    """``count`` slowly varying force QPs ``(BoxQP, B)``, like consecutive control ticks.

    Normals drift, the desired wrench drifts, ``f_prev`` is the previous tick's optimal
    force (computed here with scipy's ``nnls``), occasionally the breaking finger changes;
    with probability ``p_jump`` the grasp is redrawn.
    """
    rng = np.random.default_rng(seed)
    grasp = _Grasp(rng)
    for _ in range(count):
        if rng.random() < p_jump:
            grasp.redraw()
        else:
            grasp.drift()
        problem, B = grasp.problem()
        yield problem, B
        grasp.f_prev = _nnls_forces(problem, B)


def qp_objective_scale(problem: BoxQP, objective: float) -> float:
    """Scale for relative QP objective errors: ``max(|obj|, ‖b‖²)`` (cost in [−‖b‖², 0])."""
    return max(abs(objective), float(problem.b @ problem.b), 1e-300)


# ----------------------------------------------------------------------------------------
# exact LP
# ----------------------------------------------------------------------------------------
def _highs(problem: LinearProgram):
    return linprog(
        problem.c,
        A_eq=problem.a_eq.reshape(1, -1),
        b_eq=[problem.b_eq],
        bounds=list(zip(problem.lb, problem.ub)),
        method="highs",
        options={
            "primal_feasibility_tolerance": HIGHS_TOL,
            "dual_feasibility_tolerance": HIGHS_TOL,
        },
    )


def _check_lp_against_highs(problem: LinearProgram, solver: ExactLP) -> None:
    ref = _highs(problem)
    sol = solver.solve(problem)
    if ref.status == 2:
        assert sol.status == "infeasible" and sol.x is None
        return
    assert ref.status == 0, ref.message
    assert sol.status == "solved", sol.message
    assert sol.violation <= LP_FEAS_TOL
    assert abs(sol.objective - ref.fun) <= LP_OBJ_TOL, (sol.objective, ref.fun, problem)
    assert sol.objective == pytest.approx(float(problem.c @ sol.x), abs=1e-15)


def test_exact_lp_matches_highs_on_gait_lps():
    rng = np.random.default_rng(SEED_LP)
    solver = ExactLP()
    for _ in range(N_INSTANCES):
        problem = random_gait_lp(rng)
        _check_lp_against_highs(problem, solver)


def test_exact_lp_matches_highs_on_a_stream():
    solver = ExactLP()
    for problem in gait_lp_stream(SEED_LP + 1, N_INSTANCES // 2):
        _check_lp_against_highs(problem, solver)


@pytest.mark.parametrize("n", [1, 2, 4, 5, MAX_LP_VARIABLES])
def test_exact_lp_general_sizes(n):
    rng = np.random.default_rng(SEED_LP + n)
    solver = ExactLP()
    for _ in range(100):
        _check_lp_against_highs(random_gait_lp(rng, n), solver)


def test_exact_lp_optimum_is_a_best_vertex():
    rng = np.random.default_rng(SEED_LP + 7)
    solver = ExactLP()
    for _ in range(200):
        problem = random_gait_lp(rng)
        verts = lp_vertices(problem)
        sol = solver.solve(problem)
        assert abs(sol.objective - float(np.min(verts @ problem.c))) <= LP_OBJ_TOL


def test_exact_lp_infeasible():
    rng = np.random.default_rng(SEED_LP + 8)
    solver = ExactLP()
    for _ in range(100):
        problem = infeasible_lp(rng)
        assert not problem.is_feasible()
        sol = solver.solve(problem)
        assert sol.status == "infeasible"
        assert sol.x is None and not sol.success
        assert math.isnan(sol.objective) and math.isnan(sol.violation)


def test_exact_lp_zero_equality_row():
    c = np.array([1.0, -2.0, 0.5])
    lb, ub = np.array([-0.3, -0.2, -0.1]), np.array([0.4, 0.5, 0.6])
    sol = ExactLP().solve(LinearProgram(c=c, a_eq=np.zeros(3), b_eq=0.0, lb=lb, ub=ub))
    assert sol.status == "solved"
    np.testing.assert_array_equal(sol.x, [-0.3, 0.5, -0.1])
    assert sol.objective == pytest.approx(float(c @ sol.x))
    sol = ExactLP().solve(LinearProgram(c=c, a_eq=np.zeros(3), b_eq=0.3, lb=lb, ub=ub))
    assert sol.status == "infeasible" and sol.x is None


def test_exact_lp_degenerate_boxes():
    """Fixed variables (lb = ub) and a plane touching the box at one vertex only."""
    solver = ExactLP()
    p = LinearProgram(
        c=[1.0, 1.0, 1.0], a_eq=[1.0, 1.0, 1.0], b_eq=0.0, lb=[0.0, 0.0, 0.0], ub=[1.0, 1.0, 1.0]
    )
    sol = solver.solve(p)
    assert sol.status == "solved"
    np.testing.assert_array_equal(sol.x, [0.0, 0.0, 0.0])
    p = LinearProgram(
        c=[0.3, -1.0, 2.0], a_eq=[1.0, 2.0, -1.0], b_eq=0.1, lb=[0.1, -1.0, 0.0],
        ub=[0.1, 1.0, 0.0],
    )
    sol = solver.solve(p)
    assert sol.status == "solved"
    np.testing.assert_allclose(sol.x, [0.1, 0.0, 0.0], atol=1e-15)
    # a vertex hit only up to rounding: 0.1 + 0.2 − 0.3 ≠ 0 in floating point
    p = LinearProgram(
        c=[1.0, 1.0, -1.0], a_eq=[1.0, 1.0, -1.0], b_eq=0.0, lb=[0.1, 0.2, 0.3], ub=[0.5, 0.5, 0.3]
    )
    sol = solver.solve(p)
    assert sol.status == "solved" and sol.violation <= 1e-15


def test_exact_lp_too_many_variables():
    n = MAX_LP_VARIABLES + 1
    p = LinearProgram(c=np.ones(n), a_eq=np.ones(n), b_eq=0.0, lb=-np.ones(n), ub=np.ones(n))
    with pytest.raises(ProblemError, match=f"n <= {MAX_LP_VARIABLES}"):
        ExactLP().solve(p)


def test_exact_lp_settings_validated():
    with pytest.raises(ValueError, match="feas_tol"):
        ExactLP(feas_tol=-1.0)


# ----------------------------------------------------------------------------------------
# exact QP
# ----------------------------------------------------------------------------------------
def _bvls(problem: BoxQP) -> np.ndarray:
    """Reference λ from scipy's BVLS on the free columns (lsq_linear needs lb < ub)."""
    free = np.isposinf(problem.ub)
    lam = np.zeros(problem.n)
    if free.any():
        res = lsq_linear(
            problem.A[:, free], problem.b, bounds=(0.0, np.inf), method="bvls", tol=1e-14
        )
        assert res.success, res.message
        lam[free] = res.x
    return lam


def _check_qp_against_bvls(problem: BoxQP, B: np.ndarray, solver: ExactQP) -> None:
    ref = _bvls(problem)
    sol = solver.solve(problem)
    assert sol.status == "solved", sol.message
    assert sol.violation == 0.0
    ref_obj = problem.objective(ref)
    scale = qp_objective_scale(problem, ref_obj)
    assert abs(sol.objective - ref_obj) <= QP_OBJ_RTOL * scale
    assert np.max(np.abs(B @ sol.x - B @ ref)) <= QP_FORCE_TOL
    assert sol.objective <= ref_obj + QP_OBJ_RTOL * scale  # nnls is not worse than BVLS
    np.testing.assert_array_equal(sol.x[~np.isposinf(problem.ub)], 0.0)


def test_exact_qp_matches_bvls_on_force_qps():
    rng = np.random.default_rng(SEED_QP)
    solver = ExactQP()
    for _ in range(N_INSTANCES):
        problem, B = random_force_qp(rng)
        _check_qp_against_bvls(problem, B, solver)


def test_exact_qp_matches_bvls_on_a_stream():
    solver = ExactQP()
    for problem, B in force_qp_stream(SEED_QP + 1, N_INSTANCES // 2):
        _check_qp_against_bvls(problem, B, solver)


def test_exact_qp_all_switched_off():
    rng = np.random.default_rng(SEED_QP + 2)
    A = rng.normal(size=(30, 16))
    p = BoxQP(A=A, b=rng.normal(size=30), lb=np.zeros(16), ub=np.zeros(16))
    sol = ExactQP().solve(p)
    assert sol.status == "solved"
    np.testing.assert_array_equal(sol.x, np.zeros(16))
    assert sol.objective == 0.0


@pytest.mark.parametrize(
    ("lb", "ub", "match"),
    [
        (np.r_[0.0, -1.0, 0.0], np.full(3, np.inf), r"lb\[1\]"),
        (np.zeros(3), np.r_[np.inf, np.inf, 2.0], r"ub\[2\]"),
    ],
)
def test_exact_qp_rejects_other_bounds(lb, ub, match):
    p = BoxQP(A=np.eye(3), b=np.ones(3), lb=lb, ub=ub)
    with pytest.raises(ProblemError, match=match):
        ExactQP().solve(p)


def test_exact_qp_max_iter_status():
    rng = np.random.default_rng(SEED_QP + 3)
    problem, _ = random_force_qp(rng)
    sol = ExactQP(maxiter=1).solve(problem)
    assert sol.status in ("solved", "max_iter")
    if sol.status == "max_iter":
        assert sol.x is None and "iterations" in sol.message
