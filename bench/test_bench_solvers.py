"""Solver benchmarks on the recorded per-tick problems, and per-stage controller timings.

Run with pytest-benchmark (``bench/`` is not in the default test paths)::

    .venv/bin/python -m pytest bench/ --benchmark-json out.json
    .venv/bin/python -m pytest bench/ --bench-problems 200 --bench-duration 5   # smoke

**Solver benchmarks** (``test_solver``): backend (exact, proxsuite, piqp) × problem kind
(``lp``: gait LP, eq. 8; ``qp``: force QP, eq. 12) × start:

- ``warm``: one persistent backend object solves the recorded stream in order, as in the
  control loop (it is reset at the start of each recorded window, see
  :mod:`bench.problemset`);
- ``cold``: a fresh backend object per problem (built untimed in the setup, so what is
  timed is the first ``solve`` of a new object: ProxQP ``init`` / PIQP ``setup`` + solve).

Each problem is one pytest-benchmark *round* of one iteration
(``benchmark.pedantic(rounds=N, iterations=1, setup=...)``): the setup hands the next
problem (and, cold, the new object) to the target, and pytest-benchmark times exactly one
``backend.solve(problem)`` call with ``time.perf_counter`` — the whole call the controller
pays (update + solve + copy + building the Solution), plus a thin wrapper that appends
the Solution to a list (``harness_overhead_us`` in extra_info measures that wrapper
around a no-op solve). pytest-benchmark's own statistics (min, median, mean, IQR, …) are
therefore per-solve statistics, and its JSON and ``pytest-benchmark compare`` work as
usual. ``extra_info`` adds, per benchmark: ``median_us``, ``p99_us``, ``max_us``,
``sgm_us`` (shifted geometric mean, qpbenchmark-style, shift 10 µs), the backend's own
``Solution.solve_time_s`` median, ``success_rate``, iterations, the largest errors
against the exact backend (see :mod:`bench.problemset`) and the largest constraint
violation; ``ratio_to_fastest_*`` is added when the JSON is written (bench/conftest.py).

**Closed-loop stage timings** (``test_closed_loop_tick``): one in-process closed-loop run
of the default task per backend (``--bench-duration`` simulated seconds, default 20);
one round = one ``DualStageController.step`` (the plant step and recording are in the
untimed setup). ``extra_info`` has the controller's own per-stage times (kinematics,
quality, LP, QP, whole tick) from the :class:`stack.experiment.Recorder` series:
p50 / p99 / max [µs] over the ticks where the stage ran (LP: gait ticks; quality, QP and
``tick_manip``: ticks after the grasp; ``tick_all``: every tick).
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np
import pytest

from bench import problemset
from stack.config import config_from_dict
from stack.controller import DualStageController, Mode
from stack.experiment import (
    ExperimentSpec,
    Recorder,
    controller_config,
    n_ticks,
    plant_config,
    start_configuration,
    summarize,
)
from stack.model import HandModel
from stack.plant import Plant
from stack.solvers import LP_BACKENDS, QP_BACKENDS, make_lp_solver, make_qp_solver

#: Shift of the shifted geometric mean [µs] (qpbenchmark's convention for runtimes).
SGM_SHIFT_US = 10.0
#: Untimed solves on a throw-away object before each benchmark (imports, caches).
WARMUP_SOLVES = 20

BACKENDS = sorted(set(LP_BACKENDS) & set(QP_BACKENDS), key=["exact", "proxsuite", "piqp"].index)


def shifted_geomean(values_us, shift: float = SGM_SHIFT_US) -> float:
    """``exp(mean(log(t + shift))) − shift`` [µs]."""
    v = np.asarray(values_us, dtype=float)
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def _pct(a, q) -> float:
    a = np.asarray(a, dtype=float)
    return float(np.percentile(a, q)) if a.size else float("nan")


def _clean(value):
    """NaN/inf → None (valid JSON), recursively."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _timings_us(benchmark) -> np.ndarray:
    """Per-round durations [µs] recorded by pytest-benchmark (empty when disabled)."""
    meta = getattr(benchmark, "stats", None)
    data = getattr(getattr(meta, "stats", None), "data", None) or []
    return np.asarray(data, dtype=float) * 1e6


