"""Manipulation controller maths (paper Sec. 5): impedance law, friction pyramids, grasp
map, contact-force QP and joint torques.

numpy and compiled kernels (the force QP's arrays, the rotation error; :mod:`stack.jit`),
no solver calls: :func:`build_force_qp` returns a :class:`ForceQP` wrapping a
:class:`~stack.solvers.problems.BoxQP` that a persistent backend solves every tick (2 ms).

Conventions (world frame, SI, ``N_CONTACTS = 4`` fingertip contacts):

- ``p``: contact points, shape (4, 3) [m]; ``p_o``: object reference point (3,) [m].
- ``n``: unit surface normals, shape (4, 3), pointing OUT of the object (towards the
  fingertip).
- ``f_k``: force fingertip ``k`` applies ON the object (3,) [N]; pressing means
  ``f_k · n_k < 0``. Stacked ``f = [f_1; …; f_4]`` (12,).
- Object wrench ``W = [force (3) [N]; torque about p_o (3) [N·m]]``.
- Pose error ``e = x_o − x_des = [p_o − p_des (3) [m]; rotvec(R_o R_desᵀ) (3) [rad]]``,
  twist error ``ė = [v_o − v_des (3) [m/s]; ω_o − ω_des (3) [rad/s]]`` (world frame).

Every public function validates its inputs and raises :class:`ValueError` naming the
offending argument (wrong shape, non-finite entries, out-of-range scalars); the methods
of :class:`ForceQP` take a solver's λ (16,) as it comes (per tick, unchecked).

Trusted calls. The per-tick functions (:func:`build_force_qp`, :func:`rotation_error`,
:meth:`ImpedanceController.wrench` / :meth:`~ImpedanceController.desired_wrench`) take a
keyword ``check``: ``check=False`` skips the argument validation for a caller that
knows its data is well formed (the controller, on a tick with a finite observation and
contact estimate; each docstring lists what it must guarantee). The result is the same
bit for bit: the public call is validation + the same implementation. Checks that are
part of the maths stay (a zero normal cannot be normalised). With invalid data a trusted
call gives garbage or NaN rather than an error: callers that cannot guarantee their
data call with the default ``check=True``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .jit import kernel
from .solvers.problems import BoxQP

#: Number of fingertip contacts of the hand.
N_CONTACTS = 4
#: Edges per friction pyramid (paper eq. 12d, "similar to Liu (2009)").
N_EDGES = 4
#: Standard gravity vector used by default [m/s²].
GRAVITY = (0.0, 0.0, -9.81)
#: Paper Sec. 6.2 QP weights (α1, α2, α3) of eq. (12a).
PAPER_ALPHA = (0.01, 0.01, 1000.0)

#: Above this |n_z| the tangent basis is seeded with the world x axis instead of z.
_AXIS_SWITCH = 0.9
#: Normals shorter than this are rejected (cannot be normalised) [1].
_MIN_NORMAL_NORM = 1e-9
#: Below this cosine the rotation log uses the symmetric-part (near-π) branch.
_LOG_NEAR_PI_COS = -0.5


# ----------------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------------
def _array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of exactly ``shape`` with finite entries, else ValueError."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape {shape}: {exc}") from None
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} has non-finite entries")
    return arr


def _points(name: str, value, k: int | None = None) -> np.ndarray:
    """A (k, 3) finite array (any k ≥ 1 when ``k`` is None)."""
    shape = np.shape(value)
    if len(shape) != 2 or shape[1] != 3 or shape[0] < 1 or (k is not None and shape[0] != k):
        want = f"({k}, 3)" if k is not None else "(k, 3)"
        raise ValueError(f"{name} must have shape {want}, got {shape}")
    return _array(name, value, shape)


def _scalar(name: str, value, *, positive: bool = False) -> float:
    """A finite scalar ≥ 0 (> 0 when ``positive``), else ValueError."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real scalar, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    if x < 0.0 or (positive and x == 0.0):
        raise ValueError(f"{name} must be {'> 0' if positive else '>= 0'}, got {x}")
    return x


def _mask(name: str, value, k: int) -> np.ndarray:
    """A boolean (k,) array; numeric input must be exactly 0/1."""
    arr = np.asarray(value)
    if arr.shape != (k,):
        raise ValueError(f"{name} must have shape ({k},), got {arr.shape}")
    if arr.dtype == bool:
        return arr
    if not np.isin(arr, (0, 1)).all():
        raise ValueError(f"{name} must be boolean (or 0/1), got {arr.tolist()}")
    return arr.astype(bool)


def _unit_rows(name: str, rows: list) -> list[tuple[float, float, float]]:
    """Normalise 3-vectors given as Python sequences (defensive: inputs are meant to be
    unit already); ValueError naming ``name`` on a (near-)zero row.

    Scalar arithmetic, the same operations in the same order as the former
    ``n / np.sqrt(np.add.reduce(n * n, axis=1, keepdims=True))`` (``== np.linalg.norm``):
    numpy sums the three squares left to right, and square roots and divisions are
    correctly rounded in both."""
    out = []
    for x, y, z in rows:
        norm = math.sqrt(x * x + y * y + z * z)
        if norm < _MIN_NORMAL_NORM:
            raise ValueError(f"{name} has (near-)zero rows; normals must be unit vectors")
        out.append((x / norm, y / norm, z / norm))
    return out


