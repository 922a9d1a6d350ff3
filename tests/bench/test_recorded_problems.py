"""Every backend agrees with exact on every recorded closed-loop problem (bench/problems/).

The problems are the gait LPs (paper eq. 8) and force QPs (paper eq. 12) recorded from a
real closed-loop run by ``bench/record_problems.py`` (see :mod:`bench.problemset` for the
format and the error measures). Each backend solves every recorded problem twice: warm
(one persistent object over the recorded stream in order, reset at the start of each
recorded window, as the benchmarks do) and cold (a fresh object per problem).
This is a test, not a benchmark: no timing is asserted.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench import problemset
from stack.solvers import make_lp_solver, make_qp_solver

#: |cᵀx − cᵀx_exact| for the gait LP [units of cᵀx, 1/s].
LP_OBJ_TOL = 1e-7
#: ‖x − x_exact‖∞ where the exact LP optimum is unique, i.e. every other vertex costs at
#: least problemset.LP_UNIQUE_SEPARATION more per rad/s of distance [rad/s].
LP_X_TOL = 1e-6
#: ‖A x − A x_exact‖∞ for the force QP (A x determines the cost; λ is not unique).
QP_AX_TOL = 1e-4
#: |obj − obj_exact| / max(|obj_exact|, ‖b‖²) for the force QP [1].
QP_OBJ_RTOL = 1e-6
#: Largest constraint violation (LP: box and equality [rad/s]; QP: bounds on λ).
VIOLATION_TOL = 1e-7
#: Committed-set size limits (keep the repository small).
MAX_PROBLEMS = 2000

BACKENDS = ("exact", "proxsuite", "piqp")
STARTS = ("warm", "cold")


@pytest.fixture(scope="module")
def lp_data():
    s = problemset.load_lps()
    problems = s.problems()
    exact = make_lp_solver("exact")
    ref = [exact.solve(p) for p in problems]
    sep = np.array([problemset.lp_separation(p, r.x) if r.success else np.nan
                    for p, r in zip(problems, ref)])
    return s, problems, ref, sep


@pytest.fixture(scope="module")
def qp_data():
    s = problemset.load_qps()
    problems = s.problems()
    exact = make_qp_solver("exact")
    ref = [exact.solve(p) for p in problems]
    return s, problems, ref


def _solve_all(make, name: str, start: str, problems, segment):
    solver = make(name)
    out = []
    for i, p in enumerate(problems):
        if start == "cold":
            solver = make(name)
        elif i > 0 and segment[i] != segment[i - 1]:
            solver.reset()
        out.append(solver.solve(p))
    return out


def _worst(values: np.ndarray) -> tuple[int, float]:
    i = int(np.nanargmax(values))
    return i, float(values[i])


def test_recorded_sets_are_small_contiguous_and_solved_in_the_loop(lp_data, qp_data):
    for s, problems, ref in (lp_data[:3], qp_data):
        assert 0 < len(problems) <= MAX_PROBLEMS
        assert s.solved_rec.all() and all(r.success for r in ref)
        # windows are contiguous pieces of the controller's stream, in tick order
        assert (np.diff(s.segment) >= 0).all()
        for k in np.unique(s.segment):
            ticks = s.tick[s.segment == k]
            assert (np.diff(ticks) >= 1).all()
    # the QP is solved on every tick after the grasp: its windows have no gaps
    qs = qp_data[0]
    for k in np.unique(qs.segment):
        assert (np.diff(qs.tick[qs.segment == k]) == 1).all()
    # the recorded in-loop (exact) solutions are reproduced by exact now
    ls, lps, lref = lp_data[:3]
    for p, r, x in zip(lps, lref, ls.x_rec):
        assert abs(float(p.c @ r.x) - float(p.c @ x)) <= LP_OBJ_TOL
    _, qps, qref = qp_data
    for p, r, x in zip(qps, qref, qs.x_rec):
        assert np.max(np.abs(p.A @ (r.x - x))) <= QP_AX_TOL


@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("name", BACKENDS)
def test_lp_backend_matches_exact_on_every_recorded_problem(lp_data, name, start):
    s, problems, ref, sep = lp_data
    sols = _solve_all(make_lp_solver, name, start, problems, s.segment)
    failed = [(i, sol.status, sol.message) for i, sol in enumerate(sols) if not sol.success]
    assert not failed, f"{name} {start}: {len(failed)} not solved, first {failed[:3]}"
    e = problemset.lp_errors(problems, sols, ref, sep)
    i, v = _worst(e.objective)
    assert v <= LP_OBJ_TOL, f"{name} {start}: LP #{i} (tick {s.tick[i]}) objective error {v:.3g}"
    i, v = _worst(e.violation)
    assert v <= VIOLATION_TOL, f"{name} {start}: LP #{i} violation {v:.3g}"
    assert e.unique.sum() > 0, "no recorded LP with a well-separated optimum"
    i, v = _worst(e.x)
    assert v <= LP_X_TOL, f"{name} {start}: LP #{i} (separation {sep[i]:.3g}) x error {v:.3g}"


@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("name", BACKENDS)
def test_qp_backend_matches_exact_on_every_recorded_problem(qp_data, name, start):
    s, problems, ref = qp_data
    sols = _solve_all(make_qp_solver, name, start, problems, s.segment)
    failed = [(i, sol.status, sol.message) for i, sol in enumerate(sols) if not sol.success]
    assert not failed, f"{name} {start}: {len(failed)} not solved, first {failed[:3]}"
    e = problemset.qp_errors(problems, sols, ref, s.meta["alpha"][0])
    i, v = _worst(e.Ax)
    assert v <= QP_AX_TOL, f"{name} {start}: QP #{i} (tick {s.tick[i]}) |A(x − x*)| {v:.3g}"
    i, v = _worst(e.objective_rel)
    assert v <= QP_OBJ_RTOL, f"{name} {start}: QP #{i} relative objective error {v:.3g}"
    i, v = _worst(e.violation)
    assert v <= VIOLATION_TOL, f"{name} {start}: QP #{i} violation {v:.3g}"
