"""ProxQP backends (name ``"proxsuite"``): ``proxsuite.proxqp.dense.QP`` with native boxes.

- :class:`ProxsuiteLP` — the gait LP (paper eq. 8): ``H = 0`` (passed as ``None``), one
  equality row, box ``lb ≤ x ≤ ub``.
- :class:`ProxsuiteQP` — the contact-force QP (paper eq. 12): ``H = 2AᵀA``, ``g = −2Aᵀb``,
  box ``lb ≤ x ≤ ub``.

The ``QP`` object is built once (``init``) and then fed with ``update(...)`` every tick
and solved with ``initial_guess = WARM_START_WITH_PREVIOUS_RESULT`` (the previous primal
and dual solution and proximal parameters). It is rebuilt when the number of variables
changes, after :meth:`reset`, and after any solve that did not end ``"solved"`` (the
iterate of a failed solve is a poor warm start).

Settings (see ``/work/shared/notes/measured-facts.md``, "Solvers"): ProxQP's defaults are
**not** accurate on these problems, and the measured-facts settings alone are not enough
either. Constructor defaults, with numbers from streams of the generators in
``tests/stack/solvers/test_exact.py`` (paper weights α = (0.01, 0.01, 1000)) against
:mod:`.exact`:

- ``eps_abs = 1e-9``, ``eps_rel = 0`` (LP and QP); for the LP also
  ``eps_primal_inf = eps_dual_inf = 0`` (otherwise PRIMAL_INFEASIBLE on feasible LPs,
  13 % of ticks cold). The measured-facts QP value 1e-7 is too loose for the forces: the
  cost is flat (curvature α1 + α2 = 0.02) in the force directions that do not change the
  wrench, and cold solves were off by up to 5e-2 N (7 of 20000), warm ones by 3e-4 N.
- ``check_duality_gap = True``, ``eps_duality_gap_abs = 1e-9``, ``eps_duality_gap_rel =
  0``. By default ProxQP stops on the primal and dual residuals only, and a warm start
  can stop after 1-2 iterations on the wrong active set. Without the gap test (6 streams
  × 2000 ticks): LP objective errors up to 1e-3 (33 of 12000 ticks above 1e-8, x off by
  7e-4), QP forces off by 4e-2 N to 1.5 N (varies between identical runs, see below).
- ``complementarity_tol = 1e-7`` (LP) / ``1e-6`` (QP): even with the gap test, warm starts
  were accepted as PROXQP_SOLVED with wrong-sign box multipliers, e.g. z_i = +2.08
  ("upper bound active") on a λ_i = 0 whose upper bound is +inf, force error 12 N; or
  z_i = +3.2e-5 on a λ_i that should be 4e-4, force error 2.8e-4 N. ProxQP's gap only
  sums the multipliers its active set flags, so they pass. Each solved result is checked
  here: ``max_i |z_i| · min(distance of x_i to the bound z_i claims active, 1)`` must not
  exceed ``complementarity_tol``; otherwise the solve counts as failed.
- ``max_iter = max_iter_in = 50``. ``max_iter`` does not bound ProxQP's inner loop
  (``max_iter_in``, default 1500): one warm LP tick ran 3008 inner iterations (5 outer),
  20 ms. Cold solves need ≤ 19 (LP) / ≤ 44 (QP, eps_abs 1e-7) iterations here.
- ``retry_cold = True``: a failed warm solve (PRIMAL_INFEASIBLE on a feasible LP even with
  ``eps_primal_inf = 0``, MAX_ITER, or the complementarity check) is retried once on a
  fresh object; ``iterations`` counts both attempts. LP: 8 of 12000 ticks; QP: 63 of
  20000. With all of the above: LP objective ≤ 2e-9, x ≤ 1.1e-8; QP forces ≤ 1e-7 N,
  objective ≤ 2e-11 relative, no failures warm or cold in 20 streams × 1000 ticks.

ProxQP 0.8.0 warm-started force-QP streams are not bitwise reproducible between
processes (same data, same settings: different iterates and iteration counts; the LP
stream, cold solves and PIQP are reproducible), so rare failures move from tick to tick
between runs. It is the memory layout, not the data: ProxSuite's package loads its AVX2
build on this machine's CPU; 16 fresh processes gave 5 different results on the recorded
force-QP stream and 2 in a 5 s closed loop. With the layout fixed (``setarch -R``,
``PYTHONHASHSEED=0``) or with the plain build instead, all 16 were the same to the last
bit in each job, closed loop too, at the same speed (``bench/proxsuite_determinism.py``,
``bench/results/proxsuite_determinism.md``). ``ProxsuiteQP.library`` names the build loaded.

Settings are read when the ``QP`` object is (re)built: after changing an attribute call
:meth:`reset`.

With ``eps_primal_inf = 0`` ProxQP does not declare an LP infeasible: it runs to
``max_iter``. A failed LP solve is therefore checked with
:meth:`LinearProgram.is_feasible` (interval arithmetic, only on that slow path) and
reported ``"infeasible"`` (without a cold retry) when the plane misses the box.

Non-finite data (NaN/Inf in ``H, g, c, a_eq, b_eq`` or the bounds) is refused before
ProxQP sees it (status ``"invalid"``, :func:`.base.check_lp` / :func:`.base.check_qp`):
ProxQP runs to ``max_iter`` on NaN costs and "solves" with NaN bounds.

Infinite upper bounds (``ub = +inf`` of the force QP): ProxQP represents a missing bound
internally by ``sqrt(DBL_MAX) ≈ 1.34e154`` (``proxsuite::helpers::infinite_bound``) and
clips bounds to it in its duality-gap computation. ``np.inf`` works in the box in 0.8.0,
but to stay on the path ProxQP itself uses, bounds are clipped to ``±infinity`` (setting,
default ``1e20``, far above any force in N) before they are passed.
"""