# ----------------------------------------------------------------------------------------
# friction pyramids (eq. 12d-e)
# ----------------------------------------------------------------------------------------
def _frame(x: float, y: float, z: float) -> tuple[float, float, float, float, float, float]:
    """Tangents ``t1 = normalize(seed × n)``, ``t2 = n × t1`` of a unit normal ``n = (x, y,
    z)`` as six floats ``(t1x, t1y, t1z, t2x, t2y, t2z)`` (:func:`tangent_basis`).

    Scalar arithmetic on Python floats (far cheaper than numpy calls on 3-vectors). The
    seed's zero and unit components are multiplied, not dropped, so that signed zeros
    come out as in the vectorised numpy formulation this replaces (bit for bit; the
    norm sums the three squares left to right, like numpy's reduction)."""
    if abs(z) > _AXIS_SWITCH:
        s0, s1, s2 = 1.0, 0.0, 0.0  # world x
    else:
        s0, s1, s2 = 0.0, 0.0, 1.0  # world z
    a = s1 * z - s2 * y
    b = s2 * x - s0 * z
    c = s0 * y - s1 * x
    m = math.sqrt(a * a + b * b + c * c)  # ≥ sqrt(1 − 0.9²)
    a /= m
    b /= m
    c /= m
    return a, b, c, y * c - z * b, z * a - x * c, x * b - y * a


def _edges(x: float, y: float, z: float, mu: float, scale: float) -> tuple[float, ...]:
    """The 4 unit pyramid edges of the unit normal ``(x, y, z)`` (:func:`friction_pyramid`),
    12 floats in edge-major order ``(e_0x, e_0y, e_0z, e_1x, …)``, edges
    ``(−n + μt1, −n − μt1, −n + μt2, −n − μt2) / scale`` with ``scale = sqrt(1 + μ²)``."""
    a, b, c, d, e, f = _frame(x, y, z)
    a, b, c, d, e, f = mu * a, mu * b, mu * c, mu * d, mu * e, mu * f
    x, y, z = -x, -y, -z
    return ((x + a) / scale, (y + b) / scale, (z + c) / scale,
            (x - a) / scale, (y - b) / scale, (z - c) / scale,
            (x + d) / scale, (y + e) / scale, (z + f) / scale,
            (x - d) / scale, (y - e) / scale, (z - f) / scale)


def tangent_basis(n) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal contact tangents ``(t1, t2)`` of a normal ``n`` (3,) or rows of (k, 3).

    Choice (deterministic, no randomness, no state):

    - ``t1 = normalize(z × n)`` when ``|n_z| ≤ 0.9``, else ``t1 = normalize(x × n)``
      (z, x: world axes). The seed axis is never within ~25.8° of ``n``, so the cross
      product has norm ≥ 0.436 and no singularity exists anywhere on the sphere.
    - ``t2 = n × t1``, so ``(t1, t2, n)`` is a right-handed orthonormal frame.

    The basis is continuous in ``n`` everywhere except across the switching cones
    ``|n_z| = 0.9``; fingertip normals here are mostly horizontal (|n_z| ≪ 0.9), where
    ``t1`` is horizontal and ``t2`` is the upward-tilted tangent (exactly ``+z`` for a
    horizontal normal), i.e. the pyramid edges resist gravity at the full cone slope μ.

    Args:
        n: Normal(s), shape (3,) or (k, 3); normalised defensively (must be non-zero).

    Returns:
        ``(t1, t2)`` with the shape of ``n``.
    """
    arr = np.asarray(n, dtype=float)
    single = arr.shape == (3,)
    nn = _unit_rows("n", _points("n", arr.reshape(1, 3) if single else arr).tolist())
    T = np.array([_frame(x, y, z) for x, y, z in nn]).reshape(len(nn), 2, 3)
    t1, t2 = T[:, 0], T[:, 1]
    return (t1[0], t2[0]) if single else (t1, t2)


def friction_pyramid(n, mu: float, n_edges: int = N_EDGES) -> np.ndarray:
    """Conservative (inscribed) 4-sided friction pyramid of one contact (paper eq. 12d-e).

    Edge ``j`` is ``e_j = (−n + μ t_j) / sqrt(1 + μ²)`` for ``t_j ∈ {t1, −t1, t2, −t2}``
    (:func:`tangent_basis`). Each edge lies ON the Coulomb cone ``‖f_t‖ ≤ μ |f_n|`` and
    presses (``e_j · n < 0``); the convex cone they span, ``f = Σ λ_j e_j`` with
    ``λ ≥ 0``, is the inscribed square pyramid, hence inside the cone (Liu 2009 style).

    Normalisation: edges have UNIT length (the unnormalised ``−n + μ t_j`` would have
    length ``sqrt(1 + μ²)``), so each ``λ_j`` is the force magnitude along edge j [N] and
    the QP columns are equally scaled.

    Args:
        n: Outward unit surface normal (3,) (normalised defensively).
        mu: Friction coefficient μ > 0 [1].
        n_edges: Must be 4 (the only pyramid implemented).

    Returns:
        Edge matrix ``B_k`` (3, 4): columns are the edges [1].
    """
    if n_edges != N_EDGES:
        raise ValueError(f"n_edges must be {N_EDGES}, got {n_edges!r}")
    mu = _scalar("mu", mu, positive=True)
    ((x, y, z),) = _unit_rows("n", [_array("n", n, (3,)).tolist()])
    return np.array(_edges(x, y, z, mu, math.sqrt(1.0 + mu * mu))).reshape(N_EDGES, 3).T


def pyramid_matrix(normals, mu: float) -> np.ndarray:
    """Block-diagonal pyramid matrix ``B = diag(B_1, …, B_k)`` (paper eq. 12d).

    Args:
        normals: Outward unit normals, shape (k, 3) (k = 4 for the hand).
        mu: Friction coefficient μ > 0 [1].

    Returns:
        ``B`` of shape (3k, 4k) [1]: ``f = B λ`` with ``λ ≥ 0`` [N] lies in the pyramids.
    """
    mu = _scalar("mu", mu, positive=True)
    nn = _unit_rows("normals", _points("normals", normals).tolist())
    scale = math.sqrt(1.0 + mu * mu)
    vals = []
    for x, y, z in nn:
        vals += _edges(x, y, z, mu, scale)
    k = len(nn)
    B = np.zeros(3 * k * N_EDGES * k)
    B[_block_index(k)] = vals
    return B.reshape(3 * k, N_EDGES * k)


_BLOCK_INDEX: dict[int, np.ndarray] = {}


def _block_index(k: int) -> np.ndarray:
    """Flat indices (12k,) into a (3k, 4k) matrix of the entries of its diagonal (3, 4)
    blocks, in the order of :func:`_edges` per contact: contact, edge (column), component
    (row) (cached per k)."""
    idx = _BLOCK_INDEX.get(k)
    if idx is None:
        kk, c, r = np.meshgrid(np.arange(k), np.arange(N_EDGES), np.arange(3), indexing="ij")
        idx = ((3 * kk + r) * (N_EDGES * k) + N_EDGES * kk + c).ravel()
        idx.setflags(write=False)
        _BLOCK_INDEX[k] = idx
    return idx


# ----------------------------------------------------------------------------------------
# grasp map
# ----------------------------------------------------------------------------------------
#: Skew entries (row, col) of ``S = skew(r)`` (``S v = r × v``) in the order of
#: :func:`_skew_entries`.
_SKEW_RC = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))
_GRASP_CACHE: dict[tuple[bool, ...], tuple[np.ndarray, np.ndarray]] = {}


def _grasp_template(mask: tuple[bool, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(G0, idx)`` for the activity pattern ``mask`` of k contacts (cached, read-only):
    G with the identity blocks of the active contacts filled (everything else zero), and
    the flat indices of the skew entries of ``skew(r_j)`` of the active contacts j, in
    (j, ``_SKEW_RC``) order."""
    hit = _GRASP_CACHE.get(mask)
    if hit is None:
        k = len(mask)
        G0 = np.zeros((6, 3 * k))
        idx = []
        for j, on in enumerate(mask):
            if on:
                G0[:3, 3 * j : 3 * j + 3] = np.eye(3)
                idx += [(3 + r) * 3 * k + 3 * j + c for r, c in _SKEW_RC]
        idx = np.array(idx, dtype=np.intp)
        for arr in (G0, idx):
            arr.setflags(write=False)
        hit = _GRASP_CACHE[mask] = (G0, idx)
    return hit


