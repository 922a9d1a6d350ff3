"""Recorded per-tick problems of the controller: file format and comparison with exact.

The files under ``bench/problems/`` are written by :mod:`bench.record_problems` from a
real closed-loop run (see there for the command that records them again):

- ``gait_lp.npz`` — gait LPs (paper eq. 8) as solved by ``ctrl.lp_solver``, in tick order;
- ``force_qp.npz`` — force QPs (paper eq. 12) as solved by ``ctrl.qp_solver``;
- ``meta.json`` — how they were recorded (spec, command, windows, run summary).

Each ``.npz`` holds stacked float64 arrays (one row per problem) plus

- ``tick`` (int): control tick at which the controller built the problem;
- ``segment`` (int): index of the contiguous window of the controller's stream the
  problem belongs to (the committed files are a few contiguous windows, so warm starts
  see what they see in the loop; between windows the stream jumps);
- ``x_rec``, ``solved_rec``: the solution of the backend that ran in the loop (exact);
- ``meta``: the JSON of ``meta.json`` as a 0-d string array.

LP arrays: ``c, a_eq, lb, ub`` (N, n), ``b_eq`` (N,). QP arrays: ``A`` (N, m, n),
``b`` (N, m), ``lb, ub`` (N, n) (``ub`` is 0 or +inf).

Comparison with the exact backend (:func:`lp_errors`, :func:`qp_errors`):

- LP: objective gap ``|cᵀx − cᵀx*|``; the x error ``‖x − x*‖∞`` only where the optimum is
  unique *and well separated*: :func:`lp_separation` is the smallest cost increase per
  unit ∞-distance from ``x*`` to any other vertex of box ∩ plane; where it is ≥
  :data:`LP_UNIQUE_SEPARATION`, every feasible ``x`` obeys
  ``‖x − x*‖∞ ≤ (cᵀx − cᵀx*) / separation`` (convexity), so x is determined by the
  objective and comparing it is meaningful. Elsewhere several vertices (an edge or face)
  are optimal or nearly so and x is not compared.
- QP: λ is not unique (4 pyramid edges per 3-D force) but ``A x`` is (the cost is
  strictly convex in ``A x``): ``‖A x − A x*‖∞``, the objective error relative to
  ``max(|obj*|, ‖b‖²)`` (the objective ``‖Ax − b‖² − ‖b‖²`` lies in ``[−‖b‖², 0]``; the
  scale of ``tests/stack/solvers``), and the force error ``‖B (x − x*)‖∞`` [N], read from the first 12
  rows of ``A = [√α1 B; √α2 B; √α3 G B]`` (``stack.forces.build_force_qp``) with α1 from
  the recorded controller configuration.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stack.solvers import BoxQP, LinearProgram, Solution

#: Folder of the committed recorded problems.
PROBLEM_DIR = Path(__file__).resolve().parent / "problems"
LP_FILE = "gait_lp.npz"
QP_FILE = "force_qp.npz"
META_FILE = "meta.json"

#: Smallest cost increase per unit ∞-distance (rad/s) from the optimum to any other vertex
#: for which the LP optimum counts as unique (see module doc). With the iterative
#: backends' duality-gap tolerance of 1e-9 the x error is then ≤ 6.7e-7 rad/s. The gait
#: LP's costs are ~1e-2 (‖c‖∞ ≈ 9e-3), so most recorded optima are nearly tied with a
#: neighbouring vertex: about 5 % of the committed LPs qualify (~20 % at 1e-3, none at
#: 2e-3; the benchmarks report the count as ``x_compared``).
LP_UNIQUE_SEPARATION = 1.5e-3


@dataclass
class LPSet:
    """Stacked gait LPs (paper eq. 8), one row per problem."""

    c: np.ndarray
    a_eq: np.ndarray
    b_eq: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    tick: np.ndarray
    segment: np.ndarray
    x_rec: np.ndarray
    solved_rec: np.ndarray
    meta: dict

    def __len__(self) -> int:
        return self.c.shape[0]

    def problem(self, i: int) -> LinearProgram:
        return LinearProgram(self.c[i], self.a_eq[i], float(self.b_eq[i]), self.lb[i], self.ub[i])

    def problems(self, limit: int | None = None) -> list[LinearProgram]:
        n = len(self) if limit is None else min(limit, len(self))
        return [self.problem(i) for i in range(n)]


@dataclass
class QPSet:
    """Stacked force QPs (paper eq. 12), one row per problem."""

    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    tick: np.ndarray
    segment: np.ndarray
    x_rec: np.ndarray
    solved_rec: np.ndarray
    meta: dict

    def __len__(self) -> int:
        return self.A.shape[0]

    def problem(self, i: int) -> BoxQP:
        return BoxQP(self.A[i], self.b[i], self.lb[i], self.ub[i])

    def problems(self, limit: int | None = None) -> list[BoxQP]:
        n = len(self) if limit is None else min(limit, len(self))
        return [self.problem(i) for i in range(n)]


_LP_KEYS = ("c", "a_eq", "b_eq", "lb", "ub")
_QP_KEYS = ("A", "b", "lb", "ub")
_COMMON = ("tick", "segment", "x_rec", "solved_rec")


def save_lps(path: Path, problems: list[LinearProgram], tick, segment, x_rec, solved_rec,
             meta: dict) -> None:
    arrays = {
        "c": np.stack([p.c for p in problems]),
        "a_eq": np.stack([p.a_eq for p in problems]),
        "b_eq": np.array([p.b_eq for p in problems]),
        "lb": np.stack([p.lb for p in problems]),
        "ub": np.stack([p.ub for p in problems]),
    }
    _save(path, arrays, tick, segment, x_rec, solved_rec, meta)


def save_qps(path: Path, problems: list[BoxQP], tick, segment, x_rec, solved_rec,
             meta: dict) -> None:
    arrays = {
        "A": np.stack([p.A for p in problems]),
        "b": np.stack([p.b for p in problems]),
        "lb": np.stack([p.lb for p in problems]),
        "ub": np.stack([p.ub for p in problems]),
    }
    _save(path, arrays, tick, segment, x_rec, solved_rec, meta)


def _save(path, arrays, tick, segment, x_rec, solved_rec, meta) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path, **arrays,
        tick=np.asarray(tick, dtype=np.int64), segment=np.asarray(segment, dtype=np.int64),
        x_rec=np.asarray(x_rec, dtype=float), solved_rec=np.asarray(solved_rec, dtype=bool),
        meta=np.array(json.dumps(meta)),
    )


def _load(path: Path, keys) -> dict:
    with np.load(path, allow_pickle=False) as z:
        out = {k: np.array(z[k]) for k in (*keys, *_COMMON)}
        out["meta"] = json.loads(str(z["meta"]))
    return out


def load_lps(directory: Path = PROBLEM_DIR) -> LPSet:
    """The recorded gait LPs in ``directory``."""
    return LPSet(**_load(Path(directory) / LP_FILE, _LP_KEYS))


def load_qps(directory: Path = PROBLEM_DIR) -> QPSet:
    """The recorded force QPs in ``directory``."""
    return QPSet(**_load(Path(directory) / QP_FILE, _QP_KEYS))


# --------------------------------------------------------------------------- LP accuracy
def lp_vertices(p: LinearProgram, tol: float = 1e-12) -> np.ndarray:
    """All vertices of ``{lb ≤ x ≤ ub, a_eqᵀx = b_eq}`` (k, n), duplicates removed.

    A vertex is a crossing of a box edge (all coordinates but one at a bound) with the
    plane; with ``a_eq = 0`` and ``b_eq = 0`` the box vertices themselves.
    """
    n, a, b, lb, ub = p.n, p.a_eq, p.b_eq, p.lb, p.ub
    pts = []
    if not a.any():
        if abs(b) <= tol:
            for bits in itertools.product((0, 1), repeat=n):
                pts.append(np.where(np.array(bits, bool), ub, lb))
    else:
        for j in range(n):
            if a[j] == 0.0:
                continue
            others = [i for i in range(n) if i != j]
            for bits in itertools.product((0, 1), repeat=n - 1):
                x = np.empty(n)
                for i, hi in zip(others, bits):
                    x[i] = ub[i] if hi else lb[i]
                xj = (b - a[others] @ x[others]) / a[j]
                t = tol * (1.0 + abs(lb[j]) + abs(ub[j]))
                if lb[j] - t <= xj <= ub[j] + t:
                    x[j] = min(max(xj, lb[j]), ub[j])
                    pts.append(x)
    if not pts:
        return np.zeros((0, n))
    pts = np.array(pts)
    keep = []
    for x in pts:
        if not any(np.max(np.abs(x - y)) <= 1e-13 * (1.0 + np.max(np.abs(y))) for y in keep):
            keep.append(x)
    return np.array(keep)


def lp_separation(p: LinearProgram, x_star: np.ndarray) -> float:
    """Smallest ``(cᵀv − cᵀx*) / ‖v − x*‖∞`` over the vertices ``v ≠ x*`` (``inf`` if none).

    ≥ :data:`LP_UNIQUE_SEPARATION`: the optimum is unique and x is determined by the
    objective gap (see module doc); ≤ 0: another vertex is optimal too.
    """
    v = lp_vertices(p)
    if v.shape[0] == 0:
        return float("inf")
    d = np.max(np.abs(v - x_star), axis=1)
    scale = 1e-12 * (1.0 + np.max(np.abs(x_star)))
    other = d > scale
    if not other.any():
        return float("inf")
    rise = v[other] @ p.c - float(p.c @ x_star)
    return float(np.min(rise / d[other]))


@dataclass
class LPErrors:
    """Per-problem errors of LP solutions against the exact reference (NaN: not solved)."""

    objective: np.ndarray  # |cᵀx − cᵀx*|
    x: np.ndarray  # ‖x − x*‖∞, NaN where the optimum is not unique (see lp_separation)
    violation: np.ndarray  # LinearProgram.violation(x)
    solved: np.ndarray  # bool
    unique: np.ndarray  # bool: x compared


def lp_errors(problems, solutions: list[Solution], reference: list[Solution],
              separation: np.ndarray) -> LPErrors:
    n = len(problems)
    obj, xe, viol = (np.full(n, np.nan) for _ in range(3))
    solved = np.array([s.success for s in solutions])
    unique = np.asarray(separation) >= LP_UNIQUE_SEPARATION
    for i, (p, s, r) in enumerate(zip(problems, solutions, reference)):
        if not (s.success and r.success):
            continue
        obj[i] = abs(float(p.c @ s.x) - float(p.c @ r.x))
        viol[i] = p.violation(s.x)
        if unique[i]:
            xe[i] = float(np.max(np.abs(s.x - r.x)))
    return LPErrors(obj, xe, viol, solved, unique)


# --------------------------------------------------------------------------- QP accuracy
@dataclass
class QPErrors:
    """Per-problem errors of QP solutions against the exact reference (NaN: not solved)."""

    Ax: np.ndarray  # ‖A x − A x*‖∞
    objective_rel: np.ndarray  # |obj − obj*| / max(|obj*|, ‖b‖²)
    force: np.ndarray  # ‖B (x − x*)‖∞ [N] (NaN without α1)
    violation: np.ndarray  # BoxQP.violation(x)
    solved: np.ndarray  # bool


def qp_errors(problems, solutions: list[Solution], reference: list[Solution],
              alpha1: float | None = None) -> QPErrors:
    n = len(problems)
    ax, objr, frc, viol = (np.full(n, np.nan) for _ in range(4))
    solved = np.array([s.success for s in solutions])
    s1 = float(np.sqrt(alpha1)) if alpha1 else 0.0
    for i, (p, s, r) in enumerate(zip(problems, solutions, reference)):
        if not (s.success and r.success):
            continue
        d = p.A @ (s.x - r.x)
        ax[i] = float(np.max(np.abs(d)))
        o, o_ref = p.objective(s.x), p.objective(r.x)
        objr[i] = abs(o - o_ref) / max(abs(o_ref), float(p.b @ p.b), 1e-300)
        viol[i] = p.violation(s.x)
        if s1 > 0.0 and p.A.shape[0] >= 12:
            frc[i] = float(np.max(np.abs(d[:12]))) / s1
    return QPErrors(ax, objr, frc, viol, solved)


def nanmax(a) -> float:
    """``max`` ignoring NaN; NaN if nothing is finite (no warning)."""
    a = np.asarray(a, dtype=float)
    a = a[~np.isnan(a)]
    return float(a.max()) if a.size else float("nan")
