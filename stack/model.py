"""Hand model on Pinocchio, built from ``urdf/hand4/hand4.urdf``.

Joint order used everywhere in ``stack`` (the *hand order*): finger f0..f3, and within a
finger J1 (proximal flexion), J2 (abduction), J3 (distal flexion), i.e.
``f0_j1, f0_j2, f0_j3, f1_j1, ...``. Pinocchio orders the chain J2 → J1 → J3; joints are
mapped by name, never by position.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .jit import kernel

#: The URDF of the hand (the one file both Pinocchio and MuJoCo load).
DEFAULT_URDF = Path(__file__).resolve().parents[1] / "urdf" / "hand4" / "hand4.urdf"

N_FINGERS = 4
N_JOINTS = 3
FINGERS = tuple(f"f{k}" for k in range(N_FINGERS))
#: Hand order of the 12 joints.
JOINT_NAMES = tuple(f"{f}_{j}" for f in FINGERS for j in ("j1", "j2", "j3"))
#: Fingertip link names (spherical fingertips are links of their own).
TIP_LINKS = tuple(f"{f}_tip" for f in FINGERS)


def skew(r: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(r) @ v == np.cross(r, v)``."""
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


# skew(r) (row-major, 9 entries) taken from [0, r0, r1, r2, -r0, -r1, -r2]
_SKEW_TAKE = np.array([0, 6, 2, 3, 0, 4, 5, 1, 0])