def _skew_entries(p_rows: list, p_o: list, mask: tuple[bool, ...]) -> list[float]:
    """Entries of ``skew(p_j − p_o)`` of the active contacts j in (j, ``_SKEW_RC``) order:
    ``(−r_z, r_y, r_z, −r_x, −r_y, r_x)`` with ``r = p_j − p_o`` (Python floats)."""
    ox, oy, oz = p_o
    vals = []
    for (x, y, z), on in zip(p_rows, mask):
        if on:
            rx, ry, rz = x - ox, y - oy, z - oz
            vals += (-rz, ry, rz, -rx, -ry, rx)
    return vals


def _grasp_map(p_rows: list, p_o: list, mask: tuple[bool, ...]) -> np.ndarray:
    """:func:`grasp_map` of contact points ``p_rows`` (k 3-sequences), ``p_o`` (3 floats)
    and the activity ``mask`` (k bools)."""
    G0, idx = _grasp_template(mask)
    G = G0.copy()
    G.put(idx, _skew_entries(p_rows, p_o, mask))  # moment rows: skew(p_j − p_o)
    return G


def grasp_map(p, p_o, active) -> np.ndarray:
    """Grasp map ``G`` (Murray et al. 1994; paper eq. 12c): ``W = G f``.

    ``G_k = [I3; skew(p_k − p_o)]`` maps the force ``f_k`` [N] applied at ``p_k`` to the
    object wrench ``[f_k; (p_k − p_o) × f_k]`` [N; N·m] about the reference point ``p_o``.
    Columns of inactive contacts (the breaking finger ``I_b``, lost contacts) are zero
    (paper text after eq. 12).

    Args:
        p: Contact points, shape (k, 3) [m] (k = 4 for the hand).
        p_o: Object reference point, shape (3,) [m].
        active: Boolean mask, shape (k,).

    Returns:
        ``G`` of shape (6, 3k) [1 | m].
    """
    p = _points("p", p)
    p_o = _array("p_o", p_o, (3,))
    active = _mask("active", active, p.shape[0])
    return _grasp_map(p.tolist(), p_o.tolist(), tuple(active.tolist()))


