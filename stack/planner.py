"""Velocity-level finger-gait planner (paper Sec. 4.2): the gait LP (8) and controller (9).

Fan et al., "Real-Time Finger Gaits Planning for Dexterous Manipulation", IFAC 2017.

Per control tick (2 ms) for the breaking finger ``I_b``:

1. :func:`stack.quality.quality_rate_coefficients` gives ``c`` with ``Q̇ = cᵀ q̇`` (eq. 7);
2. :func:`build_gait_lp` builds LP (8) — ``max cᵀq̇`` s.t. velocity bounds (8b), tangency
   ``n_Ibᵀ J q̇ = 0`` (8c) and the rate limit ``‖q̇ − q̇_des,prev‖_∞ ≤ σ`` (8d) — as a
   :class:`~stack.solvers.problems.LinearProgram` in minimisation form.
   Ours, not in the paper: while the finger's distal link leans into the surface,
   :func:`clearance_coefficients` adds a term to the objective that turns it away
   (:func:`distal_clearance`; ``GaitConfig.clearance_weight``);
3. a solver backend returns ``q̇_des``; :func:`velocity_force_torque` turns it into the
   finger torque of eq. (9);
4. the gait ends when ``Q̇ = cᵀ q̇_des < δ`` (end of Sec. 4.2; :func:`should_terminate` is that
   test; the controller makes the same comparison inline, on the per-tick path without
   :func:`should_terminate`'s argument checks, after ``GaitConfig.min_duration``, with a
   ``max_duration`` bound and an optional "achievable" rate, see
   :class:`stack.config.GaitConfig`).

Trusted calls: :func:`build_gait_lp` and :func:`velocity_force_torque` take a keyword
``check``; ``check=False`` skips the argument validation for a caller that knows its
data is well formed (see each docstring), with the same result bit for bit. A zero
normal in eq. (9) still raises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from stack.jit import kernel
from stack.solvers.problems import LinearProgram

__all__ = [
    "GaitLP",
    "REPAIR_NONE",
    "REPAIR_RECENTRED",
    "REPAIR_VELOCITY_BOX",
    "Clearance",
    "build_gait_lp",
    "clearance_coefficients",
    "distal_clearance",
    "velocity_force_torque",
    "should_terminate",
]

#: :attr:`GaitLP.repair_stage` values.
REPAIR_NONE = 0
REPAIR_RECENTRED = 1
REPAIR_VELOCITY_BOX = 2

_N = 3  # joints of the breaking finger


def _array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _bound(name: str, value) -> np.ndarray:
    """A per-joint bound given as a scalar or shape (3,) (always a new array)."""
    if isinstance(value, float) and math.isfinite(value):  # fast path: a plain float
        return np.full(_N, value)
    arr = np.asarray(value, dtype=float)
    if arr.shape not in ((), (_N,)):
        raise ValueError(f"{name} must be a scalar or shape ({_N},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr}")
    return np.broadcast_to(arr, (_N,)).astype(float)


def _scalar(name: str, value) -> float:
    if isinstance(value, float) and math.isfinite(value):  # fast path: a plain float
        return float(value)
    arr = np.asarray(value, dtype=float)
    if arr.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}")
    v = float(arr)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


@dataclass(frozen=True)
class GaitLP:
    """The gait LP (8) as built for one tick.

    Attributes:
        lp: ``min −cᵀq̇ s.t. lb ≤ q̇ ≤ ub, aᵀq̇ = 0`` with ``a = J_Ibᵀ n_Ib`` [rad/s bounds].
        repaired: ``True`` when the box of (8b) ∩ (8d) did not meet the plane (8c) and was
            replaced (see :func:`build_gait_lp`); (8d) is then not honoured this tick.
        repair_stage: :data:`REPAIR_NONE`, :data:`REPAIR_RECENTRED` (σ-box re-centred on the
            projection of ``q̇_prev``) or :data:`REPAIR_VELOCITY_BOX` (velocity bounds only).
    """

    lp: LinearProgram
    repaired: bool
    repair_stage: int = REPAIR_NONE


def build_gait_lp(c, a, qdot_prev, qdot_min, qdot_max, sigma, *, check: bool = True) -> GaitLP:
    """Build the gait LP (8) in minimisation form.

    ``max cᵀq̇`` (8a) becomes ``min (−c)ᵀq̇``; the box is the intersection of (8b) and (8d)::

        lb = max(q̇_min, q̇_prev − σ),   ub = min(q̇_max, q̇_prev + σ)

    and the single equality row is (8c), ``aᵀq̇ = 0`` with ``a = J_Ibᵀ n_Ib``. ``a = 0``
    (e.g. a singular Jacobian along the normal) gives the trivially satisfied row
    ``0ᵀq̇ = 0``.

    **Repair (our deviation from the paper).** When the surface normal turns, the plane
    (8c) can move away from the σ-box around ``q̇_prev`` (σ = 0.002 rad/s in Sec. 6.2 is
    tiny), and if ``q̇_prev`` is more than σ outside the velocity bounds the box is even
    empty; LP (8) is then infeasible and the paper says nothing about it. We repair
    deterministically, in this order, and flag it (``repaired=True``):

    1. :data:`REPAIR_RECENTRED`: re-centre the σ-box on ``x0``, the orthogonal projection of
       ``q̇_prev`` onto ``{aᵀx = 0}`` clipped to ``[q̇_min, q̇_max]``:
       ``[max(q̇_min, x0 − σ), min(q̇_max, x0 + σ)]`` (feasible whenever the clipping left
       ``x0`` on the plane). This keeps the motion as close to the previous command as
       the tangency allows, but the step from ``q̇_prev`` violates (8d) once.
    2. :data:`REPAIR_VELOCITY_BOX`: if still infeasible, the velocity bounds (8b) alone;
       they contain ``q̇ = 0``, which lies on the plane, so the LP is always feasible.

    Args:
        c: Quality-rate coefficients, shape (3,) (``Q̇ = cᵀq̇``, eq. 7).
        a: Tangency row ``J_Ibᵀ n_Ib``, shape (3,) [m/rad].
        qdot_prev: Previous desired joint velocity ``q̇_des,prev``, shape (3,) [rad/s].
        qdot_min, qdot_max: Joint-velocity bounds (8b), scalar or shape (3,) [rad/s]; must
            satisfy ``q̇_min ≤ 0 ≤ q̇_max``.
        sigma: Rate limit σ of (8d), scalar ``≥ 0`` [rad/s] (joint acceleration ≤ σ/T_s).
        check: ``False``: trusted call, no validation (see the module doc): ``c``, ``a``,
            ``qdot_prev`` finite, C-contiguous, writable float64 arrays (3,) (the compiled
            kernel's signature, :mod:`stack.jit`), ``qdot_min``, ``qdot_max`` floats with
            ``q̇_min ≤ 0 ≤ q̇_max``, ``sigma`` a float ``≥ 0``.

    Raises:
        ValueError: wrong shapes, non-finite input, ``σ < 0`` or bounds not bracketing 0.
    """
    if check:
        c = _array("c", c, (_N,))
        a = _array("a", a, (_N,))
        qdot_prev = _array("qdot_prev", qdot_prev, (_N,))
        vmin = _bound("qdot_min", qdot_min)
        vmax = _bound("qdot_max", qdot_max)
        sigma = _scalar("sigma", sigma)
        if sigma < 0.0:
            raise ValueError(f"sigma must be >= 0, got {sigma}")
        if not ((vmin <= 0.0).all() and (vmax >= 0.0).all()):
            raise ValueError(
                f"velocity bounds must satisfy qdot_min <= 0 <= qdot_max, got {vmin}, {vmax}"
            )
        c, a, qdot_prev = np.array(c), np.array(a), np.array(qdot_prev)  # the kernel's (copies)
    else:
        vmin = np.full(_N, qdot_min, dtype=float)
        vmax = np.full(_N, qdot_max, dtype=float)
    make = LinearProgram if check else LinearProgram.trusted
    cost, lb, ub, stage = _gait_lp_kernel(c, a, qdot_prev, vmin, vmax, sigma)
    return GaitLP(make(cost, a, 0.0, lb, ub), repaired=stage != REPAIR_NONE, repair_stage=stage)


@kernel("b1(f8[::1], f8[::1], f8[::1])")
def _meets_plane_kernel(a, lb, ub):  # pragma: no cover (compiled)
    """Whether ``{aᵀx = 0}`` meets the box ``[lb, ub]`` (interval arithmetic, as
    :meth:`LinearProgram.is_feasible`, compiled): the same products and left-to-right sums
    as numpy's ``a * lb`` and ``np.minimum(a * lb, a * ub).sum()``. Where the min/max of ±0
    is ambiguous only the sign of a zero sum can differ, which the test ``lo ≤ 0 ≤ hi``
    does not see."""
    lo = 0.0
    hi = 0.0
    for i in range(a.shape[0]):
        x, y = a[i] * lb[i], a[i] * ub[i]
        if y < x:
            x, y = y, x
        lo += x
        hi += y
    return lo <= 0.0 <= hi


@kernel("Tuple((f8[::1], f8[::1], f8[::1], i8))(f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8)")
def _gait_lp_kernel(c, a, qdot_prev, vmin, vmax, sigma):  # pragma: no cover (compiled)
    """The data of :func:`build_gait_lp` (compiled, see :mod:`stack.jit`): ``(−c, lb, ub,
    repair stage)``: the box of (8b) ∩ (8d), else the σ-box re-centred on the clipped
    projection of ``q̇_prev`` onto ``aᵀx = 0``, else (8b) alone (:func:`_meets_plane_kernel`
    decides; the same operations as the former code, the dot products summed in index
    order)."""
    cost = np.empty(3)
    lb = np.empty(3)
    ub = np.empty(3)
    ordered = True
    for i in range(3):
        cost[i] = -c[i]
        lb[i] = max(vmin[i], qdot_prev[i] - sigma)
        ub[i] = min(vmax[i], qdot_prev[i] + sigma)
        if not lb[i] <= ub[i]:
            ordered = False
    if ordered and _meets_plane_kernel(a, lb, ub):
        return cost, lb, ub, REPAIR_NONE
    # stage 1: the σ-box around the projection of q̇_prev onto the tangent plane
    x0 = qdot_prev.copy()
    if a[0] * a[0] + a[1] * a[1] + a[2] * a[2] > 0.0:
        scale = max(abs(a[0]), abs(a[1]), abs(a[2]))  # normalise: a·a may underflow for tiny a
        an = a / scale
        t = (an[0] * qdot_prev[0] + an[1] * qdot_prev[1] + an[2] * qdot_prev[2]) / (
            an[0] * an[0] + an[1] * an[1] + an[2] * an[2])
        for i in range(3):
            x0[i] = qdot_prev[i] - an[i] * t
    for i in range(3):
        x = min(max(x0[i], vmin[i]), vmax[i])  # np.clip
        lb[i] = max(vmin[i], x - sigma)
        ub[i] = min(vmax[i], x + sigma)
    if _meets_plane_kernel(a, lb, ub):
        return cost, lb, ub, REPAIR_RECENTRED
    # stage 2: the velocity bounds alone (contain 0, which is on the plane)
    for i in range(3):
        lb[i], ub[i] = vmin[i], vmax[i]
    return cost, lb, ub, REPAIR_VELOCITY_BOX


class Clearance(NamedTuple):
    """How far the breaking finger's distal link leans away from the surface.

    Attributes:
        h: ``d·n`` [1]: ``d`` the distal link's unit axis from the fingertip centre toward
            the distal joint, ``n`` the outward surface normal at the contact. ``h < 0``: the
            link leans into the tangent plane (on this hand it lies on the object once
            ``h ≈ −0.35``: the 20 % larger ellipsoid, see ``GaitConfig.clearance_weight``).
        gradient: ``∂h/∂q`` of the finger's three joints with ``n`` held fixed, shape (3,)
            [1/rad]: ``ḋ = ω × d`` with ``ω = J_ω q̇``, so ``ḣ = q̇ᵀ J_ωᵀ (d × n)``.
    """

    h: float
    gradient: np.ndarray


def distal_clearance(tip_rotation, distal_axis, angular_jacobian, normal, *, check: bool = True) -> Clearance:
    """:class:`Clearance` of one finger (ours, not in the paper; shape-free: the normal is
    the tactile one, the axis and Jacobian come from the hand's kinematics).

    Args:
        tip_rotation: Orientation of the fingertip link in the world frame, shape (3, 3).
        distal_axis: Unit axis of the distal link in the fingertip link's frame, from the
            fingertip centre toward the distal joint (:attr:`stack.model.HandModel.distal_axes`),
            shape (3,) [1].
        angular_jacobian: Angular Jacobian of the fingertip link (rigid with the distal
            link), shape (3, 3) [1]: ``ω = J_ω q̇``.
        normal: Outward unit surface normal at the contact (from the object toward the
            fingertip), shape (3,) [1].
        check: ``False``: trusted call (see the module doc): finite, C-contiguous float64
            arrays of these shapes (the compiled kernel's signature, :mod:`stack.jit`).

    Raises:
        ValueError: wrong shapes or non-finite input (``check=True``).
    """
    if check:
        tip_rotation = np.ascontiguousarray(_array("tip_rotation", tip_rotation, (_N, _N)))
        distal_axis = np.ascontiguousarray(_array("distal_axis", distal_axis, (_N,)))
        angular_jacobian = np.ascontiguousarray(_array("angular_jacobian", angular_jacobian, (_N, _N)))
        normal = np.ascontiguousarray(_array("normal", normal, (_N,)))
    h, grad = _clearance_kernel(tip_rotation, distal_axis, angular_jacobian, normal)
    return Clearance(h, grad)


@kernel("Tuple((f8, f8[::1]))(f8[:, ::1], f8[::1], f8[:, ::1], f8[::1])")
def _clearance_kernel(R, axis, Jw, n):  # pragma: no cover (compiled)
    """``h = d·n`` and ``J_ωᵀ (d × n)`` with ``d = R axis`` (compiled, see :mod:`stack.jit`)."""
    d0 = R[0, 0] * axis[0] + R[0, 1] * axis[1] + R[0, 2] * axis[2]
    d1 = R[1, 0] * axis[0] + R[1, 1] * axis[1] + R[1, 2] * axis[2]
    d2 = R[2, 0] * axis[0] + R[2, 1] * axis[1] + R[2, 2] * axis[2]
    h = d0 * n[0] + d1 * n[1] + d2 * n[2]
    x0 = d1 * n[2] - d2 * n[1]
    x1 = d2 * n[0] - d0 * n[2]
    x2 = d0 * n[1] - d1 * n[0]
    grad = np.empty(3)
    for j in range(3):
        grad[j] = Jw[0, j] * x0 + Jw[1, j] * x1 + Jw[2, j] * x2
    return h, grad


def clearance_coefficients(c, clearance: Clearance, weight: float, h_on: float) -> np.ndarray:
    """The gait LP's objective (8a) with the distal-clearance term (ours, not in the paper).

    ``c + weight·(h_on − h)·∂h/∂q`` while ``h < h_on``, else ``c`` unchanged (the same array):
    the LP then also turns the distal link away from the surface, in proportion to how far
    it leans in. The tactile sensors are in the fingertips only, so a link lying on the
    object is a contact the controller cannot see: its push (≈ 1 N) goes into no force
    balance of eq. (12). ``weight = 0`` is the paper's objective.

    Args:
        c: Quality-rate coefficients of eq. (7), shape (3,) [1/rad].
        clearance: The finger's :class:`Clearance`.
        weight: Weight of the term [1] (it scales ``clearance.gradient`` [1/rad]), ``≥ 0``.
        h_on: The term acts below this ``h`` [1].
    """
    if weight == 0.0 or clearance.h >= h_on:
        return c
    return c + (weight * (h_on - clearance.h)) * clearance.gradient


def velocity_force_torque(qdot_des, qdot_act, J, n, f_des, f_act, Kv, Kf, *,
                          check: bool = True) -> np.ndarray:
    """Velocity-force controller of eq. (9) for the breaking finger, shape (3,) [N·m].

    ``τ = K_v (q̇_des − q̇_act) + K_f Jᵀ (−n) (f_des − f_act)``

    The paper writes ``K_f Jᵀ (f_des − f_act)`` with *scalar* normal forces; the direction
    is implicit. ``n`` is the outward surface normal (object → fingertip) and forces are
    those the fingertip applies on the object, so pressing into the surface is a force
    along ``−n``. A static fingertip force ``F`` needs the joint torque ``τ = Jᵀ F``; hence a
    deficit ``f_des > f_act`` must add ``Jᵀ(−n)·(f_des − f_act)``, which pushes the
    fingertip towards the object and keeps/restores the contact (so the tactile normal
    stays updated, Sec. 4.2); a surplus backs it off.

    Args:
        qdot_des: Desired joint velocity from LP (8), shape (3,) [rad/s].
        qdot_act: Measured joint velocity, shape (3,) [rad/s].
        J: Translational Jacobian of the contact point, shape (3, 3) [m/rad].
        n: Unit outward surface normal at the contact, shape (3,) (normalised here).
        f_des: Desired normal force magnitude, scalar [N].
        f_act: Measured normal force magnitude (1-D tactile sensor), scalar [N].
        Kv: Velocity gain, shape (3, 3) [N·m·s/rad] (paper: diag(0.1, 0.1, 0.1)).
        Kf: Force gain, shape (3, 3), dimensionless — it maps the joint torque ``Jᵀ F``
            [N·m] to a torque [N·m] (paper: diag(1, 1, 1)).
        check: ``False``: trusted call, no validation (see the module doc): the arrays
            finite, writable float64 of the shapes above (the compiled kernel's signature,
            :mod:`stack.jit`), ``f_des``, ``f_act`` finite floats. A zero ``n`` still
            raises.
    """
    if check:
        qdot_des = _array("qdot_des", qdot_des, (_N,))
        qdot_act = _array("qdot_act", qdot_act, (_N,))
        J = _array("J", J, (3, _N))
        n = _array("n", n, (3,))
        Kv = _array("Kv", Kv, (_N, _N))
        Kf = _array("Kf", Kf, (_N, _N))
        f_des = _scalar("f_des", f_des)
        f_act = _scalar("f_act", f_act)
        # own writable copies (the kernel's signature)
        qdot_des, qdot_act, J, n, Kv, Kf = (np.array(x) for x in (qdot_des, qdot_act, J, n, Kv, Kf))
    else:
        f_des, f_act = float(f_des), float(f_act)
    tau = _velocity_force_kernel(qdot_des, qdot_act, J, n, f_des, f_act, Kv, Kf)
    if tau[0] != tau[0] and not math.sqrt(n.dot(n)) > 0.0:
        raise ValueError("n must be a non-zero surface normal")
    return tau


@kernel("f8[::1](f8[:], f8[:], f8[:, :], f8[:], f8, f8, f8[:, :], f8[:, :])")
def _velocity_force_kernel(qdot_des, qdot_act, J, n, f_des, f_act, Kv, Kf):  # pragma: no cover
    """Eq. (9) (compiled, see :mod:`stack.jit`): ``K_v (q̇_des − q̇_act) + K_f Jᵀ (−n̂)(f_des −
    f_act)`` with ``n̂ = n/‖n‖`` (the products summed in index order); NaN for a zero ``n``."""
    tau = np.empty(3)
    norm = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    if not norm > 0.0:
        tau[:] = math.nan
        return tau
    df = f_des - f_act
    p0, p1, p2 = -(n[0] / norm) * df, -(n[1] / norm) * df, -(n[2] / norm) * df  # force on the object [N]
    d0, d1, d2 = qdot_des[0] - qdot_act[0], qdot_des[1] - qdot_act[1], qdot_des[2] - qdot_act[2]
    j0 = J[0, 0] * p0 + J[1, 0] * p1 + J[2, 0] * p2  # Jᵀ press
    j1 = J[0, 1] * p0 + J[1, 1] * p1 + J[2, 1] * p2
    j2 = J[0, 2] * p0 + J[1, 2] * p1 + J[2, 2] * p2
    for i in range(3):
        tau[i] = (Kv[i, 0] * d0 + Kv[i, 1] * d1 + Kv[i, 2] * d2) + (Kf[i, 0] * j0 + Kf[i, 1] * j1 + Kf[i, 2] * j2)
    return tau


def should_terminate(qdot_rate, delta) -> bool:
    """End of gaiting: ``Q̇ < δ`` (end of Sec. 4.2; paper ``δ = 1e-5``, Sec. 6.2).

    Args:
        qdot_rate: Achieved quality rate ``Q̇ = cᵀ q̇_des`` of the last LP (8) [1/s].
        delta: Threshold δ > 0 (a small positive number) [1/s].
    """
    rate = _scalar("qdot_rate", qdot_rate)
    delta = _scalar("delta", delta)
    if not delta > 0:
        raise ValueError(f"delta must be > 0 [1/s], got {delta}")
    return rate < delta
