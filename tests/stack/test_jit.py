"""The compiled kernels of the per-tick path (:mod:`stack.jit`).

- every kernel is compiled for its one signature when its module is imported, and a
  call with the per-tick types compiles nothing more (no JIT pause on a tick);
- the contact-estimate and tracking kernels equal the former numpy formulation (seeded
  random fingers: touching, lifted, never touched; object poses and desired motions
  with errors up to π) up to the order of 3-term sums;
- the grasp-quality kernels (eq. 1-3) equal the Python-float / numpy code of the public
  :func:`~stack.quality.object_quality` and :func:`~stack.quality.hand_manipulability`
  bit for bit (the breaking-finger selection and the rate coefficients of eq. 7 are
  pinned in ``test_trusted_paths``);
- the fingertip kernel gives Pinocchio's own LOCAL_WORLD_ALIGNED frame Jacobians,
  placements and gravity bit for bit;
- the public force-QP builder takes any array layout (Fortran order, read-only,
  lists) with the same result; the trusted call refuses non-contiguous arrays with a
  ``TypeError`` rather than computing on them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stack import controller as ctl
from stack import forces as F
from stack import planner as pl
from stack import jit
from stack import model as model_mod
from stack import quality as qm
from stack.solvers import base as sb
from stack.solvers import proxsuite_backend as pb

KERNELS = (F._force_qp_kernel, F._rotation_error_kernel, ctl._contact_kernel, ctl._tracking_kernel,
           qm._grasp_quality_kernel, qm._object_quality_kernel, qm._hand_manipulability_kernel,
           qm._select_kernel, qm._rate_kernel, model_mod._tip_kernel, pl._velocity_force_kernel,
           F._impedance_kernel, pl._gait_lp_kernel, pl._meets_plane_kernel,
           pb._box_complementarity_kernel, pb._clip_box_kernel, sb._usable_lp, sb._usable_qp,
           sb._all_finite, qm._plane_kernel)
SEED = 20261218
#: Tolerance of kernel vs numpy: ulps of the largest entry (sum order of 3 terms).
ULPS = 4


def test_settings_are_what_the_module_doc_says():
    assert jit.SETTINGS == {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: k.__name__)
def test_kernels_compiled_once_at_import(kernel):
    assert len(kernel.signatures) == 1


def test_a_closed_loop_tick_compiles_nothing_more():
    """A second of the default task (approach, grasp, then force QPs every tick) adds no
    signature: the controller calls every kernel with the types it was compiled for."""
    from stack.controller import Mode
    from stack.experiment import ExperimentSpec, run_experiment

    result = run_experiment(ExperimentSpec(duration=1.0))
    assert (np.asarray(result.series["mode"]) == Mode.HOLD).any()  # the QP ran
    for kernel in KERNELS:
        assert len(kernel.signatures) == 1, kernel.__name__


def _former_contacts(tip_rot, location, flags, force, threshold, last, tip_pos, obj_pos, r, Jv, Jw):
    """The contact estimate as computed before the kernel (whole-array numpy)."""
    in_contact = flags & (force > threshold)
    u = np.matmul(tip_rot, location[:, :, None])
    uu = np.matmul(u.transpose(0, 2, 1), u)[:, :, 0]
    np.copyto(last, -(u[:, :, 0] / np.sqrt(np.where(in_contact[:, None], uu, 1.0))),
              where=in_contact[:, None])
    for k in range(4):
        if not in_contact[k] and np.isnan(last[k, 0]):
            d = tip_pos[k] - obj_pos
            d[2] = 0.0
            last[k] = d / max(np.linalg.norm(d), 1e-9)
    normals = last.copy()
    points = tip_pos - r * normals
    rr = points - tip_pos
    S = np.zeros((4, 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 0] = -rr[:, 2], rr[:, 1], rr[:, 2]
    S[:, 1, 2], S[:, 2, 0], S[:, 2, 1] = -rr[:, 0], -rr[:, 1], rr[:, 0]
    return points, normals, Jv - S @ Jw, in_contact


def _random_rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _assert_close(a, b):
    tol = ULPS * np.finfo(float).eps * max(np.abs(b).max(), 1e-300)
    np.testing.assert_allclose(a, b, rtol=0.0, atol=tol)


def test_contact_kernel_equals_the_numpy_formulation():
    rng = np.random.default_rng(SEED)
    for _ in range(300):
        tip_rot = np.array([_random_rotation(rng) for _ in range(4)])
        loc = rng.normal(size=(4, 3))
        loc /= np.linalg.norm(loc, axis=1, keepdims=True)
        flags = rng.random(4) < 0.7
        force = rng.uniform(0.0, 2.0, 4)
        last = rng.normal(size=(4, 3))
        last[rng.random(4) < 0.3] = np.nan  # never touched
        tip_pos = rng.normal(scale=0.05, size=(4, 3))
        obj_pos = rng.normal(scale=0.01, size=3)
        Jv, Jw = rng.normal(scale=0.05, size=(4, 3, 3)), rng.normal(size=(4, 3, 3))
        args = (tip_rot, loc, flags, force, 0.1)
        rest = (tip_pos, obj_pos, 0.012, Jv, Jw)
        last_k, last_r = last.copy(), last.copy()
        got = ctl._contact_kernel(*args, last_k, *rest)
        ref = _former_contacts(*args, last_r, *rest)
        np.testing.assert_array_equal(got[3], ref[3])
        for a, b in zip(got[:3], ref[:3]):
            _assert_close(a, b)
        _assert_close(last_k, last_r)  # the last normals are updated in place alike
        assert np.isfinite(last_k).all()
        assert not got[4].any()  # unit locations: no tactile fault


def test_contact_jacobian_is_the_derivative_of_the_contact_point_on_the_hand():
    """With the hand model's kinematics, the contact kernel's Jacobian (what eq. 6-9 and
    eq. 12 use) is HandKinematics.point_jacobian at its contact point, and the derivative
    of that point carried by the fingertip (tip − r n, n from the tactile location in the
    tip frame) by central finite differences."""
    from stack.model import HandModel

    model = HandModel()
    rng = np.random.default_rng(SEED + 1)
    r, h = 0.012, 1e-6  # tip radius [m], FD step [rad]
    for _ in range(30):
        q = rng.uniform(model.q_min, model.q_max)
        loc = rng.normal(size=(4, 3))
        loc /= np.linalg.norm(loc, axis=1, keepdims=True)

        def contact(qq):
            kin = model.kinematics(qq)
            return kin, ctl._contact_kernel(kin.tip_rotations, loc, np.ones(4, bool), np.ones(4), 0.1,
                                            np.full((4, 3), np.nan), kin.tip_positions, np.zeros(3), r,
                                            kin.tip_jacobians, kin.tip_angular_jacobians)

        kin, (points, _, jac, in_contact, _) = contact(q)
        assert in_contact.all()
        for k in range(4):
            _assert_close(jac[k], kin.point_jacobian(k, points[k]))
            for j in range(3):
                dq = np.zeros(12)
                dq[3 * k + j] = h
                pp, pm = contact(q + dq)[1][0][k], contact(q - dq)[1][0][k]
                np.testing.assert_allclose((pp - pm) / (2 * h), jac[k][:, j], rtol=0, atol=1e-8)


def test_a_zero_tactile_location_keeps_the_last_normal():
    """A finger flagged in contact with a zero location (no direction) keeps its last
    normal, or the horizontal guess if it has none yet, and is reported; the others are
    as without it."""
    rng = np.random.default_rng(SEED)
    tip_rot = np.array([_random_rotation(rng) for _ in range(4)])
    loc = rng.normal(size=(4, 3))
    loc /= np.linalg.norm(loc, axis=1, keepdims=True)
    flags, force = np.ones(4, bool), np.full(4, 1.0)
    last = rng.normal(size=(4, 3))
    last /= np.linalg.norm(last, axis=1, keepdims=True)
    last[2] = np.nan  # finger 2 never touched
    tip_pos = rng.normal(scale=0.05, size=(4, 3))
    rest = (tip_pos, np.zeros(3), 0.012, rng.normal(size=(4, 3, 3)), rng.normal(size=(4, 3, 3)))
    good_last = last.copy()
    good = ctl._contact_kernel(tip_rot, loc, flags, force, 0.1, good_last, *rest)
    loc[[1, 2]] = 0.0
    bad_last = last.copy()
    points, normals, jac, in_contact, bad = ctl._contact_kernel(tip_rot, loc, flags, force, 0.1, bad_last, *rest)
    np.testing.assert_array_equal(bad, [False, True, True, False])
    np.testing.assert_array_equal(in_contact, [True] * 4)  # the force reading stands
    np.testing.assert_array_equal(normals[1], last[1])
    horizontal = tip_pos[2, :2] / np.linalg.norm(tip_pos[2, :2])
    np.testing.assert_allclose(normals[2], [*horizontal, 0.0], rtol=0, atol=1e-15)
    for k in (0, 3):
        np.testing.assert_array_equal(normals[k], good[1][k])
        np.testing.assert_array_equal(points[k], good[0][k])
    assert np.isfinite(points).all() and np.isfinite(jac).all() and np.isfinite(bad_last).all()


def _force_qp_args():
    rng = np.random.default_rng(SEED + 1)
    p = rng.normal(scale=0.04, size=(4, 3))
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    return dict(p=p, n=n, p_o=np.zeros(3), active=np.array([True, True, False, True]),
                W_des=np.array([0.1, -0.2, 5.0, 0.01, 0.0, -0.02]), f_prev=rng.normal(size=12),
                mu=0.8, alpha=F.PAPER_ALPHA, f_min=0.5)


def _same_qp(a: F.ForceQP, b: F.ForceQP):
    for name in ("A", "b", "lb", "ub", "H", "g"):
        np.testing.assert_array_equal(getattr(a.qp, name), getattr(b.qp, name))
    for name in ("B", "f0", "G"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.parametrize("layout", ["fortran", "readonly", "list", "strided"])
def test_public_force_qp_takes_any_layout(layout):
    args = _force_qp_args()
    ref = F.build_force_qp(**args)
    other = {}
    for name in ("p", "n", "p_o", "W_des", "f_prev", "active"):
        x = args[name]
        if layout == "fortran":
            x = np.asfortranarray(x)
        elif layout == "readonly":
            x = x.copy()
            x.setflags(write=False)
        elif layout == "list":
            x = x.tolist()
        else:  # every other entry of a twice as long array
            y = np.repeat(x, 2, axis=0)
            x = y[::2]
        other[name] = x
    _same_qp(F.build_force_qp(**{**args, **other}), ref)


def test_trusted_force_qp_refuses_non_contiguous_arrays():
    args = _force_qp_args()
    args["n"] = np.asfortranarray(args["n"])
    with pytest.raises(TypeError, match="No matching definition"):
        F.build_force_qp(**args, check=False)


def _former_rotation_error(R, R_des):
    """The SO(3) log as computed before the kernel (numpy; the doc of rotation_error)."""
    E = R @ R_des.T
    v = 0.5 * np.array((E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]))
    c = min(1.0, max(-1.0, 0.5 * (np.trace(E) - 1.0)))
    s = float(np.sqrt(v @ v))
    theta = float(np.arctan2(s, c))
    if c >= -0.5:
        return v * (theta / s) if s > 0.0 else np.zeros(3)
    uu = (0.5 * (E + E.T) - c * np.eye(3)) / (1.0 - c)
    i = int(np.argmax(np.diag(uu)))
    u = uu[:, i] / np.sqrt(uu[i, i])
    u /= np.linalg.norm(u)
    return theta * (-u if u @ v < 0.0 else u)


def test_rotation_error_kernel_equals_the_numpy_formulation():
    rng = np.random.default_rng(SEED + 2)
    for i in range(400):
        R_des = _random_rotation(rng)
        axis = rng.normal(size=3)
        angle = rng.uniform(0.0, np.pi) if i % 2 else np.pi - rng.uniform(0.0, 1e-3)
        R = ctl.quat_to_matrix(np.cos(angle / 2), *(np.sin(angle / 2) * axis / np.linalg.norm(axis))) @ R_des
        got, ref = F.rotation_error(R, R_des, check=False), _former_rotation_error(R, R_des)
        np.testing.assert_allclose(got, ref, rtol=0.0, atol=16 * np.finfo(float).eps)


def test_tracking_kernel_equals_the_numpy_formulation():
    rng = np.random.default_rng(SEED + 3)
    for i in range(300):
        v = rng.normal(size=53)
        v[40:43] *= 0.05
        in_contact = rng.random(4) < 0.6
        tip_pos = v[40:43] + rng.normal(scale=0.05, size=(4, 3))
        normals = rng.normal(size=(4, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        state = [np.full((4, 3), np.nan) if i % 3 == 0 else rng.normal(size=(4, 3)) for _ in range(3)]
        off = np.where(rng.random(4) < 0.5, np.nan, rng.uniform(0.0, 1.0, 4))
        t, after = 1.0 + rng.random(), 0.3
        des = (rng.normal(size=3), _random_rotation(rng), rng.normal(size=3), rng.normal(size=3))
        mine = [x.copy() for x in state] + [off.copy()]
        R, e, e_dot, far, ok = ctl._tracking_kernel(v, tip_pos, normals, v[:12], in_contact, t, after,
                                                    *mine, *des)
        assert ok
        R_ref = ctl.quat_to_matrix(*v[43:47])
        _assert_close(R, R_ref)
        ref = [x.copy() for x in state] + [off.copy()]
        touch = in_contact[:, None]
        np.copyto(ref[0], (tip_pos - v[40:43]) @ R_ref, where=touch)
        np.copyto(ref[1], normals @ R_ref, where=touch)
        np.copyto(ref[2], v[:12].reshape(4, 3), where=touch)
        ref[3][in_contact] = np.nan
        ref[3][~in_contact & np.isnan(ref[3])] = t
        for a, b in zip(mine, ref):
            np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
            _assert_close(np.nan_to_num(a), np.nan_to_num(b))
        np.testing.assert_array_equal(far, t - ref[3] >= after - 1e-9)
        e_ref = np.concatenate([v[40:43] - des[0], _former_rotation_error(R_ref, des[1])])
        np.testing.assert_allclose(e, e_ref, rtol=0.0, atol=64 * np.finfo(float).eps)
        np.testing.assert_array_equal(e_dot, np.concatenate([v[47:50] - des[2], v[50:53] - des[3]]))


def test_tracking_kernel_reports_a_zero_quaternion():
    v = np.zeros(53)
    out = ctl._tracking_kernel(v, np.zeros((4, 3)), np.ones((4, 3)), v[:12], np.ones(4, bool), 0.0, 0.3,
                               np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4),
                               np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3))
    assert not out[-1]


def test_grasp_quality_kernel_is_the_python_code_bit_for_bit():
    rng = np.random.default_rng(SEED + 4)
    lo, hi = np.array([-0.17, -0.79, -0.17]), np.array([2.36, 0.79, 2.97])
    lo4, hi4 = np.tile(lo, (4, 1)), np.tile(hi, (4, 1))
    for i in range(500):
        q = rng.uniform(lo - 0.2, hi + 0.2, size=(4, 3))
        p = rng.normal(scale=0.04, size=(4, 3))
        free = i % 4
        g = qm.grasp_quality(q, lo4, hi4, p, free, w1=0.99, w2=0.01, check=False)
        others = [p[k].tolist() for k in range(4) if k != free]
        assert np.float64(g.Q_o).tobytes() == np.float64(qm._object_quality(others, p[free].tolist())).tobytes()
        assert np.float64(g.Q_h).tobytes() == np.float64(qm._hand_manipulability(q, lo, hi)).tobytes()
        assert g.Q == 0.99 * g.Q_o + 0.01 * g.Q_h
        assert g == qm.grasp_quality(q, lo, hi, p, free, w1=0.99, w2=0.01)  # (3,) limits, public


def test_grasp_quality_collinear_message():
    p = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.03, 0.0]])
    q = np.zeros((4, 3))
    for check in (True, False):
        with pytest.raises(ValueError, match=r"collinear or coincident \(2·area = 0.000e\+00 m², longest edge² = 4.000e-04 m²\)"):
            qm.grasp_quality(q, -np.ones((4, 3)), np.ones((4, 3)), p, 3, check=check)


def test_tip_kernel_is_pinocchio_bit_for_bit():
    import pinocchio as pin

    hm = model_mod.HandModel()
    rng = np.random.default_rng(SEED + 5)
    for _ in range(100):
        q = rng.uniform(hm.q_min, hm.q_max)
        kin = hm.kinematics(q)
        qp = hm.to_pinocchio(q)
        pin.computeJointJacobians(hm.model, hm.data, qp)
        pin.updateFramePlacements(hm.model, hm.data)
        for k, fid in enumerate(hm.tip_frames):
            J = pin.getFrameJacobian(hm.model, hm.data, fid, pin.LOCAL_WORLD_ALIGNED)
            cols = hm.pin_index[3 * k:3 * k + 3]
            np.testing.assert_array_equal(kin.tip_jacobians[k], J[:3, cols])
            np.testing.assert_array_equal(kin.tip_angular_jacobians[k], J[3:, cols])
            np.testing.assert_array_equal(kin.tip_positions[k], hm.data.oMf[fid].translation)
            np.testing.assert_array_equal(kin.tip_rotations[k], hm.data.oMf[fid].rotation)
        np.testing.assert_array_equal(kin.gravity, pin.computeGeneralizedGravity(hm.model, hm.data, qp)[hm.pin_index])


def test_observation_vector_layout():
    """The offsets the kernels read are where _observation_vector puts each field."""
    from stack.messages import Observation, Tactile

    rng = np.random.default_rng(SEED + 6)
    obs = Observation(tick=1, t=0.5, q=rng.normal(size=12), qdot=rng.normal(size=12), tau=np.zeros(12),
                      tactile=Tactile(in_contact=np.ones(4, bool), normal_force=rng.random(4),
                                      location=rng.normal(size=(4, 3))),
                      object_pos=rng.normal(size=3), object_quat=rng.normal(size=4),
                      object_linvel=rng.normal(size=3), object_angvel=rng.normal(size=3))
    v = ctl._observation_vector(obs)
    assert v.shape == (53,) and v.dtype == np.float64 and v.flags.c_contiguous and v.flags.writeable
    np.testing.assert_array_equal(v[:12], obs.q)
    np.testing.assert_array_equal(v[12:24], obs.qdot)
    np.testing.assert_array_equal(v[ctl._OBS_SLICES["force"]], obs.tactile.normal_force)
    np.testing.assert_array_equal(v[ctl._OBS_SLICES["location"]].reshape(4, 3), obs.tactile.location)
    np.testing.assert_array_equal(v[ctl._OBS_SLICES["object_pos"]], obs.object_pos)
    np.testing.assert_array_equal(v[ctl._OBS_QUAT:ctl._OBS_QUAT + 4], obs.object_quat)
    np.testing.assert_array_equal(v[ctl._OBS_LINVEL:ctl._OBS_LINVEL + 3], obs.object_linvel)
    np.testing.assert_array_equal(v[ctl._OBS_ANGVEL:ctl._OBS_ANGVEL + 3], obs.object_angvel)
    bad = dataclasses.replace(obs, object_linvel=np.array([0.0, np.nan, 0.0]))
    assert ctl._observation_vector(bad) is None


def test_velocity_force_kernel_equals_the_numpy_formulation():
    rng = np.random.default_rng(SEED + 7)
    for _ in range(300):
        qd, qa, n = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        J, Kv, Kf = rng.normal(size=(3, 3)), np.diag(rng.random(3)), rng.normal(size=(3, 3))
        fd, fa = rng.random(), rng.random()
        ref = Kv @ (qd - qa) + Kf @ (J.T @ (-(n / np.linalg.norm(n)) * (fd - fa)))
        for got in (pl.velocity_force_torque(qd, qa, J, n, fd, fa, Kv, Kf),
                    pl.velocity_force_torque(qd, qa, J.T.copy().T, n, fd, fa, Kv, Kf, check=False)):
            np.testing.assert_allclose(got, ref, rtol=0.0, atol=ULPS * np.finfo(float).eps * np.abs(ref).max() * 4)
    with pytest.raises(ValueError, match="non-zero surface normal"):
        pl.velocity_force_torque(qd, qa, J, np.zeros(3), fd, fa, Kv, Kf, check=False)


def test_impedance_kernel_is_the_numpy_expression_bit_for_bit():
    """Eq. (11) with the integral clamp: the same elementwise operations as before."""
    rng = np.random.default_rng(SEED + 8)
    gains = F.ImpedanceGains(K=rng.random(6) * 50, B=rng.random(6) * 5, I=rng.random(6) * 50)
    lim = np.where(rng.random(6) < 0.5, np.inf, rng.random(6) * 0.01)
    ctl_k = F.ImpedanceController(gains, integral_limit=lim)
    integral = np.zeros(6)
    for _ in range(500):
        e, e_dot, dt = rng.normal(size=6) * 0.01, rng.normal(size=6) * 0.1, 0.002
        got = ctl_k.wrench(e, e_dot, dt, check=False)
        integral += e * dt
        np.minimum(np.maximum(integral, -lim, out=integral), lim, out=integral)
        ref = gains.B * e_dot + gains.K * e + gains.I * integral
        assert got.tobytes() == ref.tobytes()
        assert ctl_k.integral.tobytes() == integral.tobytes()


def test_proxsuite_box_kernels_equal_the_numpy_formulation():
    rng = np.random.default_rng(SEED + 9)
    for _ in range(300):
        n = int(rng.integers(1, 20))
        x, z = rng.normal(size=n), rng.normal(size=n) * (rng.random(n) < 0.5)
        lb = x - rng.random(n) * (rng.random(n) < 0.7)
        ub = np.where(rng.random(n) < 0.3, np.inf, x + rng.random(n))
        up = np.maximum(z, 0.0) * np.minimum(ub - x, 1.0)
        lo = np.maximum(-z, 0.0) * np.minimum(x - lb, 1.0)
        assert pb._box_complementarity(x, z, lb, ub) == max(up.max(initial=0.0), lo.max(initial=0.0))
        lo_b, hi_b = pb._clip_box_kernel(lb, ub, 1e20)
        np.testing.assert_array_equal(lo_b, np.maximum(lb, -1e20))
        np.testing.assert_array_equal(hi_b, np.minimum(ub, 1e20))