# ----------------------------------------------------------------------------------------
# orientation error
# ----------------------------------------------------------------------------------------
def rotation_error(R, R_des, *, check: bool = True) -> np.ndarray:
    """Orientation error: rotation vector [rad] of ``R R_desᵀ`` (world frame), i.e. the
    ``δ`` with ``R = exp(skew(δ)) R_des``; ``|δ| ∈ [0, π]``.

    Hand-written SO(3) log (scipy is only the test oracle), with ``E = R R_desᵀ``,
    ``c = (tr E − 1)/2 = cos θ`` and ``v = vee(E − Eᵀ)/2 = sin θ · u``:

    - ``c ≥ −0.5`` (θ ≤ 120°): ``θ = atan2(‖v‖, c)`` and ``δ = (θ / ‖v‖) v``; the factor
      ``θ/‖v‖ = θ/sin θ`` is evaluated directly (no cancellation, relative accuracy ~1e-16
      even for θ ~ 1e-12) and taken as 1 when ``v = 0``.
    - ``c < −0.5`` (near π, where ``v`` loses the axis): the axis comes from the symmetric
      part ``(E + Eᵀ)/2 − c I = (1 − c) u uᵀ`` (column with the largest diagonal,
      normalised), its sign from ``u · v ≥ 0``, and ``θ = atan2(‖v‖, c)``. At exactly π
      both signs are valid and either is returned.

    ``R`` and ``R_des`` are assumed to be rotation matrices (not re-orthonormalised).

    Args:
        R: Actual orientation ``R_o``, shape (3, 3).
        R_des: Desired orientation, shape (3, 3).
        check: ``False``: trusted call (see the module doc): both finite float64 arrays
            (3, 3), C-contiguous (the compiled kernel's signature, :mod:`stack.jit`).

    Returns:
        Rotation vector (3,) [rad].
    """
    if check:
        R = np.array(_array("R", R, (3, 3)), order="C")  # the kernel's layout (own copies)
        R_des = np.array(_array("R_des", R_des, (3, 3)), order="C")
    return _rotation_error_kernel(R, R_des)


@kernel("f8[::1](f8[:, ::1], f8[:, ::1])")
def _rotation_error_kernel(R, R_des):  # pragma: no cover (compiled)
    """:func:`rotation_error` (compiled, see :mod:`stack.jit`): the SO(3) log of ``E = R
    R_desᵀ`` (the products summed in index order) as documented there."""
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            E[i, j] = R[i, 0] * R_des[j, 0] + R[i, 1] * R_des[j, 1] + R[i, 2] * R_des[j, 2]
    v0, v1, v2 = 0.5 * (E[2, 1] - E[1, 2]), 0.5 * (E[0, 2] - E[2, 0]), 0.5 * (E[1, 0] - E[0, 1])
    c = min(1.0, max(-1.0, 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)))
    s = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    theta = math.atan2(s, c)
    out = np.zeros(3)
    if c >= _LOG_NEAR_PI_COS:
        if s > 0.0:
            k = theta / s
            out[0], out[1], out[2] = v0 * k, v1 * k, v2 * k
        return out
    # near π: the axis from the symmetric part (E + Eᵀ)/2 − c I = (1 − c) u uᵀ, the column
    # of its largest diagonal entry (the first of equal ones), sign from u · v ≥ 0
    i = 0
    best = -math.inf
    for j in range(3):
        d = (E[j, j] - c) / (1.0 - c)
        if d > best:
            i, best = j, d
    for j in range(3):
        out[j] = ((0.5 * (E[j, i] + E[i, j]) - (c if j == i else 0.0)) / (1.0 - c)) / math.sqrt(best)
    nu = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    sign = -1.0 if (out[0] * v0 + out[1] * v1 + out[2] * v2) / nu < 0.0 else 1.0
    for j in range(3):
        out[j] = sign * theta * (out[j] / nu)
    return out


# ----------------------------------------------------------------------------------------
# impedance control (eq. 11)
# ----------------------------------------------------------------------------------------
def _gain(name: str, value) -> np.ndarray:
    arr = _array(name, value, (6,))
    if (arr < 0.0).any():
        raise ValueError(f"{name} must be >= 0, got {arr.tolist()}")
    return arr.copy()


@dataclass(frozen=True)
class ImpedanceGains:
    """Diagonal gains of the modified impedance law (paper eq. 11).

    Rows are ``[x, y, z, rx, ry, rz]`` (translation, then rotation), matching ``e``.

    Attributes:
        K: Stiffness ``K^d`` (6,) [N/m ×3 | N·m/rad ×3].
        B: Damping ``B^d`` (6,) [N·s/m ×3 | N·m·s/rad ×3].
        I: Integral gain ``I^d`` (6,) [N/(m·s) ×3 | N·m/(rad·s) ×3].
    """

    K: np.ndarray
    B: np.ndarray
    I: np.ndarray  # noqa: E741 (paper symbol)

    def __post_init__(self) -> None:
        for name in ("K", "B", "I"):
            object.__setattr__(self, name, _gain(name, getattr(self, name)))

    @classmethod
    def paper(cls) -> "ImpedanceGains":
        """Alias of :func:`paper_gains`."""
        return paper_gains()


