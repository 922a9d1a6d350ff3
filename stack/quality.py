"""Grasp quality analysis (paper Sec. 3) and the quality rate used by the gait LP (Sec. 4.2).

Fan et al., "Real-Time Finger Gaits Planning for Dexterous Manipulation", IFAC 2017.

Conventions (whole module):

- ``q``: joint angles of the hand, shape (4, 3) [rad] (4 fingers × 3 revolute joints);
  ``q_min``/``q_max`` have shape (4, 3) or (3,) (the same limits for every finger) [rad].
- ``p``: contact / fingertip points in the world frame, shape (4, 3) [m].
- ``J``: 3×3 translational Jacobian of one finger's contact point, ``v = J q̇`` [m/rad].
- Qualities: ``Q_o`` is a doubled area [m²]; ``Q_h`` is dimensionless; ``Q = w1 Q_o + w2 Q_h``
  (eq. 3) mixes them; this module's defaults are the paper's weights (``w1 = 0.99``,
  ``w2 = 0.01``, Sec. 6.2), the controller passes its own (``QualityConfig``: ``w2`` = 0.06
  by default, see there why).

Object quality as a piecewise-linear function
---------------------------------------------
Let ``x`` be the projection of the free fingertip onto the plane through the static
contacts ``p1, p2, p3`` and orient the triangle counter-clockwise in that plane. For each
edge ``e = (p_i → p_j)`` let ``d_e(x) = cross2(p_j − p_i, x − p_i)`` (twice the signed area
of ``(p_i, p_j, x)``; ``> 0`` on the triangle's side of the edge line). With ``A`` = twice
the triangle area, the doubled hull area of eq. (2) is exactly::

    Q_o(x) = A + Σ_e max(0, −d_e(x))

(inside: ``A``; beyond one edge: triangle plus the triangle ``(p_i, p_j, x)``; beyond two
edges, i.e. in the cone opposite a vertex ``v``: the vertex is swallowed and the hull is the
triangle of ``x`` and the other two vertices, whose doubled area is ``A − d_e1 − d_e2``
because the three ``d_e`` sum to ``A``). ``Q_o`` is therefore **convex** and piecewise
linear in ``x``, continuous everywhere, and not differentiable on the three edge lines.

Trusted calls. :func:`select_breaking_finger`, :func:`grasp_quality` and
:func:`quality_rate_coefficients` take a keyword ``check``: ``check=False`` skips the
argument validation for a caller that knows its data is well formed (finite float arrays
of the documented shapes, valid joint limits and weights; each docstring lists them).
The result is the same bit for bit (one implementation behind both). Collinear static
contacts still raise: that is part of eq. (2), not validation.

Compiled kernels. Those three run as Numba kernels (:mod:`stack.jit`) with the same
floating-point operations, in the same order, as the Python-float and numpy code of the
public single-purpose functions (:func:`object_quality`, :func:`hand_manipulability`,
:func:`object_quality_gradient`, ...), which stay the readable reference; the trusted
calls therefore take C-contiguous float64 arrays (their docstrings say which).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .jit import kernel

__all__ = [
    "W1_DEFAULT",
    "W2_DEFAULT",
    "Q_THRES_FRACTION",
    "GraspQuality",
    "hand_manipulability",
    "finger_manipulability",
    "object_quality",
    "object_quality_gradient",
    "quality",
    "grasp_quality",
    "default_q_thres",
    "joint_limit_weights",
    "quality_rate_coefficients",
    "remaining_quality",
    "select_breaking_finger",
]

#: Weight of the object quality ``Q_o`` in eq. (3) (paper Sec. 6.2).
W1_DEFAULT = 0.99
#: Weight of the hand manipulability ``Q_h`` in eq. (3) (paper Sec. 6.2).
W2_DEFAULT = 0.01
#: ``q_thres = Q_THRES_FRACTION · (q_max − q_min)`` (our reading of Sec. 6.2, see
#: :func:`default_q_thres`).
Q_THRES_FRACTION = 0.25

N_FINGERS = 4
N_JOINTS = 3

# p1, p2, p3 count as collinear when twice their triangle area is below this fraction of
# the squared longest edge (i.e. the triangle's height is < 1e-9 × its longest edge).
_DEGENERATE_REL_TOL = 1e-9
#: The three other fingers of each finger, in index order (also the kernels' constant).
_OTHERS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
# Distance floor used by the joint-limit weighting when q is at / over a limit, as a
# fraction of the joint range (see joint_limit_weights).
_LIMIT_DISTANCE_FLOOR = 1e-6


# --------------------------------------------------------------------------------------
# Input checks (cheap: these functions run every control tick of 2 ms)
# --------------------------------------------------------------------------------------


def _array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _limits(q_min, q_max, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits of ``shape`` or broadcastable from (3,); requires ``q_max > q_min``."""
    lo = np.asarray(q_min, dtype=float)
    hi = np.asarray(q_max, dtype=float)
    for name, arr in (("q_min", lo), ("q_max", hi)):
        if arr.shape != shape and arr.shape != (N_JOINTS,):
            raise ValueError(f"{name} must have shape {shape} or ({N_JOINTS},), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {arr}")
    if not (hi > lo).all():
        raise ValueError(f"joint limits need q_max > q_min, got q_min={lo}, q_max={hi}")
    return lo, hi


