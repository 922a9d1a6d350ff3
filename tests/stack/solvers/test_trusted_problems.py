"""The trusted (unvalidated) problem constructors build exactly what the validating ones build."""

import numpy as np
import pytest

from stack.solvers.problems import BoxQP, LinearProgram, ProblemError


@pytest.mark.parametrize("seed", range(20))
def test_trusted_box_qp_equals_validated(seed):
    rng = np.random.default_rng(seed)
    A, b = rng.normal(size=(30, 16)), rng.normal(size=30)
    lb = np.zeros(16)
    ub = np.where(rng.random(16) < 0.25, 0.0, np.inf)
    ref, fast = BoxQP(A=A, b=b, lb=lb, ub=ub), BoxQP.trusted(A=A, b=b, lb=lb, ub=ub)
    for name in ("A", "b", "lb", "ub", "H", "g"):
        assert np.array_equal(getattr(ref, name), getattr(fast, name)), name
    x = rng.random(16)
    assert ref.objective(x) == fast.objective(x) and ref.violation(x) == fast.violation(x)


@pytest.mark.parametrize("seed", range(20))
def test_trusted_linear_program_equals_validated(seed):
    rng = np.random.default_rng(seed)
    c, a = rng.normal(size=3), rng.normal(size=3)
    lb = -rng.random(3)
    ub = rng.random(3)
    ref, fast = LinearProgram(c, a, 0.0, lb, ub), LinearProgram.trusted(c, a, 0.0, lb, ub)
    for name in ("c", "a_eq", "lb", "ub"):
        assert np.array_equal(getattr(ref, name), getattr(fast, name)), name
    assert ref.b_eq == fast.b_eq and ref.is_feasible() == fast.is_feasible()


def test_the_validating_constructors_still_refuse_bad_data():
    with pytest.raises(ProblemError, match="A must be a finite"):
        BoxQP(A=np.full((2, 2), np.nan), b=np.zeros(2), lb=np.zeros(2), ub=np.ones(2))
    with pytest.raises(ProblemError, match="ub < lb"):
        LinearProgram(np.zeros(3), np.ones(3), 0.0, np.ones(3), np.zeros(3))