def paper_gains() -> ImpedanceGains:
    """Sec. 6.2 gains.

    - ``K^d = 50 · diag(1, 1, 1, 0.2, 0.2, 0.05)``. The paper prints only FIVE entries,
      "50×diag([1,1,1,0.2,0.05])"; we read the missing one as 0.2 for the second
      rotational axis (ry), by symmetry with ``B^d`` and ``I^d`` whose rx and ry entries
      are equal and whose rz entry is the smallest.
    - ``B^d = 5 · diag(1, 1, 1, 0.02, 0.02, 0.005)``.
    - ``I^d = 50 · diag(1, 1, 1, 0.02, 0.02, 0.005)``.
    """
    return ImpedanceGains(
        K=50.0 * np.array([1.0, 1.0, 1.0, 0.2, 0.2, 0.05]),
        B=5.0 * np.array([1.0, 1.0, 1.0, 0.02, 0.02, 0.005]),
        I=50.0 * np.array([1.0, 1.0, 1.0, 0.02, 0.02, 0.005]),
    )


class ImpedanceController:
    """Modified impedance law with an integral term (paper eq. 11).

    ``F_imp = B^d ė + K^d e + I^d ∫₀ᵗ e dt``. The ``M^d ẍ_o`` term of eq. (11) is absent:
    with ``M^d = M_o`` it cancels against ``M_o ẍ_o`` in eq. (12b) (paper text after
    eq. 12, Li et al. 2014), so no acceleration is measured. ``F_imp`` has the sign of
    the error (a "spring" force); the fingers apply ``−F_imp`` (see
    :meth:`desired_wrench`).

    State: the integral ``∫e dt`` (6,) [m·s | rad·s], updated by rectangle rule
    ``∫ ← ∫ + e·dt`` BEFORE the wrench is evaluated (so ``F_imp`` uses the current sample).

    Anti-windup: ``integral_limit`` (6,) [m·s | rad·s] clamps each entry of the integral
    to ``[−limit, +limit]`` after every update. Default ``None`` means no clamp (+inf),
    i.e. exactly eq. (11).
    """

    def __init__(self, gains: ImpedanceGains | None = None, integral_limit=None) -> None:
        self.gains = gains if gains is not None else paper_gains()
        if not isinstance(self.gains, ImpedanceGains):
            raise ValueError(f"gains must be an ImpedanceGains, got {type(gains).__name__}")
        if integral_limit is None:
            self.integral_limit = np.full(6, np.inf)
        else:
            lim = np.asarray(integral_limit, dtype=float)
            if lim.shape != (6,) or np.isnan(lim).any() or (lim < 0.0).any():
                raise ValueError("integral_limit must have shape (6,) with entries >= 0 (inf allowed)")
            self.integral_limit = lim.copy()
        self._integral = np.zeros(6)

    @property
    def integral(self) -> np.ndarray:
        """Copy of the integral ``∫e dt`` (6,) [m·s | rad·s]."""
        return self._integral.copy()

    def reset(self) -> None:
        """Zero the integral (e.g. at a new grasp)."""
        self._integral[:] = 0.0

    def wrench(self, e, e_dot, dt: float, *, check: bool = True) -> np.ndarray:
        """Advance the integral by ``e·dt`` and return ``F_imp`` (6,) [N | N·m] (eq. 11).

        Args:
            e: Pose error ``x_o − x_des`` (6,) [m | rad].
            e_dot: Twist error (6,) [m/s | rad/s].
            dt: Time step ≥ 0 [s] (0 leaves the integral unchanged).
            check: ``False``: trusted call (see the module doc): ``e``, ``e_dot`` finite
                float arrays (6,), ``dt`` a finite float ≥ 0.
        """
        if check:
            e = _array("e", e, (6,))
            e_dot = _array("e_dot", e_dot, (6,))
            dt = _scalar("dt", dt)
            e, e_dot = np.array(e), np.array(e_dot)  # own writable copies (the kernel's)
        g = self.gains
        return _impedance_kernel(e, e_dot, dt, self._integral, self.integral_limit, g.K, g.B, g.I)

    def desired_wrench(
        self, e, e_dot, dt: float, mass_estimate: float, accel_des, gravity=GRAVITY, *,
        check: bool = True,
    ) -> np.ndarray:
        """Wrench the fingers must apply on the object, ``W_des`` (6,) [N | N·m] (eq. 12b).

        Sign logic. The object obeys ``m ẍ_o = Σ f_k + m g`` (``g`` the gravity vector,
        default (0, 0, −9.81) m/s²). The target closed loop (eq. 11 with ``M^d = M_o``) is
        ``M_o (ẍ_o − ẍ_des) = −(B ė + K e + I ∫e) = −F_imp``. Eliminating ``ẍ_o``:

            W_des = [m̂ (a_des − g); 0] − F_imp

        - ``−m̂ g`` is gravity compensation: at rest with zero error ``W_des = [0, 0, m̂·9.81,
          0, 0, 0]`` (fingers push up).
        - ``−F_imp`` restores: an object too high (``e_z > 0``) gets less upward force.
        - If the true mass exceeds ``m̂`` the object sags (``e_z < 0``), ``∫e_z`` goes
          negative and ``−I ∫e`` adds the missing upward force (the reason for the
          integral term, Sec. 5).
        - The rotational feedforward is zero: the object's inertia is not estimated (and
          cancels, paper after eq. 12); no gyroscopic term.

        With ``accel_des = 0`` this is the paper literally: ``F_des = g(x_o) − (B ė + K e
        + I ∫e)``; ``m̂ a_des`` is our translational feedforward.

        Calls :meth:`wrench`, so the integral advances by ``e·dt``.

        Args:
            e, e_dot, dt: As in :meth:`wrench`.
            mass_estimate: Object mass estimate ``m̂`` ≥ 0 [kg].
            accel_des: Desired linear acceleration of the object (3,) [m/s²].
            gravity: Gravity vector (3,) [m/s²].
            check: ``False``: trusted call (see the module doc): as in :meth:`wrench`,
                ``mass_estimate`` a finite float ≥ 0, ``accel_des`` a finite float array
                (3,), ``gravity`` a sequence of 3 finite floats.
        """
        if check:
            m = _scalar("mass_estimate", mass_estimate)
            a = _array("accel_des", accel_des, (3,)).tolist()
            grav = _array("gravity", gravity, (3,)).tolist()
        else:
            m, a, grav = mass_estimate, accel_des.tolist(), gravity
        W = -self.wrench(e, e_dot, dt, check=check)
        # W[:3] += m (a − g), on Python floats (the same operations as numpy's)
        (a0, a1, a2), (g0, g1, g2) = a, grav
        W[:3] += (m * (a0 - g0), m * (a1 - g1), m * (a2 - g2))
        return W


