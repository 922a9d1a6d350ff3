"""Pinocchio hand model against MuJoCo (same URDF) and against finite differences."""

import mujoco
import numpy as np
import pytest

from stack.model import JOINT_NAMES, HandModel, skew
from stack.plant import ARMATURE, Plant

N_CONFIGS = 100
AGREE_TOL = 1e-9  # Pinocchio vs MuJoCo [m], [m/rad], [N·m]
FD_STEP = 1e-6  # [rad]
FD_TOL = 1e-8  # central differences, O(h²) ≈ 1e-12 plus rounding ≈ 1e-10


@pytest.fixture(scope="module")
def model():
    return HandModel(armature=ARMATURE)


@pytest.fixture(scope="module")
def plant():
    return Plant()


def random_configs(model, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(model.q_min, model.q_max, size=(n, 12))


def test_limits_from_urdf(model):
    deg = np.degrees
    for k in range(4):
        np.testing.assert_allclose(deg(model.q_min[3 * k : 3 * k + 3]), [-10, -45, -10])
        np.testing.assert_allclose(deg(model.q_max[3 * k : 3 * k + 3]), [135, 45, 170])
    np.testing.assert_allclose(model.qdot_max, 1.0)


def test_joint_mapping_is_by_name(model, plant):
    # Pinocchio's chain order (j2, j1, j3) differs from the hand order (j1, j2, j3).
    assert list(model.pin_index[:3]) == [1, 0, 2]
    for i, name in enumerate(JOINT_NAMES):
        assert plant.model.joint(name).qposadr[0] == plant.qpos_adr[i]


def test_pinocchio_matches_mujoco(model, plant):
    m, d = plant.model, plant.data
    jacp = np.zeros((3, m.nv))
    for q in random_configs(model, N_CONFIGS):
        kin = model.kinematics(q)
        d.qpos[:] = 0
        d.qpos[plant.qpos_adr] = q
        d.qpos[plant.obj_qpos : plant.obj_qpos + 7] = [0.5, 0.5, 0.5, 1, 0, 0, 0]  # out of the way
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        for k in range(4):
            sid = m.site(f"f{k}_tip_site").id
            np.testing.assert_allclose(kin.tip_positions[k], d.site_xpos[sid], atol=AGREE_TOL)
            mujoco.mj_jacSite(m, d, jacp, None, sid)
            np.testing.assert_allclose(kin.tip_jacobians[k], jacp[:, plant.dof_adr[3 * k : 3 * k + 3]],
                                       atol=AGREE_TOL)
            # the other fingers' joints do not move this tip
            others = np.delete(plant.dof_adr, np.arange(3 * k, 3 * k + 3))
            assert np.abs(jacp[:, others]).max() < AGREE_TOL
        np.testing.assert_allclose(kin.gravity, d.qfrc_bias[plant.dof_adr], atol=AGREE_TOL)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(model.mass_matrix(q), M[np.ix_(plant.dof_adr, plant.dof_adr)],
                                   atol=AGREE_TOL)


def test_jacobians_finite_difference(model):
    for q in random_configs(model, 50, seed=1):
        kin = model.kinematics(q)
        for i in range(12):
            dq = np.zeros(12)
            dq[i] = FD_STEP
            kp, km = model.kinematics(q + dq), model.kinematics(q - dq)
            fd = (kp.tip_positions - km.tip_positions) / (2 * FD_STEP)
            k = i // 3
            np.testing.assert_allclose(fd[k], kin.tip_jacobians[k][:, i % 3], atol=FD_TOL)
            np.testing.assert_allclose(np.delete(fd, k, axis=0), 0.0, atol=FD_TOL)
            # angular Jacobian: R(q+dq) R(q-dq)^T ≈ exp(skew(ω · 2h))
            dR = kp.tip_rotations[k] @ km.tip_rotations[k].T
            w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2
            np.testing.assert_allclose(w / (2 * FD_STEP), kin.tip_angular_jacobians[k][:, i % 3],
                                       atol=FD_TOL)


def test_point_jacobian_finite_difference(model):
    rng = np.random.default_rng(2)
    for q in random_configs(model, 30, seed=3):
        kin = model.kinematics(q)
        k = int(rng.integers(4))
        offset_local = rng.normal(size=3)
        offset_local *= 0.01 / np.linalg.norm(offset_local)
        point = kin.tip_positions[k] + kin.tip_rotations[k] @ offset_local
        J = kin.point_jacobian(k, point)
        for j in range(3):
            dq = np.zeros(12)
            dq[3 * k + j] = FD_STEP
            kp, km = model.kinematics(q + dq), model.kinematics(q - dq)
            pp = kp.tip_positions[k] + kp.tip_rotations[k] @ offset_local
            pm = km.tip_positions[k] + km.tip_rotations[k] @ offset_local
            np.testing.assert_allclose((pp - pm) / (2 * FD_STEP), J[:, j], atol=FD_TOL)


def test_point_jacobians_are_point_jacobian_bit_for_bit_and_finite_differences(model):
    """The batched HandKinematics.point_jacobians equals point_jacobian per finger bit for
    bit (its docstring), and is the derivative of the body-fixed points."""
    rng = np.random.default_rng(21)
    for q in random_configs(model, 30, seed=22):
        kin = model.kinematics(q)
        offsets = rng.normal(size=(4, 3))
        offsets *= 0.01 / np.linalg.norm(offsets, axis=1, keepdims=True)  # 10 mm, in each tip frame
        points = kin.tip_positions + np.einsum("kij,kj->ki", kin.tip_rotations, offsets)
        Js = kin.point_jacobians(points)
        for k in range(4):
            np.testing.assert_array_equal(Js[k], kin.point_jacobian(k, points[k]))
            for j in range(3):
                dq = np.zeros(12)
                dq[3 * k + j] = FD_STEP
                kp, km = model.kinematics(q + dq), model.kinematics(q - dq)
                pp = kp.tip_positions[k] + kp.tip_rotations[k] @ offsets[k]
                pm = km.tip_positions[k] + km.tip_rotations[k] @ offsets[k]
                np.testing.assert_allclose((pp - pm) / (2 * FD_STEP), Js[k][:, j], atol=FD_TOL)


def test_gravity_is_gradient_of_potential(model):
    # N(q) = dV/dq with V = Σ m g z_com: check by finite differences of the potential.
    import pinocchio as pin

    for q in random_configs(model, 10, seed=4):
        g = model.kinematics(q).gravity
        for i in range(12):
            dq = np.zeros(12)
            dq[i] = FD_STEP
            vp = pin.computePotentialEnergy(model.model, model.data, model.to_pinocchio(q + dq))
            vm = pin.computePotentialEnergy(model.model, model.data, model.to_pinocchio(q - dq))
            assert abs((vp - vm) / (2 * FD_STEP) - g[i]) < 1e-7


def test_hand_jacobian_is_block_diagonal(model):
    kin = model.kinematics(random_configs(model, 1, seed=5)[0])
    J = kin.hand_jacobian()
    for k in range(4):
        np.testing.assert_array_equal(J[3 * k : 3 * k + 3, 3 * k : 3 * k + 3], kin.tip_jacobians[k])
        for m in range(4):
            if m != k:  # a finger's joints move no other fingertip
                np.testing.assert_array_equal(J[3 * k : 3 * k + 3, 3 * m : 3 * m + 3], 0.0)


def test_bad_input_is_rejected(model):
    with pytest.raises(ValueError, match="12 finite"):
        model.kinematics(np.zeros(11))
    with pytest.raises(ValueError, match="12 finite"):
        model.kinematics(np.full(12, np.nan))
    with pytest.raises(FileNotFoundError):
        HandModel("/nonexistent.urdf")


def test_skew():
    a, b = np.array([1.0, 2, 3]), np.array([-2.0, 0.5, 4])
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b))


