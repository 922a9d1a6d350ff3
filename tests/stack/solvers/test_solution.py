"""Solution: residuals computed from the problem on first read, read-only."""

import numpy as np
import pytest

from stack.solvers import make_lp_solver, make_qp_solver
from stack.solvers.problems import BoxQP, LinearProgram, Solution


def _lp() -> LinearProgram:
    return LinearProgram(c=[1.0, -2.0, 0.5], a_eq=[1.0, 1.0, 1.0], b_eq=0.0,
                         lb=[-1.0, -1.0, -1.0], ub=[1.0, 1.0, 1.0])


def _qp() -> BoxQP:
    rng = np.random.default_rng(3)
    return BoxQP(A=rng.normal(size=(6, 4)), b=rng.normal(size=6), lb=np.zeros(4),
                 ub=np.full(4, np.inf))


@pytest.mark.parametrize("name", ["piqp", "proxsuite", "exact"])
def test_lazy_residuals_match_the_problem(name):
    for problem, solver in ((_lp(), make_lp_solver(name)), (_qp(), make_qp_solver(name))):
        sol = solver.solve(problem)
        assert sol.success
        x = sol.x.copy()
        expected = (problem.objective(x), problem.violation(x))
        sol.x[:] = 1e6  # the caller owns x: changing it must not change the residuals
        assert (sol.objective, sol.violation) == expected
        assert np.isfinite(sol.objective) and sol.violation <= 1e-6


def test_explicit_and_missing_residuals():
    sol = Solution(x=np.zeros(2), status="solved", solver="t", objective=1.5, violation=0.0)
    assert (sol.objective, sol.violation) == (1.5, 0.0)
    none = Solution(x=None, status="error", solver="t", message="m")
    assert np.isnan(none.objective) and np.isnan(none.violation) and not none.success


def test_read_only_and_problem_needs_x():
    sol = Solution(x=np.zeros(3), status="solved", solver="t", problem=_lp())
    with pytest.raises(AttributeError, match="read-only"):
        sol.status = "error"
    with pytest.raises(ValueError, match="need an x"):
        Solution(x=None, status="solved", solver="t", problem=_lp())
    assert "objective=0.0" in repr(sol)