@kernel("f8[::1](f8[::1], f8[::1], f8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1])")
def _impedance_kernel(e, e_dot, dt, integral, lim, K, B, I):  # noqa: E741  # pragma: no cover
    """Eq. (11) (compiled, see :mod:`stack.jit`): ``∫ ← clip(∫ + e·dt, −lim, lim)`` in
    place, then ``F_imp = B ė + K e + I ∫`` (6,), elementwise: the same operations as the
    numpy expressions of :meth:`ImpedanceController.wrench`."""
    out = np.empty(6)
    for i in range(6):
        x = integral[i] + e[i] * dt
        x = max(x, -lim[i])  # finite data: np.maximum / np.minimum
        x = min(x, lim[i])
        integral[i] = x
        out[i] = B[i] * e_dot[i] + K[i] * e[i] + I[i] * x
    return out


# ----------------------------------------------------------------------------------------
# contact-force QP (eq. 12)
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ForceQP:
    """The contact-force QP of eq. (12) in the pyramid coefficients λ (16,) [N].

    Attributes:
        qp: ``min ‖Aλ − b‖²  s.t.  0 ≤ λ ≤ ub`` (ub = 0 for inactive contacts, else +inf).
        B: Pyramid matrix (12, 16) [1] (eq. 12d), with the blocks of inactive contacts
            zeroed.
        f0: Constant force offset (12,) [N]: ``−f_min n_k`` for active contacts, else 0.
        G: Grasp map (6, 12) (inactive columns zeroed).
        W_des: Desired wrench (6,) [N | N·m].
    """

    qp: BoxQP
    B: np.ndarray
    f0: np.ndarray
    G: np.ndarray
    W_des: np.ndarray

    def forces(self, lam) -> np.ndarray:
        """Contact forces ``f = B λ + f0`` (12,) [N] (eq. 12d plus the f_min offset)."""
        return self.B @ np.asarray(lam, dtype=float) + self.f0

    def wrench(self, lam) -> np.ndarray:
        """Object wrench ``G f`` (6,) [N | N·m] produced by ``λ``."""
        return self.G @ self.forces(lam)


def _alpha_sqrt(alpha) -> tuple[float, float, float]:
    """Validated QP weights ``alpha`` → ``(√α1, √α2, √α3)``."""
    if type(alpha) is tuple and len(alpha) == 3:
        a1, a2, a3 = alpha
        if isinstance(a1, float) and isinstance(a2, float) and isinstance(a3, float):
            # fast path (plain floats): same checks and (correctly rounded) square roots
            if (math.isfinite(a1) and math.isfinite(a2) and math.isfinite(a3)
                    and a1 >= 0.0 and a2 >= 0.0 and a3 >= 0.0
                    and (a1 > 0.0 or a2 > 0.0 or a3 > 0.0)):
                return math.sqrt(a1), math.sqrt(a2), math.sqrt(a3)
            raise ValueError(f"alpha must be 3 finite weights >= 0, not all zero, got {alpha!r}")
    a = np.asarray(alpha, dtype=float)
    if a.shape != (3,) or not np.isfinite(a).all() or (a < 0.0).any() or not (a > 0.0).any():
        raise ValueError(f"alpha must be 3 finite weights >= 0, not all zero, got {alpha!r}")
    s1, s2, s3 = np.sqrt(a)
    return s1, s2, s3


