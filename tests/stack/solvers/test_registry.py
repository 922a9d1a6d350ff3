"""Solver registry and the backend contract shared by every backend."""

from __future__ import annotations

import numpy as np
import pytest

from stack.solvers import (
    LP_BACKENDS,
    QP_BACKENDS,
    LPSolver,
    QPSolver,
    UnknownSettingError,
    UnknownSolverError,
    available_solvers,
    make_lp_solver,
    make_qp_solver,
)
from stack.solvers.base import STATUSES

from .test_exact import random_force_qp, random_gait_lp

NAMES = ("exact", "proxsuite", "piqp")
SEED = 2017
#: Two solves of the same problem by the same backend agree to this [units of x].
REPEAT_TOL = 1e-6


def test_registry_names():
    assert tuple(LP_BACKENDS) == NAMES
    assert tuple(QP_BACKENDS) == NAMES
    assert available_solvers() == {"lp": list(NAMES), "qp": list(NAMES)}


@pytest.mark.parametrize("make", [make_lp_solver, make_qp_solver])
@pytest.mark.parametrize("bad", ["osqp", "", "Exact", 3, None])
def test_unknown_name_lists_valid_names(make, bad):
    with pytest.raises(UnknownSolverError) as info:
        make(bad)
    assert isinstance(info.value, ValueError)
    message = str(info.value)
    assert repr(bad) in message
    for name in NAMES:
        assert repr(name) in message


@pytest.mark.parametrize("make", [make_lp_solver, make_qp_solver])
@pytest.mark.parametrize("name", NAMES)
def test_unknown_setting_is_named(make, name):
    with pytest.raises(UnknownSettingError, match="'max_iterations'") as info:
        make(name, max_iterations=10)
    assert isinstance(info.value, TypeError)
    assert name in str(info.value)


@pytest.mark.parametrize(
    ("make", "name", "settings"),
    [
        (make_lp_solver, "exact", {"feas_tol": 1e-11}),
        (make_qp_solver, "exact", {"maxiter": 100}),
        (make_lp_solver, "proxsuite", {"max_iter": 30, "eps_abs": 2e-9}),
        (make_qp_solver, "proxsuite", {"eps_abs": 1e-8, "retry_cold": False}),
        (make_lp_solver, "piqp", {"max_iter": 100}),
        (make_qp_solver, "piqp", {"preconditioner_reuse_on_update": False}),
    ],
)
def test_settings_become_attributes(make, name, settings):
    solver = make(name, **settings)
    assert solver.name == name
    for key, value in settings.items():
        assert getattr(solver, key) == value
        assert solver.settings()[key] == value
    assert type(solver).__name__ in repr(solver)


@pytest.mark.parametrize("name", NAMES)
def test_kinds(name):
    assert isinstance(make_lp_solver(name), LPSolver)
    assert isinstance(make_qp_solver(name), QPSolver)


def _lp_pair():
    rng = np.random.default_rng(SEED)
    return random_gait_lp(rng), random_gait_lp(rng)


def _qp_pair():
    rng = np.random.default_rng(SEED + 1)
    return random_force_qp(rng)[0], random_force_qp(rng)[0]


@pytest.mark.parametrize("kind", ["lp", "qp"])
@pytest.mark.parametrize("name", NAMES)
def test_solutions_are_copies(name, kind):
    solver = make_lp_solver(name) if kind == "lp" else make_qp_solver(name)
    p1, p2 = _lp_pair() if kind == "lp" else _qp_pair()

    first = solver.solve(p1)
    assert first.status == "solved" and first.status in STATUSES
    kept = first.x.copy()
    first.x[:] = 1e6  # the caller owns x: scribbling on it must not affect the solver
    again = solver.solve(p1)
    assert again.status == "solved"
    np.testing.assert_allclose(again.x, kept, atol=REPEAT_TOL)
    assert not np.shares_memory(first.x, again.x)

    kept_again = again.x.copy()
    other = solver.solve(p2)  # a later solve must not overwrite an earlier Solution.x
    assert other.status == "solved"
    np.testing.assert_array_equal(again.x, kept_again)
    assert not np.shares_memory(again.x, other.x)
    assert np.max(np.abs(other.x - again.x)) > 0.0


@pytest.mark.parametrize("name", NAMES)
def test_problem_arrays_are_not_modified(name):
    p_lp, _ = _lp_pair()
    p_qp, _ = _qp_pair()
    before = [a.copy() for a in (p_lp.c, p_lp.a_eq, p_lp.lb, p_lp.ub)]
    make_lp_solver(name).solve(p_lp)
    for a, b in zip(before, (p_lp.c, p_lp.a_eq, p_lp.lb, p_lp.ub)):
        np.testing.assert_array_equal(a, b)
    before = [a.copy() for a in (p_qp.A, p_qp.b, p_qp.lb, p_qp.ub, p_qp.H, p_qp.g)]
    make_qp_solver(name).solve(p_qp)
    for a, b in zip(before, (p_qp.A, p_qp.b, p_qp.lb, p_qp.ub, p_qp.H, p_qp.g)):
        np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------- faults
# Issue #8: bad data gives a failed Solution with a meaningful status, never an
# exception or a non-finite x. The problem classes validate at construction, but their
# arrays are mutable: the tests corrupt them afterwards, as a bug upstream could.