def _finger_index(name: str, k) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"{name} must be an integer finger index, got {k!r}")
    k = int(k)
    if not 0 <= k < N_FINGERS:
        raise ValueError(f"{name} must be in 0..{N_FINGERS - 1}, got {k}")
    return k


# --------------------------------------------------------------------------------------
# Hand / finger manipulability (eq. 1 and the text after eq. 3)
# --------------------------------------------------------------------------------------


def hand_manipulability(q, q_min, q_max) -> float:
    """Hand manipulability ``Q_h`` of eq. (1) (Liégeois 1977) [dimensionless].

    ``Q_h = −½ Σ_j Σ_i ((q_j^i − q̄_j^i) / (q_max,j^i − q_min,j^i))²`` with the mid-range
    ``q̄ = (q_max + q_min)/2``. Maximal (0) with every joint at mid-range.

    Args:
        q: Joint angles, shape (4, 3) [rad].
        q_min, q_max: Joint limits, shape (4, 3) or (3,) [rad], ``q_max > q_min``.
    """
    q = _array("q", q, (N_FINGERS, N_JOINTS))
    lo, hi = _limits(q_min, q_max, q.shape)
    return _hand_manipulability(q, lo, hi)


def _hand_manipulability(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """:func:`hand_manipulability` on validated arrays (``np.add.reduce`` is what
    ``np.sum`` calls)."""
    r = (q - 0.5 * (lo + hi)) / (hi - lo)
    return float(-0.5 * np.add.reduce(r * r, axis=None))


def finger_manipulability(q_k, q_min_k, q_max_k) -> float:
    """Finger manipulability used to choose the breaking finger (Sec. 3, after eq. 3).

    ``−Σ_i ((q^i − q̄^i) / (q_max^i − q_min^i))²`` [dimensionless] — as printed in the
    paper, *without* the ½ of eq. (1). Only its ordering between fingers matters for the
    selection (and its scale relative to the remaining area, see
    :func:`select_breaking_finger`).

    Args:
        q_k: Joint angles of one finger, shape (3,) [rad].
        q_min_k, q_max_k: Its joint limits, shape (3,) [rad].
    """
    q_k = _array("q_k", q_k, (N_JOINTS,))
    lo, hi = _limits(q_min_k, q_max_k, q_k.shape)
    r = (q_k - 0.5 * (lo + hi)) / (hi - lo)
    return float(-np.sum(r * r))


# --------------------------------------------------------------------------------------
# Object grasp quality (eq. 2) and its gradient (eq. 6)
# --------------------------------------------------------------------------------------


def _plane_geometry(p_static, p_free, axes: bool = True):
    """Plane frame of ``p_static`` and the edge functions of the projected free point.

    Plane coordinates: origin ``p1``, axes ``e1 = (p2 − p1)/‖p2 − p1‖`` and ``e2 = m × e1``
    with ``m`` the unit normal ``(p2 − p1) × (p3 − p1)/‖·‖``; the triangle is then
    counter-clockwise, with vertices ``(0, 0)``, ``(l, 0)``, ``(w·e1, A/l)``. Dropping the
    ``m`` component of ``p_free − p1`` is the projection of eq. (2).

    Returns ``(a2, d, edges, e1, e2)``: ``a2`` = twice the triangle area ``A`` [m²]; ``d``
    the edge functions ``d_e(x)`` of the edges p1→p2, p2→p3, p3→p1 [m²]; ``edges`` those
    edge vectors in plane coordinates [m]; ``e1, e2`` the in-plane axes (3,) (``None`` when
    ``axes`` is false: :func:`object_quality` does not need them). Written with scalar
    arithmetic: this runs every control tick and ``np.cross`` on 3-vectors is slow.
    ``p_static`` and ``p_free`` are Python sequences of floats (three 3-sequences, one
    3-sequence), e.g. from ``ndarray.tolist()``; ``e1``, ``e2`` are tuples.
    """
    (p1x, p1y, p1z), (p2x, p2y, p2z), (p3x, p3y, p3z) = p_static
    fx, fy, fz = p_free
    ux, uy, uz = p2x - p1x, p2y - p1y, p2z - p1z
    wx, wy, wz = p3x - p1x, p3y - p1y, p3z - p1z
    rx, ry, rz = fx - p1x, fy - p1y, fz - p1z
    nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx  # u × w
    a2 = math.sqrt(nx * nx + ny * ny + nz * nz)
    uu = ux * ux + uy * uy + uz * uz
    ww = wx * wx + wy * wy + wz * wz
    vv = (wx - ux) ** 2 + (wy - uy) ** 2 + (wz - uz) ** 2
    longest2 = max(uu, ww, vv)
    if not a2 > _DEGENERATE_REL_TOL * longest2:
        raise ValueError(
            "object_quality: the static contacts p1, p2, p3 are (nearly) collinear or "
            f"coincident (2·area = {a2:.3e} m², longest edge² = {longest2:.3e} m²); "
            "the plane of eq. (2) is undefined"
        )
    lu = math.sqrt(uu)
    # vertex p3 and the projected free point x in plane coordinates
    w1 = (wx * ux + wy * uy + wz * uz) / lu
    w2 = a2 / lu
    x1 = (rx * ux + ry * uy + rz * uz) / lu
    cx, cy, cz = uy * rz - uz * ry, uz * rx - ux * rz, ux * ry - uy * rx  # u × r
    x2 = (nx * cx + ny * cy + nz * cz) / (a2 * lu)  # = r · (m × e1)
    edges = ((lu, 0.0), (w1 - lu, w2), (-w1, -w2))
    d = (
        lu * x2,  # cross2(p2 − p1, x − p1)
        (w1 - lu) * x2 - w2 * (x1 - lu),  # cross2(p3 − p2, x − p2)
        -w1 * (x2 - w2) + w2 * (x1 - w1),  # cross2(p1 − p3, x − p3)
    )
    if not axes:
        return a2, d, edges, None, None
    e1 = (ux / lu, uy / lu, uz / lu)
    # m × e1 = (n × u) / (A l)
    al = a2 * lu
    e2 = ((ny * uz - nz * uy) / al, (nz * ux - nx * uz) / al, (nx * uy - ny * ux) / al)
    return a2, d, edges, e1, e2


def object_quality(p_static, p_free) -> float:
    """Object grasp quality ``Q_o`` of eq. (2) (Supuk et al. 2005) [m²].

    ``Q_o = 2·Area(conv(p1, p2, p3, proj(p_free)))`` where ``proj`` is the orthogonal
    projection onto the plane through ``p1, p2, p3``; the area is that of the 2-D convex
    hull in the plane. If the projection lies inside the triangle the hull is the triangle.
    Computed as ``A + Σ_e max(0, −d_e(x))`` (see module docstring), which equals the
    hull area exactly; invariant under permutations of ``p_static``.

    Args:
        p_static: The three static contact points, shape (3, 3) [m] (one per row).
        p_free: The free fingertip position, shape (3,) [m].

    Raises:
        ValueError: on wrong shapes, non-finite input, or (nearly) collinear ``p_static``.
    """
    p_static = _array("p_static", p_static, (3, 3))
    p_free = _array("p_free", p_free, (3,))
    return _object_quality(p_static.tolist(), p_free.tolist())


def _object_quality(p_static, p_free) -> float:
    """:func:`object_quality` on validated data as Python sequences (see
    :func:`_plane_geometry`)."""
    a2, d, _, _, _ = _plane_geometry(p_static, p_free, axes=False)
    return a2 + sum(-de for de in d if de < 0.0)


def object_quality_gradient(p_static, p_free) -> np.ndarray:
    """Gradient ``∇_{p_free} Q_o`` of eq. (2), shape (3,) [m] (Q_o in m² per m).

    This is the vector of eq. (6), ``Q̇_o = ‖p_a − p_b‖ n1ᵀ v``, generalised to every hull
    configuration: with ``x = proj(p_free)``,

    - ``x`` strictly inside the triangle: ``0`` (moving the free finger a little does not
      change the hull);
    - ``x`` beyond exactly one edge ``p_a p_b``: ``‖p_b − p_a‖ n_out`` with ``n_out`` the
      in-plane unit normal of that edge pointing *out of the triangle* (towards ``x``) —
      the paper's eq. (6) with ``p2 p3`` as that edge;
    - ``x`` beyond two edges (in the cone opposite vertex ``p_v``; ``p_v`` is then inside
      the hull, whose neighbours of ``x`` are the two other vertices ``p_a, p_b``):
      ``‖p_b − p_a‖ n`` with ``n`` the in-plane unit normal of ``p_a p_b`` pointing towards
      ``x`` (equivalently, the sum of the two single-edge vectors).

    In both outside cases the gradient is ``‖p_b − p_a‖ n`` where ``p_a, p_b`` are the
    hull neighbours of ``x`` and ``n`` is the in-plane unit normal of the segment
    ``p_a p_b`` pointing towards ``x``. It lies in the plane, so moving ``p_free`` along
    the plane normal has no first-order effect (the projection in eq. 2 removes it).

    Hull-degenerate boundaries: ``Q_o`` has kinks on the three edge lines (``x`` on an
    edge, or on an edge's extension beyond a vertex, where the hull changes from a
    quadrilateral to a triangle). There an edge counts as "crossed" only when ``x`` is
    strictly beyond it (``d_e < 0``); the value returned is the one-sided gradient of the
    piece where the boundary edge is not crossed. Because ``Q_o`` is convex in ``x`` this
    is always a valid **subgradient** (and exact, one-sided, in the directions that stay
    on that piece), so a linear model ``Q_o + gᵀΔp`` never over-predicts the change.

    Args:
        p_static: The three static contact points, shape (3, 3) [m].
        p_free: The free fingertip position, shape (3,) [m].

    Raises:
        ValueError: on wrong shapes, non-finite input, or (nearly) collinear ``p_static``.
    """
    p_static = _array("p_static", p_static, (3, 3))
    p_free = _array("p_free", p_free, (3,))
    return np.array(_object_quality_gradient(p_static.tolist(), p_free.tolist()))


def _object_quality_gradient(p_static, p_free) -> tuple[float, float, float]:
    """:func:`object_quality_gradient` on validated data as Python sequences; a tuple
    (elementwise the same operations as the numpy ``g1 * e1 + g2 * e2``)."""
    _, d, edges, (e1x, e1y, e1z), (e2x, e2y, e2z) = _plane_geometry(p_static, p_free)
    # ∇_x d_e = rot90(edge) = (−edge_y, edge_x) points to the triangle's side, so the
    # gradient of max(0, −d_e) when d_e < 0 is −rot90(edge) = ‖edge‖ · n_out.
    g1 = g2 = 0.0
    for de, (ex, ey) in zip(d, edges):
        if de < 0.0:  # strictly beyond this edge line (see "Hull-degenerate boundaries")
            g1 += ey
            g2 -= ex
    return g1 * e1x + g2 * e2x, g1 * e1y + g2 * e2y, g1 * e1z + g2 * e2z


# --------------------------------------------------------------------------------------
# Overall quality (eq. 3)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GraspQuality:
    """Overall grasp quality of eq. (3) with its two terms.

    Attributes:
        Q: ``w1 Q_o + w2 Q_h`` (eq. 3).
        Q_o: Object quality, eq. (2) [m²].
        Q_h: Hand manipulability, eq. (1) [dimensionless].
        free: Index of the free (breaking) finger ``I_b`` used for ``Q_o``.
    """

    Q: float
    Q_o: float
    Q_h: float
    free: int


def grasp_quality(q, q_min, q_max, p, free, *, w1: float = W1_DEFAULT,
                  w2: float = W2_DEFAULT, check: bool = True) -> GraspQuality:
    """Overall quality ``Q = w1 Q_o + w2 Q_h`` of eq. (3) for a given free finger.

    ``Q_o`` (eq. 2) uses the other three points of ``p`` (in index order) as the static
    contacts and ``p[free]`` as the free fingertip; ``Q_h`` (eq. 1) sums over the whole hand.

    Args:
        q: Joint angles, shape (4, 3) [rad].
        q_min, q_max: Joint limits, shape (4, 3) or (3,) [rad].
        p: Contact / fingertip points, shape (4, 3) [m].
        free: Index ``I_b`` of the free finger, 0..3.
        w1, w2: Weights of eq. (3), ``> 0`` (paper: 0.99 and 0.01).
        check: ``False``: trusted call, no validation (see the module doc): ``q``, ``p``
            finite float64 arrays (4, 3), ``q_min``, ``q_max`` finite float64 (4, 3) or
            (3,) with ``q_max > q_min``, all C-contiguous (the compiled kernel's
            signature, :mod:`stack.jit`), ``free`` an int 0..3, ``w1``, ``w2`` floats
            > 0. Collinear static contacts still raise.
    """
    if check:
        free = _finger_index("free", free)
        p = np.array(_array("p", p, (N_FINGERS, 3)), order="C")  # the kernel's layout (copies)
        w1, w2 = _weights(w1, w2)
        q_o, a2, longest2 = _object_quality_kernel(p, free)  # collinear: before q's checks
        if q_o != q_o:
            _raise_collinear(a2, longest2)
        q = np.array(_array("q", q, (N_FINGERS, N_JOINTS)), order="C")
        lo, hi = _limits(q_min, q_max, q.shape)
        q_min, q_max = _per_finger(lo), _per_finger(hi)
    elif q_min.ndim == 1:  # the same limits for every finger
        q_min, q_max = _per_finger(q_min), _per_finger(q_max)
    Q, q_o, q_h, a2, longest2 = _grasp_quality_kernel(q, q_min, q_max, p, free, w1, w2)
    if q_o != q_o:  # NaN: collinear static contacts
        _raise_collinear(a2, longest2)
    return GraspQuality(Q=Q, Q_o=q_o, Q_h=q_h, free=free)


@kernel("f8(f8[:, ::1], f8[:, ::1], f8[:, ::1])")
def _hand_manipulability_kernel(q, lo, hi):  # pragma: no cover (compiled)
    """``Q_h`` of eq. (1) on (4, 3) arrays: ``−½ Σ r²``, ``r = (q − q̄)/(q_max − q_min)``,
    the 12 squares summed as numpy's pairwise sum does (8 partial sums, then the rest)."""
    sq = np.empty(12)
    for k in range(4):
        for i in range(3):
            r = (q[k, i] - 0.5 * (lo[k, i] + hi[k, i])) / (hi[k, i] - lo[k, i])
            sq[3 * k + i] = r * r
    total = ((sq[0] + sq[1]) + (sq[2] + sq[3])) + ((sq[4] + sq[5]) + (sq[6] + sq[7]))
    for i in range(8, 12):
        total += sq[i]
    return -0.5 * total


@kernel("UniTuple(f8, 13)(f8[:], f8[:], f8[:], f8[:])")
def _plane_kernel(p1, p2, p3, pf):  # pragma: no cover (compiled)
    """:func:`_plane_geometry` (compiled, see :mod:`stack.jit`) without its collinearity
    error: ``(2·area, longest edge², l, w1, w2, x1, x2, n_x, n_y, n_z, u_x, u_y, u_z)``,
    the same operations (``u = p2 − p1``, ``n = u × (p3 − p1)``, ``l = ‖u‖``, ``(w1, w2)``
    vertex p3 and ``(x1, x2)`` the projected free point in plane coordinates); the caller
    checks ``2·area > tol · longest edge²`` before using the rest (NaN/inf otherwise)."""
    p1x, p1y, p1z = p1[0], p1[1], p1[2]
    ux, uy, uz = p2[0] - p1x, p2[1] - p1y, p2[2] - p1z
    wx, wy, wz = p3[0] - p1x, p3[1] - p1y, p3[2] - p1z
    rx, ry, rz = pf[0] - p1x, pf[1] - p1y, pf[2] - p1z
    nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    a2 = math.sqrt(nx * nx + ny * ny + nz * nz)
    uu = ux * ux + uy * uy + uz * uz
    ww = wx * wx + wy * wy + wz * wz
    vv = (wx - ux) ** 2 + (wy - uy) ** 2 + (wz - uz) ** 2
    longest2 = max(uu, ww, vv)
    lu = math.sqrt(uu)
    w1 = (wx * ux + wy * uy + wz * uz) / lu
    w2 = a2 / lu
    x1 = (rx * ux + ry * uy + rz * uz) / lu
    cx, cy, cz = uy * rz - uz * ry, uz * rx - ux * rz, ux * ry - uy * rx
    x2 = (nx * cx + ny * cy + nz * cz) / (a2 * lu)
    return a2, longest2, lu, w1, w2, x1, x2, nx, ny, nz, ux, uy, uz


@kernel("Tuple((f8, f8, f8))(f8[:, ::1], i8)")
def _object_quality_kernel(p, free):  # pragma: no cover (compiled)
    """``(Q_o, 2·area, longest edge²)`` of eq. (2) [m²] with ``p[free]`` free and the other
    rows (index order) static: :func:`_plane_geometry` (``axes=False``) and
    :func:`_object_quality`, the same operations; ``Q_o`` NaN for collinear static
    contacts."""
    i1, i2, i3 = _OTHERS[free, 0], _OTHERS[free, 1], _OTHERS[free, 2]
    a2, longest2, lu, w1, w2, x1, x2, _, _, _, _, _, _ = _plane_kernel(p[i1], p[i2], p[i3], p[free])
    if not a2 > _DEGENERATE_REL_TOL * longest2:
        return math.nan, a2, longest2
    extra = 0.0  # Σ_e max(0, −d_e), left to right
    for de in (lu * x2, (w1 - lu) * x2 - w2 * (x1 - lu), -w1 * (x2 - w2) + w2 * (x1 - w1)):
        if de < 0.0:
            extra += -de
    return a2 + extra, a2, longest2


@kernel("Tuple((f8, f8, f8, f8, f8))(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], i8, f8, f8)")
def _grasp_quality_kernel(q, lo, hi, p, free, w1, w2):  # pragma: no cover (compiled)
    """``(Q, Q_o, Q_h, 2·area, longest edge²)`` of :func:`grasp_quality` (compiled, see
    :mod:`stack.jit`); ``Q_o`` NaN for collinear static contacts."""
    q_o, a2, longest2 = _object_quality_kernel(p, free)
    if q_o != q_o:
        return math.nan, math.nan, math.nan, a2, longest2
    q_h = _hand_manipulability_kernel(q, lo, hi)
    return w1 * q_o + w2 * q_h, q_o, q_h, a2, longest2


def _raise_collinear(a2: float, longest2: float) -> None:
    raise ValueError(
        "object_quality: the static contacts p1, p2, p3 are (nearly) collinear or "
        f"coincident (2·area = {a2:.3e} m², longest edge² = {longest2:.3e} m²); "
        "the plane of eq. (2) is undefined"
    )


def quality(q, q_min, q_max, p, free, *, w1: float = W1_DEFAULT,
            w2: float = W2_DEFAULT) -> float:
    """``Q = w1 Q_o + w2 Q_h`` (eq. 3); see :func:`grasp_quality` for the arguments."""
    return grasp_quality(q, q_min, q_max, p, free, w1=w1, w2=w2).Q


def _weights(w1, w2) -> tuple[float, float]:
    w1, w2 = float(w1), float(w2)
    if not (math.isfinite(w1) and math.isfinite(w2) and w1 > 0.0 and w2 > 0.0):
        raise ValueError(f"weights must be finite and > 0 (eq. 3), got w1={w1}, w2={w2}")
    return w1, w2


# --------------------------------------------------------------------------------------
# Quality rate of the breaking finger (eqs. 6, 7 and the c weighting)
# --------------------------------------------------------------------------------------


def default_q_thres(q_min, q_max) -> np.ndarray:
    """Default joint-limit threshold ``q_thres = 0.25 (q_max − q_min)`` [rad].

    Sec. 6.2 prints ``q̇_thres^i = 0.25 (q̇_max,k^i − q̇_min,k^i)``, i.e. with *velocity*
    symbols. ``q_thres`` of the c weighting is an angle (it is compared with ``q − q̄``),
    and the same section lists the velocity bounds separately, so we read the dots as a
    typesetting slip and use a quarter of the *joint range*: the weighting is 1 on the
    middle half of the range and grows in the outer quarters. (The literal reading would
    give 0.25·(1 − (−1)) = 0.5 rad for every joint, which exceeds half the range of no
    joint of Sec. 6.1 but ignores the joints' different ranges.)

    Args:
        q_min, q_max: Joint limits, any matching shapes [rad].
    """
    lo = np.asarray(q_min, dtype=float)
    hi = np.asarray(q_max, dtype=float)
    return Q_THRES_FRACTION * (hi - lo)


def joint_limit_weights(q_k, q_min_k, q_max_k, q_thres_k=None) -> np.ndarray:
    """Joint-limit weighting ``c`` of eq. (7), shape (3,) [dimensionless, ≥ 1].

    Per joint, with ``q̄ = (q_max + q_min)/2``::

        c = ln((q̄ − q_min − q_thres) / (q − q_min)) + 1   if q − q̄ < −q_thres
        c = 1                                            if |q − q̄| ≤ q_thres
        c = ln((q_max − q̄ − q_thres) / (q_max − q)) + 1   if q − q̄ >  q_thres

    ``c`` is continuous (``= 1`` at ``q − q̄ = ±q_thres``) and grows logarithmically
    towards the limits. Guard: the distance to the limit (``q − q_min`` or ``q_max − q``)
    is clamped to at least ``1e-6 · (q_max − q_min)``, so at or beyond a limit ``c`` stays
    finite (``ln((range/2 − q_thres)/(1e-6 range)) + 1``, ≈ 13.4 with the default
    ``q_thres``) instead of producing ``log(≤ 0)``; beyond the limit the weight is held at
    that cap.

    Args:
        q_k: Joint angles of one finger, shape (3,) [rad].
        q_min_k, q_max_k: Its joint limits, shape (3,) [rad].
        q_thres_k: Thresholds, shape (3,) or scalar [rad], ``0 ≤ q_thres < (q_max − q_min)/2``;
            ``None`` → :func:`default_q_thres`.
    """
    q_k = _array("q_k", q_k, (N_JOINTS,))
    lo, hi = _limits(q_min_k, q_max_k, q_k.shape)
    return _joint_limit_weights(q_k, lo, hi, _thresholds(q_thres_k, lo, hi, q_k.shape))


def _thresholds(q_thres, lo: np.ndarray, hi: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Validated c-weight thresholds of ``shape`` (``None`` → :func:`default_q_thres`)."""
    rng = hi - lo
    if q_thres is None:
        return Q_THRES_FRACTION * rng
    thres = np.asarray(q_thres, dtype=float)
    if thres.shape != shape:
        thres = np.broadcast_to(thres, shape)
    # NaN and ±inf fail one of the two comparisons, so this is also the finiteness check
    if not ((thres >= 0.0) & (thres < 0.5 * rng)).all():
        raise ValueError(
            f"q_thres must satisfy 0 <= q_thres < (q_max - q_min)/2, got {thres}"
        )
    return thres


def _joint_limit_weights(q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                         thres: np.ndarray) -> np.ndarray:
    """:func:`joint_limit_weights` on validated arrays (``thres`` from :func:`_thresholds`)."""
    rng = hi - lo
    mid = 0.5 * (lo + hi)
    dev = q - mid
    c = np.ones_like(q)
    low = dev < -thres
    high = dev > thres
    if not (low.any() or high.any()):
        return c
    floor = _LIMIT_DISTANCE_FLOOR * rng
    num = 0.5 * rng - thres  # = q̄ − q_min − q_thres = q_max − q̄ − q_thres  (> 0)
    if low.any():
        c[low] = np.log(num[low] / np.maximum(q[low] - lo[low], floor[low])) + 1.0
    if high.any():
        c[high] = np.log(num[high] / np.maximum(hi[high] - q[high], floor[high])) + 1.0
    return c


def quality_rate_coefficients(p_static, p_free, J_free, q_k, q_min_k, q_max_k,
                              q_thres_k=None, w1: float = W1_DEFAULT,
                              w2: float = W2_DEFAULT, *, check: bool = True) -> np.ndarray:
    """Coefficients ``c`` of the quality rate ``Q̇ = cᵀ q̇_Ib`` (eq. 7), shape (3,).

    ``c = w1 J_freeᵀ ∇Q_o + w2 · c_w ⊙ (q̄ − q) / (q_max − q_min)²`` where ``∇Q_o`` is
    :func:`object_quality_gradient` (eq. 6, ``v_Ib = J q̇_Ib``) and ``c_w`` the weights of
    :func:`joint_limit_weights`. With ``c_w = 1`` this is exactly ``∂Q/∂q_Ib`` of eq. (3)
    (the static fingers held still); the gait LP (8) maximises ``cᵀ q̇``.

    Units: ``Q̇`` [1/s] mixes ``w1 · m²/s`` and ``w2 · 1/s`` like eq. (3); ``c`` is per
    [rad/s].

    Args:
        p_static: The three static contacts, shape (3, 3) [m].
        p_free: The free fingertip, shape (3,) [m].
        J_free: Translational Jacobian of the free fingertip, shape (3, 3) [m/rad].
        q_k: Joint angles of the free finger, shape (3,) [rad].
        q_min_k, q_max_k: Its joint limits, shape (3,) [rad].
        q_thres_k: c-weight thresholds [rad] (``None`` → :func:`default_q_thres`).
        w1, w2: Weights of eq. (3).
        check: ``False``: trusted call, no validation (see the module doc):
            ``p_static`` (3, 3), ``p_free`` (3,), ``J_free`` (3, 3), ``q_k``, ``q_min_k``,
            ``q_max_k`` (3,) finite float64 arrays, C-contiguous (the compiled kernel's
            signature, :mod:`stack.jit`), with ``q_max_k > q_min_k``, ``q_thres_k``
            ``None`` or a valid float64 array (3,), ``w1``, ``w2`` floats > 0. Collinear
            static contacts still raise.
    """
    if check:
        J_free = np.array(_array("J_free", J_free, (3, 3)), order="C")  # the kernel's layout
        q_k = np.array(_array("q_k", q_k, (N_JOINTS,)))
        q_min_k, q_max_k = (np.array(x) for x in _limits(q_min_k, q_max_k, q_k.shape))
        w1, w2 = _weights(w1, w2)
        object_quality_gradient(p_static, p_free)  # validates them, collinear raises: in this order
        p_static = np.array(p_static, dtype=float, order="C")
        p_free = np.array(p_free, dtype=float)
        thres = np.array(_thresholds(q_thres_k, q_min_k, q_max_k, q_k.shape), dtype=float)
    else:
        thres = Q_THRES_FRACTION * (q_max_k - q_min_k) if q_thres_k is None else q_thres_k
    coef, a2, longest2 = _rate_kernel(p_static, p_free, J_free, q_k, q_min_k, q_max_k, thres, w1, w2)
    if a2 != a2:  # NaN: collinear static contacts
        _raise_collinear(coef[1], longest2)
    return coef


@kernel("Tuple((f8[::1], f8, f8))(f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[::1],"
        " f8, f8)")
def _rate_kernel(ps, pf, J, q, lo, hi, thres, w1, w2):  # pragma: no cover (compiled)
    """Eq. (7) (compiled, see :mod:`stack.jit`): ``(c, 2·area, longest edge²)``; for
    collinear static contacts the area is returned as NaN and ``c[1]`` holds it.

    ``∇Q_o`` as :func:`_object_quality_gradient` (the same operations), then ``c = w1
    J_freeᵀ ∇Q_o + w2 c_w (q̄ − q) / (q_max − q_min)²`` with the weights ``c_w`` of
    :func:`joint_limit_weights` (1 inside the thresholds; the product ``J_freeᵀ ∇Q_o`` summed
    in index order)."""
    coef = np.empty(3)
    a2, longest2, lu, w1p, w2p, x1, x2, nx, ny, nz, ux, uy, uz = _plane_kernel(ps[0], ps[1], ps[2], pf)
    if not a2 > _DEGENERATE_REL_TOL * longest2:
        coef[0], coef[1], coef[2] = math.nan, a2, math.nan
        return coef, math.nan, longest2
    d0 = lu * x2
    d1 = (w1p - lu) * x2 - w2p * (x1 - lu)
    d2 = -w1p * (x2 - w2p) + w2p * (x1 - w1p)
    g1 = 0.0
    g2 = 0.0
    if d0 < 0.0:  # edge (lu, 0)
        g1 += 0.0
        g2 -= lu
    if d1 < 0.0:  # edge (w1 − lu, w2)
        g1 += w2p
        g2 -= w1p - lu
    if d2 < 0.0:  # edge (−w1, −w2)
        g1 += -w2p
        g2 -= -w1p
    e1x, e1y, e1z = ux / lu, uy / lu, uz / lu
    al = a2 * lu
    e2x, e2y, e2z = (ny * uz - nz * uy) / al, (nz * ux - nx * uz) / al, (nx * uy - ny * ux) / al
    gx, gy, gz = g1 * e1x + g2 * e2x, g1 * e1y + g2 * e2y, g1 * e1z + g2 * e2z
    inside = True
    for i in range(3):
        dev = q[i] - 0.5 * (lo[i] + hi[i])
        if dev < -thres[i] or dev > thres[i]:
            inside = False
    for i in range(3):
        mid = 0.5 * (lo[i] + hi[i])
        rng = hi[i] - lo[i]
        cw = 1.0
        if not inside:
            dev = q[i] - mid
            floor = _LIMIT_DISTANCE_FLOOR * rng
            num = 0.5 * rng - thres[i]
            if dev < -thres[i]:
                cw = math.log(num / max(q[i] - lo[i], floor)) + 1.0
            elif dev > thres[i]:
                cw = math.log(num / max(hi[i] - q[i], floor)) + 1.0
        jg = J[0, i] * gx + J[1, i] * gy + J[2, i] * gz
        coef[i] = w1 * jg + w2 * cw * (mid - q[i]) / (rng * rng)
    return coef, a2, longest2


# --------------------------------------------------------------------------------------
# Breaking-finger selection (Sec. 3)
# --------------------------------------------------------------------------------------


def remaining_quality(p, k) -> float:
    """Grasp quality of the fingers other than ``k``: 2·area of their triangle [m²] (Sec. 3).

    Returns 0 for collinear remaining contacts (no error: it only ranks candidates).

    Args:
        p: Contact points, shape (4, 3) [m].
        k: The finger left out, 0..3.
    """
    p = _array("p", p, (N_FINGERS, 3))
    k = _finger_index("k", k)
    return _remaining_quality(p, k)




#: Index lists of the three other fingers, per finger (read-only).
OTHER_FINGERS = _OTHERS
OTHER_FINGERS.setflags(write=False)



def _remaining_quality(p: np.ndarray, k: int) -> float:
    a, b, c = p[_OTHERS[k]]
    return float(np.linalg.norm(np.cross(b - a, c - a)))


def select_breaking_finger(q, q_min, q_max, p, w1: float = W1_DEFAULT,
                           w2: float = W2_DEFAULT, current=None, *, exclude=(), check: bool = True) -> int:
    """Choose the breaking finger ``I_b`` (Sec. 3).

    The paper: "the preferred finger for gaiting is the one with small finger
    manipulability and large remaining grasp quality. If there is already one free finger,
    that finger will continue its gaiting." It gives no formula for combining the two
    criteria. **Our reading** reuses the weights of eq. (3)::

        score_k = w1 · remaining_quality(p, k) − w2 · finger_manipulability(q_k)
        I_b = argmax_k score_k

    (``finger_manipulability ≤ 0``, so a finger far from mid-range raises its score; a
    large triangle left behind raises it too). Ties go to the lowest index.

    Args:
        q: Joint angles, shape (4, 3) [rad].
        q_min, q_max: Joint limits, shape (4, 3) or (3,) [rad].
        p: Contact points, shape (4, 3) [m].
        w1, w2: Weights of eq. (3), ``> 0``.
        current: Index of a finger that is already free, or ``None``; if given it is
            returned unchanged.
        exclude: Fingers that may not be chosen (ours: the controller's gait-start
            check, see :class:`stack.config.GaitConfig`); the best of the others.
        check: ``False``: trusted call, no validation (see the module doc): ``q``, ``p``
            finite float64 arrays (4, 3), ``q_min``, ``q_max`` finite float64 (4, 3) or
            (3,) with ``q_max > q_min``, all C-contiguous (the compiled kernel's
            signature, :mod:`stack.jit`), ``w1``, ``w2`` floats > 0, ``current`` None or
            an int 0..3, ``exclude`` a collection of ints 0..3.

    Returns:
        The finger index 0..3, or −1 if ``exclude`` holds every finger.
    """
    if check:
        if current is not None:
            return _finger_index("current", current)
        q = np.array(_array("q", q, (N_FINGERS, N_JOINTS)), order="C")  # the kernel's layout
        lo, hi = _limits(q_min, q_max, q.shape)
        q_min, q_max = _per_finger(lo), _per_finger(hi)
        p = np.array(_array("p", p, (N_FINGERS, 3)), order="C")
        w1, w2 = _weights(w1, w2)
        exclude = [_finger_index("exclude", k) for k in exclude]
    elif current is not None:
        return current
    elif q_min.ndim == 1:  # the same limits for every finger
        q_min, q_max = _per_finger(q_min), _per_finger(q_max)
    if exclude:
        allowed = np.ones(N_FINGERS, dtype=bool)
        allowed[list(exclude)] = False
    else:
        allowed = _ALL_FINGERS
    return int(_select_kernel(q, q_min, q_max, p, w1, w2, allowed))


def _per_finger(limit: np.ndarray) -> np.ndarray:
    """Joint limits (3,) as the (4, 3) C-contiguous array of the kernels."""
    return np.array(np.broadcast_to(limit, (N_FINGERS, N_JOINTS)), order="C")


#: Every finger allowed (the argument of :func:`_select_kernel` without ``exclude``; never
#: written: a kernel argument cannot be a read-only array).
_ALL_FINGERS = np.ones(N_FINGERS, dtype=bool)


@kernel("i8(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8, f8, b1[::1])")
def _select_kernel(q, lo, hi, p, w1, w2, allowed):  # pragma: no cover (compiled)
    """:func:`select_breaking_finger` (compiled, see :mod:`stack.jit`): the first maximum
    over the ``allowed`` fingers of ``w1 · remaining_quality − w2 · finger_manipulability``
    (or the first NaN score, as ``np.argmax``); −1 if none is allowed. The same operations
    as :func:`remaining_quality` and numpy's ``add.reduce(r * r, axis=1)`` (left to
    right)."""
    best = -1
    top = math.nan
    for k in range(4):
        if not allowed[k]:
            continue
        acc = 0.0
        for i in range(3):
            r = (q[k, i] - 0.5 * (lo[k, i] + hi[k, i])) / (hi[k, i] - lo[k, i])
            acc = r * r if i == 0 else acc + r * r
        fm = -acc
        a, b, c = _OTHERS[k, 0], _OTHERS[k, 1], _OTHERS[k, 2]
        ux, uy, uz = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
        wx, wy, wz = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
        nx = uy * wz - uz * wy
        ny = uz * wx - ux * wz
        nz = ux * wy - uy * wx
        rq = math.sqrt(nx * nx + ny * ny + nz * nz)
        score = w1 * rq - w2 * fm
        if best < 0 or not score <= top:
            best, top = k, score
            if score != score:
                break
    return best