def build_force_qp(
    p,
    n,
    p_o,
    active,
    W_des,
    f_prev,
    mu: float,
    alpha=PAPER_ALPHA,
    f_min: float = 0.0,
    *,
    check: bool = True,
) -> ForceQP:
    """Build the contact-force QP of paper eq. (12) as a :class:`BoxQP` in λ.

    ``min_λ α1‖f‖² + α2‖f − f_prev‖² + α3‖Δ‖²`` (12a), ``Δ = W_des − G f`` (12c),
    ``f = B λ + f0`` (12d), ``λ ≥ 0`` (12e); eq. (12b) is folded into ``W_des`` (see
    :meth:`ImpedanceController.desired_wrench`).

    Our addition ``f0``: each ACTIVE contact presses with at least ``f_min`` along
    ``−n_k`` (``f0_k = −f_min n_k``), so a grasp never rests on zero normal force. As
    the pyramid part ``B_k λ_k`` presses too, ``−f_k · n_k ≥ f_min`` exactly, and since
    ``f0_k`` is purely normal ``f_k`` stays inside the friction cone. ``f_min = 0`` is
    the paper exactly.

    Inactive contacts (breaking finger, lost contacts): ``ub = 0`` for their 4 λ's,
    ``f0_k = 0``, zero grasp-map columns, and their pyramid blocks in ``B`` are zeroed
    too, so ``forces(λ)`` is exactly 0 for them whatever a solver returns within its
    bound tolerance (the cost does not depend on those λ's).

    Least-squares form (rows 12 + 12 + 6 = 30, columns 16):
    ``A = [√α1 B; √α2 B; √α3 G B]``, ``b = [−√α1 f0; √α2 (f_prev − f0); √α3 (W_des − G f0)]``.

    Args:
        p: Contact points (4, 3) [m].
        n: Outward unit normals (4, 3) (normalised defensively).
        p_o: Object reference point (3,) [m].
        active: Boolean mask (4,).
        W_des: Desired wrench (6,) [N | N·m].
        f_prev: Previous contact forces (12,) or (4, 3) [N].
        mu: Friction coefficient μ > 0 [1].
        alpha: Weights (α1, α2, α3) ≥ 0, not all zero (the α3 term mixes N² and (N·m)²,
            as in the paper). Paper Sec. 6.2: (0.01, 0.01, 1000).
        f_min: Minimum normal force of active contacts ≥ 0 [N].
        check: ``False``: trusted call, the arguments are not validated (see the module
            doc); the caller guarantees ``p``, ``n`` float64 arrays (4, 3), ``p_o`` (3,),
            ``active`` a bool array (4,), ``W_des`` (6,), ``f_prev`` (12,), all finite,
            C-contiguous and writable (the compiled kernel's signature, :mod:`stack.jit`;
            others raise ``TypeError``), and ``mu``, ``alpha``, ``f_min`` in range. A
            (near-)zero normal still raises.

    Returns:
        The :class:`ForceQP`.
    """
    if check:
        p = _points("p", p, N_CONTACTS)
        n = _points("n", n, N_CONTACTS)
        _unit_rows("n", n.tolist())  # the zero-row check, in the order of the checks
        p_o = _array("p_o", p_o, (3,))
        active = _mask("active", active, N_CONTACTS)
        W_des = _array("W_des", W_des, (6,))
        fp = np.asarray(f_prev, dtype=float)
        if fp.shape == (N_CONTACTS, 3):
            fp = fp.reshape(3 * N_CONTACTS)
        f_prev = _array("f_prev", fp, (3 * N_CONTACTS,))
        mu = _scalar("mu", mu, positive=True)
        f_min = _scalar("f_min", f_min)
        s = _alpha_sqrt(alpha)
        # the compiled kernel takes C-contiguous, writable arrays only (own copies)
        p, n, p_o, W_des, f_prev = (np.array(x, dtype=np.float64, order="C")
                                    for x in (p, n, p_o, W_des, f_prev))
        active = np.array(active, dtype=bool)
    else:
        s = (math.sqrt(alpha[0]), math.sqrt(alpha[1]), math.sqrt(alpha[2]))
    return _force_qp(p, n, p_o, active, W_des, f_prev, mu, s, f_min)


_QP_CACHE: dict[tuple[bool, ...], np.ndarray] = {}


def _qp_template(mask: tuple[bool, ...]) -> np.ndarray:
    """The upper bounds (16,) of λ for the activity pattern ``mask`` of the 4 contacts (0
    for inactive contacts, else +inf; cached, read-only)."""
    ub = _QP_CACHE.get(mask)
    if ub is None:
        ub = np.repeat(np.where(mask, np.inf, 0.0), N_EDGES)
        ub.setflags(write=False)
        _QP_CACHE[mask] = ub
    return ub


@kernel("Tuple((f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], b1))"
        "(f8[:, ::1], f8[:, ::1], f8[::1], b1[::1], f8[::1], f8[::1], f8, f8, f8, f8, f8)")
