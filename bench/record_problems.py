"""Record the controller's per-tick LPs and QPs from a real closed-loop run.

Runs one in-process closed-loop experiment (plant and controller in lockstep, the loop of
:func:`stack.experiment.run_experiment`) and records every gait LP (paper eq. 8) and
force QP (paper eq. 12) the controller hands to its solvers, **without modifying the
controller**: ``ctrl.lp_solver`` and ``ctrl.qp_solver`` are wrapped in a
:class:`RecordingSolver` proxy with the same ``solve`` / ``reset`` interface that copies
each problem and forwards it to the real backend.

The committed set (``bench/problems/``) keeps a few contiguous windows of each stream
(``--segments`` windows, at most ``--max-lp`` / ``--max-qp`` problems in all), spread
evenly over the run, so that warm starts in the benchmarks see consecutive ticks as in the
loop. Record it again with::

    .venv/bin/python -m bench.record_problems            # defaults below
    .venv/bin/python -m bench.record_problems --duration 20 --solver exact \\
        --max-lp 2000 --max-qp 2000 --segments 4 --out bench/problems

Defaults: the default task (cylinder, gaits, ``ExperimentSpec()`` with ``duration``
20 s), solver ``exact`` in the loop (its solutions are stored as ``x_rec``). The run is
deterministic for a given version of ``stack/`` (seeded sensor noise): the same command
gives the same arrays (only the date in ``meta`` differs).
See :mod:`bench.problemset` for the file format.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench import problemset  # noqa: E402
from stack.config import config_from_dict  # noqa: E402
from stack.experiment import ExperimentSpec, controller_config, run_experiment  # noqa: E402
from stack.solvers import BoxQP, LinearProgram  # noqa: E402

COMMAND = "python -m bench.record_problems"


def _copy_problem(problem):
    """A private copy (the controller may reuse its buffers)."""
    if isinstance(problem, LinearProgram):
        return LinearProgram(problem.c.copy(), problem.a_eq.copy(), problem.b_eq,
                             problem.lb.copy(), problem.ub.copy())
    if isinstance(problem, BoxQP):
        return BoxQP(problem.A.copy(), problem.b.copy(), problem.lb.copy(), problem.ub.copy())
    raise TypeError(f"unexpected problem type {type(problem).__name__}")


class RecordingSolver:
    """Proxy around a persistent backend: records every problem and solution, forwards
    ``solve`` and ``reset`` unchanged (other attributes are read from the backend).

    Attributes:
        inner: The wrapped backend.
        tick: Set by the loop before each controller step; stored with each problem.
        problems, solutions, ticks: What was solved, in call order.
        resets: Ticks at which ``reset`` was called.
    """

    def __init__(self, inner) -> None:
        self.inner = inner
        self.tick = -1
        self.problems: list = []
        self.solutions: list = []
        self.ticks: list[int] = []
        self.resets: list[int] = []

    def solve(self, problem):
        sol = self.inner.solve(problem)
        self.problems.append(_copy_problem(problem))
        self.solutions.append(sol)
        self.ticks.append(self.tick)
        return sol

    def reset(self) -> None:
        self.resets.append(self.tick)
        self.inner.reset()

    def __getattr__(self, name):  # name, settings(), ... of the backend
        return getattr(self.inner, name)


def record_run(spec: ExperimentSpec, progress: bool = False):
    """Run ``spec`` in process (:func:`stack.experiment.run_experiment`) with recording
    proxies on both solvers.

    Returns ``(lp_proxy, qp_proxy, summary)``.
    """
    proxies: dict[str, RecordingSolver] = {}
    dt = spec.controller.control_dt

    def prepare(ctrl) -> None:
        proxies["lp"] = ctrl.lp_solver = RecordingSolver(ctrl.lp_solver)
        proxies["qp"] = ctrl.qp_solver = RecordingSolver(ctrl.qp_solver)
        proxies["lp"].tick = proxies["qp"].tick = 0

    def on_tick(t: float, rotation: float, gaits: int) -> None:
        tick = round(t / dt)  # index of the next controller step
        lp, qp = proxies["lp"], proxies["qp"]
        lp.tick = qp.tick = tick
        if progress and tick % 1000 == 1:
            print(f"  t = {t:5.1f} s  LPs {len(lp.problems):5d}  QPs {len(qp.problems):5d}", file=sys.stderr)

    result = run_experiment(spec, progress=on_tick, prepare=prepare)
    return proxies["lp"], proxies["qp"], result.summary


def windows(total: int, max_count: int, segments: int) -> list[tuple[int, int]]:
    """``segments`` contiguous, non-overlapping ``[start, stop)`` windows of equal length
    spread evenly over ``range(total)``, ``max_count`` indices in all (all of it if
    ``total ≤ max_count``)."""
    if total <= max_count:
        return [(0, total)] if total else []
    segments = max(1, segments)
    length = max_count // segments
    starts = np.linspace(0, total - length, segments).round().astype(int)
    return [(int(s), int(s) + length) for s in starts]


def _select(proxy: RecordingSolver, max_count: int, segments: int):
    wins = windows(len(proxy.problems), max_count, segments)
    idx = [i for a, b in wins for i in range(a, b)]
    seg = [k for k, (a, b) in enumerate(wins) for _ in range(a, b)]
    problems = [proxy.problems[i] for i in idx]
    sols = [proxy.solutions[i] for i in idx]
    n = problems[0].n if problems else 0
    x_rec = np.array([s.x if s.success else np.full(n, np.nan) for s in sols]).reshape(len(idx), n)
    solved = np.array([s.success for s in sols], dtype=bool)
    ticks = np.array([proxy.ticks[i] for i in idx], dtype=np.int64)
    return wins, problems, ticks, np.array(seg, dtype=np.int64), x_rec, solved


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=20.0, help="simulated time [s]")
    p.add_argument("--solver", default="exact", help="backend in the loop (default exact)")
    p.add_argument("--max-lp", type=int, default=2000, help="LPs kept in all")
    p.add_argument("--max-qp", type=int, default=2000, help="QPs kept in all")
    p.add_argument("--segments", type=int, default=4, help="contiguous windows per stream")
    p.add_argument("--out", type=Path, default=problemset.PROBLEM_DIR, help="output folder")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)

    spec = ExperimentSpec(duration=args.duration, controller=config_from_dict({"solver": args.solver}))
    t0 = time.perf_counter()
    lp, qp, summary = record_run(spec, progress=not args.quiet)
    wall = time.perf_counter() - t0
    cc = controller_config(spec)

    lp_w, lp_p, lp_t, lp_s, lp_x, lp_ok = _select(lp, args.max_lp, args.segments)
    qp_w, qp_p, qp_t, qp_s, qp_x, qp_ok = _select(qp, args.max_qp, args.segments)
    command = (f"{COMMAND} --duration {args.duration:g} --solver {args.solver} "
               f"--max-lp {args.max_lp} --max-qp {args.max_qp} --segments {args.segments}")
    meta = {
        "command": command,
        "recorded": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "spec": {"duration_s": args.duration, "solver": args.solver, "task": "default (ExperimentSpec())",
                 "object": summary["object"], "seed": spec.seed},
        "alpha": [cc.force.alpha1, cc.force.alpha2, cc.force.alpha3],
        "control_dt": cc.control_dt,
        "run_wall_s": round(wall, 2),
        "lp": {"recorded": len(lp.problems), "kept": len(lp_p), "windows": lp_w,
               "resets_at_ticks": lp.resets, "not_solved_in_loop": int((~lp_ok).sum())},
        "qp": {"recorded": len(qp.problems), "kept": len(qp_p), "windows": qp_w,
               "resets_at_ticks": qp.resets, "not_solved_in_loop": int((~qp_ok).sum())},
        "summary": {k: summary[k] for k in ("grasp_s", "rotation_rad", "gait_count", "gait_aborts",
                                            "lp_failures", "qp_failures", "lp_repaired", "dropped")},
    }
    out = Path(args.out)
    if lp_p:
        problemset.save_lps(out / problemset.LP_FILE, lp_p, lp_t, lp_s, lp_x, lp_ok, meta)
    if qp_p:
        problemset.save_qps(out / problemset.QP_FILE, qp_p, qp_t, qp_s, qp_x, qp_ok, meta)
    (out / problemset.META_FILE).write_text(json.dumps(meta, indent=1) + "\n")
    sizes = {f: (out / f).stat().st_size for f in (problemset.LP_FILE, problemset.QP_FILE)
             if (out / f).exists()}
    print(f"recorded {len(lp.problems)} LPs, {len(qp.problems)} QPs in {wall:.1f} s; kept "
          f"{len(lp_p)} LPs in {lp_w}, {len(qp_p)} QPs in {qp_w}; files {sizes} in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
