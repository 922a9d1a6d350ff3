"""PIQP backends (name ``"piqp"``): ``piqp.DenseSolver`` with native ``x_l ≤ x ≤ x_u``.

- :class:`PiqpLP` — the gait LP (paper eq. 8): ``P = 0``, one equality row, box bounds.
- :class:`PiqpQP` — the contact-force QP (paper eq. 12): ``P = 2AᵀA``, ``c = −2Aᵀb``,
  box bounds (``x_u = +inf`` is accepted natively by PIQP).

The solver object is set up once (``setup``) and then fed with ``update(...)`` every tick;
it is set up again when the number of variables changes, after :meth:`reset` and after
any solve that did not end ``"solved"``. PIQP (interior point) has no warm start: an
``update`` saves allocations (and, with ``preconditioner_reuse_on_update``, the Ruiz
scaling) but costs about as much as a ``setup``.

Settings (see ``/work/shared/notes/measured-facts.md``, "Solvers"): PIQP's defaults are
**not** accurate here: its relative duality-gap test is measured against a cost of ~2e4
(α3 = 1000 in eq. 12) and leaves force errors of 1e-2 N in 44 % of ticks. Constructor
defaults:

- LP: ``eps_rel = eps_duality_gap_rel = 0``, ``eps_abs = eps_duality_gap_abs = 1e-10``.
- QP: ``eps_rel = 0``, ``eps_abs = 1e-8``, ``eps_duality_gap_abs = 1e-10`` and a tiny
  ``eps_duality_gap_rel = 1e-13`` (measured-facts: 1e-9 and 0). Numbers from 20 streams ×
  1000 ticks (paper weights α = (0.01, 0.01, 1000)) against :mod:`.exact`: with a purely
  absolute gap, 2-3 ticks hit ``max_iter`` at large forces (|f| ≈ 160 N, cost ~1e8, where
  an absolute gap of 1e-10 is below rounding; x was already right); 1e-13 relative ends
  them (≤ 27 iterations). Forces agree to ≤ 6e-5 N: with α1 = α2 = 0.01 the cost is flat
  (curvature 0.02) in the force directions that do not change the wrench and H is
  singular (rank 12 of 16), so an interior point's last 1e-12 of cost leaves ~1e-5 N in
  f. A gap of 1e-9 absolute only (measured-facts) gave up to 4.4e-5 N on 6 streams.
  ``preconditioner_reuse_on_update = True``.

Settings are read when the solver is (re)built: after changing an attribute call
:meth:`reset`.

PIQP 0.7 quirk: ``setup``/``update`` with mismatched dimensions do **not** raise; they
print e.g. "P has wrong dimensions" to stderr and return. A following ``solve()`` then
re-solves the previous problem and reports PIQP_SOLVED with the *old* x, or, after a
failed ``setup``, prints "Solver not setup yet" and segfaults. NaN bounds are accepted
silently too. This backend therefore runs ``setup`` again whenever n changes, relies on
:class:`LinearProgram` / :class:`BoxQP` for consistent shapes, and checks the data of
every solve (:func:`.base.check_lp` / :func:`.base.check_qp`): NaN/Inf gives status
``"invalid"`` without calling PIQP (on NaN costs PIQP runs to ``max_iter``, NaN bounds it
"solves").
"""

from __future__ import annotations

import time

import numpy as np
import piqp

from .base import LPSolver, QPSolver, check_lp, check_qp
from .problems import BoxQP, LinearProgram, Solution

_STATUS = {
    piqp.Status.PIQP_SOLVED: "solved",
    piqp.Status.PIQP_MAX_ITER_REACHED: "max_iter",
    piqp.Status.PIQP_PRIMAL_INFEASIBLE: "infeasible",
    piqp.Status.PIQP_DUAL_INFEASIBLE: "error",
    piqp.Status.PIQP_NUMERICS: "error",
    piqp.Status.PIQP_UNSOLVED: "error",
    piqp.Status.PIQP_INVALID_SETTINGS: "error",
}


