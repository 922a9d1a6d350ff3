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