# ------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def lp_set(bench_options):
    s = problemset.load_lps(bench_options["problem_dir"])
    problems = s.problems(bench_options["limit"])
    exact = make_lp_solver("exact")
    reference = [exact.solve(p) for p in problems]
    separation = np.array([problemset.lp_separation(p, r.x) if r.success else np.nan
                           for p, r in zip(problems, reference)])
    return {"set": s, "problems": problems, "reference": reference, "separation": separation,
            "segment": s.segment[:len(problems)]}


@pytest.fixture(scope="session")
def qp_set(bench_options):
    s = problemset.load_qps(bench_options["problem_dir"])
    problems = s.problems(bench_options["limit"])
    exact = make_qp_solver("exact")
    reference = [exact.solve(p) for p in problems]
    return {"set": s, "problems": problems, "reference": reference,
            "segment": s.segment[:len(problems)], "alpha1": s.meta.get("alpha", [None])[0]}


@pytest.fixture(scope="session")
def harness_overhead_us() -> float:
    """Median cost [µs] of the timed wrapper around a no-op solve (same code path)."""

    class _Noop:
        def solve(self, problem):
            return problem

    out: list = []
    solver = _Noop()

    def target(s, p):
        out.append(s.solve(p))

    t = []
    for _ in range(2000):
        t0 = time.perf_counter()
        target(solver, None)
        t.append(time.perf_counter() - t0)
    return float(np.median(t) * 1e6)