class _PiqpBackend:
    """Shared life cycle of the persistent ``piqp.DenseSolver``."""

    name = "piqp"
    library = f"piqp {piqp.__version__}"

    eps_abs: float
    eps_rel: float
    eps_duality_gap_abs: float
    eps_duality_gap_rel: float
    max_iter: int
    preconditioner_reuse_on_update: bool

    def _init_settings(
        self,
        eps_abs: float,
        eps_rel: float,
        eps_duality_gap_abs: float,
        eps_duality_gap_rel: float,
        max_iter: int,
        preconditioner_reuse_on_update: bool,
    ) -> None:
        for key, value in (
            ("eps_abs", eps_abs), ("eps_rel", eps_rel),
            ("eps_duality_gap_abs", eps_duality_gap_abs),
            ("eps_duality_gap_rel", eps_duality_gap_rel),
        ):
            if not value >= 0.0:
                raise ValueError(f"{key} must be >= 0, got {value!r}")
        if int(max_iter) != max_iter or max_iter < 1:
            raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        self.eps_abs = float(eps_abs)
        self.eps_rel = float(eps_rel)
        self.eps_duality_gap_abs = float(eps_duality_gap_abs)
        self.eps_duality_gap_rel = float(eps_duality_gap_rel)
        self.max_iter = int(max_iter)
        self.preconditioner_reuse_on_update = bool(preconditioner_reuse_on_update)
        self._solver: piqp.DenseSolver | None = None
        self._dims: tuple[int, int] = (0, 0)

    def reset(self) -> None:
        """Drop the solver object; the next solve runs ``setup`` again."""
        self._solver = None

    def _new_solver(self) -> piqp.DenseSolver:
        solver = piqp.DenseSolver()
        s = solver.settings
        s.eps_abs = self.eps_abs
        s.eps_rel = self.eps_rel
        s.eps_duality_gap_abs = self.eps_duality_gap_abs
        s.eps_duality_gap_rel = self.eps_duality_gap_rel
        s.max_iter = self.max_iter
        s.preconditioner_reuse_on_update = self.preconditioner_reuse_on_update
        s.verbose = False
        return solver

    def _run(self, n, n_eq, P, c, A, b, x_l, x_u):
        """setup/update + solve; returns (status, x copy, iterations, message)."""
        solver = self._solver
        try:
            if solver is None or self._dims != (n, n_eq):
                solver = self._new_solver()
                solver.setup(P, c, A, b, None, None, None, x_l, x_u)
                self._solver, self._dims = solver, (n, n_eq)
            else:
                solver.update(P, c, A, b, None, None, None, x_l, x_u)
            raw = solver.solve()
        except (ValueError, RuntimeError) as exc:  # std::invalid_argument, std::runtime_error
            self._solver = None
            return "error", None, 0, f"{type(exc).__name__}: {exc}"
        result = solver.result
        status = _STATUS.get(raw, "error")
        x = result.x.copy()  # a view into the solver's workspace: overwritten next solve
        if status != "solved":
            self._solver = None
        return status, x, int(result.info.iter), "" if status == "solved" else str(raw)


class PiqpLP(_PiqpBackend, LPSolver):
    """Gait LP (paper eq. 8) with PIQP dense: ``min cᵀx, lb ≤ x ≤ ub, a_eqᵀx = b_eq``.

    Args:
        eps_abs: Absolute primal/dual residual tolerance.
        eps_rel: Relative residual tolerance (0: purely absolute).
        eps_duality_gap_abs: Absolute duality-gap tolerance (units of cᵀx).
        eps_duality_gap_rel: Relative duality-gap tolerance (0: purely absolute).
        max_iter: Iteration bound per solve.
        preconditioner_reuse_on_update: Keep the Ruiz scaling of ``setup`` on ``update``.
    """

    def __init__(
        self,
        *,
        eps_abs: float = 1e-10,
        eps_rel: float = 0.0,
        eps_duality_gap_abs: float = 1e-10,
        eps_duality_gap_rel: float = 0.0,
        max_iter: int = 250,
        preconditioner_reuse_on_update: bool = False,
    ) -> None:
        self._init_settings(
            eps_abs, eps_rel, eps_duality_gap_abs, eps_duality_gap_rel, max_iter,
            preconditioner_reuse_on_update,
        )
        self._P: np.ndarray | None = None
        self._b = np.zeros(1)

    def solve(self, problem: LinearProgram) -> Solution:
        t0 = time.perf_counter()
        fault = check_lp(problem)
        if fault is not None:
            return self._rejected(fault, t0)
        n = problem.n
        P = self._P
        if P is None or P.shape[0] != n:
            P = self._P = np.zeros((n, n), order="F")
        b = self._b
        b[0] = problem.b_eq
        status, x, iters, msg = self._run(
            n, 1, P, problem.c, problem.a_eq.reshape(1, n), b, problem.lb, problem.ub
        )
        elapsed = time.perf_counter() - t0
        if status == "max_iter" and not problem.is_feasible():
            status, msg = "infeasible", "the equality plane does not meet the box"
        return self._solution(problem, x, status, iters, elapsed, msg)


class PiqpQP(_PiqpBackend, QPSolver):
    """Force QP (paper eq. 12) with PIQP dense: ``min ½xᵀPx + cᵀx, x_l ≤ x ≤ x_u``.

    ``P = H = 2AᵀA`` (passed as ``H.T``, the Fortran-ordered view of the symmetric
    matrix, to avoid a copy) and ``c = g = −2Aᵀb`` come from the :class:`BoxQP`.

    Args:
        eps_abs: Absolute primal/dual residual tolerance.
        eps_rel: Relative residual tolerance (0: purely absolute).
        eps_duality_gap_abs: Absolute duality-gap tolerance (units of the cost).
        eps_duality_gap_rel: Relative duality-gap tolerance (0: purely absolute).
        max_iter: Iteration bound per solve.
        preconditioner_reuse_on_update: Keep the Ruiz scaling of ``setup`` on ``update``.
    """

    def __init__(
        self,
        *,
        eps_abs: float = 1e-8,
        eps_rel: float = 0.0,
        eps_duality_gap_abs: float = 1e-10,
        eps_duality_gap_rel: float = 1e-13,
        max_iter: int = 250,
        preconditioner_reuse_on_update: bool = True,
    ) -> None:
        self._init_settings(
            eps_abs, eps_rel, eps_duality_gap_abs, eps_duality_gap_rel, max_iter,
            preconditioner_reuse_on_update,
        )

    def solve(self, problem: BoxQP) -> Solution:
        t0 = time.perf_counter()
        fault = check_qp(problem)
        if fault is not None:
            return self._rejected(fault, t0)
        status, x, iters, msg = self._run(
            problem.n, 0, problem.H.T, problem.g, None, None, problem.lb, problem.ub
        )
        elapsed = time.perf_counter() - t0
        return self._solution(problem, x, status, iters, elapsed, msg)
