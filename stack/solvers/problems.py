"""Problem and solution types shared by every solver backend.

The controller builds a problem (so tests and benchmarks can inspect it) and hands it to a
persistent backend object that solves it. Two problem shapes occur on the per-tick path:

- :class:`LinearProgram` — the gait LP (paper eq. 8) in minimisation form: a few
  variables, a box and **one** equality row.
- :class:`BoxQP` — the contact-force QP (paper eq. 12) over the pyramid coefficients λ:
  a least-squares cost ``‖A x − b‖²`` with box bounds, where each upper bound is either
  ``0`` (variable switched off: breaking finger, lost contact) or ``+inf``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class ProblemError(ValueError):
    """A problem was built with wrong shapes, non-finite data or inconsistent bounds."""


def _vector(name: str, value, n: int | None = None, allow_inf: bool = False) -> np.ndarray:
    """``value`` as a fresh float64 vector (an own, writable copy: the backends' compiled
    checks take writable arrays), validated."""
    arr = np.array(value, dtype=float)
    if arr.ndim != 1:
        raise ProblemError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ProblemError(f"{name} must have length {n}, got {arr.shape[0]}")
    ok = (not np.isnan(arr).any()) if allow_inf else np.isfinite(arr).all()
    if not ok:
        bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
        raise ProblemError(f"{name} has non-finite entries at {np.flatnonzero(bad).tolist()}")
    return arr


def _box_violation(x: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> float:
    """``max(0, max_i(lb_i − x_i), max_i(x_i − ub_i))`` (NaN if x has a NaN): one
    elementwise maximum and one reduction (``np.max(..., initial=0)`` twice costs 3×
    as much on the per-tick path)."""
    if x.shape[0] == 0:
        return 0.0
    worst = float(np.maximum(lb - x, x - ub).max())
    return worst if not worst < 0.0 else 0.0


@dataclass(frozen=True)
class LinearProgram:
    """``min cᵀx  s.t.  lb ≤ x ≤ ub,  a_eqᵀ x = b_eq`` (one equality row).

    Attributes:
        c: Cost vector, shape (n,).
        a_eq: The single equality row, shape (n,).
        b_eq: Right-hand side of the equality.
        lb: Lower bounds, shape (n,), finite.
        ub: Upper bounds, shape (n,), finite, ``ub ≥ lb``.
    """

    c: np.ndarray
    a_eq: np.ndarray
    b_eq: float
    lb: np.ndarray
    ub: np.ndarray

    def __post_init__(self) -> None:
        c = _vector("c", self.c)
        n = c.shape[0]
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "a_eq", _vector("a_eq", self.a_eq, n))
        object.__setattr__(self, "lb", _vector("lb", self.lb, n))
        object.__setattr__(self, "ub", _vector("ub", self.ub, n))
        b = float(self.b_eq)
        if not np.isfinite(b):
            raise ProblemError("b_eq must be finite")
        object.__setattr__(self, "b_eq", b)
        if (self.ub < self.lb).any():
            raise ProblemError(f"ub < lb at {np.flatnonzero(self.ub < self.lb).tolist()}")

    @classmethod
    def trusted(cls, c: np.ndarray, a_eq: np.ndarray, b_eq: float, lb: np.ndarray,
                ub: np.ndarray) -> LinearProgram:
        """The same problem without validation (per-tick path): the caller guarantees
        finite, writable float64 vectors of one length, ``ub ≥ lb`` and a finite float
        ``b_eq``."""
        lp = object.__new__(cls)
        for name, value in (("c", c), ("a_eq", a_eq), ("b_eq", b_eq), ("lb", lb), ("ub", ub)):
            object.__setattr__(lp, name, value)
        return lp

    @property
    def n(self) -> int:
        return self.c.shape[0]

    def objective(self, x: np.ndarray) -> float:
        """``cᵀx``."""
        return float(self.c @ x)

    def violation(self, x: np.ndarray) -> float:
        """Largest constraint violation of ``x`` (box and equality) [same units as x]."""
        x = np.asarray(x, dtype=float)
        return max(_box_violation(x, self.lb, self.ub), abs(float(self.a_eq @ x) - self.b_eq))

    def is_feasible(self, tol: float = 0.0) -> bool:
        """Whether the plane ``a_eqᵀx = b_eq`` meets the box (interval arithmetic)."""
        lo = np.minimum(self.a_eq * self.lb, self.a_eq * self.ub).sum()
        hi = np.maximum(self.a_eq * self.lb, self.a_eq * self.ub).sum()
        return lo - tol <= self.b_eq <= hi + tol


@dataclass(frozen=True)
class BoxQP:
    """``min ‖A x − b‖²  s.t.  lb ≤ x ≤ ub`` written also as ``½ xᵀH x + gᵀx``.

    ``H = 2 AᵀA`` and ``g = −2 Aᵀb`` are derived; the constant ``‖b‖²`` is dropped from
    :meth:`objective`. Upper bounds are ``0`` or ``+inf`` for the force QP (eq. 12e with
    switched-off contacts), but backends other than ``exact`` accept any ``ub ≥ lb``.

    Attributes:
        A: Least-squares matrix, shape (m, n).
        b: Least-squares target, shape (m,).
        lb: Lower bounds, shape (n,), finite.
        ub: Upper bounds, shape (n,), finite or ``+inf``.
    """

    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    H: np.ndarray = field(init=False, repr=False)
    g: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        A = np.array(self.A, dtype=float)  # an own, writable copy (see _vector)
        if A.ndim != 2 or not np.isfinite(A).all():
            raise ProblemError(f"A must be a finite 2-D array, got shape {A.shape}")
        m, n = A.shape
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", _vector("b", self.b, m))
        object.__setattr__(self, "lb", _vector("lb", self.lb, n))
        ub = _vector("ub", self.ub, n, allow_inf=True)
        # lb is finite here, so ub = -inf is caught by ub < lb as well
        if (ub < self.lb).any():
            raise ProblemError("ub must be >= lb and not -inf")
        object.__setattr__(self, "ub", ub)
        At = A.T
        object.__setattr__(self, "H", 2.0 * At @ A)
        object.__setattr__(self, "g", -2.0 * At @ self.b)

    @classmethod
    def trusted(cls, A: np.ndarray, b: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> BoxQP:
        """The same problem without validation (per-tick path): the caller guarantees a
        finite float64 ``A`` (m, n), finite ``b`` (m,) and ``lb`` (n,), ``ub ≥ lb`` (n,),
        all writable.
        ``H`` and ``g`` are computed exactly as by the validating constructor."""
        qp = object.__new__(cls)
        for name, value in (("A", A), ("b", b), ("lb", lb), ("ub", ub)):
            object.__setattr__(qp, name, value)
        At = A.T
        object.__setattr__(qp, "H", 2.0 * At @ A)
        object.__setattr__(qp, "g", -2.0 * At @ b)
        return qp

    @classmethod
    def derived(cls, A: np.ndarray, b: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                H: np.ndarray, g: np.ndarray) -> BoxQP:
        """The same problem with ``H = 2AᵀA`` and ``g = −2Aᵀb`` computed by the caller
        (a compiled builder, :func:`stack.forces.build_force_qp`), not validated: as
        :meth:`trusted`, and ``H`` (n, n), ``g`` (n,) must be those products (up to the
        order of the sums)."""
        qp = object.__new__(cls)
        for name, value in (("A", A), ("b", b), ("lb", lb), ("ub", ub), ("H", H), ("g", g)):
            object.__setattr__(qp, name, value)
        return qp

    @property
    def n(self) -> int:
        return self.A.shape[1]

    def objective(self, x: np.ndarray) -> float:
        """``½ xᵀH x + gᵀx`` (= ``‖Ax − b‖² − ‖b‖²``)."""
        x = np.asarray(x, dtype=float)
        return float(0.5 * x @ self.H @ x + self.g @ x)

    def violation(self, x: np.ndarray) -> float:
        """Largest bound violation of ``x``."""
        return _box_violation(np.asarray(x, dtype=float), self.lb, self.ub)


class Solution:
    """What a backend returns (read-only after construction).

    Attributes:
        x: Primal solution (a copy owned by the caller), or ``None`` if none was found.
        status: ``"solved"``, ``"infeasible"``, ``"max_iter"``, ``"error"`` or ``"invalid"``.
        solver: Backend name.
        objective: Objective value at ``x`` (problem's own convention), NaN without x.
        violation: Largest constraint violation of ``x``, NaN without x.
        iterations: Iterations reported by the backend (0 for closed-form methods).
        solve_time_s: Wall time of the backend call [s] (update + solve + copy).
        message: Backend-specific detail for errors.

    ``objective`` and ``violation`` are either given or, with ``problem``, computed from
    ``problem.objective(x)`` / ``problem.violation(x)`` on first access, at the ``x`` the
    backend returned (a private copy: changing ``x`` in place does not change them). The
    per-tick path never reads them, so it does not pay for them (≈ 20 µs per solve on
    this VM). The problem must not be changed in place before they are read (the
    builders make fresh arrays every tick).
    """

    __slots__ = ("x", "status", "solver", "_objective", "_violation", "iterations",
                 "solve_time_s", "message", "_problem", "_x0")

    def __init__(self, x: np.ndarray | None, status: str, solver: str,
                 objective: float = float("nan"), violation: float = float("nan"),
                 iterations: int = 0, solve_time_s: float = 0.0, message: str = "",
                 problem: LinearProgram | BoxQP | None = None) -> None:
        if problem is not None and x is None:
            raise ValueError("Solution: residuals from a problem need an x")
        put = object.__setattr__
        put(self, "x", x)
        put(self, "status", status)
        put(self, "solver", solver)
        put(self, "_objective", objective)
        put(self, "_violation", violation)
        put(self, "iterations", iterations)
        put(self, "solve_time_s", solve_time_s)
        put(self, "message", message)
        put(self, "_problem", problem)
        put(self, "_x0", None if problem is None else x.copy())

    def __setattr__(self, name: str, value) -> None:
        raise AttributeError(f"Solution is read-only (cannot set {name!r})")

    def _residuals(self) -> None:
        problem, x = self._problem, self._x0
        object.__setattr__(self, "_objective", problem.objective(x))
        object.__setattr__(self, "_violation", problem.violation(x))
        object.__setattr__(self, "_problem", None)
        object.__setattr__(self, "_x0", None)

    @property
    def objective(self) -> float:
        if self._problem is not None:
            self._residuals()
        return self._objective

    @property
    def violation(self) -> float:
        if self._problem is not None:
            self._residuals()
        return self._violation

    @property
    def success(self) -> bool:
        return self.status == "solved" and self.x is not None

    def __repr__(self) -> str:
        return (f"Solution(status={self.status!r}, solver={self.solver!r}, "
                f"objective={self.objective!r}, violation={self.violation!r}, "
                f"iterations={self.iterations}, solve_time_s={self.solve_time_s!r}, "
                f"message={self.message!r}, x={self.x!r})")
