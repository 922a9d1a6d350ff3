"""Exact reference backends (name ``"exact"``).

- :class:`ExactLP` — the gait LP (paper eq. 8) by vertex enumeration of box ∩ plane.
- :class:`ExactQP` — the contact-force QP (paper eq. 12) as non-negative least squares.

Both are closed-form / finite active-set methods: no tolerances to tune, and they serve
as ground truth for the iterative backends (:mod:`.proxsuite_backend`, :mod:`.piqp_backend`).
Non-finite data gives status ``"invalid"`` (``nnls`` would raise on it; the vertex
enumeration would report a NaN LP "infeasible" or "solve" it), see :mod:`.base`.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy
from scipy.optimize import nnls

from .base import LPSolver, QPSolver, check_lp, check_qp
from .problems import BoxQP, LinearProgram, ProblemError, Solution

#: Largest number of LP variables the enumeration accepts (n · 2ⁿ⁻¹ box edges).
MAX_LP_VARIABLES = 6

# _EDGES[n] = [(j, others), ...]: the free coordinate j of a box edge and the coordinates
# held at a bound. Built once per n.
_EDGES: dict[int, list[tuple[int, tuple[int, ...]]]] = {}


def _edges(n: int) -> list[tuple[int, tuple[int, ...]]]:
    edges = _EDGES.get(n)
    if edges is None:
        edges = [(j, tuple(i for i in range(n) if i != j)) for j in range(n)]
        _EDGES[n] = edges
    return edges


def _lp3(
    c: list[float], a: list[float], b: float, lb: list[float], ub: list[float], tol: float
) -> tuple[float, float, float] | None:
    """:func:`_lp_edges` unrolled for n = 3 (the gait LP): 12 box edges, 4 per free axis."""
    c0, c1, c2 = c
    a0, a1, a2 = a
    l0, l1, l2 = lb
    u0, u1, u2 = ub
    best = math.inf
    bx = None
    if a0 != 0.0:
        t = tol * (1.0 + abs(l0) + abs(u0))
        lo, hi = l0 - t, u0 + t
        for v1, v2 in ((l1, l2), (u1, l2), (l1, u2), (u1, u2)):
            x0 = (b - a1 * v1 - a2 * v2) / a0
            if lo <= x0 <= hi:
                x0 = l0 if x0 < l0 else (u0 if x0 > u0 else x0)
                val = c0 * x0 + c1 * v1 + c2 * v2
                if val < best:
                    best = val
                    bx = (x0, v1, v2)
    if a1 != 0.0:
        t = tol * (1.0 + abs(l1) + abs(u1))
        lo, hi = l1 - t, u1 + t
        for v0, v2 in ((l0, l2), (u0, l2), (l0, u2), (u0, u2)):
            x1 = (b - a0 * v0 - a2 * v2) / a1
            if lo <= x1 <= hi:
                x1 = l1 if x1 < l1 else (u1 if x1 > u1 else x1)
                val = c0 * v0 + c1 * x1 + c2 * v2
                if val < best:
                    best = val
                    bx = (v0, x1, v2)
    if a2 != 0.0:
        t = tol * (1.0 + abs(l2) + abs(u2))
        lo, hi = l2 - t, u2 + t
        for v0, v1 in ((l0, l1), (u0, l1), (l0, u1), (u0, u1)):
            x2 = (b - a0 * v0 - a1 * v1) / a2
            if lo <= x2 <= hi:
                x2 = l2 if x2 < l2 else (u2 if x2 > u2 else x2)
                val = c0 * v0 + c1 * v1 + c2 * x2
                if val < best:
                    best = val
                    bx = (v0, v1, x2)
    return bx


def _lp_edges(
    c: list[float], a: list[float], b: float, lb: list[float], ub: list[float], tol: float
) -> list[float] | tuple[float, ...] | None:
    """Best crossing of a box edge with the plane ``aᵀx = b`` for ``min cᵀx`` (any n).

    An edge holds every coordinate but one (``j``, with ``a_j ≠ 0``) at a bound; ``x_j``
    follows from the equality and is kept if within ``[lb_j, ub_j]`` (up to ``tol`` scaled
    by ``1 + |lb_j| + |ub_j|``, then clipped). Returns None if no edge crosses the plane.
    """
    n = len(c)
    best_val = math.inf
    best: tuple[int, int, float, tuple[int, ...]] | None = None
    for j, others in _edges(n):
        aj = a[j]
        if aj == 0.0:
            continue
        # Partial sums over the 2^(n-1) bound choices of the other coordinates; bit p of
        # the list index k is 1 when others[p] sits at its upper bound.
        sa = [0.0]
        sc = [0.0]
        for i in others:
            ai, ci, lo, hi = a[i], c[i], lb[i], ub[i]
            sa = [s + ai * lo for s in sa] + [s + ai * hi for s in sa]
            sc = [s + ci * lo for s in sc] + [s + ci * hi for s in sc]
        lo_j, hi_j, cj = lb[j], ub[j], c[j]
        tj = tol * (1.0 + abs(lo_j) + abs(hi_j))
        lo_t, hi_t = lo_j - tj, hi_j + tj
        for k in range(len(sa)):
            xj = (b - sa[k]) / aj
            if lo_t <= xj <= hi_t:
                # Clip the rounding overshoot (at most tj) back into the box.
                xj = lo_j if xj < lo_j else (hi_j if xj > hi_j else xj)
                val = sc[k] + cj * xj
                if val < best_val:
                    best_val = val
                    best = (j, k, xj, others)
    if best is None:
        return None
    j, k, xj, others = best
    x = [0.0] * n
    x[j] = xj
    for p, i in enumerate(others):
        x[i] = ub[i] if (k >> p) & 1 else lb[i]
    return x


def _lp_optimum(
    c: list[float], a: list[float], b: float, lb: list[float], ub: list[float], tol: float
) -> list[float] | tuple[float, ...] | None:
    """Best vertex of ``{lb ≤ x ≤ ub, aᵀx = b}`` for ``min cᵀx``, or None if it is empty.

    Plain Python floats: for n = 3 the 12 box edges are cheaper in a loop than through
    numpy. A vertex of box ∩ plane is either where a box edge crosses the plane
    transversally, or a box vertex lying on the plane; the latter is also the crossing of
    any edge through it along an axis with ``a_j ≠ 0``, so only ``a = 0`` needs the box
    vertices themselves: then the whole box is feasible if ``|b| ≤ tol`` (best box vertex)
    and nothing is otherwise.
    """
    x = _lp3(c, a, b, lb, ub, tol) if len(c) == 3 else _lp_edges(c, a, b, lb, ub, tol)
    if x is not None:
        return x
    if any(ai != 0.0 for ai in a) or abs(b) > tol:
        return None
    return [lb[i] if c[i] >= 0.0 else ub[i] for i in range(len(c))]


def _nnls(A: np.ndarray, b: np.ndarray, maxiter: int | None) -> np.ndarray:
    """``scipy.optimize.nnls(A, b, maxiter=maxiter)[0]`` (public API only)."""
    return nnls(A, b, maxiter=maxiter)[0]


class ExactLP(LPSolver):
    """Gait LP (paper eq. 8) solved exactly by enumerating the vertices of box ∩ plane.

    ``min cᵀx  s.t.  lb ≤ x ≤ ub,  a_eqᵀx = b_eq`` with ``n ≤ 6`` variables (n = 3 in the
    gait planner: the joint velocities q̇ of the breaking finger [rad/s]). The box is
    bounded, so the optimum is attained at a vertex; ties between vertices are broken
    arbitrarily (the returned x may be any optimal vertex).

    Args:
        feas_tol: Relative tolerance for accepting an edge crossing that falls just
            outside its bounds by rounding, scaled by ``1 + |lb_j| + |ub_j|``; the
            crossing is then clipped into the box. Also the tolerance on ``|b_eq|`` when
            ``a_eq = 0``.
    """

    name = "exact"
    library = f"numpy {np.__version__} (vertex enumeration in stack.solvers.exact)"

    def __init__(self, *, feas_tol: float = 1e-12) -> None:
        if not feas_tol >= 0.0:
            raise ValueError(f"feas_tol must be >= 0, got {feas_tol!r}")
        self.feas_tol = float(feas_tol)

    def reset(self) -> None:
        """Nothing to drop: the method keeps no state between solves."""

    def solve(self, problem: LinearProgram) -> Solution:
        t0 = time.perf_counter()
        fault = check_lp(problem)
        if fault is not None:
            return self._rejected(fault, t0)
        n = problem.n
        if n > MAX_LP_VARIABLES:
            raise ProblemError(
                f"ExactLP enumerates box edges: n <= {MAX_LP_VARIABLES}, got n = {n}"
            )
        c = problem.c.tolist()
        xs = _lp_optimum(
            c, problem.a_eq.tolist(), problem.b_eq, problem.lb.tolist(), problem.ub.tolist(),
            self.feas_tol,
        )
        x = None if xs is None else np.array(xs)
        elapsed = time.perf_counter() - t0
        if x is None:
            return Solution(
                x=None, status="infeasible", solver=self.name, solve_time_s=elapsed,
                message="the equality plane does not meet the box",
            )
        return Solution(
            x=x,
            status="solved",
            solver=self.name,
            objective=math.fsum(ci * xi for ci, xi in zip(c, xs)),
            violation=problem.violation(x),
            iterations=0,
            solve_time_s=elapsed,
        )


class ExactQP(QPSolver):
    """Force QP (paper eq. 12) solved exactly as non-negative least squares.

    Requires the force-QP bound pattern: ``lb = 0`` and each ``ub`` either ``0`` (pyramid
    coefficient switched off: breaking finger, lost contact) or ``+inf``. The variables
    with ``ub = +inf`` are solved by :func:`scipy.optimize.nnls` (Lawson–Hanson active
    set, exact up to rounding) on the matching columns of ``A``; the others stay at 0.
    λ is not unique in general (4 pyramid edges per 3-D force) but ``A x`` is.

    Args:
        maxiter: Iteration bound passed to ``nnls`` (``None``: scipy's default ``3 n``).
            Reaching it gives status ``"max_iter"``.
    """

    name = "exact"
    library = f"scipy {scipy.__version__} (nnls)"

    def __init__(self, *, maxiter: int | None = None) -> None:
        if maxiter is not None and (int(maxiter) != maxiter or maxiter < 1):
            raise ValueError(f"maxiter must be a positive integer or None, got {maxiter!r}")
        self.maxiter = None if maxiter is None else int(maxiter)

    def reset(self) -> None:
        """Nothing to drop: ``nnls`` is always started cold."""

    @staticmethod
    def free_mask(problem: BoxQP) -> np.ndarray:
        """Boolean mask of the variables with ``ub = +inf``; raises on other bounds."""
        ub = problem.ub
        free = ub == np.inf  # == np.isposinf(ub) for a float array
        # fast path: one cheap test per bound; the messages below are built only on failure
        if not problem.lb.any() and not (ub != 0.0)[~free].any():
            return free
        bad_lb = np.flatnonzero(problem.lb != 0.0)
        if bad_lb.size:
            i = int(bad_lb[0])
            raise ProblemError(
                f"ExactQP needs lb == 0; lb[{i}] = {problem.lb[i]!r} "
                f"(offending indices {bad_lb.tolist()})"
            )
        free = np.isposinf(problem.ub)
        bad_ub = np.flatnonzero(~free & (problem.ub != 0.0))
        if bad_ub.size:
            i = int(bad_ub[0])
            raise ProblemError(
                f"ExactQP needs each ub to be 0 or +inf; ub[{i}] = {problem.ub[i]!r} "
                f"(offending indices {bad_ub.tolist()})"
            )
        return free

    def solve(self, problem: BoxQP) -> Solution:
        t0 = time.perf_counter()
        fault = check_qp(problem, least_squares=True)
        if fault is not None:
            return self._rejected(fault, t0)
        free = self.free_mask(problem)
        x = np.zeros(problem.n)
        status, message = "solved", ""
        if free.any():
            try:
                x[free] = _nnls(problem.A[:, free], problem.b, self.maxiter)
            except RuntimeError as exc:  # scipy: "Maximum number of iterations reached."
                status, message = "max_iter", str(exc)
        elapsed = time.perf_counter() - t0
        if status != "solved":
            return self._solution(problem, None, status, 0, elapsed, message)
        return self._solution(problem, x, status, 0, elapsed)