from __future__ import annotations

import math
import time

import numpy as np
import proxsuite
from proxsuite import proxqp

from ..jit import kernel
from .base import LPSolver, QPSolver, check_lp, check_qp
from .problems import BoxQP, LinearProgram, Solution

_STATUS = {
    proxqp.QPSolverOutput.PROXQP_SOLVED: "solved",
    proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: "max_iter",
    proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: "infeasible",
    # Only produced with primal_infeasibility_solving = True (not used here): the
    # closest feasible point of an infeasible problem.
    proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: "infeasible",
    proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: "error",
    proxqp.QPSolverOutput.PROXQP_NOT_RUN: "error",
}


def _box_complementarity(
    x: np.ndarray, z: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> float:
    """Largest ``|z_i| · min(distance to the bound z_i declares active, 1)``.

    ProxQP's box multiplier ``z_i`` is > 0 for an active upper bound and < 0 for an active
    lower bound. A multiplier on a bound that x is far from is a wrong active set; the
    distance is capped at 1 (units of x) so that infinite bounds stay finite.
    """
    return _box_complementarity_kernel(x, z, lb, ub)


@kernel("f8(f8[:], f8[:], f8[:], f8[:])")
def _box_complementarity_kernel(x, z, lb, ub):  # pragma: no cover (compiled)
    """:func:`_box_complementarity` (compiled, see :mod:`stack.jit`): per variable
    ``max(z, 0) · min(ub − x, 1)`` and ``max(−z, 0) · min(x − lb, 1)``, the largest of all
    and 0 (NaN propagates, as numpy's ``max``)."""
    worst = 0.0
    for i in range(x.shape[0]):
        up = max(z[i], 0.0) * min(ub[i] - x[i], 1.0)
        lo = max(-z[i], 0.0) * min(x[i] - lb[i], 1.0)
        if up != up or lo != lo:
            return math.nan
        worst = max(worst, up, lo)
    return worst


@kernel("Tuple((f8[::1], f8[::1]))(f8[:], f8[:], f8)")
def _clip_box_kernel(lb, ub, inf):  # pragma: no cover (compiled)
    """``(max(lb, −inf), min(ub, inf))`` (compiled, see :mod:`stack.jit`)."""
    lo = np.empty(lb.shape[0])
    hi = np.empty(ub.shape[0])
    for i in range(lb.shape[0]):
        lo[i] = max(lb[i], -inf)
        hi[i] = min(ub[i], inf)
    return lo, hi


class _ProxsuiteBackend:
    """Shared life cycle of the persistent ``proxqp.dense.QP`` object."""

    name = "proxsuite"
    #: ``proxqp`` is the module of the build the package loaded: ``proxsuite_pywrap_avx2``
    #: on a CPU with AVX2, ``proxsuite_pywrap`` (plain) otherwise or through the shim of
    #: ``bench/proxsuite_determinism.py``.
    library = f"proxsuite {proxsuite.__version__} ({proxqp.__name__.split('.')[-2]})"

    eps_abs: float
    eps_rel: float
    eps_primal_inf: float
    eps_dual_inf: float
    check_duality_gap: bool
    eps_duality_gap_abs: float
    eps_duality_gap_rel: float
    max_iter: int
    max_iter_in: int
    update_preconditioner: bool
    retry_cold: bool
    complementarity_tol: float
    infinity: float

    def _init_settings(
        self,
        eps_abs: float,
        eps_rel: float,
        eps_primal_inf: float,
        eps_dual_inf: float,
        check_duality_gap: bool,
        eps_duality_gap_abs: float,
        eps_duality_gap_rel: float,
        max_iter: int,
        max_iter_in: int,
        update_preconditioner: bool,
        retry_cold: bool,
        complementarity_tol: float,
        infinity: float,
    ) -> None:
        for key, value in (
            ("eps_abs", eps_abs), ("eps_rel", eps_rel),
            ("eps_primal_inf", eps_primal_inf), ("eps_dual_inf", eps_dual_inf),
            ("eps_duality_gap_abs", eps_duality_gap_abs),
            ("eps_duality_gap_rel", eps_duality_gap_rel),
            ("complementarity_tol", complementarity_tol),
        ):
            if not value >= 0.0:
                raise ValueError(f"{key} must be >= 0, got {value!r}")
        for key, value in (("max_iter", max_iter), ("max_iter_in", max_iter_in)):
            if int(value) != value or value < 1:
                raise ValueError(f"{key} must be a positive integer, got {value!r}")
        if not infinity > 0.0:
            raise ValueError(f"infinity must be > 0, got {infinity!r}")
        self.eps_abs = float(eps_abs)
        self.eps_rel = float(eps_rel)
        self.eps_primal_inf = float(eps_primal_inf)
        self.eps_dual_inf = float(eps_dual_inf)
        self.check_duality_gap = bool(check_duality_gap)
        self.eps_duality_gap_abs = float(eps_duality_gap_abs)
        self.eps_duality_gap_rel = float(eps_duality_gap_rel)
        self.max_iter = int(max_iter)
        self.max_iter_in = int(max_iter_in)
        self.update_preconditioner = bool(update_preconditioner)
        self.retry_cold = bool(retry_cold)
        self.complementarity_tol = float(complementarity_tol)
        self.infinity = float(infinity)
        self._qp: proxqp.dense.QP | None = None
        self._dims: tuple[int, int] = (0, 0)

    def reset(self) -> None:
        """Drop the ``QP`` object (and its warm start); the next solve rebuilds it cold."""
        self._qp = None

    def _new_qp(self, n: int, n_eq: int) -> proxqp.dense.QP:
        qp = proxqp.dense.QP(n, n_eq, 0, True)
        s = qp.settings
        s.eps_abs = self.eps_abs
        s.eps_rel = self.eps_rel
        s.eps_primal_inf = self.eps_primal_inf
        s.eps_dual_inf = self.eps_dual_inf
        s.check_duality_gap = self.check_duality_gap
        s.eps_duality_gap_abs = self.eps_duality_gap_abs
        s.eps_duality_gap_rel = self.eps_duality_gap_rel
        s.max_iter = self.max_iter
        s.max_iter_in = self.max_iter_in
        s.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        s.verbose = False
        return qp

    def _box(self, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _clip_box_kernel(lb, ub, self.infinity)

    def _attempt(self, n, n_eq, H, g, A, b, l_box, u_box):
        """One init/update + solve; returns (status, x copy, iterations, message)."""
        qp = self._qp
        try:
            if qp is None or self._dims != (n, n_eq):
                qp = self._new_qp(n, n_eq)
                qp.init(H, g, A, b, None, None, None, l_box=l_box, u_box=u_box)
                self._qp, self._dims = qp, (n, n_eq)
            else:
                qp.update(
                    H, g, A, b, None, None, None, l_box=l_box, u_box=u_box,
                    update_preconditioner=self.update_preconditioner,
                )
            qp.solve()
        except (ValueError, RuntimeError) as exc:  # pybind11: std::invalid_argument etc.
            self._qp = None
            return "error", None, 0, f"{type(exc).__name__}: {exc}"
        res = qp.results
        info = res.info
        status = _STATUS.get(info.status, "error")
        x = res.x.copy()  # a view into the solver's workspace: overwritten next solve
        msg = "" if status == "solved" else str(info.status)
        if status == "solved":
            comp = _box_complementarity(x, res.z[-n:], l_box, u_box)
            if comp > self.complementarity_tol:
                status = "error"
                msg = (
                    f"PROXQP_SOLVED but box complementarity {comp:.3g} > "
                    f"complementarity_tol {self.complementarity_tol:.3g}"
                )
        if status != "solved":
            self._qp = None  # do not warm start from a failed iterate
        return status, x, int(info.iter), msg

    def _run(self, n, n_eq, H, g, A, b, l_box, u_box, feasible=None):
        """Warm solve, then (``retry_cold``) one cold retry on a fresh ``QP`` if it failed.

        ``feasible`` (LP only) is called on failure; an infeasible problem is not retried.
        Returns (status, x, total iterations, message).
        """
        warm = self._qp is not None and self._dims == (n, n_eq)
        status, x, iters, msg = self._attempt(n, n_eq, H, g, A, b, l_box, u_box)
        if status == "solved":
            return status, x, iters, msg
        if feasible is not None and not feasible():
            return "infeasible", None, iters, "the equality plane does not meet the box"
        if warm and self.retry_cold:
            # _attempt dropped the QP object: this builds a fresh one (cold start).
            status, x2, iters2, msg2 = self._attempt(n, n_eq, H, g, A, b, l_box, u_box)
            msg = f"warm start ended {msg}; cold retry: {msg2 or 'solved'}"
            return status, x2, iters + iters2, msg
        return status, x, iters, msg


class ProxsuiteLP(_ProxsuiteBackend, LPSolver):
    """Gait LP (paper eq. 8) with ProxQP dense: ``min cᵀx, lb ≤ x ≤ ub, a_eqᵀx = b_eq``.

    Args:
        eps_abs: Absolute primal/dual residual tolerance (units of x, c).
        eps_rel: Relative tolerance (0: purely absolute).
        eps_primal_inf: Primal infeasibility tolerance (0: never declared, see module doc).
        eps_dual_inf: Dual infeasibility tolerance (0: never declared).
        check_duality_gap: Also require the duality gap below ``eps_duality_gap_abs``
            (needed for accuracy, see module doc).
        eps_duality_gap_abs: Absolute duality-gap tolerance (units of cᵀx).
        eps_duality_gap_rel: Relative duality-gap tolerance (0: purely absolute).
        max_iter: Outer iteration bound per solve attempt.
        max_iter_in: Inner iteration bound per outer iteration.
        update_preconditioner: Recompute the Ruiz equilibration on every ``update``
            (default False: reuse the one from ``init``).
        retry_cold: After a failed warm-started solve, retry once on a fresh object.
        complementarity_tol: Largest accepted box complementarity of a PROXQP_SOLVED
            result (units of cᵀx); above it the solve counts as failed (see module doc).
        infinity: Magnitude bounds are clipped to (LP bounds are finite anyway).
    """

    def __init__(
        self,
        *,
        eps_abs: float = 1e-9,
        eps_rel: float = 0.0,
        eps_primal_inf: float = 0.0,
        eps_dual_inf: float = 0.0,
        check_duality_gap: bool = True,
        eps_duality_gap_abs: float = 1e-9,
        eps_duality_gap_rel: float = 0.0,
        max_iter: int = 50,
        max_iter_in: int = 50,
        update_preconditioner: bool = False,
        retry_cold: bool = True,
        complementarity_tol: float = 1e-7,
        infinity: float = 1e20,
    ) -> None:
        self._init_settings(
            eps_abs, eps_rel, eps_primal_inf, eps_dual_inf, check_duality_gap,
            eps_duality_gap_abs, eps_duality_gap_rel, max_iter, max_iter_in,
            update_preconditioner, retry_cold, complementarity_tol, infinity,
        )
        self._b = np.zeros(1)

    def solve(self, problem: LinearProgram) -> Solution:
        t0 = time.perf_counter()
        fault = check_lp(problem)
        if fault is not None:
            return self._rejected(fault, t0)
        n = problem.n
        b = self._b
        b[0] = problem.b_eq
        status, x, iters, msg = self._run(
            n, 1, None, problem.c, problem.a_eq.reshape(1, n), b, problem.lb, problem.ub,
            feasible=problem.is_feasible,
        )
        elapsed = time.perf_counter() - t0
        return self._solution(problem, x, status, iters, elapsed, msg)


class ProxsuiteQP(_ProxsuiteBackend, QPSolver):
    """Force QP (paper eq. 12) with ProxQP dense: ``min ½xᵀHx + gᵀx, lb ≤ x ≤ ub``.

    ``H = 2AᵀA`` and ``g = −2Aᵀb`` come from the :class:`BoxQP`; upper bounds may be
    ``+inf`` (clipped to ``infinity``).

    Args:
        eps_abs: Absolute residual tolerance (units of the gradient of the cost).
        eps_rel: Relative tolerance (0: purely absolute).
        eps_primal_inf: Primal infeasibility tolerance (ProxQP default).
        eps_dual_inf: Dual infeasibility tolerance (ProxQP default).
        check_duality_gap: Also require the duality gap below ``eps_duality_gap_abs``
            (needed for accurate forces, see module doc).
        eps_duality_gap_abs: Absolute duality-gap tolerance (units of the cost, which is
            ~1e2-1e4 for the force QP with α3 = 1000).
        eps_duality_gap_rel: Relative duality-gap tolerance (0: purely absolute).
        max_iter: Outer iteration bound per solve attempt.
        max_iter_in: Inner iteration bound per outer iteration.
        update_preconditioner: Recompute the Ruiz equilibration on every ``update``.
        retry_cold: After a failed warm-started solve, retry once on a fresh object.
        complementarity_tol: Largest accepted box complementarity of a PROXQP_SOLVED
            result (units of the cost); above it the solve counts as failed (see module
            doc).
        infinity: Magnitude bounds are clipped to (``+inf`` upper bounds become this).
    """

    def __init__(
        self,
        *,
        eps_abs: float = 1e-9,
        eps_rel: float = 0.0,
        eps_primal_inf: float = 1e-4,
        eps_dual_inf: float = 1e-4,
        check_duality_gap: bool = True,
        eps_duality_gap_abs: float = 1e-9,
        eps_duality_gap_rel: float = 0.0,
        max_iter: int = 50,
        max_iter_in: int = 50,
        update_preconditioner: bool = False,
        retry_cold: bool = True,
        complementarity_tol: float = 1e-6,
        infinity: float = 1e20,
    ) -> None:
        self._init_settings(
            eps_abs, eps_rel, eps_primal_inf, eps_dual_inf, check_duality_gap,
            eps_duality_gap_abs, eps_duality_gap_rel, max_iter, max_iter_in,
            update_preconditioner, retry_cold, complementarity_tol, infinity,
        )

    def solve(self, problem: BoxQP) -> Solution:
        t0 = time.perf_counter()
        fault = check_qp(problem)
        if fault is not None:
            return self._rejected(fault, t0)
        l_box, u_box = self._box(problem.lb, problem.ub)
        status, x, iters, msg = self._run(
            problem.n, 0, problem.H, problem.g, None, None, l_box, u_box
        )
        elapsed = time.perf_counter() - t0
        return self._solution(problem, x, status, iters, elapsed, msg)
