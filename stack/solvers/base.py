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
"""

from __future__ import annotations

import abc
import inspect

from .problems import BoxQP, LinearProgram, Solution

#: Status strings a backend may report in :attr:`Solution.status`.
STATUSES = ("solved", "infeasible", "max_iter", "error")


class _Backend(abc.ABC):
    """Common part of :class:`LPSolver` and :class:`QPSolver`."""

    #: Registry name of the backend ("exact", "proxsuite", "piqp").
    name: str = ""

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

    def _solution(self, problem, x, status: str, iterations: int, elapsed: float,
                  message: str = "") -> Solution:
        """The :class:`Solution` of a solve: without ``x`` (or when infeasible) no
        objective and violation; otherwise ``problem.objective(x)`` and
        ``problem.violation(x)``."""
        if x is None or status == "infeasible":
            return Solution(x=None, status=status, solver=self.name, iterations=iterations,
                            solve_time_s=elapsed, message=message)
        return Solution(x=x, status=status, solver=self.name, objective=problem.objective(x),
                        violation=problem.violation(x), iterations=iterations,
                        solve_time_s=elapsed, message=message)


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