def test_distal_axes_point_from_the_tip_to_the_distal_joint(model):
    """The distal axis (tip frame) in the world is the unit vector from the tip centre
    to the origin of the joint that carries the tip (Pinocchio's joint placement)."""
    for q in random_configs(model, 20, seed=5):
        kin = model.kinematics(q)
        for k, fid in enumerate(model.tip_frames):
            joint = model.model.frames[fid].parentJoint
            p_joint = model.data.oMi[joint].translation
            v = p_joint - kin.tip_positions[k]
            np.testing.assert_allclose(kin.tip_rotations[k] @ model.distal_axes[k], v / np.linalg.norm(v),
                                       atol=1e-12)
            assert model.model.names[joint].endswith("_j3")


def test_distal_clearance_gradient_finite_difference(model):
    """∂(d·n)/∂q of stack.planner.distal_clearance (n held fixed) against central differences."""
    from stack.planner import distal_clearance

    rng = np.random.default_rng(11)
    for q in random_configs(model, 30, seed=6):
        kin = model.kinematics(q)
        for k in range(4):
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            cl = distal_clearance(kin.tip_rotations[k], model.distal_axes[k], kin.tip_angular_jacobians[k], n)
            fast = distal_clearance(kin.tip_rotations[k], model.distal_axes[k], kin.tip_angular_jacobians[k], n,
                                    check=False)
            assert fast.h == cl.h and np.array_equal(fast.gradient, cl.gradient)
            fd = np.empty(3)
            for j in range(3):
                dq = np.zeros(12)
                dq[3 * k + j] = FD_STEP
                hp = (model.kinematics(q + dq).tip_rotations[k] @ model.distal_axes[k]) @ n
                hm = (model.kinematics(q - dq).tip_rotations[k] @ model.distal_axes[k]) @ n
                fd[j] = (hp - hm) / (2 * FD_STEP)
            np.testing.assert_allclose(cl.gradient, fd, atol=FD_TOL)
            assert cl.h == pytest.approx((kin.tip_rotations[k] @ model.distal_axes[k]) @ n, abs=1e-15)