LP_FIELDS = ("c", "a_eq", "lb", "ub")
#: The arrays each QP backend hands to its library (the others are derived / unused).
QP_FIELDS = {"exact": ("A", "b", "lb", "ub"), "proxsuite": ("H", "g", "lb", "ub"),
             "piqp": ("H", "g", "lb", "ub")}


def _assert_failed(sol, status: str, name: str) -> None:
    assert sol.status == status and sol.status in STATUSES, (sol.status, sol.message)
    assert sol.x is None and not sol.success and sol.solver == name
    assert np.isnan(sol.objective) and np.isnan(sol.violation)
    assert sol.message


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("field", LP_FIELDS)
@pytest.mark.parametrize("name", NAMES)
def test_lp_nonfinite_data_is_invalid_and_keeps_the_warm_start(name, field, bad):
    p1, p2 = _lp_pair()
    solver = make_lp_solver(name)
    ref = solver.solve(p1)
    getattr(p2, field)[1] = bad
    sol = solver.solve(p2)
    _assert_failed(sol, "invalid", name)
    assert f"{field}[1]" in sol.message
    again = solver.solve(p1)  # the library never saw the bad data
    assert again.status == "solved"
    np.testing.assert_allclose(again.x, ref.x, atol=REPEAT_TOL)


@pytest.mark.parametrize("name", NAMES)
def test_lp_nonfinite_b_eq_is_invalid(name):
    p, _ = _lp_pair()
    object.__setattr__(p, "b_eq", float("nan"))
    _assert_failed(make_lp_solver(name).solve(p), "invalid", name)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("name", NAMES)
def test_qp_nonfinite_data_is_invalid(name, bad):
    for field in QP_FIELDS[name]:
        if field == "ub" and bad == np.inf:
            continue  # +inf is a valid upper bound (eq. 12e)
        p, _ = _qp_pair()
        solver = make_qp_solver(name)
        getattr(p, field).flat[2] = bad
        sol = solver.solve(p)
        _assert_failed(sol, "invalid", name)
        assert f"{field}[2]" in sol.message, sol.message


@pytest.mark.parametrize("name", NAMES)
def test_contradictory_bounds_are_infeasible(name):
    lp, _ = _lp_pair()
    ub = lp.ub.copy()
    ub[0] = lp.lb[0] - 0.1
    object.__setattr__(lp, "ub", ub)
    _assert_failed(make_lp_solver(name).solve(lp), "infeasible", name)
    qp, _ = _qp_pair()
    ub = qp.ub.copy()
    ub[3] = -1.0  # < lb = 0
    object.__setattr__(qp, "ub", ub)
    sol = make_qp_solver(name).solve(qp)
    _assert_failed(sol, "infeasible", name)
    assert "[3]" in sol.message


@pytest.mark.parametrize("name", ["proxsuite", "piqp"])
def test_tiny_iteration_cap_is_max_iter(name):
    lp = make_lp_solver(name, max_iter=1, **({"max_iter_in": 1} if name == "proxsuite" else {}))
    qp = make_qp_solver(name, max_iter=1, **({"max_iter_in": 1} if name == "proxsuite" else {}))
    p_lp, _ = _lp_pair()
    p_qp, _ = _qp_pair()
    for sol in (lp.solve(p_lp), qp.solve(p_qp)):
        # the last iterate may come along (finite), but the solve counts as failed
        assert sol.status == "max_iter" and not sol.success, (sol.status, sol.message)
        assert sol.x is None or np.isfinite(sol.x).all()


def test_nonfinite_library_result_is_an_error():
    """A library that returns NaN x with "solved" (any backend, via the shared helper)."""
    p, _ = _lp_pair()
    solver = make_lp_solver("piqp")
    sol = solver._solution(p, np.array([0.0, np.nan, 0.0]), "solved", 3, 1e-6)
    _assert_failed(sol, "error", "piqp")
    assert "non-finite x" in sol.message
    sol = solver._solution(p, np.array([np.inf, 0.0, 0.0]), "max_iter", 3, 1e-6)
    assert sol.status == "max_iter" and sol.x is None


def test_solver_libraries_name_the_library_version_and_build():
    from importlib import metadata

    from proxsuite import proxqp

    from stack.solvers import solver_libraries

    assert solver_libraries("piqp") == {"lp": f"piqp {metadata.version('piqp')}",
                                        "qp": f"piqp {metadata.version('piqp')}"}
    build = proxqp.__name__.split(".")[1]  # the build this process loaded
    assert build.startswith("proxsuite_pywrap")
    prox = f"proxsuite {metadata.version('proxsuite')} ({build})"
    assert solver_libraries("proxsuite") == {"lp": prox, "qp": prox}
    exact = solver_libraries("exact")
    assert exact["lp"].startswith(f"numpy {metadata.version('numpy')} ")
    assert exact["qp"] == f"scipy {metadata.version('scipy')} (nnls)"
    for name in NAMES:  # every registered backend says what solves it
        assert LP_BACKENDS[name].library and QP_BACKENDS[name].library


@pytest.mark.parametrize("bad", ["osqp", "", 3, None])
def test_solver_libraries_of_an_unknown_name_lists_the_valid_names(bad):
    from stack.solvers import solver_libraries

    with pytest.raises(UnknownSolverError, match="valid names: 'exact', 'proxsuite', 'piqp'"):
        solver_libraries(bad)
