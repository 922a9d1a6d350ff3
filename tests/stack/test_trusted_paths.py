"""Trusted calls (``check=False``) of the per-tick math are the validating public calls,
bit for bit, and the public calls still reject bad input as before.

The controller calls the eq. 1-3/6-9/11/12 helpers with ``check=False`` on ticks whose
data it knows to be well formed (see the module docs of :mod:`stack.forces`,
:mod:`stack.quality`, :mod:`stack.planner`). Here, for seeded random well-formed inputs
and for inputs recorded from a short closed-loop run:

- trusted == public: every output array equal bit for bit (dtype, shape and bytes, so
  signed zeros count), scalars equal bit for bit, and an impedance controller driven
  through both paths keeps a bit-identical integral;
- the scalar (Python-float) kernels that replaced vectorised numpy code equal that former
  numpy formulation bit for bit (reference copies below): this pins the summation order
  of numpy's small reductions that the scalar code reproduces, so a numpy that sums
  differently fails here instead of changing the controller's results silently; the
  compiled force-QP builder (:mod:`stack.jit`) equals it up to the order of its sums
  (a few ulps, :data:`FORCE_QP_ULPS`);
- the public functions raise the same ``ValueError`` messages on bad input, in the same
  order of checks, and the trusted calls still raise on degenerate geometry (zero
  normal, collinear contacts), which is part of the maths rather than validation.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from stack import controller as ctl
from stack import forces as F
from stack import planner as pl
from stack import quality as qm
from stack.experiment import ExperimentSpec, run_experiment
from stack.model import HandModel
from stack.plant import ARMATURE
from stack.solvers.problems import BoxQP

SEED = 20170709
N_RANDOM = 400
#: Closed loop long enough for a gait (the first starts at ≈ 4.5 s) [s].
RECORD_DURATION = 5.0
# Sec. 6.1 joint limits (J1, J2, J3) [rad]
DEG = np.pi / 180.0
Q_MIN = np.array([-10.0, -45.0, -10.0]) * DEG
Q_MAX = np.array([135.0, 45.0, 170.0]) * DEG


# ----------------------------------------------------------------------------------------
# bitwise comparison
# ----------------------------------------------------------------------------------------
def bits(x):
    """What "bit for bit" compares: type, dtype, shape and raw bytes."""
    if isinstance(x, np.ndarray):
        return ("ndarray", x.dtype.str, x.shape, x.tobytes())
    if isinstance(x, (float, np.floating)):
        return (type(x).__name__, np.float64(x).tobytes())
    return (type(x).__name__, x)


def assert_same(a, b):
    assert bits(a) == bits(b)


def assert_same_force_qp(a: F.ForceQP, b: F.ForceQP):
    for name in ("A", "b", "lb", "ub", "H", "g"):
        assert_same(getattr(a.qp, name), getattr(b.qp, name))
    for name in ("B", "f0", "G", "W_des"):
        assert_same(getattr(a, name), getattr(b, name))


def assert_same_gait_lp(a: pl.GaitLP, b: pl.GaitLP):
    assert (a.repaired, a.repair_stage) == (b.repaired, b.repair_stage)
    for name in ("c", "a_eq", "b_eq", "lb", "ub"):
        assert_same(getattr(a.lp, name), getattr(b.lp, name))


def assert_same_quality(a: qm.GraspQuality, b: qm.GraspQuality):
    for name in ("Q", "Q_o", "Q_h", "free"):
        assert_same(getattr(a, name), getattr(b, name))


# ----------------------------------------------------------------------------------------
# the checks: public vs trusted on one argument set
# ----------------------------------------------------------------------------------------
#: How far the compiled force-QP builder may be from the former numpy formulation: its
#: sums run in index order, numpy's matrix products in BLAS order, so A (the G B rows), b,
#: H and g differ by rounding: at most this many ulps of each array's largest entry.
FORCE_QP_ULPS = 8


def assert_close_force_qp(a: F.ForceQP, ref: F.ForceQP):
    """``a`` (the compiled builder) against the former numpy formulation ``ref``: B, f0
    and G equal (the same floating-point operations; only the sign of zeros may differ),
    lb and ub bit for bit, A, b, H, g within :data:`FORCE_QP_ULPS` ulps of their largest
    entry."""
    for name in ("lb", "ub"):
        assert_same(getattr(a.qp, name), getattr(ref.qp, name))
    for name in ("B", "f0", "G"):
        np.testing.assert_array_equal(getattr(a, name), getattr(ref, name))
    assert_same(a.W_des, ref.W_des)
    for name in ("A", "b", "H", "g"):
        x, y = getattr(a.qp, name), getattr(ref.qp, name)
        assert x.shape == y.shape and x.dtype == y.dtype
        tol = FORCE_QP_ULPS * np.finfo(float).eps * np.abs(y).max()
        np.testing.assert_allclose(x, y, rtol=0.0, atol=tol, err_msg=name)


def check_force_qp(args):
    assert_same_force_qp(F.build_force_qp(*args), F.build_force_qp(*args, check=False))
    assert_close_force_qp(F.build_force_qp(*args), _former_force_qp(*args))


def check_select(args):
    ref = _former_select(*args)
    assert_same(qm.select_breaking_finger(*args), ref)
    assert_same(qm.select_breaking_finger(*args, check=False), ref)


def check_grasp_quality(args, kw):
    assert_same_quality(qm.grasp_quality(*args, **kw), qm.grasp_quality(*args, **kw, check=False))


def check_rate(args):
    ref = _former_rate(*args)
    assert_same(qm.quality_rate_coefficients(*args), ref)
    assert_same(qm.quality_rate_coefficients(*args, check=False), ref)


def check_gait_lp(args):
    public = pl.build_gait_lp(*args)
    assert_same_gait_lp(public, pl.build_gait_lp(*args, check=False))
    assert public.repair_stage == _former_repair_stage(*args)


def check_press(args):
    assert_same(pl.velocity_force_torque(*args), pl.velocity_force_torque(*args, check=False))


def check_rotation(args):
    assert_same(F.rotation_error(*args), F.rotation_error(*args, check=False))


def check_desired_wrench(args, integral):
    a, b = F.ImpedanceController(), F.ImpedanceController()
    a._integral[:] = integral
    b._integral[:] = integral
    assert_same(a.desired_wrench(*args), b.desired_wrench(*args, check=False))
    assert_same(a.integral, b.integral)


# ----------------------------------------------------------------------------------------
# former numpy formulations of the kernels now written on Python floats
# ----------------------------------------------------------------------------------------
def _former_force_qp(p, n, p_o, active, W_des, f_prev, mu, alpha, f_min) -> F.ForceQP:
    """eq. (12) as built before the scalar kernels (whole-array numpy)."""
    p, n, p_o, W_des, f_prev = (np.asarray(x, dtype=float) for x in (p, n, p_o, W_des, f_prev))
    active = np.asarray(active, dtype=bool)
    s1, s2, s3 = np.sqrt(np.asarray(alpha, dtype=float))
    nn = n / np.sqrt(np.add.reduce(n * n, axis=1, keepdims=True))
    # tangents on cyclically extended (5, k) copies (rows 1:4 and 2:5 are the cyclic shifts)
    k = nn.shape[0]
    cycle = np.array([0, 1, 2, 0, 1])
    seeds = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    N = nn.T[cycle]
    S = seeds.take((np.abs(nn.T[2]) > 0.9).view(np.uint8), axis=1)
    t1 = np.empty((5, k))
    np.subtract(S[1:4] * N[2:5], S[2:5] * N[1:4], out=t1[:3])
    t1[:3] /= np.sqrt(np.einsum("ji,ji->i", t1[:3], t1[:3]))
    t1[3:] = t1[:2]
    T = np.empty((2, 3, k))
    T[0] = t1[:3]
    np.subtract(N[1:4] * t1[2:5], N[2:5] * t1[1:4], out=T[1])
    U = mu * T
    m = -nn.T
    P = np.empty((2, 2) + m.shape)
    np.add(m, U, out=P[:, 0])
    np.subtract(m, U, out=P[:, 1])
    P /= math.sqrt(1.0 + mu * mu)
    P = P.reshape(4, 3, k)
    P[:, :, ~active] = 0.0
    c, r, kk = np.meshgrid(np.arange(4), np.arange(3), np.arange(k), indexing="ij")
    B = np.zeros(3 * k * 4 * k)
    B[(3 * kk + r) * (4 * k) + 4 * kk + c] = P
    B = B.reshape(3 * k, 4 * k)
    # grasp map
    G = np.zeros((6, 3 * k))
    G[:3].reshape(3, k, 3)[:] = np.eye(3)[:, None, :]
    rc = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))
    idx = np.array([(3 + i) * 3 * k + 3 * j + c_ for j in range(k) for i, c_ in rc])
    comp = np.array([3 * j + i for j in range(k) for i in (2, 1, 2, 0, 1, 0)])
    G.put(idx, (p - p_o).take(comp) * np.tile((-1.0, 1.0, 1.0, -1.0, -1.0, 1.0), k))
    G[:, ~np.repeat(active, 3)] = 0.0
    f0 = (-f_min * nn * active[:, None]).reshape(3 * k)
    GB = G @ B
    A = np.empty((30, 16))
    np.multiply(s1, B, out=A[:12])
    np.multiply(s2, B, out=A[12:24])
    np.multiply(s3, GB, out=A[24:])
    b = np.empty(30)
    b[:12] = -s1 * f0
    b[12:24] = s2 * (f_prev - f0)
    b[24:] = s3 * (W_des - G @ f0)
    ub = np.where(np.repeat(active, 4), np.inf, 0.0)
    return F.ForceQP(qp=BoxQP(A=A, b=b, lb=np.zeros(16), ub=ub), B=B, f0=f0, G=G, W_des=W_des)


def _former_select(q, q_min, q_max, p, w1, w2) -> int:
    r = (q - 0.5 * (q_min + q_max)) / (q_max - q_min)
    fm = -np.sum(r * r, axis=1)
    t = p.T[:, np.ascontiguousarray(qm._OTHERS.T)]
    (ux, uy, uz), (wx, wy, wz) = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    cx, cy, cz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    rq = np.sqrt(cx * cx + cy * cy + cz * cz)
    return int(np.argmax(w1 * rq - w2 * fm))


def _former_rate(p_static, p_free, J, q, lo, hi, thres, w1, w2) -> np.ndarray:
    grad = qm.object_quality_gradient(p_static, p_free)
    rng = hi - lo
    cw = qm.joint_limit_weights(q, lo, hi, thres)
    return w1 * (J.T @ grad) + w2 * cw * (0.5 * (lo + hi) - q) / (rng * rng)


def _former_meets(a, lb, ub) -> bool:
    al, au = a * lb, a * ub
    return bool(np.minimum(al, au).sum() <= 0.0 <= np.maximum(al, au).sum())


def _former_repair_stage(c, a, qdot_prev, qdot_min, qdot_max, sigma) -> int:
    vmin, vmax = np.full(3, float(qdot_min)), np.full(3, float(qdot_max))
    lb, ub = np.maximum(vmin, qdot_prev - sigma), np.minimum(vmax, qdot_prev + sigma)
    if (lb <= ub).all() and _former_meets(a, lb, ub):
        return pl.REPAIR_NONE
    x0 = qdot_prev
    if float(a @ a) > 0.0:
        an = a / float(np.max(np.abs(a)))
        x0 = qdot_prev - an * (float(an @ qdot_prev) / float(an @ an))
    x0 = np.clip(x0, vmin, vmax)
    if _former_meets(a, np.maximum(vmin, x0 - sigma), np.minimum(vmax, x0 + sigma)):
        return pl.REPAIR_RECENTRED
    return pl.REPAIR_VELOCITY_BOX


# ----------------------------------------------------------------------------------------
# seeded random well-formed inputs
# ----------------------------------------------------------------------------------------
def rng(offset: int = 0) -> np.random.Generator:
    return np.random.default_rng(SEED + offset)


def _normals(r: np.random.Generator, i: int) -> np.ndarray:
    n = r.normal(size=(4, 3))
    if i % 4 == 1:
        n[:, 2] *= 10.0  # |n_z| > 0.9: the x seed
    elif i % 4 == 2:
        n = np.round(n)  # exact zeros, both signs
        n[r.integers(4), r.integers(3)] = -0.0
        n[~n.any(axis=1)] = (0.0, -0.0, 1.0)
    return n * r.uniform(0.5, 2.0)  # not unit: normalised defensively


def random_force_qps(n_cases: int = N_RANDOM):
    r = rng(1)
    for i in range(n_cases):
        active = r.random(4) < 0.75
        yield (r.normal(size=(4, 3)) * 0.05, _normals(r, i), r.normal(size=3) * 0.05, active,
               r.normal(size=6) * 3.0, r.normal(size=12), (0.7, 0.3, 1.3)[i % 3],
               ((0.01, 0.01, 1000.0), (1.0, 0.0, 2.0), (0.5, 0.25, 0.125))[i % 3],
               (1.0, 0.0, 0.37)[i % 3])


def random_hands(n_cases: int = N_RANDOM):
    """(q, q_min, q_max, p) with q also beyond the c-weight thresholds and the limits."""
    r = rng(2)
    lo, hi = np.tile(Q_MIN, (4, 1)), np.tile(Q_MAX, (4, 1))
    for i in range(n_cases):
        q = r.uniform(lo - 0.1, hi + 0.1)
        p = r.normal(size=(4, 3)) * 0.05
        if i % 5 == 0:
            p = np.round(p, 2)
        if i % 7 == 0:
            p[2] = p[1]  # tied remaining qualities
        yield q, lo, hi, p


W_PAIRS = ((0.99, 0.01), (0.99, 0.06), (0.5, 3.0))


def test_force_qp_random():
    for args in random_force_qps():
        check_force_qp(args)


def test_select_and_grasp_quality_random():
    for i, (q, lo, hi, p) in enumerate(random_hands()):
        w1, w2 = W_PAIRS[i % 3]
        limits = (lo, hi) if i % 2 else (Q_MIN, Q_MAX)
        check_select((q, *limits, p, w1, w2))
        try:
            check_grasp_quality((q, *limits, p, i % 4), {"w1": w1, "w2": w2})
        except ValueError as exc:  # collinear static contacts: both paths raise
            assert "collinear" in str(exc)
            with pytest.raises(ValueError, match="collinear"):
                qm.grasp_quality(q, *limits, p, i % 4, w1=w1, w2=w2, check=False)


def test_quality_rate_coefficients_random():
    r = rng(3)
    n_log = 0
    for i, (q, lo, hi, p) in enumerate(random_hands()):
        k = i % 4
        ps, pf = p[qm._OTHERS[k]], p[k]
        if not qm.remaining_quality(p, k) > 1e-6:
            continue
        J = r.normal(size=(3, 3)) * 0.05
        for thres in (None, 0.25 * (hi[k] - lo[k]), 0.05 * (hi[k] - lo[k])):
            check_rate((ps, pf, J, q[k], lo[k], hi[k], thres, *W_PAIRS[i % 3]))
            n_log += not (qm.joint_limit_weights(q[k], lo[k], hi[k], thres) == 1.0).all()
    assert n_log > 50  # the log branch of the c weighting is covered


def test_gait_lp_random_all_repair_stages():
    r = rng(4)
    stages = set()
    for i in range(3 * N_RANDOM):
        a = r.normal(size=3)
        if i % 5 == 0:
            a[r.integers(3)] = 0.0
        if i % 17 == 0:
            a[:] = 0.0
        prev = r.normal(size=3) * (0.001, 0.5, 1.5)[i % 3]
        if i % 9 == 0:
            prev[r.integers(3)] = -0.0
        bounds = ((-1.0, 1.0), (0.0, 0.5), (-0.3, 0.0))[i % 3] if i % 4 else (-1.0, 1.0)
        args = (r.normal(size=3), a, prev, *bounds, (0.002, 0.0, 0.05)[i % 3])
        check_gait_lp(args)
        stages.add(pl.build_gait_lp(*args).repair_stage)
    assert stages == {pl.REPAIR_NONE, pl.REPAIR_RECENTRED, pl.REPAIR_VELOCITY_BOX}


def test_velocity_force_torque_random():
    r = rng(5)
    for _ in range(N_RANDOM):
        check_press((r.normal(size=3), r.normal(size=3), r.normal(size=(3, 3)), r.normal(size=3),
                     0.3, np.float64(r.uniform(0.0, 1.0)), np.diag(r.uniform(0.05, 0.2, 3)),
                     np.diag(r.uniform(0.5, 2.0, 3))))


def test_rotation_error_random_and_near_pi():
    r = rng(6)
    for i in range(N_RANDOM):
        R = ctl.quat_to_matrix(*r.normal(size=4))
        R_des = R if i % 10 == 0 else ctl.quat_to_matrix(*r.normal(size=4))
        check_rotation((R, R_des))
        check_rotation((ctl.rot_z(np.pi - 1e-3 * r.random()) @ R_des, R_des))  # c < −0.5 branch


def test_impedance_random_sequence_keeps_the_same_integral():
    r = rng(7)
    public, trusted = F.ImpedanceController(integral_limit=np.full(6, 0.05)), \
        F.ImpedanceController(integral_limit=np.full(6, 0.05))
    for _ in range(N_RANDOM):  # long enough for the clamp to act
        args = (0.3 + r.normal(size=6) * 0.1, r.normal(size=6), 0.002, 0.5, r.normal(size=3))
        assert_same(public.desired_wrench(*args), trusted.desired_wrench(*args, check=False))
        assert_same(public.integral, trusted.integral)
    assert (np.abs(public.integral) == 0.05).any()


def test_kinematics_trusted():
    model = HandModel(armature=ARMATURE)
    for q in rng(8).uniform(model.q_min, model.q_max, size=(20, 12)):
        a, b = model.kinematics(q), model.kinematics(q, check=False)
        for name in ("q", "tip_positions", "tip_rotations", "tip_jacobians",
                     "tip_angular_jacobians", "gravity"):
            assert_same(getattr(a, name), getattr(b, name))


# ----------------------------------------------------------------------------------------
# inputs recorded from a short closed-loop run
# ----------------------------------------------------------------------------------------
RECORDED = {
    "quality": ("select_breaking_finger", "grasp_quality", "quality_rate_coefficients"),
    "planner": ("build_gait_lp", "velocity_force_torque"),
    "forces": ("build_force_qp",),  # rotation_error: inside the tracking kernel (test_jit)
}


class _Recorder:
    """Stands in for a math module in :mod:`stack.controller`: forwards everything and
    records (a deep copy of) the arguments of the per-tick calls, ``check`` dropped."""

    def __init__(self, module, names, calls):
        self._module = module
        for name in names:
            setattr(self, name, self._wrap(getattr(module, name), calls.setdefault(name, [])))

    @staticmethod
    def _wrap(fn, log):
        def call(*args, **kwargs):
            kwargs.pop("check", None)
            log.append(copy.deepcopy((args, kwargs)))
            return fn(*args, **kwargs)
        return call

    def __getattr__(self, name):
        return getattr(self._module, name)


@pytest.fixture(scope="module")
def recorded():
    calls: dict[str, list] = {}

    def prepare(ctrl):
        kinematics, desired = ctrl.model.kinematics, ctrl.impedance.desired_wrench

        def kin(q, **kw):
            calls.setdefault("kinematics", []).append(np.array(q))
            return kinematics(q, **kw)

        def wrench(*args, **kw):
            kw.pop("check", None)
            calls.setdefault("desired_wrench", []).append(
                (copy.deepcopy(args), ctrl.impedance.integral))
            return desired(*args, **kw)

        ctrl.model.kinematics = kin
        ctrl.impedance.desired_wrench = wrench

    with pytest.MonkeyPatch.context() as mp:
        for module_name, names in RECORDED.items():
            mp.setattr(ctl, module_name, _Recorder(getattr(ctl, module_name), names, calls))
        result = run_experiment(ExperimentSpec(duration=RECORD_DURATION), prepare=prepare)
    assert result.summary["gait_count"] >= 1
    return calls


def test_recorded_run_has_every_call(recorded):
    for names in RECORDED.values():
        for name in names:
            assert len(recorded[name]) > 0, name
    assert len(recorded["build_gait_lp"]) >= 20  # a gait
    assert len(recorded["build_force_qp"]) >= 1000


def test_recorded_force_qps(recorded):
    for args, kw in recorded["build_force_qp"]:
        assert not kw
        check_force_qp(args)


def test_recorded_quality(recorded):
    for args, kw in recorded["select_breaking_finger"]:
        assert not kw
        check_select(args)
    for args, kw in recorded["grasp_quality"]:
        check_grasp_quality(args, kw)
    for args, kw in recorded["quality_rate_coefficients"]:
        assert not kw
        check_rate(args)


def test_recorded_planner(recorded):
    for args, kw in recorded["build_gait_lp"]:
        assert not kw
        check_gait_lp(args)
    for args, kw in recorded["velocity_force_torque"]:
        assert not kw
        check_press(args)


def test_recorded_rotation_impedance_kinematics(recorded):
    for args, integral in recorded["desired_wrench"]:
        check_desired_wrench(args, integral)
    model = HandModel(armature=ARMATURE)
    for q in recorded["kinematics"][::50]:
        assert_same(model.kinematics(q).tip_jacobians, model.kinematics(q, check=False).tip_jacobians)


# ----------------------------------------------------------------------------------------
# the public functions still reject bad input (same messages, same order of checks)
# ----------------------------------------------------------------------------------------
_R = np.random.default_rng(SEED)
P4 = _R.normal(size=(4, 3)) * 0.05
N4 = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
ZERO_N = N4.copy()
ZERO_N[2] = 0.0
ACTIVE = np.array([True, True, False, True])
QP_ARGS = (P4, N4, np.zeros(3), ACTIVE, np.array([0, 0, 5.0, 0, 0, 0]), np.zeros(12), 0.7,
           (0.01, 0.01, 1000.0), 1.0)
Q4, LO4, HI4 = np.full((4, 3), 0.2), np.tile(Q_MIN, (4, 1)), np.tile(Q_MAX, (4, 1))
J3 = _R.normal(size=(3, 3))
RATE_ARGS = (P4[1:], P4[0], J3, Q4[0], Q_MIN, Q_MAX, None, 0.99, 0.01)
LP_ARGS = (np.ones(3), np.ones(3), np.zeros(3), -1.0, 1.0, 0.002)
PRESS_ARGS = (np.zeros(3), np.zeros(3), J3, N4[0], 0.3, 0.1, 0.1 * np.eye(3), np.eye(3))


def _with(args, i, value):
    out = list(args)
    out[i] = value
    return tuple(out)


BAD_INPUTS = [
    # build_force_qp: each argument, in the order of the checks
    (F.build_force_qp, _with(QP_ARGS, 0, np.zeros((3, 3))), r"^p must have shape \(4, 3\), got \(3, 3\)$"),
    (F.build_force_qp, _with(QP_ARGS, 0, np.full((4, 3), np.nan)), r"^p has non-finite entries$"),
    (F.build_force_qp, _with(QP_ARGS, 1, [[1, 0, 0]]), r"^n must have shape \(4, 3\), got \(1, 3\)$"),
    (F.build_force_qp, _with(QP_ARGS, 1, ZERO_N), r"^n has \(near-\)zero rows; normals must be unit vectors$"),
    (F.build_force_qp, _with(_with(QP_ARGS, 1, ZERO_N), 2, np.full(3, np.nan)),
     r"^n has \(near-\)zero rows"),  # normals are checked before p_o
    (F.build_force_qp, _with(QP_ARGS, 2, np.zeros(2)), r"^p_o must have shape \(3,\), got \(2,\)$"),
    (F.build_force_qp, _with(QP_ARGS, 3, np.array([0, 2, 1, 1])), r"^active must be boolean \(or 0/1\)"),
    (F.build_force_qp, _with(QP_ARGS, 4, np.full(6, np.inf)), r"^W_des has non-finite entries$"),
    (F.build_force_qp, _with(QP_ARGS, 5, np.zeros(11)), r"^f_prev must have shape \(12,\), got \(11,\)$"),
    (F.build_force_qp, _with(QP_ARGS, 6, 0.0), r"^mu must be > 0, got 0.0$"),
    (F.build_force_qp, _with(QP_ARGS, 7, (0.0, 0.0, 0.0)), r"^alpha must be 3 finite weights >= 0"),
    (F.build_force_qp, _with(QP_ARGS, 8, -1.0), r"^f_min must be >= 0, got -1.0$"),
    (F.rotation_error, (np.eye(3), np.zeros((2, 3))), r"^R_des must have shape \(3, 3\), got \(2, 3\)$"),
    (F.rotation_error, (np.full((3, 3), np.nan), np.eye(3)), r"^R has non-finite entries$"),
    (F.ImpedanceController().desired_wrench, (np.zeros(6), np.zeros(6), -0.1, 0.5, np.zeros(3)),
     r"^dt must be >= 0, got -0.1$"),
    (F.ImpedanceController().desired_wrench, (np.zeros(6), np.zeros(5), 0.002, 0.5, np.zeros(3)),
     r"^e_dot must have shape \(6,\), got \(5,\)$"),
    (F.ImpedanceController().desired_wrench, (np.zeros(6), np.zeros(6), 0.002, np.nan, np.zeros(3)),
     r"^mass_estimate must be finite, got nan$"),
    # quality
    (qm.select_breaking_finger, (Q4, LO4, HI4, np.zeros((3, 3))), r"^p must have shape \(4, 3\), got \(3, 3\)$"),
    (qm.select_breaking_finger, (Q4, HI4, LO4, P4), r"^joint limits need q_max > q_min"),
    (qm.select_breaking_finger, (np.full((4, 3), np.nan), LO4, HI4, P4), r"^q must be finite"),
    (qm.select_breaking_finger, (Q4, LO4, HI4, P4, 0.99, 0.0), r"^weights must be finite and > 0"),
    (qm.select_breaking_finger, (Q4, LO4, HI4, P4, 0.99, 0.01, 4), r"^current must be in 0..3, got 4$"),
    (qm.grasp_quality, (Q4, LO4, HI4, P4, 1.0), r"^free must be an integer finger index, got 1.0$"),
    (qm.grasp_quality, (Q4, LO4, HI4, np.zeros((4, 3)), 1), r"collinear or coincident"),
    (qm.grasp_quality, (np.zeros(3), LO4, HI4, np.zeros((4, 3)), 1),
     r"collinear or coincident"),  # the geometry before q
    (qm.grasp_quality, (np.zeros(3), LO4, HI4, P4, 1), r"^q must have shape \(4, 3\), got \(3,\)$"),
    (qm.quality_rate_coefficients, _with(RATE_ARGS, 2, np.zeros((3, 2))),
     r"^J_free must have shape \(3, 3\), got \(3, 2\)$"),
    (qm.quality_rate_coefficients, _with(RATE_ARGS, 0, np.zeros((3, 3))), r"collinear or coincident"),
    (qm.quality_rate_coefficients, _with(_with(RATE_ARGS, 0, np.zeros((3, 3))), 6, -1.0),
     r"collinear or coincident"),  # the geometry before q_thres
    (qm.quality_rate_coefficients, _with(RATE_ARGS, 6, 10.0), r"^q_thres must satisfy 0 <= q_thres"),
    (qm.quality_rate_coefficients, _with(RATE_ARGS, 1, np.full(3, np.inf)), r"^p_free must be finite"),
    # planner
    (pl.build_gait_lp, _with(LP_ARGS, 0, np.zeros(2)), r"^c must have shape \(3,\), got \(2,\)$"),
    (pl.build_gait_lp, _with(LP_ARGS, 2, np.full(3, np.nan)), r"^qdot_prev must be finite"),
    (pl.build_gait_lp, _with(LP_ARGS, 3, 0.5), r"^velocity bounds must satisfy qdot_min <= 0 <= qdot_max"),
    (pl.build_gait_lp, _with(LP_ARGS, 5, -1.0), r"^sigma must be >= 0, got -1.0$"),
    (pl.velocity_force_torque, _with(PRESS_ARGS, 3, np.zeros(3)), r"^n must be a non-zero surface normal$"),
    (pl.velocity_force_torque, _with(PRESS_ARGS, 2, np.full((3, 3), np.nan)), r"^J must be finite"),
    (pl.velocity_force_torque, _with(PRESS_ARGS, 5, None), r"^f_act must be finite, got nan$"),
]


@pytest.mark.parametrize("fn, args, message", BAD_INPUTS)
def test_public_functions_reject_bad_input(fn, args, message):
    with pytest.raises(ValueError, match=message):
        fn(*args)


def test_model_rejects_bad_q():
    model = HandModel(armature=ARMATURE)
    with pytest.raises(ValueError, match=r"^q must be 12 finite joint angles"):
        model.kinematics(np.full(12, np.nan))


@pytest.mark.parametrize("fn, args, message", [
    (F.build_force_qp, _with(QP_ARGS, 1, ZERO_N), r"^n has \(near-\)zero rows"),
    (qm.grasp_quality, (Q4, LO4, HI4, np.zeros((4, 3)), 1), r"collinear or coincident"),
    (qm.quality_rate_coefficients, _with(RATE_ARGS, 0, np.zeros((3, 3))), r"collinear or coincident"),
    (pl.velocity_force_torque, _with(PRESS_ARGS, 3, np.zeros(3)), r"^n must be a non-zero surface normal$"),
])
def test_trusted_calls_still_raise_on_degenerate_geometry(fn, args, message):
    with pytest.raises(ValueError, match=message):
        fn(*args, check=False)
