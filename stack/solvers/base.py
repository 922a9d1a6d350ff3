"""Small abstract base classes shared by every solver backend.

One module per backend behind one signature (in the style of pink / qpsolvers):

- :class:`LPSolver` solves the gait LP (paper eq. 8) as a :class:`LinearProgram`;
- :class:`QPSolver` solves the contact-force QP (paper eq. 12) as a :class:`BoxQP`.

A backend object is **persistent**: the controller creates it once and calls
:meth:`solve` every control tick (500 Hz) with a new problem of the same size. Backends
keep their internal solver object and warm start between calls and rebuild it when the
problem size changes; :meth:`reset` drops the warm start (the next call is a cold solve).

Every backend returns a :class:`Solution` whose ``x`` is a fresh array owned by the caller
(the libraries return views that their next solve overwrites) and whose ``solve_time_s``
is the wall time of update + solve + copy measured with :func:`time.perf_counter`.

Faults never raise and never return a non-finite ``x`` (issue #8):

- non-finite problem data (NaN/Inf in the arrays a backend uses: the problem classes
  validate at construction, but their arrays are mutable numpy arrays) → status
  ``"invalid"``, ``x = None``; the data is not passed to the library (PIQP accepts NaN
  bounds silently, ProxQP/PIQP run to ``max_iter`` on NaN costs, ``nnls`` raises) and the
  warm start is kept;
- contradictory bounds (``ub < lb``) or an equality plane that misses the box →
  ``"infeasible"``, ``x = None``;
- a library result with a non-finite ``x`` → ``"error"``, ``x = None``.
"""

from __future__ import annotations

import abc
import inspect
import math
import time

import numpy as np

from ..jit import kernel
from .problems import BoxQP, LinearProgram, Solution

#: Status strings a backend may report in :attr:`Solution.status`: ``"invalid"`` is
#: non-finite problem data (see the module doc), ``"error"`` any other library failure.
STATUSES = ("solved", "infeasible", "max_iter", "error", "invalid")


def _nonfinite(**arrays: np.ndarray) -> str:
    """Message naming the non-finite entries of ``arrays`` (slow path, only on failure)."""
    parts = []
    for name, arr in arrays.items():
        bad = np.flatnonzero(~np.isfinite(np.asarray(arr, dtype=float)))
        if bad.size:
            parts.append(f"{name}[{', '.join(str(int(i)) for i in bad[:4])}{', ...' if bad.size > 4 else ''}]")
    return "non-finite problem data: " + ", ".join(parts)


@kernel("b1(f8[:], f8[:], f8, f8[:], f8[:])")
def _usable_lp(c, a, b, lb, ub):  # pragma: no cover (compiled)
    """Whether ``c, a, b, lb, ub`` are finite and ``ub ≥ lb`` (compiled, see :mod:`stack.jit`)."""
    if not math.isfinite(b):
        return False
    for i in range(c.shape[0]):
        if not (math.isfinite(c[i]) and math.isfinite(a[i]) and math.isfinite(lb[i])
                and math.isfinite(ub[i]) and ub[i] >= lb[i]):
            return False
    return True


@kernel("b1(f8[:, :], f8[:], f8[:], f8[:])")
def _usable_qp(M, v, lb, ub):  # pragma: no cover (compiled)
    """Whether ``M, v, lb`` are finite and ``ub ≥ lb`` (``ub`` may be +inf; NaN is not ≥)
    (compiled, see :mod:`stack.jit`)."""
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if not math.isfinite(M[i, j]):
                return False
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    for i in range(lb.shape[0]):
        if not (math.isfinite(lb[i]) and ub[i] >= lb[i]):
            return False
    return True