@dataclass(frozen=True)
class HandKinematics:
    """Kinematic quantities of the hand at one configuration (world frame).

    Attributes:
        q: Joint angles in hand order, shape (12,) [rad].
        tip_positions: Fingertip sphere centres, shape (4, 3) [m].
        tip_rotations: Fingertip link orientations, shape (4, 3, 3).
        tip_jacobians: Translational Jacobians of the tip centres, shape (4, 3, 3)
            [m/rad]: ``v_k = tip_jacobians[k] @ qdot[3k:3k+3]``.
        tip_angular_jacobians: Angular Jacobians of the tip links, shape (4, 3, 3) [1].
        gravity: Gravity torque N(q), shape (12,) [N·m]: the torque that holds the
            hand still against gravity.
    """

    q: np.ndarray
    tip_positions: np.ndarray
    tip_rotations: np.ndarray
    tip_jacobians: np.ndarray
    tip_angular_jacobians: np.ndarray
    gravity: np.ndarray

    def point_jacobian(self, k: int, point: np.ndarray) -> np.ndarray:
        """Translational Jacobian (3, 3) [m/rad] of a world point rigidly attached to
        fingertip ``k`` (e.g. the contact point on the sphere)."""
        r0, r1, r2 = (np.asarray(point, dtype=float) - self.tip_positions[k]).tolist()
        # skew(r) from a flat tuple (same entries as skew(); cheaper than nested lists)
        S = np.array((0.0, -r2, r1, r2, 0.0, -r0, -r1, r0, 0.0)).reshape(3, 3)
        return self.tip_jacobians[k] - S @ self.tip_angular_jacobians[k]

    def point_jacobians(self, points: np.ndarray) -> np.ndarray:
        """Point Jacobians (4, 3, 3) [m/rad] of one world point per fingertip, shape
        (4, 3): ``out[k] == point_jacobian(k, points[k])`` (bit for bit)."""
        r = np.asarray(points, dtype=float) - self.tip_positions
        ext = np.zeros((r.shape[0], 7))
        ext[:, 1:4] = r
        np.negative(r, out=ext[:, 4:7])
        S = ext[:, _SKEW_TAKE].reshape(-1, 3, 3)
        return self.tip_jacobians - S @ self.tip_angular_jacobians

    def hand_jacobian(self) -> np.ndarray:
        """Stacked 12×12 block-diagonal hand Jacobian of the tip centres [m/rad]."""
        J = np.zeros((12, 12))
        for k in range(N_FINGERS):
            J[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = self.tip_jacobians[k]
        return J


@kernel("Tuple((f8[:, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[::1]))"
        "(f8[:, :, ::1], f8[:, :], f8[:], i8[:, ::1])")
def _tip_kernel(T, J, grav, cols):  # pragma: no cover (compiled)
    """Fingertip quantities in hand order from Pinocchio's outputs (compiled, see
    :mod:`stack.jit`): ``(positions (4, 3), rotations (4, 3, 3), J_v (4, 3, 3), J_ω
    (4, 3, 3), N(q) (12,))`` from the tip placements ``T`` (4, 4, 4), the WORLD-frame joint
    Jacobian ``J`` (6, 12) (spatial velocity at the world origin, Pinocchio columns) and
    the gravity torque (Pinocchio order); ``cols`` (4, 3): Pinocchio's column of each
    finger's joints. At the tip centre ``p`` (LOCAL_WORLD_ALIGNED): ``J_v = J_lin − p × J_ω``,
    ``J_ω = J_ang``, over the finger's own columns (all of them support its tip)."""
    pos = np.empty((4, 3))
    rot = np.empty((4, 3, 3))
    jv = np.empty((4, 3, 3))
    jw = np.empty((4, 3, 3))
    g = np.empty(12)
    for k in range(4):
        px, py, pz = T[k, 0, 3], T[k, 1, 3], T[k, 2, 3]
        pos[k, 0], pos[k, 1], pos[k, 2] = px, py, pz
        for i in range(3):
            for j in range(3):
                rot[k, i, j] = T[k, i, j]
        for j in range(3):
            c = cols[k, j]
            wx, wy, wz = J[3, c], J[4, c], J[5, c]
            jw[k, 0, j], jw[k, 1, j], jw[k, 2, j] = wx, wy, wz
            # v_p = v_O + ω × p
            jv[k, 0, j] = J[0, c] + (wy * pz - wz * py)
            jv[k, 1, j] = J[1, c] + (wz * px - wx * pz)
            jv[k, 2, j] = J[2, c] + (wx * py - wy * px)
            g[3 * k + j] = grav[c]
    return pos, rot, jv, jw, g


class HandModel:
    """Pinocchio model of the hand with name-based joint mapping.

    Args:
        urdf: Path of the URDF.
        armature: Reflected rotor inertia per joint [kg·m²] mirrored from the MuJoCo
            plant (affects only the mass matrix).
    """

    def __init__(self, urdf: str | Path = DEFAULT_URDF, armature: float | None = None) -> None:
        self.urdf = Path(urdf)
        if not self.urdf.is_file():
            raise FileNotFoundError(f"URDF not found: {self.urdf}")
        self.model = pin.buildModelFromUrdf(str(self.urdf))
        self.data = self.model.createData()
        names = list(self.model.names)
        missing = [n for n in JOINT_NAMES if n not in names]
        if missing:
            raise ValueError(f"URDF {self.urdf} lacks joints {missing}")
        if self.model.nq != 12 or self.model.nv != 12:
            raise ValueError(f"expected a 12-DOF hand, got nq={self.model.nq}")
        # hand index i  ->  pinocchio q / v index
        self.pin_index = np.array(
            [self.model.joints[self.model.getJointId(n)].idx_q for n in JOINT_NAMES], dtype=int
        )
        self.tip_frames = [self.model.getFrameId(t) for t in TIP_LINKS]
        if any(fid >= len(self.model.frames) for fid in self.tip_frames):
            raise ValueError(f"URDF {self.urdf} lacks fingertip links {TIP_LINKS}")
        #: Per finger, the unit vector from the fingertip centre toward the joint that carries
        #: it (the distal joint), in the fingertip link's frame [1]: the distal link's axis.
        self.distal_axes = np.empty((N_FINGERS, 3))
        for k, fid in enumerate(self.tip_frames):
            placement = self.model.frames[fid].placement  # the tip frame in its joint's frame
            v = -placement.rotation.T @ placement.translation
            norm = float(np.linalg.norm(v))
            if norm == 0.0:
                raise ValueError(f"URDF {self.urdf}: fingertip {TIP_LINKS[k]} sits on its joint (no distal link axis)")
            self.distal_axes[k] = v / norm
        if armature is not None:
            self.model.armature = np.full(self.model.nv, float(armature))
        self.q_min = self.model.lowerPositionLimit[self.pin_index].copy()
        self.q_max = self.model.upperPositionLimit[self.pin_index].copy()
        self.qdot_max = self.model.velocityLimit[self.pin_index].copy()
        self.effort_max = self.model.effortLimit[self.pin_index].copy()
        self._q_pin = np.zeros(12)
        # per fingertip k: (k, frame id); a buffer for the frame placements (4, 4, 4); the
        # Pinocchio columns of each finger's joints in hand order (4, 3)
        self._tips = tuple(enumerate(self.tip_frames))
        self._T = np.empty((N_FINGERS, 4, 4))
        self._cols = np.ascontiguousarray(self.pin_index.reshape(N_FINGERS, 3), dtype=np.int64)

    def to_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """Hand-order vector (12,) → Pinocchio order."""
        out = np.empty(12)
        out[self.pin_index] = q
        return out

    def from_pinocchio(self, x: np.ndarray) -> np.ndarray:
        """Pinocchio-order vector (12,) → hand order."""
        return np.asarray(x)[self.pin_index]

    def kinematics(self, q: np.ndarray, *, check: bool = True) -> HandKinematics:
        """Forward kinematics, fingertip Jacobians and gravity at ``q`` (hand order) [rad].

        ``check=False``: trusted call, ``q`` is not validated; the caller guarantees a
        finite float64 array (12,) (e.g. an observation checked finite)."""
        if check:
            q = np.asarray(q, dtype=float)
            if q.shape != (12,) or not np.isfinite(q).all():
                raise ValueError(f"q must be 12 finite joint angles, got shape {q.shape}")
        m, d = self.model, self.data
        qp = self._q_pin
        qp[self.pin_index] = q
        pin.computeJointJacobians(m, d, qp)  # also runs forward kinematics
        pin.updateFramePlacements(m, d)
        T = self._T  # placements, copied exactly from Pinocchio
        oMf = d.oMf
        for k, fid in self._tips:
            T[k] = oMf[fid].homogeneous
        grav = pin.computeGeneralizedGravity(m, d, qp)
        pos, rot, jv, jw, g = _tip_kernel(T, d.J, grav, self._cols)
        return HandKinematics(q.copy(), pos, rot, jv, jw, g)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space mass matrix (12, 12) in hand order [kg·m²]."""
        M = pin.crba(self.model, self.data, self.to_pinocchio(q))
        M = np.triu(M) + np.triu(M, 1).T
        return M[np.ix_(self.pin_index, self.pin_index)]