def _force_qp_kernel(p, n, p_o, active, W_des, f_prev, mu, s1, s2, s3, f_min):  # pragma: no cover (compiled)
    """The arrays of eq. (12) (compiled, see :mod:`stack.jit`): ``(B, f0, G, A, b, H, g,
    ok)``; ``ok`` False if a normal is (near-)zero (then the arrays are meaningless).

    Per contact k: the unit normal, its pyramid edges (:func:`_edges`) in B's diagonal
    block and ``f0_k = −f_min n_k`` (active contacts only); the grasp map ``[I; skew(p_k −
    p_o)]`` (eq. 12c); then ``A = [s1 B; s2 B; s3 G B]``, ``b = [−s1 f0; s2 (f_prev − f0);
    s3 (W_des − G f0)]``, ``H = 2AᵀA``, ``g = −2Aᵀb`` (sums in index order)."""
    nc = p.shape[0]
    nv = N_EDGES * nc
    m12 = 3 * nc
    B = np.zeros((m12, nv))
    f0 = np.zeros(m12)
    G = np.zeros((6, m12))
    A = np.zeros((2 * m12 + 6, nv))
    b = np.zeros(2 * m12 + 6)
    H = np.zeros((nv, nv))
    g = np.zeros(nv)
    scale = math.sqrt(1.0 + mu * mu)
    for k in range(nc):
        x, y, z = n[k, 0], n[k, 1], n[k, 2]
        norm = math.sqrt(x * x + y * y + z * z)
        if not norm >= _MIN_NORMAL_NORM:
            return B, f0, G, A, b, H, g, False
        if not active[k]:
            continue
        x, y, z = x / norm, y / norm, z / norm
        # tangents t1 = normalize(seed × n), t2 = n × t1 (_frame), edges (_edges)
        if abs(z) > _AXIS_SWITCH:
            ta, tb, tc = 0.0, -z, y  # (1, 0, 0) × n
        else:
            ta, tb, tc = -y, x, 0.0  # (0, 0, 1) × n
        tm = math.sqrt(ta * ta + tb * tb + tc * tc)
        ta, tb, tc = ta / tm, tb / tm, tc / tm
        ua, ub, uc = y * tc - z * tb, z * ta - x * tc, x * tb - y * ta
        r0, c0 = 3 * k, N_EDGES * k
        for j in range(N_EDGES):
            sgn = 1.0 if j % 2 == 0 else -1.0
            if j < 2:
                da, db, dc = sgn * mu * ta, sgn * mu * tb, sgn * mu * tc
            else:
                da, db, dc = sgn * mu * ua, sgn * mu * ub, sgn * mu * uc
            B[r0, c0 + j] = (da - x) / scale
            B[r0 + 1, c0 + j] = (db - y) / scale
            B[r0 + 2, c0 + j] = (dc - z) / scale
        f0[r0], f0[r0 + 1], f0[r0 + 2] = -f_min * x, -f_min * y, -f_min * z
        rx, ry, rz = p[k, 0] - p_o[0], p[k, 1] - p_o[1], p[k, 2] - p_o[2]
        for i in range(3):
            G[i, r0 + i] = 1.0
        G[3, r0 + 1], G[3, r0 + 2] = -rz, ry
        G[4, r0], G[4, r0 + 2] = rz, -rx
        G[5, r0], G[5, r0 + 1] = -ry, rx
    for i in range(m12):
        for j in range(nv):
            A[i, j] = s1 * B[i, j]
            A[m12 + i, j] = s2 * B[i, j]
        b[i] = -s1 * f0[i]
        b[m12 + i] = s2 * (f_prev[i] - f0[i])
    for i in range(6):
        gf = 0.0
        for k in range(m12):
            gf += G[i, k] * f0[k]
        b[2 * m12 + i] = s3 * (W_des[i] - gf)
        for j in range(nv):
            acc = 0.0
            for k in range(m12):
                acc += G[i, k] * B[k, j]
            A[2 * m12 + i, j] = s3 * acc
    rows = 2 * m12 + 6
    for i in range(nv):
        for j in range(i, nv):
            acc = 0.0
            for k in range(rows):
                acc += A[k, i] * A[k, j]
            H[i, j] = 2.0 * acc
            H[j, i] = 2.0 * acc
        acc = 0.0
        for k in range(rows):
            acc += A[k, i] * b[k]
        g[i] = -2.0 * acc
    return B, f0, G, A, b, H, g, True


def _force_qp(p: np.ndarray, n: np.ndarray, p_o: np.ndarray, active: np.ndarray,
              W_des: np.ndarray, f_prev: np.ndarray, mu: float,
              s: tuple[float, float, float], f_min: float) -> ForceQP:
    """:func:`build_force_qp` on well-formed data (``s`` = the square roots of α): the
    compiled :func:`_force_qp_kernel` and the cached bounds of the activity pattern."""
    B, f0, G, A, b, H, g, ok = _force_qp_kernel(p, n, p_o, active, W_des, f_prev, mu, *s, f_min)
    if not ok:
        raise ValueError("n has (near-)zero rows; normals must be unit vectors")
    ub = _qp_template(tuple(active.tolist()))
    # A, b, H, g, lb, ub are built here from validated (or trusted) arguments: finite, shapes
    # right, ub ∈ {0, +inf}; the solver backends still refuse non-finite data ("invalid")
    qp = BoxQP.derived(A=A, b=b, lb=np.zeros(N_EDGES * N_CONTACTS), ub=ub.copy(), H=H, g=g)
    return ForceQP(qp=qp, B=B, f0=f0, G=G, W_des=W_des)


# ----------------------------------------------------------------------------------------
# joint torques
# ----------------------------------------------------------------------------------------
def joint_torques(J_blocks, f, gravity_torque) -> np.ndarray:
    """Joint torques ``τ = J_hᵀ f* + N(q)`` (paper text after eq. 12).

    ``J_h = blockdiag(J_1, …, J_4)``; ``J_k`` (3, 3) [m/rad] is the world-frame
    translational Jacobian of fingertip k's contact point (``v_k = J_k q̇_k``). Sign:
    ``τ = Jᵀ f`` holds with ``f`` the force the fingertip applies ON the environment
    (here: on the object), which is exactly our ``f`` convention.

    Args:
        J_blocks: Fingertip Jacobians, shape (4, 3, 3) [m/rad].
        f: Optimal contact forces ``f*`` (12,) [N].
        gravity_torque: ``N(q)`` (12,) [N·m], the torque holding the hand against gravity.

    Returns:
        ``τ`` (12,) [N·m] in hand order.
    """
    J = _array("J_blocks", J_blocks, (N_CONTACTS, 3, 3))
    f = _array("f", f, (3 * N_CONTACTS,))
    N = _array("gravity_torque", gravity_torque, (3 * N_CONTACTS,))
    return np.einsum("kji,kj->ki", J, f.reshape(N_CONTACTS, 3)).reshape(3 * N_CONTACTS) + N