@kernel("b1(f8[:])")
def _all_finite(x):  # pragma: no cover (compiled)
    """Whether every entry of ``x`` is finite (compiled, see :mod:`stack.jit`)."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


def check_lp(problem: LinearProgram) -> tuple[str, str] | None:
    """``None`` if the gait LP's data is usable, else ``(status, message)``: ``"invalid"``
    for NaN/Inf in ``c, a_eq, b_eq, lb, ub``, ``"infeasible"`` for ``ub < lb``.

    One compiled pass over the data (:func:`_usable_lp`) on the hot path; the message is
    built only on failure.
    """
    c, a, lb, ub = problem.c, problem.a_eq, problem.lb, problem.ub
    if _usable_lp(c, a, problem.b_eq, lb, ub):
        return None
    if not (np.isfinite(np.concatenate((c, a, lb, ub))).all() and math.isfinite(problem.b_eq)):
        return "invalid", _nonfinite(c=c, a_eq=a, b_eq=[problem.b_eq], lb=lb, ub=ub)
    return "infeasible", f"contradictory bounds: ub < lb at {np.flatnonzero(ub < lb).tolist()}"


def check_qp(problem: BoxQP, least_squares: bool = False) -> tuple[str, str] | None:
    """``None`` if the force QP's data is usable, else ``(status, message)``.

    Checks the arrays the backend passes on: ``H, g`` (``least_squares=False``) or
    ``A, b`` (``True``: the NNLS backend), and ``lb`` (finite), ``ub`` (finite or
    ``+inf``, ``≥ lb``). ``"invalid"`` for NaN/Inf data, ``"infeasible"`` for ``ub < lb``.
    One compiled pass (:func:`_usable_qp`) on the hot path; the message is built only on
    failure.
    """
    lb, ub = problem.lb, problem.ub
    m1, m2 = (problem.A, problem.b) if least_squares else (problem.H, problem.g)
    if _usable_qp(m1, m2, lb, ub):
        return None
    names = ("A", "b") if least_squares else ("H", "g")
    if not np.isfinite(np.concatenate((m1.ravel(), m2, lb))).all() or np.isnan(ub).any():
        return "invalid", _nonfinite(**{names[0]: m1, names[1]: m2, "lb": lb},
                                     ub=np.where(np.isposinf(ub), 0.0, ub))
    return "infeasible", f"contradictory bounds: ub < lb at {np.flatnonzero(~(ub >= lb)).tolist()}"


class _Backend(abc.ABC):
    """Common part of :class:`LPSolver` and :class:`QPSolver`."""

    #: Registry name of the backend ("exact", "proxsuite", "piqp").
    name: str = ""

    #: The library that solves, with its version and, where it has several, the build
    #: loaded (e.g. ``"proxsuite 0.8.0 (proxsuite_pywrap_avx2)"``).
    library: str = ""

    @abc.abstractmethod
    def reset(self) -> None:
        """Drop the warm start and any cached solver state; the next solve is cold."""

    @classmethod
    def setting_names(cls) -> tuple[str, ...]:
        """Names of the keyword settings accepted by the constructor."""
        params = inspect.signature(cls.__init__).parameters.values()
        return tuple(
            p.name
            for p in params
            if p.name != "self" and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
        )

    def settings(self) -> dict[str, object]:
        """Current values of the constructor settings (they are plain attributes)."""
        return {k: getattr(self, k) for k in self.setting_names()}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.settings().items())
        return f"{type(self).__name__}({args})"

    def _rejected(self, fault: tuple[str, str], t0: float) -> Solution:
        """The failed :class:`Solution` of a problem refused by :func:`check_lp` /
        :func:`check_qp` (the library is not called; its warm start is kept)."""
        status, message = fault
        return Solution(x=None, status=status, solver=self.name,
                        solve_time_s=time.perf_counter() - t0, message=message)

    def _solution(self, problem, x, status: str, iterations: int, elapsed: float,
                  message: str = "") -> Solution:
        """The :class:`Solution` of a solve: without ``x`` (or when infeasible) no
        objective and violation; otherwise ``problem.objective(x)`` and
        ``problem.violation(x)``, computed when first read. A non-finite ``x`` is dropped;
        a ``"solved"`` one becomes status ``"error"``."""
        if x is not None and not _all_finite(x):
            x = None
            message = f"non-finite x from the library{': ' + message if message else ''}"
            if status == "solved":
                status = "error"
        if x is None or status in ("infeasible", "invalid"):
            return Solution(x=None, status=status, solver=self.name, iterations=iterations,
                            solve_time_s=elapsed, message=message)
        return Solution(x=x, status=status, solver=self.name, iterations=iterations,
                        solve_time_s=elapsed, message=message, problem=problem)


class LPSolver(_Backend):
    """Backend for the gait LP (paper eq. 8): ``min cᵀx, lb ≤ x ≤ ub, a_eqᵀx = b_eq``."""

    @abc.abstractmethod
    def solve(self, problem: LinearProgram) -> Solution:
        """Solve ``problem``; ``Solution.objective`` is ``cᵀx``."""


class QPSolver(_Backend):
    """Backend for the force QP (paper eq. 12): ``min ‖Ax − b‖², lb ≤ x ≤ ub``."""

    @abc.abstractmethod
    def solve(self, problem: BoxQP) -> Solution:
        """Solve ``problem``; ``Solution.objective`` is ``problem.objective(x)``."""