# ------------------------------------------------------------------------- solvers
@pytest.mark.parametrize("start", ["warm", "cold"])
@pytest.mark.parametrize("kind", ["lp", "qp"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_solver(benchmark, request, backend, kind, start, harness_overhead_us):
    data = request.getfixturevalue(f"{kind}_set")
    problems, reference, segment = data["problems"], data["reference"], data["segment"]
    make = make_lp_solver if kind == "lp" else make_qp_solver
    benchmark.group = f"{kind} {start}"

    throwaway = make(backend)
    for p in problems[:WARMUP_SOLVES]:
        throwaway.solve(p)

    solutions: list = []
    state = {"i": 0, "solver": make(backend)}

    def setup():
        i = state["i"]
        state["i"] = i + 1
        if start == "cold":
            state["solver"] = make(backend)
        elif i > 0 and segment[i] != segment[i - 1]:
            state["solver"].reset()  # a new recorded window: the stream jumps here
        return (state["solver"], problems[i]), {}

    def target(solver, problem):
        solutions.append(solver.solve(problem))

    benchmark.pedantic(target, setup=setup, rounds=len(problems), iterations=1, warmup_rounds=0)

    t_us = _timings_us(benchmark)
    n = len(solutions)
    status = Counter(s.status for s in solutions)
    info = {
        "bench": "solver", "backend": backend, "kind": kind, "start": start,
        "problems": n, "timer": "time.perf_counter around one solve() call",
        "harness_overhead_us": harness_overhead_us,
        "success_rate": status.get("solved", 0) / n if n else float("nan"),
        "failures": n - status.get("solved", 0),
        "statuses": dict(status),
        "mean_iterations": float(np.mean([s.iterations for s in solutions])) if n else float("nan"),
        "max_iterations": int(max((s.iterations for s in solutions), default=0)),
        "backend_solve_median_us": _pct([s.solve_time_s * 1e6 for s in solutions], 50),
    }
    if t_us.size:
        info.update({
            "median_us": _pct(t_us, 50), "p99_us": _pct(t_us, 99), "max_us": float(t_us.max()),
            "mean_us": float(t_us.mean()), "sgm_us": shifted_geomean(t_us),
        })
    sub = problems[:n]
    if kind == "lp":
        e = problemset.lp_errors(sub, solutions, reference[:n], data["separation"][:n])
        info.update({
            "max_objective_error": problemset.nanmax(e.objective),
            "max_x_error": problemset.nanmax(e.x),
            "x_compared": int(e.unique.sum()),
            "x_unique_separation": problemset.LP_UNIQUE_SEPARATION,
            "max_violation": problemset.nanmax(e.violation),
        })
    else:
        e = problemset.qp_errors(sub, solutions, reference[:n], data["alpha1"])
        info.update({
            "max_Ax_error": problemset.nanmax(e.Ax),
            "max_objective_rel_error": problemset.nanmax(e.objective_rel),
            "max_force_error_N": problemset.nanmax(e.force),
            "max_violation": problemset.nanmax(e.violation),
        })
    benchmark.extra_info.update(_clean(info))
    assert n > 0


# ------------------------------------------------------------------------- closed loop
STAGES = {
    "kinematics": "t_kinematics", "quality": "t_quality", "lp": "t_lp", "qp": "t_qp",
}


def _stage_stats(us: np.ndarray) -> dict:
    return {"n": int(us.size), "p50_us": _pct(us, 50), "p99_us": _pct(us, 99),
            "max_us": float(us.max()) if us.size else float("nan")}


@pytest.mark.parametrize("backend", BACKENDS)
def test_closed_loop_tick(benchmark, bench_options, backend):
    benchmark.group = "closed-loop tick"
    spec = ExperimentSpec(duration=bench_options["duration"],
                          controller=config_from_dict({"solver": backend}))
    plant = Plant(plant_config(spec))
    model = HandModel(plant.config.urdf, armature=spec.armature)
    ctrl = DualStageController(controller_config(spec), model)
    rec = Recorder(n_ticks(spec))
    state = {"obs": plant.reset(start_configuration(spec, model)), "out": None}

    def setup():
        out = state["out"]
        if out is not None:  # record and apply the previous tick's command (untimed)
            cmd, diag = out
            rec.record(state["obs"], cmd.tau, diag.to_vector())
            state["obs"] = plant.step(cmd)
        return (state["obs"],), {}

    def target(obs):
        state["out"] = ctrl.step(obs)

    benchmark.pedantic(target, setup=setup, rounds=rec.n, iterations=1, warmup_rounds=0)
    if state["out"] is not None and rec.i < rec.n:
        cmd, diag = state["out"]
        rec.record(state["obs"], cmd.tau, diag.to_vector())

    s = rec.series()
    manip = s["manipulating"]
    gait_lp = s["t_lp"] > 0
    stages = {
        "kinematics": _stage_stats(s["t_kinematics"] * 1e6),
        "quality": _stage_stats(s["t_quality"][manip] * 1e6),
        "lp": _stage_stats(s["t_lp"][gait_lp] * 1e6),
        "qp": _stage_stats(s["t_qp"][manip] * 1e6),
        "tick_manip": _stage_stats(s["tick_s"][manip] * 1e6),
        "tick_all": _stage_stats(s["tick_s"] * 1e6),
    }
    summary = summarize(spec, s) if rec.i else {}
    benchmark.extra_info.update(_clean({
        "bench": "closed_loop", "backend": backend, "duration_s": spec.duration,
        "ticks": int(rec.i), "manipulating_ticks": int(manip.sum()),
        "gait_ticks": int((s["mode"] == int(Mode.GAIT)).sum()),
        "stages": stages,
        "timer": "controller's own perf_counter stages (Diagnostics.times); "
                 "benchmark stats: one DualStageController.step per round",
        "gait_count": summary.get("gait_count"),
        "lp_failures": summary.get("lp_failures"), "qp_failures": summary.get("qp_failures"),
        "rotation_rad": summary.get("rotation_rad"), "dropped": summary.get("dropped"),
    }))
    assert rec.i > 0
