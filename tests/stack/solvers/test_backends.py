"""Iterative backends (ProxQP, PIQP) against the exact ones, as in the control loop.

Each backend object is persistent and solves a stream of slowly varying problems with
occasional jumps (warm-started like the 500 Hz loop); every instance is also solved by
a fresh object (cold) and both are compared with the exact backend and with each other.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from stack.solvers import make_lp_solver, make_qp_solver
from stack.solvers.exact import ExactLP, ExactQP
from stack.solvers.piqp_backend import PiqpLP, PiqpQP
from stack.solvers.problems import BoxQP, LinearProgram
from stack.solvers.proxsuite_backend import ProxsuiteLP, ProxsuiteQP

from .test_exact import (
    force_qp_stream,
    gait_lp_stream,
    infeasible_lp,
    lp_vertices,
    qp_objective_scale,
    random_force_qp,
    random_gait_lp,
)

#: Instances per stream (each solved warm and cold by every backend).
N_STREAM = 1000
#: |cᵀx − cᵀx_exact| for the gait LP (eq. 8) [units of cᵀx].
LP_OBJ_TOL = 1e-7
#: max |x − x_exact| where the exact LP optimum is unique [rad/s].
LP_X_TOL = 1e-6
#: Largest box/equality violation of an LP solution [rad/s].
LP_VIOL_TOL = 1e-7
#: The LP optimum counts as unique when every other vertex of box ∩ plane is worse by
#: more than this [units of cᵀx].
LP_UNIQUE_GAP = 1e-6
#: max |f − f_exact| over the 12 force components f = Bλ of the force QP (eq. 12) [N].
QP_FORCE_TOL = 1e-4
#: |obj − obj_exact| / max(|obj_exact|, ‖b‖²) for the force QP [1].
QP_OBJ_RTOL = 1e-6
#: Largest bound violation of a QP solution λ [N].
QP_VIOL_TOL = 1e-7

BACKENDS = ("proxsuite", "piqp")
SEED_LP_STREAM = 2017_08
SEED_QP_STREAM = 2017_12


def _unique_optimum(problem: LinearProgram, x_star: np.ndarray, value: float) -> bool:
    verts = lp_vertices(problem)
    far = np.max(np.abs(verts - x_star), axis=1) > 1e-9
    return not far.any() or float(np.min(verts[far] @ problem.c)) - value > LP_UNIQUE_GAP


def _check_lp(sol, ref, unique: bool, what: str) -> None:
    assert sol.status == "solved", f"{what}: {sol.status} {sol.message}"
    assert sol.violation <= LP_VIOL_TOL, f"{what}: violation {sol.violation}"
    assert abs(sol.objective - ref.objective) <= LP_OBJ_TOL, (
        f"{what}: objective {sol.objective} vs {ref.objective}"
    )
    if unique:
        err = float(np.max(np.abs(sol.x - ref.x)))
        assert err <= LP_X_TOL, f"{what}: |x − x_ref| = {err}"


@pytest.mark.parametrize("name", BACKENDS)
def test_lp_stream_warm_and_cold_match_exact(name):
    exact = ExactLP()
    warm_solver = make_lp_solver(name)
    n_unique = 0
    for k, problem in enumerate(gait_lp_stream(SEED_LP_STREAM, N_STREAM)):
        ref = exact.solve(problem)
        assert ref.status == "solved"
        unique = _unique_optimum(problem, ref.x, ref.objective)
        n_unique += unique
        warm = warm_solver.solve(problem)
        cold = make_lp_solver(name).solve(problem)
        _check_lp(warm, ref, unique, f"tick {k} warm")
        _check_lp(cold, ref, unique, f"tick {k} cold")
        _check_lp(warm, cold, unique, f"tick {k} warm vs cold")
    assert n_unique >= 0.9 * N_STREAM  # the x check is not vacuous


def _check_qp(sol, ref, problem: BoxQP, B: np.ndarray, what: str) -> None:
    assert sol.status == "solved", f"{what}: {sol.status} {sol.message}"
    assert sol.violation <= QP_VIOL_TOL, f"{what}: violation {sol.violation}"
    ferr = float(np.max(np.abs(B @ sol.x - B @ ref.x)))
    assert ferr <= QP_FORCE_TOL, f"{what}: force error {ferr} N"
    scale = qp_objective_scale(problem, ref.objective)
    assert abs(sol.objective - ref.objective) <= QP_OBJ_RTOL * scale, (
        f"{what}: objective {sol.objective} vs {ref.objective} (scale {scale})"
    )


@pytest.mark.parametrize("name", BACKENDS)
def test_qp_stream_warm_and_cold_match_exact(name):
    exact = ExactQP()
    warm_solver = make_qp_solver(name)
    for k, (problem, B) in enumerate(force_qp_stream(SEED_QP_STREAM, N_STREAM)):
        ref = exact.solve(problem)
        assert ref.status == "solved"
        warm = warm_solver.solve(problem)
        cold = make_qp_solver(name).solve(problem)
        _check_qp(warm, ref, problem, B, f"tick {k} warm")
        _check_qp(cold, ref, problem, B, f"tick {k} cold")
        _check_qp(warm, cold, problem, B, f"tick {k} warm vs cold")


@pytest.mark.parametrize("name", BACKENDS)
def test_lp_independent_instances(name):
    """Unrelated consecutive problems (worst case for a warm start)."""
    rng = np.random.default_rng(SEED_LP_STREAM + 1)
    exact, solver = ExactLP(), make_lp_solver(name)
    for k in range(N_STREAM // 4):
        problem = random_gait_lp(rng)
        ref = exact.solve(problem)
        _check_lp(solver.solve(problem), ref, _unique_optimum(problem, ref.x, ref.objective),
                  f"instance {k}")


@pytest.mark.parametrize("name", BACKENDS)
def test_qp_independent_instances(name):
    rng = np.random.default_rng(SEED_QP_STREAM + 1)
    exact, solver = ExactQP(), make_qp_solver(name)
    for k in range(N_STREAM // 4):
        problem, B = random_force_qp(rng)
        _check_qp(solver.solve(problem), exact.solve(problem), problem, B, f"instance {k}")


@pytest.mark.parametrize("name", BACKENDS)
def test_lp_infeasible_then_recovers(name):
    rng = np.random.default_rng(SEED_LP_STREAM + 2)
    solver = make_lp_solver(name)
    exact = ExactLP()
    for _ in range(5):
        feasible = random_gait_lp(rng)
        _check_lp(solver.solve(feasible), exact.solve(feasible), False, "before")
        sol = solver.solve(infeasible_lp(rng))
        assert sol.status == "infeasible", (sol.status, sol.message)
        assert sol.x is None and not sol.success and math.isnan(sol.objective)
        after = random_gait_lp(rng)
        _check_lp(solver.solve(after), exact.solve(after), False, "after")
    # a fresh object too
    sol = make_lp_solver(name).solve(infeasible_lp(rng))
    assert sol.status == "infeasible" and sol.x is None


@pytest.mark.parametrize("name", BACKENDS)
def test_lp_zero_equality_row(name):
    p = LinearProgram(
        c=[1.0, -2.0, 0.5], a_eq=[0.0, 0.0, 0.0], b_eq=0.0,
        lb=[-0.3, -0.2, -0.1], ub=[0.4, 0.5, 0.6],
    )
    ref = ExactLP().solve(p)
    _check_lp(make_lp_solver(name).solve(p), ref, True, "a_eq = 0")


@pytest.mark.parametrize("name", BACKENDS)
def test_size_changes_rebuild_the_solver(name):
    rng = np.random.default_rng(SEED_LP_STREAM + 3)
    lp, exact_lp = make_lp_solver(name), ExactLP()
    for n in (3, 4, 3, 2, 3):
        p = random_gait_lp(rng, n)
        ref = exact_lp.solve(p)
        _check_lp(lp.solve(p), ref, _unique_optimum(p, ref.x, ref.objective), f"n = {n}")
    qp, exact_qp = make_qp_solver(name), ExactQP()
    for cols in (16, 12, 16):
        p, B = random_force_qp(rng)
        p = BoxQP(A=p.A[:, :cols], b=p.b, lb=p.lb[:cols], ub=p.ub[:cols])
        _check_qp(qp.solve(p), exact_qp.solve(p), p, B[:, :cols], f"n = {cols}")


@pytest.mark.parametrize("name", BACKENDS)
def test_reset_and_solution_fields(name):
    rng = np.random.default_rng(SEED_QP_STREAM + 4)
    lp, qp = make_lp_solver(name), make_qp_solver(name)
    p_lp = random_gait_lp(rng)
    p_qp, B = random_force_qp(rng)
    for _ in range(2):
        a = lp.solve(p_lp)
        b = qp.solve(p_qp)
        for sol in (a, b):
            assert sol.solver == name
            assert sol.iterations >= 1
            assert 0.0 < sol.solve_time_s < 1.0
            assert sol.x.dtype == np.float64 and sol.x.flags.owndata
        lp.reset()
        qp.reset()


def test_defaults_at_least_as_tight_as_measured_facts():
    """The settings of /work/shared/notes/measured-facts.md ("Solvers") or tighter (the
    backend module docs give the numbers behind each deviation)."""
    s = ProxsuiteLP()
    assert (s.eps_abs, s.eps_rel, s.eps_primal_inf, s.eps_dual_inf) == (1e-9, 0.0, 0.0, 0.0)
    assert s.max_iter < 1000 and s.max_iter_in < 1000 and s.check_duality_gap
    s = ProxsuiteQP()
    assert s.eps_abs <= 1e-7 and s.eps_rel == 0.0 and s.check_duality_gap
    s = PiqpLP()
    assert (s.eps_abs, s.eps_rel, s.eps_duality_gap_abs, s.eps_duality_gap_rel) == (
        1e-10, 0.0, 1e-10, 0.0,
    )
    s = PiqpQP()
    assert s.eps_abs <= 1e-8 and s.eps_rel == 0.0 and s.eps_duality_gap_abs <= 1e-9
    assert s.eps_duality_gap_rel <= 1e-12  # the default 1e-9 is far too loose here
    assert s.preconditioner_reuse_on_update


def test_settings_reach_the_library_objects():
    rng = np.random.default_rng(SEED_LP_STREAM + 5)
    p = random_gait_lp(rng)
    px = ProxsuiteLP(max_iter=37, eps_abs=2e-9)
    px.solve(p)
    assert px._qp.settings.max_iter == 37 and px._qp.settings.eps_abs == 2e-9
    pq = PiqpLP(max_iter=41, eps_abs=3e-10)
    pq.solve(p)
    assert pq._solver.settings.max_iter == 41 and pq._solver.settings.eps_abs == 3e-10
    assert px.settings()["max_iter"] == 37 and "max_iter=41" in repr(pq)


@pytest.mark.parametrize("cls", [ProxsuiteLP, ProxsuiteQP, PiqpLP, PiqpQP])
def test_bad_settings_rejected(cls):
    with pytest.raises(ValueError, match="eps_abs"):
        cls(eps_abs=-1.0)
    with pytest.raises(ValueError, match="max_iter"):
        cls(max_iter=0)
