"""The dual-stage controller (paper Fig. 1): grasp quality → gait planner for the
breaking finger (Sec. 4), force optimisation for the holding fingers (Sec. 5).

:class:`DualStageController` takes an :class:`~stack.messages.Observation` and returns a
:class:`~stack.messages.TorqueCommand` plus :class:`Diagnostics`. It never sees the
object's shape or mass: contacts come from the fingertip tactile readings through the
known fingertip sphere, the object's pose and twist from "vision".

Gait state machine (explicit, see :class:`Mode`)::

    APPROACH --all 4 fingers press for settle_time--> HOLD
    APPROACH --joining a running task (join()), >= 3 fingers in contact on its first tick--> HOLD
        (resumed; fewer: the normal approach)
    HOLD --Q < δ_Q (or the hand wound up: Q_h below TaskConfig.pause_wound, ours; the
        desired motion then waits for the gaits), gaits on, all 4 in contact for ≥
        min_hold_time--> GAIT(k)                                                  [wound_s]
    GAIT(k), its first tick --the holders' force QP needs a joint torque > start_torque_fraction
        of its effort limit (or the forces it converges to: GaitConfig.start_check_forces)--> HOLD
        (not started, k may not start one for start_retry_after; ours, see GaitConfig)   [gait_deferrals]
    GAIT(k) --Q̇* < δ after min_duration, or max_duration, and k in contact--> HOLD
    GAIT(k) --a holding finger loses contact--> HOLD (gait aborted, k presses back)
    GAIT(k) --the object off its trajectory (GaitConfig.track_*; ours)--> HOLD (aborted;
        no gait starts until it has been back on track for track_dwell, and the desired
        motion pauses while it is off: TaskConfig.pause_off_track)        [off_track_aborts]
    (after any abort k may not start a gait for GaitConfig.abort_retry_after; ours)
    HOLD/GAIT --fewer than 3 fingers in contact--> LOST (all fingers press back)   [lost_episodes]
    LOST --≥ 3 in contact--> HOLD (re-grasped)                                      [regrasps]

Force stage (Sec. 5): the holders' contact forces f* (eq. 12) produce the impedance
wrench W_des of eq. (11); during a gait, minus the sliding finger's estimated wrench on
the object (its measured push, its friction drag and their moment, low-pass filtered;
``ForceConfig.sliding_feedforward``, ours: the paper zeroes that finger in eq. 12).

A finger out of contact while not gaiting is driven back onto the surface along its
last sensed normal by the force part of eq. (9) (with q̇_des = 0); off the surface for
``gait.reacquire_after`` it re-acquires it (see "Faults"). In LOST the force QP still
runs over the fingers left in contact.

Faults (issue #8). Each is handled by the fallback below and counted in
:attr:`DualStageController.counters` (name in brackets); the flags of the tick are in
:attr:`Diagnostics.faults` (:data:`FAULT_BITS`). The controller never outputs a
non-finite torque.

- LP (eq. 8) not solved (any status but ``"solved"``, or invalid data refused by the LP
  builder): the previous q̇_des clipped into this tick's box (into (8b) alone when the
  builder refused the data); the gait does not end on such a tick's rate [lp_fail]. After
  ``fault.lp_fail_abort_ticks`` consecutive failures the gait is aborted
  (GAIT → HOLD, the breaking finger presses back) [lp_fail_aborts, gait_aborts].
- QP (eq. 12) not solved: the previous forces f_prev of the fingers still active
  [qp_fail]. After ``fault.qp_fail_hold_ticks`` consecutive failures: FALLBACK HOLD
  [fallback_holds; fallback_hold_ticks], a flag on top of HOLD/LOST::

      HOLD/GAIT/LOST --qp_fail_hold_ticks consecutive QP failures--> FALLBACK HOLD
          (a running gait is aborted, no gait starts; the forces come from eq. 12
           without the friction pyramids, in closed form (:func:`_wrench_forces`):
           a squeeze along −n at the mean normal force of the last solved QP, at
           least ForceConfig.f_min, plus
           the least-norm correction to the impedance wrench W_des of eq. 11; the
           QP is still tried every tick)
      FALLBACK HOLD --a QP solved--> normal operation

  Why not keep the previous forces: they are open loop (no impedance feedback). Measured
  on the default task, QP failing from 50 ms into the first gait: previous forces for
  0.1 s are fine (2.6 mm, 7 mrad), for 0.3 s the grasp breaks (16 LOST episodes, 54 mm,
  0.87 rad); with FALLBACK HOLD 2 s of failures stay within 2.8 mm / 5 mrad.

- Non-finite observation (NaN/Inf in t, q, q̇, tactile or the object's pose/twist;
  one ``isfinite`` over them): the observation is not used (no state changes) and the
  output is the last finite torque command, zero before the first [nonfinite_obs].
- A finger whose contact Jacobian is non-finite (a model fault, e.g. a NaN tip
  placement; one ``isfinite`` per tick) goes limp: it counts as out of contact (it
  leaves the force QP, a gait it holds for or slides in is aborted, with < 3 usable
  fingers the controller is LOST), it is the free finger of the grasp quality (its point
  is not used) and gets its gravity torque N(q) only [kinematics_faults].
- A finger flagged in contact whose tactile location is zero (no direction): it keeps
  its last normal (the horizontal guess if it has none yet) and stays in contact on its
  force reading [tactile_faults].
- Invalid data inside the math of one finger (eq. 8 LP builder: an LP failure, see
  above; eq. 9 for that finger: NaN torque) or a non-finite computed torque (e.g.
  τ = Jᵀf with a NaN Jacobian): each finger with a non-finite torque keeps its previous
  finite torque [nonfinite_guards].
- Invalid data elsewhere in the math (a zero quaternion; holder contacts on one line,
  for which eq. 2 has no area): the tick is answered with the last finite command, like a non-finite
  observation, but the state the tick had already updated before the fault (the
  trajectory clock, the contact anchors and last normals, mode changes, counters) stays
  updated [math_faults].
- A computed torque beyond a joint's effort limit (URDF ``effort``, 2 N·m): saturated
  to ±limit [torque_clips]. The output is always finite and within the limits.
- A finger off the surface for ``gait.reacquire_after`` (e.g. the object was pushed
  away from it): pressing along its last sensed normal may never find the surface again,
  and a breaking finger's LP would keep optimising the quality of an imagined contact.
  Instead it moves at ``gait.reacquire_speed`` toward where its fingertip last touched,
  carried along with the object's pose (vision), and presses along that contact's
  normal with eq. (9)'s force term until it touches again; a gait then ends as usual
  [reacquire_ticks]. A re-acquiring fingertip that does not move toward its target for
  ``gait.reacquire_stall`` is stuck (its distal link lying on the object, which the
  fingertip's tactile sensor does not see): it returns in joint space to the posture it
  last touched in, pressed in, then re-acquires again [reacquire_returns]. Ours, not in the paper
  (see :class:`stack.config.GaitConfig`).
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import forces, planner, quality
from .config import ControllerConfig
from .jit import kernel
from .messages import Observation, TorqueCommand
from .model import HandKinematics, HandModel
from .solvers import make_lp_solver, make_qp_solver
from .solvers.exact import ExactLP
from .solvers.problems import LinearProgram, Solution

log = logging.getLogger(__name__)


class Mode(enum.IntEnum):
    """Controller modes."""

    APPROACH = 0
    HOLD = 1
    GAIT = 2
    LOST = 3


def quat_to_matrix(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not n > 0:
        raise ValueError("zero quaternion")
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    return np.array((
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    )).reshape(3, 3)


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array((c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)).reshape(3, 3)


@dataclass(frozen=True)
class DesiredMotion:
    """Desired object motion at one instant (world frame)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    rotation: np.ndarray
    angular_velocity: np.ndarray
    yaw: float

    def at_rest(self) -> DesiredMotion:
        """The same pose with zero velocities and acceleration (a paused trajectory)."""
        z = np.zeros(3)
        return DesiredMotion(self.position, z, z.copy(), self.rotation, z.copy(), self.yaw)


class Trajectory:
    """Lift by ``lift`` [m] with a smooth (cosine) profile over ``lift_time`` [s], then
    rotate about world z at ``omega`` [rad/s] from ``rotate_delay`` [s] on (the rate
    ramps up over 0.5 s). Times are relative to the start of manipulation."""

    RAMP = 0.5

    def __init__(self, p0: np.ndarray, R0: np.ndarray, lift: float, lift_time: float,
                 omega: float, rotate_delay: float) -> None:
        self.p0, self.R0 = np.array(p0, dtype=float), np.array(R0, dtype=float)
        self.lift, self.lift_time = lift, lift_time
        self.omega, self.rotate_delay = omega, rotate_delay

    def __call__(self, tau: float) -> DesiredMotion:
        pos = self.p0.copy()
        vel = np.zeros(3)
        acc = np.zeros(3)
        if tau < self.lift_time:
            s = math.pi * max(tau, 0.0) / self.lift_time
            pos[2] += self.lift * 0.5 * (1 - math.cos(s))
            vel[2] = self.lift * 0.5 * math.sin(s) * math.pi / self.lift_time
            acc[2] = self.lift * 0.5 * math.cos(s) * (math.pi / self.lift_time) ** 2
        else:
            pos[2] += self.lift
        r = tau - self.rotate_delay
        if r <= 0:
            yaw, rate = 0.0, 0.0
        elif r < self.RAMP:
            yaw, rate = 0.5 * self.omega * r * r / self.RAMP, self.omega * r / self.RAMP
        else:
            yaw, rate = self.omega * (r - 0.5 * self.RAMP), self.omega
        return DesiredMotion(pos, vel, acc, rot_z(yaw) @ self.R0, np.array([0.0, 0.0, rate]), yaw)


@dataclass
class Diagnostics:
    """What the controller did this tick (all SI).

    Attributes:
        mode: :class:`Mode` value.
        breaking: Index of the breaking finger, −1 if none.
        Q, Q_o, Q_h: Grasp quality (eq. 3) and its terms for the current/candidate free finger.
        qdot_rate: Q̇ = cᵀq̇_des of eq. (7) for this tick's q̇_des [1/s]: the LP optimum
            (eq. 8) when it solved, the clipped previous command when it did not (NaN when
            no LP was built); NaN outside gaits. ``c`` without the clearance term.
        qdot_des: Planned joint velocity of the breaking finger (3,) [rad/s], NaN outside gaits.
        qdot_achievable: Best Q̇ over (8b)+(8c) without (8d) [1/s], NaN outside gaits.
        lp_status, qp_status: Solver status strings ("" when not solved this tick).
        lp_repaired: Whether the gait LP box was repaired (see planner.build_gait_lp).
        pose_error: Object pose error x_o − x_des (6,) [m, rad].
        forces: Optimised contact forces f* (12,) [N] (force on the object).
        in_contact: Contact flags used (4,).
        desired: Desired object motion this tick (None before manipulation).
        times: Per-stage compute time [s]: kinematics, quality, lp, qp, total (wall clock),
            and cpu: the tick's CPU time of the calling thread [s] (``total`` minus the
            time the OS gave to other work: preemption on a shared machine).
        gait_event: "start" / "end" / "abort" when a gait started/ended this tick.
        faults: Fault flags of this tick, a sum of :data:`FAULT_BITS` values (0: none).
    """

    mode: int = Mode.APPROACH
    breaking: int = -1
    Q: float = float("nan")
    Q_o: float = float("nan")
    Q_h: float = float("nan")
    qdot_rate: float = float("nan")
    qdot_des: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    qdot_achievable: float = float("nan")
    lp_status: str = ""
    qp_status: str = ""
    lp_repaired: bool = False
    pose_error: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    forces: np.ndarray = field(default_factory=lambda: np.zeros(12))
    in_contact: np.ndarray = field(default_factory=lambda: np.zeros(4, bool))
    desired: DesiredMotion | None = None
    times: dict = field(default_factory=dict)
    gait_event: str = ""
    faults: int = 0

    def to_vector(self) -> np.ndarray:
        """Flat float64 vector in the :data:`DIAG_FIELDS` layout; ±inf (e.g. eq. 1's Q_h
        overflowing for an absurd but finite joint angle) is reported as NaN, unknown: the
        wire format allows NaN in diagnostics, not inf."""
        d = self.desired
        t = self.times
        v = np.empty(DIAG_SIZE)  # filled slice by slice in the DIAG_FIELDS order (no temporaries)
        v[0:6] = (self.mode, self.breaking, self.Q, self.Q_o, self.Q_h, self.qdot_rate)
        v[6:9] = self.qdot_des
        v[9:14] = (self.lp_status in ("", "solved"), self.qp_status in ("", "solved"), self.lp_repaired,
                   GAIT_EVENTS[self.gait_event], d is not None)
        v[14:20] = self.pose_error
        if d is not None:
            v[20:23] = d.position
            v[23] = d.yaw
        else:
            v[20:24] = np.nan
        v[24:36] = np.ravel(self.forces)
        v[36:40] = self.in_contact
        v[40:47] = (t.get("kinematics", 0.0), t.get("quality", 0.0), t.get("lp", 0.0), t.get("qp", 0.0),
                    t.get("total", 0.0), t.get("cpu", 0.0), self.faults)
        v[np.isinf(v)] = np.nan
        return v


#: Layout of :meth:`Diagnostics.to_vector`: (name, length). This is what telemetry carries
#: and what :class:`stack.experiment.Recorder` stores per tick.
DIAG_FIELDS: tuple[tuple[str, int], ...] = (
    ("mode", 1), ("breaking", 1), ("Q", 1), ("Q_o", 1), ("Q_h", 1), ("qdot_rate", 1),
    ("qdot_des", 3), ("lp_ok", 1), ("qp_ok", 1), ("lp_repaired", 1), ("gait_event", 1),
    ("manipulating", 1), ("pose_error", 6), ("des_pos", 3), ("des_yaw", 1), ("forces", 12),
    ("in_contact", 4), ("t_kinematics", 1), ("t_quality", 1), ("t_lp", 1), ("t_qp", 1), ("tick_s", 1),
    ("tick_cpu_s", 1), ("faults", 1),
)
DIAG_SIZE = sum(n for _, n in DIAG_FIELDS)
#: gait_event codes in :data:`DIAG_FIELDS`.
GAIT_EVENTS = {"": 0, "start": 1, "end": 2, "abort": 3}
#: Bits of :attr:`Diagnostics.faults` (see the module doc for each fallback).
FAULT_BITS = {
    "lp_fail": 1,  # the gait LP was not solved: previous q̇_des
    "qp_fail": 2,  # the force QP was not solved: previous forces
    "fallback_hold": 4,  # FALLBACK HOLD active (persistent QP failure)
    "nonfinite_obs": 8,  # non-finite observation: last finite command
    "math_fault": 16,  # invalid data in the math: last finite command
    "nonfinite_guard": 32,  # non-finite computed torque replaced
    "torque_clip": 64,  # computed torque beyond the joint effort limit: saturated
    "kinematics_fault": 128,  # a finger's contact Jacobian is non-finite: finger not used
    "reacquire": 256,  # a finger off the surface too long: back to where it last touched
    "gait_deferred": 512,  # a gait's holders would need too much torque: not started
    "off_track": 1024,  # the object is off its trajectory: no gait starts, a running one aborts
    "wound": 2048,  # the hand is wound up (Q_h below TaskConfig.pause_wound): the desired motion waits
    "reacquire_return": 4096,  # a stuck re-acquiring finger returns to its last touching posture
    "tactile_fault": 8192,  # a finger in contact with a zero tactile location: its last normal kept
}

#: A stuck finger's joint-space return ends when every joint is this close to its target
#: (the posture of its last touch, pressed in) [rad] (GaitConfig.reacquire_return_*).
RETURN_TOLERANCE = 0.02


@dataclass
class _Contacts:
    """Contact estimate from tactile readings and the known fingertip sphere."""

    points: np.ndarray  # (4, 3) [m]
    normals: np.ndarray  # (4, 3) outward object normals
    jacobians: np.ndarray  # (4, 3, 3) contact-point Jacobians [m/rad]
    in_contact: np.ndarray  # (4,) bool
    force: np.ndarray  # (4,) [N]
    bad_location: np.ndarray  # (4,) bool: in contact with a zero tactile location (last normal kept)


def _wrench_forces(fqp: forces.ForceQP, normals: np.ndarray, active: np.ndarray, squeeze: float,
                   alpha1: float, alpha3: float) -> np.ndarray:
    """Contact forces (12,) [N] of the FALLBACK HOLD: eq. (12) without the friction
    pyramids (12d-e) and without the ‖f − f_prev‖² term, and with α1 on ``‖f − f0‖²``
    instead of ``‖f‖²``, in closed form (no iterations):
    ``f = f0 + Δ``, ``Δ = argmin α1‖Δ‖² + α3‖W_des − G(f0 + Δ)‖²``, with the squeeze
    ``f0_k = −squeeze·n_k`` on the active contacts. The impedance feedback of eq. (11)
    stays in the loop through ``W_des``; the cone is not enforced (the squeeze keeps
    the forces inside it for the usual small tangential share)."""
    G = fqp.G
    f0 = (-squeeze * normals * active[:, None]).reshape(12)
    M = alpha3 * (G.T @ G)
    M[np.diag_indices(12)] += alpha1
    delta = np.linalg.solve(M, alpha3 * (G.T @ (fqp.W_des - G @ f0)))
    return (f0 + delta) * np.repeat(active, 3)


def _dls(J: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Damped least-squares joint step (3,) of a fingertip step ``v`` (3,) with the
    fingertip Jacobian ``J`` (3, 3): ``Jᵀ (J Jᵀ + 1e-6 I)⁻¹ v`` (the re-acquire's)."""
    return J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(3), v)


def _observation_vector(obs: Observation) -> np.ndarray | None:
    """The fields the controller uses as one fresh float64 vector (53,), or ``None`` if
    any is not finite (one ``isfinite``, ≈ 2 µs): ``q`` (12) [rad], ``q̇`` (12) [rad/s],
    the tactile normal forces (4) [N] and locations (12) [1], the object's position (3)
    [m], quaternion (4), linear (3) [m/s] and angular velocity (3) [rad/s]. Slices of it
    (:data:`_OBS_SLICES`) are the contiguous, writable float64 inputs of the compiled
    kernels, whatever arrays the observation holds."""
    tac = obs.tactile
    v = np.concatenate((
        obs.q, obs.qdot, tac.normal_force, np.ravel(tac.location), obs.object_pos, obs.object_quat,
        obs.object_linvel, obs.object_angvel), dtype=np.float64)
    return v if math.isfinite(obs.t) and np.isfinite(v).all() else None


#: Tick-grid slack of the timers [s]: the plant's clock adds its step in floating point, so
#: a duration of n ticks may measure a few ulps short of n·dt
_SLACK = 1e-9

#: Offsets of :func:`_observation_vector`'s fields (the kernels read them as constants).
_OBS_FORCE, _OBS_LOCATION, _OBS_POS, _OBS_QUAT, _OBS_LINVEL, _OBS_ANGVEL = 24, 28, 40, 43, 47, 50
#: Slices of :func:`_observation_vector`'s fields.
_OBS_SLICES = {"force": slice(_OBS_FORCE, _OBS_LOCATION), "location": slice(_OBS_LOCATION, _OBS_POS),
               "object_pos": slice(_OBS_POS, _OBS_QUAT)}


@kernel("Tuple((f8[:, ::1], f8[::1], f8[::1], b1[::1], b1))"
        "(f8[::1], f8[:, ::1], f8[:, ::1], f8[::1], b1[::1], f8, f8, f8[:, ::1], f8[:, ::1],"
        " f8[:, ::1], f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1])")
def _tracking_kernel(v, tip_pos, normals, q, in_contact, t, reacquire_after, anchor, anchor_n,
                     touch_q, off_since, des_pos, des_rot, des_vel, des_angvel):  # pragma: no cover
    """Vision and touch of one tick (compiled, see :mod:`stack.jit`): ``(R, e, ė, far,
    ok)`` from the observation vector ``v`` (:func:`_observation_vector`).

    ``R`` (3, 3): the object's orientation from its quaternion (normalised; ``ok`` False
    for a zero quaternion, then nothing else is computed). Per finger in contact (in
    place): ``anchor`` = Rᵀ(p_tip − x_o) [m] and ``anchor_n`` = Rᵀn, where it touches in
    the object's frame, ``touch_q`` its joint angles [rad], ``off_since`` NaN; a finger
    off the surface keeps them and ``off_since`` the time [s] it left. ``far``: off for at
    least ``reacquire_after`` [s]. ``e = [x_o − p_des; rotation_error(R, R_des)]`` [m |
    rad] and ``ė = [v_o − v_des; ω_o − ω_des]`` [m/s | rad/s] (eq. 11)."""
    R = np.empty((3, 3))
    e = np.empty(6)
    e_dot = np.empty(6)
    far = np.zeros(4, np.bool_)
    qw, qx, qy, qz = v[_OBS_QUAT], v[_OBS_QUAT + 1], v[_OBS_QUAT + 2], v[_OBS_QUAT + 3]
    nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not nq > 0.0:
        return R, e, e_dot, far, False
    w, x, y, z = qw / nq, qx / nq, qy / nq, qz / nq
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    for k in range(4):
        if in_contact[k]:
            d0, d1, d2 = tip_pos[k, 0] - v[_OBS_POS], tip_pos[k, 1] - v[_OBS_POS + 1], tip_pos[k, 2] - v[_OBS_POS + 2]
            for j in range(3):
                anchor[k, j] = d0 * R[0, j] + d1 * R[1, j] + d2 * R[2, j]
                anchor_n[k, j] = normals[k, 0] * R[0, j] + normals[k, 1] * R[1, j] + normals[k, 2] * R[2, j]
                touch_q[k, j] = q[3 * k + j]
            off_since[k] = math.nan
        elif math.isnan(off_since[k]):
            off_since[k] = t
        far[k] = t - off_since[k] >= reacquire_after - _SLACK  # NaN (in contact): False
    rot = forces._rotation_error_kernel(R, des_rot)
    for i in range(3):
        e[i] = v[_OBS_POS + i] - des_pos[i]
        e[3 + i] = rot[i]
        e_dot[i] = v[_OBS_LINVEL + i] - des_vel[i]
        e_dot[3 + i] = v[_OBS_ANGVEL + i] - des_angvel[i]
    return R, e, e_dot, far, True


@kernel("Tuple((f8[:, ::1], f8[:, ::1], f8[:, :, ::1], b1[::1], b1[::1]))"
        "(f8[:, :, ::1], f8[:, ::1], b1[::1], f8[::1], f8, f8[:, ::1], f8[:, ::1], f8[::1], f8,"
        " f8[:, :, ::1], f8[:, :, ::1])")
def _contact_kernel(tip_rot, location, flags, force, threshold, last, tip_pos, obj_pos, r,
                    Jv, Jw):  # pragma: no cover (compiled)
    """The contact estimate (compiled, see :mod:`stack.jit`): ``(points, normals,
    jacobians, in_contact, bad_location)``, updating ``last`` (4, 3), the last known
    normals, in place.

    Per finger k: in contact when flagged and pressing more than ``threshold`` [N]; then
    the outward normal is minus the tactile location in the world, ``−u/‖u‖`` with ``u =
    R_tip · location``; a zero location (no direction: a tactile fault) keeps the last
    normal and sets ``bad_location[k]``. A finger without a normal yet (``last`` NaN)
    assumes the surface faces its tip from the object's axis (horizontally). The contact point is ``tip − r
    n`` [m] and its Jacobian ``J_v − skew(point − tip) J_ω`` [m/rad]."""
    nf = tip_pos.shape[0]
    in_contact = np.empty(nf, np.bool_)
    bad = np.zeros(nf, np.bool_)
    points = np.empty((nf, 3))
    normals = np.empty((nf, 3))
    jac = np.empty((nf, 3, 3))
    for k in range(nf):
        on = flags[k] and force[k] > threshold
        in_contact[k] = on
        if on:
            u0 = tip_rot[k, 0, 0] * location[k, 0] + tip_rot[k, 0, 1] * location[k, 1] + tip_rot[k, 0, 2] * location[k, 2]
            u1 = tip_rot[k, 1, 0] * location[k, 0] + tip_rot[k, 1, 1] * location[k, 1] + tip_rot[k, 1, 2] * location[k, 2]
            u2 = tip_rot[k, 2, 0] * location[k, 0] + tip_rot[k, 2, 1] * location[k, 1] + tip_rot[k, 2, 2] * location[k, 2]
            nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            if nu > 0.0:
                last[k, 0], last[k, 1], last[k, 2] = -(u0 / nu), -(u1 / nu), -(u2 / nu)
            elif nu == 0.0:  # a zero tactile location: no normal this tick, the last one stands
                bad[k] = True
            # NaN (a NaN tip rotation, a model fault): the last normal stands too, unflagged
            # here; its NaN placement makes the finger limp (DualStageController._step)
        if math.isnan(last[k, 0]):
            d0, d1 = tip_pos[k, 0] - obj_pos[0], tip_pos[k, 1] - obj_pos[1]
            nd = max(math.sqrt(d0 * d0 + d1 * d1), 1e-9)
            last[k, 0], last[k, 1], last[k, 2] = d0 / nd, d1 / nd, 0.0
        for i in range(3):
            normals[k, i] = last[k, i]
            points[k, i] = tip_pos[k, i] - r * last[k, i]
        r0, r1, r2 = points[k, 0] - tip_pos[k, 0], points[k, 1] - tip_pos[k, 1], points[k, 2] - tip_pos[k, 2]
        for j in range(3):
            w0, w1, w2 = Jw[k, 0, j], Jw[k, 1, j], Jw[k, 2, j]
            jac[k, 0, j] = Jv[k, 0, j] - (r1 * w2 - r2 * w1)  # skew(r) J_ω = r × J_ω
            jac[k, 1, j] = Jv[k, 1, j] - (r2 * w0 - r0 * w2)
            jac[k, 2, j] = Jv[k, 2, j] - (r0 * w1 - r1 * w0)
    return points, normals, jac, in_contact, bad


class DualStageController:
    """The paper's dual-stage optimisation-based controller.

    Args:
        config: Controller configuration (paper defaults).
        model: Pinocchio hand model (built from the default URDF if omitted).
    """

    def __init__(self, config: ControllerConfig | None = None, model: HandModel | None = None) -> None:
        self.config = config or ControllerConfig()
        self.model = model or HandModel()
        self.lp_solver = make_lp_solver(self.config.solver)
        self.qp_solver = make_qp_solver(self.config.solver)
        # GaitConfig.start_check_forces = "converged": the start check's own force QP solver
        self._check_qp_solver = (make_qp_solver(self.config.solver)
                                 if self.config.gait.start_check_forces == "converged" else None)
        g = self.config.impedance
        self.impedance = forces.ImpedanceController(
            forces.ImpedanceGains(K=np.array(g.K), B=np.array(g.B), I=np.array(g.I)),
            integral_limit=np.array(g.integral_limit),
        )
        self.q_min = self.model.q_min.reshape(4, 3)
        self.q_max = self.model.q_max.reshape(4, 3)
        self.q_thres = self.config.gait.q_thres_fraction * (self.q_max - self.q_min)
        self.kv = np.diag(self.config.gait.kv)
        self.kf = np.diag(self.config.gait.kf)
        self._achievable = ExactLP()
        #: Whether the joint limits are finite with q_max > q_min (what quality's checks
        #: test every tick): a precondition of the trusted (check=False) math calls.
        self._limits_ok = bool(np.isfinite(self.q_min).all() and np.isfinite(self.q_max).all()
                               and (self.q_max > self.q_min).all())
        #: Smallest joint effort limit [N·m]: the output guard's fast test.
        self._effort_bound = float(np.min(self.model.effort_max))
        if not self._effort_bound > 0:
            raise ValueError(f"the hand model needs positive joint effort limits, got {self.model.effort_max}")
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything (new run)."""
        self.mode = Mode.APPROACH
        self.breaking = -1
        self.trajectory: Trajectory | None = None
        self.t_manip0 = 0.0
        self.grasp_since: float | None = None
        self.hold_since = 0.0
        self.gait_since = 0.0
        self.qdot_des_prev = np.zeros(3)
        self.f_prev = np.zeros(12)
        self._push_b = 0.0  # ForceConfig.sliding_feedforward: the sliding finger's filtered push [N]
        self._drag_b = np.zeros(3)  # ForceConfig.sliding_feedforward_model 'full': its filtered drag [N]
        self._obs_v: np.ndarray | None = None  # this tick's _observation_vector
        self.last_normals = np.full((4, 3), np.nan)
        self.impedance.reset()
        self.lp_solver.reset()
        self.qp_solver.reset()
        if self._check_qp_solver is not None:
            self._check_qp_solver.reset()
        #: Event counters (numeric values only; see the module doc for the fault ones).
        #: ``lost_ticks`` and ``fallback_hold_ticks`` count ticks, ``last_lost_s`` is the
        #: duration of the last LOST episode that ended in a re-grasp [s].
        self.counters: dict[str, int | float] = {
            "lp_fail": 0, "qp_fail": 0, "lp_repaired": 0, "clearance_ticks": 0, "gaits": 0, "gait_aborts": 0,
            "lost_episodes": 0, "regrasps": 0, "lost_ticks": 0, "last_lost_s": 0.0,
            "lp_fail_aborts": 0, "fallback_holds": 0, "fallback_hold_ticks": 0,
            "nonfinite_obs": 0, "math_faults": 0, "nonfinite_guards": 0, "torque_clips": 0,
            "kinematics_faults": 0, "reacquire_ticks": 0, "gait_deferrals": 0, "off_track_aborts": 0,
            "reacquire_returns": 0, "tactile_faults": 0,
        }
        #: Message of the last math fault ("" if none).
        self.last_fault = ""
        self.lost_since = 0.0
        self.fallback_hold = False
        self._lp_fail_run = 0
        self._qp_fail_run = 0
        #: Per finger, the time it left the surface [s] (NaN: in contact).
        self._off_since = np.full(4, np.nan)
        #: Per finger, its fingertip centre and the outward normal at its last contact, in
        #: the object's frame (vision) (4, 3) [m], (4, 3) (NaN: never touched).
        self._anchor = np.full((4, 3), np.nan)
        self._anchor_n = np.full((4, 3), np.nan)
        #: Per finger, its joint angles at its last contact (4, 3) [rad] (NaN: never).
        self._touch_q = np.full((4, 3), np.nan)
        #: Per finger, the re-acquire's progress (GaitConfig.reacquire_stall): where its
        #: fingertip was (4, 3) [m] when it last had moved reacquire_progress toward its
        #: target, and when [s] (older than _off_since: a new episode); since when it has
        #: been in its joint-space return [s] (NaN: not returning).
        self._reacq_from = np.full((4, 3), np.nan)
        self._reacq_t = np.full(4, np.nan)
        self._return_since = np.full(4, np.nan)
        #: Per finger, until when it may not start a gait (its last one was deferred) [s].
        self._no_start_until = np.full(4, -np.inf)
        #: Since when the object has been on its trajectory (GaitConfig.track_*) [s].
        self._on_track_since = 0.0
        #: The desired motion is paused (the object was off track last tick), and the
        #: time of the last tick [s].
        self._paused = False
        self._wound = False
        self._t_prev = 0.0
        self.f_solved = np.zeros(12)
        self._f_squeeze = 0.0
        self._tau_last = np.zeros(12)
        self._desired_last: DesiredMotion | None = None
        self.gait_log: list[dict] = []
        self.q_ref: float | None = None
        self._gait_q_start = float("nan")
        self.joining = False
        self.resumed = False
        #: This tick's math validates its arguments (set by each tick, see _step).
        self._check = True

    def join(self) -> None:
        """Resume a task that is already running instead of starting one (a restarted
        controller, or one that lost track of the plant for a while).

        Decided on the next :meth:`step`: if it sees ≥ 3 fingers in contact, it skips the
        approach and the lift: it takes the object's *current* pose as the reference, holds it there for
        ``task.resume_delay`` and then rotates about z at ``task.omega`` from the current
        yaw on (the original reference is not known to a fresh controller). With fewer
        than 3 contacts on that tick it runs the normal approach (re-grasp, settle and
        lift from where the object is), whatever the later ticks see.
        """
        self.reset()
        self.joining = True

    # -------------------------------------------------------------- sensing
    def _contacts(self, obs: Observation, kin: HandKinematics) -> _Contacts:
        """The contact estimate of this tick (:func:`_contact_kernel`) from the tactile
        readings, the fingertip kinematics and the last known normals."""
        v = self._obs_v
        points, normals, jac, in_contact, bad = _contact_kernel(
            kin.tip_rotations, v[_OBS_SLICES["location"]].reshape(4, 3),
            np.array(obs.tactile.in_contact, dtype=bool), v[_OBS_SLICES["force"]],
            self.config.force.contact_threshold, self.last_normals, kin.tip_positions,
            v[_OBS_SLICES["object_pos"]], self.config.tip_radius, kin.tip_jacobians,
            kin.tip_angular_jacobians)
        return _Contacts(points, normals, jac, in_contact, v[_OBS_SLICES["force"]], bad)

    # ---------------------------------------------------------------- helpers
    def _reacquire(self, obs: Observation, kin: HandKinematics, c: _Contacts, R: np.ndarray, b: int,
                   qdot_b: np.ndarray, tau: np.ndarray, diag: Diagnostics) -> np.ndarray:
        """Move finger ``b``, off the surface for ``gait.reacquire_after``, back onto the
        object (see :class:`stack.config.GaitConfig`): toward where its fingertip last
        touched, carried along with the object's observed pose ``R``, ``obs.object_pos``,
        along the normal it had there (a target ``reacquire_standoff`` outside while the
        tip is off to the side, ``reacquire_depth`` inside once it is in front); never
        touched: horizontally toward the object's axis. q̇_des is the damped least-squares joint
        velocity of a fingertip velocity of ``reacquire_speed`` in that direction,
        clipped into (8b); eq. (9) presses along that contact's normal. A fingertip that
        has not moved ``reacquire_progress`` toward its target for ``reacquire_stall``
        is stuck (e.g. its distal link lies on the object): for up to
        ``reacquire_return_time`` it returns in joint space to the posture of its last
        touch, pressed in (:meth:`_return`), then the above starts again. Adds the
        finger's torque to ``tau`` and returns q̇_des (3,) [rad/s]."""
        g = self.config.gait
        t = obs.t
        sl = slice(3 * b, 3 * b + 3)
        tip = kin.tip_positions[b]
        if not self._reacq_t[b] >= self._off_since[b]:  # NaN or an older episode: a new one
            self._reacq_from[b] = tip
            self._reacq_t[b] = t
            self._return_since[b] = math.nan
        if not diag.faults & FAULT_BITS["reacquire"]:
            diag.faults |= FAULT_BITS["reacquire"]
            self.counters["reacquire_ticks"] += 1
        if not math.isnan(self._return_since[b]):
            qdot_des = self._return(obs, kin, c, b, qdot_b, tau, diag)
            if qdot_des is not None:
                return qdot_des
        if not math.isnan(self._anchor[b, 0]):
            n = R @ self._anchor_n[b]
            a = obs.object_pos + R @ self._anchor[b]  # fingertip centre at the last contact
            # funnel: off to the side of the contact the target stands off along n, right in
            # front of it the target is reacquire_depth inside: the tip comes back along −n
            # (a straight line from the side drags the distal link over the surface)
            d = tip - a
            side = d - d.dot(n) * n
            w = min(1.0, math.sqrt(side.dot(side)) / g.reacquire_funnel)
            e = a + (w * g.reacquire_standoff - (1.0 - w) * g.reacquire_depth) * n - tip
        else:
            e = obs.object_pos - tip
            e[2] = 0.0
            n = -e
        dist = math.sqrt(e.dot(e))
        # progress: how far the tip itself moved toward its target since the reference
        # (not the distance, which a target moving away with a pushed object keeps up)
        if dist > 1e-9 and (tip - self._reacq_from[b]).dot(e) >= g.reacquire_progress * dist:
            self._reacq_from[b] = tip
            self._reacq_t[b] = t
        elif t - self._reacq_t[b] >= g.reacquire_stall - _SLACK and not math.isnan(self._touch_q[b, 0]):
            self._return_since[b] = t  # stuck: the joint-space return, from this tick on
            qdot_des = self._return(obs, kin, c, b, qdot_b, tau, diag)
            if qdot_des is not None:
                self.counters["reacquire_returns"] += 1
                return qdot_des
        nn = math.sqrt(n.dot(n))
        if not (dist > 1e-9 and nn > 1e-9):  # degenerate (tip on the target): keep the last normal
            n = c.normals[b]
            e, dist, nn = -n, 1.0, 1.0
        self.last_normals[b] = n / nn
        c.normals[b] = self.last_normals[b]
        J = kin.tip_jacobians[b]
        v = (g.reacquire_speed / dist) * e
        qdot_des = np.clip(_dls(J, v), g.qdot_min, g.qdot_max)
        tau[sl] += self._press(b, c, qdot_b, qdot_des)
        return qdot_des

    def _return(self, obs: Observation, kin: HandKinematics, c: _Contacts, b: int, qdot_b: np.ndarray,
                tau: np.ndarray, diag: Diagnostics) -> np.ndarray | None:
        """The joint-space return of a stuck re-acquiring finger ``b`` (GaitConfig
        ``reacquire_stall``, ``reacquire_return_*``): q̇_des = gain·(q_touch + Δq_in − q)
        clipped into (8b), with Δq_in = :func:`_dls` (−reacquire_depth·n) (the touching posture,
        pressed ``reacquire_depth`` further in along the last normal n), eq. (9)'s velocity
        term without its force term; adds the torque to ``tau`` and returns q̇_des (3,)
        [rad/s]. ``None`` once that posture is reached (every joint within
        :data:`RETURN_TOLERANCE`) or the return has lasted ``reacquire_return_time``: the
        Cartesian re-acquire goes on, its stall timer restarted."""
        g = self.config.gait
        t = obs.t
        sl = slice(3 * b, 3 * b + 3)
        # the posture of the last touch, reacquire_depth further in along the contact's
        # normal (first order, with the present Jacobian: the tip pressed onto the surface)
        dq = self._touch_q[b] + _dls(kin.tip_jacobians[b], -g.reacquire_depth * c.normals[b]) - obs.q[sl]
        if (t - self._return_since[b] < g.reacquire_return_time - _SLACK
                and np.abs(dq).max() > RETURN_TOLERANCE):
            qdot_des = np.clip(g.reacquire_return_gain * dq, g.qdot_min, g.qdot_max)
            diag.faults |= FAULT_BITS["reacquire_return"]
            tau[sl] += self._press(b, c, qdot_b, qdot_des, press=False)
            return qdot_des
        self._return_since[b] = math.nan
        self._reacq_from[b] = kin.tip_positions[b]
        self._reacq_t[b] = t
        return None

    def _press(self, k: int, c: _Contacts, qdot: np.ndarray, qdot_des: np.ndarray,
               press: bool = True) -> np.ndarray:
        """Eq. (9) torque for finger k (without gravity); ``press=False``: its velocity
        term only (f_des = f_act = 0). NaN (3,) if its data is invalid (e.g. a NaN
        Jacobian): the output guard then keeps the finger's previous torque."""
        g = self.config.gait
        f_des, f_act = (g.f_des, c.force[k]) if press else (0.0, 0.0)
        try:
            return planner.velocity_force_torque(
                qdot_des, qdot, c.jacobians[k], c.normals[k], f_des, f_act, self.kv, self.kf,
                check=self._check,
            )
        except ValueError as exc:
            self.last_fault = f"eq. 9, finger {k}: {exc}"
            return np.full(3, np.nan)

    def _holders_wrench(self, c: _Contacts, b: int, qdot_b: np.ndarray, W_des: np.ndarray) -> np.ndarray:
        """What the holders carry during a gait of finger ``b`` (ForceConfig.sliding_feedforward,
        ours): ``W_des`` (6,) [N, N·m] minus the sliding finger's measured normal push −f_n n_b,
        low-pass filtered (it hops), and with the ``"full"`` model minus its friction drag
        (:meth:`_sliding_drag`, filtered the same way) and the moment of its whole force F
        about the object's position: ``W_des − (F, r × F)``. Updates the filters."""
        f = self.config.force
        f_n = float(c.force[b]) if c.in_contact[b] else 0.0
        alpha = min(1.0, self.config.control_dt / f.sliding_feedforward_time)
        self._push_b += alpha * (f_n - self._push_b)
        W_hold = W_des.copy()
        W_hold[:3] += self._push_b * c.normals[b]  # minus its force −f n_b on the object
        if f.sliding_feedforward_model == "full":
            target = self._sliding_drag(c, b, qdot_b, f_n) if f_n > 0.0 else (0.0, 0.0, 0.0)
            d, n, p, x = self._drag_b, c.normals[b], c.points[b], self._obs_v[_OBS_POS:_OBS_QUAT]
            for i in range(3):
                d[i] += alpha * (target[i] - d[i])
            Fx, Fy, Fz = (d[0] - self._push_b * n[0], d[1] - self._push_b * n[1],
                          d[2] - self._push_b * n[2])  # its force on the object [N]
            rx, ry, rz = p[0] - x[0], p[1] - x[1], p[2] - x[2]
            W_hold[:3] -= d
            W_hold[3] -= ry * Fz - rz * Fy
            W_hold[4] -= rz * Fx - rx * Fz
            W_hold[5] -= rx * Fy - ry * Fx
        return W_hold

    def _sliding_drag(self, c: _Contacts, b: int, qdot_b: np.ndarray, f_n: float) -> tuple[float, float, float]:
        """The friction force [N] the sliding finger ``b`` pressing with ``f_n`` [N] drags the
        object with (ForceConfig.sliding_feedforward_model ``"full"``): ``μ f_n v_t/‖v_t‖``, ``v_t`` the
        tangential part of the contact point's velocity relative to the object's surface
        point under it, ``J_b q̇_b − (v_o + ω_o × (p_b − x_o))`` [m/s] (joint sensors,
        vision), ``μ`` the controller's ``force.mu``; zero below 0.1 mm/s (no direction)."""
        v = self._obs_v
        p, n = c.points[b], c.normals[b]
        u = c.jacobians[b] @ qdot_b  # the finger's point
        rx, ry, rz = p[0] - v[_OBS_POS], p[1] - v[_OBS_POS + 1], p[2] - v[_OBS_POS + 2]
        wx, wy, wz = v[_OBS_ANGVEL], v[_OBS_ANGVEL + 1], v[_OBS_ANGVEL + 2]
        vx = u[0] - (v[_OBS_LINVEL] + wy * rz - wz * ry)
        vy = u[1] - (v[_OBS_LINVEL + 1] + wz * rx - wx * rz)
        vz = u[2] - (v[_OBS_LINVEL + 2] + wx * ry - wy * rx)
        vn = vx * n[0] + vy * n[1] + vz * n[2]
        tx, ty, tz = vx - vn * n[0], vy - vn * n[1], vz - vn * n[2]
        speed = math.sqrt(tx * tx + ty * ty + tz * tz)
        if not speed > 1e-4:
            return (0.0, 0.0, 0.0)
        s = self.config.force.mu * f_n / speed
        return (s * tx, s * ty, s * tz)

    def _quality(self, q: np.ndarray, c: _Contacts, free: int) -> quality.GraspQuality:
        w = self.config.quality
        return quality.grasp_quality(q, self.q_min, self.q_max, c.points, free, w1=w.w1, w2=w.w2,
                                     check=self._check)

    # ------------------------------------------------------------------ step
    def step(self, obs: Observation) -> tuple[TorqueCommand, Diagnostics]:
        """One control tick: observation in, torque command and diagnostics out.

        Never raises on bad data and never returns a non-finite torque (see the module
        doc, "Faults")."""
        c_start = time.thread_time()  # outside the wall-clock window: a syscall, ≈ 2 µs here
        t_start = time.perf_counter()
        self._obs_v = _observation_vector(obs)
        if self._obs_v is None:
            self.counters["nonfinite_obs"] += 1
            return self._safe_output(obs, t_start, c_start, FAULT_BITS["nonfinite_obs"])
        diag = Diagnostics()
        try:
            tau = self._step(obs, diag, t_start)
        except ValueError as exc:  # a zero quaternion, collinear contacts (eq. 2)
            self.counters["math_faults"] += 1
            self.last_fault = f"{type(exc).__name__}: {exc}"
            if self.counters["math_faults"] in (1, 10, 100) or self.counters["math_faults"] % 1000 == 0:
                log.warning("math fault #%d at t = %.3f s (last command held): %s",
                            self.counters["math_faults"], obs.t, self.last_fault)
            return self._safe_output(obs, t_start, c_start, FAULT_BITS["math_fault"])
        if not np.abs(tau).max() <= self._effort_bound:  # False for NaN too: one reduction
            self._guard(tau, diag)
        self._tau_last = tau.copy()
        diag.times["total"] = time.perf_counter() - t_start
        diag.times["cpu"] = time.thread_time() - c_start
        return TorqueCommand(obs.tick, tau), diag

    def _guard(self, tau: np.ndarray, diag: Diagnostics) -> None:
        """Slow path of the output guard (in place): fingers with a non-finite torque keep
        their previous one, then every joint is saturated to ±effort_max (URDF)."""
        t4 = tau.reshape(4, 3)
        bad = ~np.isfinite(t4).all(axis=1)
        if bad.any():
            self.counters["nonfinite_guards"] += 1
            diag.faults |= FAULT_BITS["nonfinite_guard"]
            t4[bad] = self._tau_last.reshape(4, 3)[bad]
        if (np.abs(tau) > self.model.effort_max).any():
            self.counters["torque_clips"] += 1
            diag.faults |= FAULT_BITS["torque_clip"]
            np.clip(tau, -self.model.effort_max, self.model.effort_max, out=tau)

    def _safe_output(self, obs: Observation, t_start: float, c_start: float,
                     bit: int) -> tuple[TorqueCommand, Diagnostics]:
        """The last finite torque command (zero before the first); the state is not
        touched here (a math fault keeps what its tick had updated before it)."""
        diag = Diagnostics(mode=self.mode, breaking=self.breaking, forces=self.f_prev.copy(),
                           desired=self._desired_last, faults=bit)
        diag.times = {"kinematics": 0.0, "quality": 0.0, "lp": 0.0, "qp": 0.0,
                      "total": time.perf_counter() - t_start, "cpu": time.thread_time() - c_start}
        return TorqueCommand(obs.tick, self._tau_last.copy()), diag

    def _step(self, obs: Observation, diag: Diagnostics, t_start: float) -> np.ndarray:
        """The control law of one tick (finite observation); returns τ (12,) [N·m]."""
        cfg = self.config
        q = self._obs_v[:12].reshape(4, 3)  # contiguous float64 views (the kernels' layout)
        qdot = self._obs_v[12:24].reshape(4, 3)
        kin = self.model.kinematics(self._obs_v[:12], check=False)  # finite: _observation_vector
        c = self._contacts(obs, kin)
        if c.bad_location.any():  # a tactile fault: the finger keeps its last normal
            self.counters["tactile_faults"] += 1
            diag.faults |= FAULT_BITS["tactile_fault"]
            self.last_fault = (f"zero tactile location of finger(s) {np.flatnonzero(c.bad_location).tolist()} in "
                               "contact: last normal kept")
        broken = None
        if not np.isfinite(c.jacobians).all():  # a model fault: that finger cannot be used
            broken = ~np.isfinite(c.jacobians).all(axis=(1, 2))
            c.in_contact &= ~broken
            # finite stand-ins for its point and normal (e.g. a NaN tip placement): it is in
            # no contact and the quality's free finger (below), so the control law uses
            # neither, but the quality and force-QP helpers check every row
            c.points[broken] = self._obs_v[_OBS_SLICES["object_pos"]]
            c.normals[broken & ~np.isfinite(c.normals).all(axis=1)] = (0.0, 0.0, 1.0)
            self.counters["kinematics_faults"] += 1
            diag.faults |= FAULT_BITS["kinematics_fault"]
            self.last_fault = f"non-finite contact Jacobian of finger(s) {np.flatnonzero(broken).tolist()}"
        # Trusted math (check=False) when the contact estimate and f_prev are finite, every
        # Jacobian is, and the limits are valid; else the validating calls as before.
        self._check = not (self._limits_ok and broken is None and np.isfinite(c.points).all()
                           and np.isfinite(self.f_prev).all())
        t_kin = time.perf_counter()
        diag.in_contact = c.in_contact.copy()
        tau = kin.gravity.copy()  # N(q) for every finger, the breaking one too (eq. 9 has none: ours)
        n_contact = int(np.count_nonzero(c.in_contact))
        times = {"kinematics": t_kin - t_start, "quality": 0.0, "lp": 0.0, "qp": 0.0}
        diag.times = times

        if self.mode == Mode.APPROACH and self.joining:  # join(): decided on its first tick
            if n_contact >= 3:
                self._resume(obs, c)
            else:
                self.joining = False  # the normal approach and lift from where the object is
        if self.mode == Mode.APPROACH:
            self._approach(obs, kin, c, tau)
            if self.mode == Mode.APPROACH:
                diag.mode = self.mode
                return tau
            tau[:] = kin.gravity  # it holds from this tick on: no approach spring on top of J_hᵀ f*

        # ---- the desired object motion (off track, GaitConfig.track_*, it pauses:
        # TaskConfig.pause_off_track); where each finger touches the object, in the object's
        # frame (vision), how long each finger has been off the surface (re-acquire, see
        # GaitConfig), and the tracking error (vision vs. trajectory): _tracking_kernel
        if self._paused:
            self.t_manip0 += obs.t - self._t_prev  # the trajectory's clock stands still
        self._t_prev = obs.t
        des = self.trajectory(obs.t - self.t_manip0)
        if self._paused:
            des = des.at_rest()
        R, e, e_dot, far, ok = _tracking_kernel(
            self._obs_v, kin.tip_positions, c.normals, self._obs_v[:12], c.in_contact,
            float(obs.t), cfg.gait.reacquire_after, self._anchor, self._anchor_n, self._touch_q, self._off_since,
            des.position, des.rotation, des.velocity, des.angular_velocity)
        if not ok:
            raise ValueError("zero quaternion")
        if broken is not None:
            far &= ~broken
        ep, eo, ev = e[:3], e[3:], e_dot[:3]
        g = cfg.gait
        on_track = (math.sqrt(ep.dot(ep)) <= g.track_position_error
                    and math.sqrt(eo.dot(eo)) <= g.track_orientation_error
                    and math.sqrt(ev.dot(ev)) <= g.track_velocity_error)
        if not on_track:
            diag.faults |= FAULT_BITS["off_track"]
            self._on_track_since = math.inf
        elif self._on_track_since > obs.t:
            self._on_track_since = obs.t
        if self._wound:  # set from the last tick's Q_h (below)
            diag.faults |= FAULT_BITS["wound"]
        self._paused = (cfg.task.pause_off_track and not on_track) or self._wound
        settled_on_track = obs.t - self._on_track_since >= g.track_dwell - _SLACK

        # ---- mode transitions on contact loss, a persistent QP failure, or off track
        if self.mode == Mode.GAIT:
            holders = [k for k in range(4) if k != self.breaking]
            if (not c.in_contact[holders].all() or self.fallback_hold
                    or (broken is not None and broken[self.breaking])):
                self._end_gait(obs.t, "abort", diag, q, c)
            elif not on_track:
                self.counters["off_track_aborts"] += 1
                self._end_gait(obs.t, "abort", diag, q, c)
        if n_contact < 3:
            if self.mode != Mode.LOST:
                self.counters["lost_episodes"] += 1
                self.lost_since = obs.t
            self.mode = Mode.LOST
            self.counters["lost_ticks"] += 1
        elif self.mode == Mode.LOST:
            self.mode = Mode.HOLD
            self.hold_since = obs.t
            self.counters["regrasps"] += 1
            self.counters["last_lost_s"] = obs.t - self.lost_since
        if self.mode == Mode.HOLD:  # QualityConfig.min_hold_time counts from all four holding
            if n_contact < 4:
                self.hold_since = math.inf
            elif self.hold_since == math.inf:
                self.hold_since = obs.t

        # ---- grasp quality (Sec. 3) and gait trigger
        t_q0 = time.perf_counter()
        limp = int(np.flatnonzero(broken)[0]) if broken is not None else -1  # free in Q: its point unused
        if self.mode == Mode.HOLD:
            cand = limp if limp >= 0 else quality.select_breaking_finger(
                q, self.q_min, self.q_max, c.points, cfg.quality.w1, cfg.quality.w2, check=self._check)
            gq = self._quality(q, c, cand)
            if self.q_ref is None and n_contact == 4:
                self.q_ref = gq.Q
            delta_q = (cfg.quality.delta_q if cfg.quality.delta_q is not None
                       else (self.q_ref if self.q_ref is not None else -np.inf) - cfg.quality.delta_q_drop)
            # a wound hand (TaskConfig.pause_wound) gaits whatever Q: its motion waits for them
            if (cfg.task.gaits and n_contact == 4 and (gq.Q < delta_q or self._wound)
                    and obs.t - self.hold_since >= cfg.quality.min_hold_time - _SLACK and not self.fallback_hold
                    and settled_on_track):
                start, q_start = cand, gq.Q
                if obs.t < self._no_start_until[cand]:  # its last gait deferred or aborted: another finger
                    blocked = [k for k in range(4) if obs.t < self._no_start_until[k]]
                    start = quality.select_breaking_finger(q, self.q_min, self.q_max, c.points, cfg.quality.w1,
                                                           cfg.quality.w2, exclude=blocked, check=self._check)
                    if start >= 0:  # the diagnostics report the finger that starts
                        gq = self._quality(q, c, start)
                        q_start = gq.Q
                if start >= 0:
                    self.mode = Mode.GAIT
                    self.breaking = start
                    self.gait_since = obs.t
                    self.qdot_des_prev = np.zeros(3)
                    self._push_b = 0.0
                    self._drag_b[:] = 0.0
                    self._gait_q_start = q_start
                    self._lp_fail_run = 0
                    self.counters["gaits"] += 1
                    diag.gait_event = "start"
        elif self.mode == Mode.GAIT:
            gq = self._quality(q, c, self.breaking)
        else:
            gq = self._quality(q, c, max(limp, 0)) if n_contact >= 3 else None
        if gq is not None:
            diag.Q, diag.Q_o, diag.Q_h = gq.Q, gq.Q_o, gq.Q_h
            # TaskConfig.pause_wound (ours): the hand's manipulability (eq. 1) is too low,
            # the desired motion waits for the gaits to raise it (with hysteresis)
            floor = cfg.task.pause_wound
            if floor is not None and cfg.task.gaits:
                if self._wound:
                    self._wound = gq.Q_h < floor + cfg.task.pause_wound_hysteresis
                else:
                    self._wound = gq.Q_h < floor
        times["quality"] = time.perf_counter() - t_q0

        # ---- gait planner for the breaking finger (Sec. 4.2, eq. 6-9)
        if self.mode == Mode.GAIT:
            b = self.breaking
            sl = slice(3 * b, 3 * b + 3)
            t_lp0 = time.perf_counter()
            g = cfg.gait
        if self.mode == Mode.GAIT and far[b]:  # off the surface too long: no LP (ours)
            qdot_des = self._reacquire(obs, kin, c, R, b, qdot[b], tau, diag)
            self.qdot_des_prev = qdot_des
            diag.qdot_des = qdot_des
            times["lp"] = time.perf_counter() - t_lp0
        elif self.mode == Mode.GAIT:
            p_static = c.points[quality.OTHER_FINGERS[b]]  # the three static contacts
            # J_b: the Jacobian of the fingertip sphere's point at the contact, for eq. (6)-(7)
            # as for (8c) and (9). Our reading: the paper's "J(q_Ib)" does not say which point;
            # the contact location on the object moves with the tip centre when the sphere
            # slides, so this J differs from that by the rolling term −r (ω × n), in the
            # tangential rows only ((8c) and the normal force of (9) are the same either way)
            a = c.jacobians[b].T @ c.normals[b]
            try:
                coef = quality.quality_rate_coefficients(
                    p_static, c.points[b], c.jacobians[b], q[b], self.q_min[b], self.q_max[b],
                    self.q_thres[b], cfg.quality.w1, cfg.quality.w2, check=self._check)
                obj = coef  # the LP's objective (8a): eq. 7's c, with the distal-clearance term (ours)
                if g.clearance_weight > 0.0:
                    cl = planner.distal_clearance(kin.tip_rotations[b], self.model.distal_axes[b],
                                                  kin.tip_angular_jacobians[b], c.normals[b], check=self._check)
                    obj = planner.clearance_coefficients(coef, cl, g.clearance_weight, g.clearance_on)
                    if obj is not coef:
                        self.counters["clearance_ticks"] += 1
                glp = planner.build_gait_lp(obj, a, self.qdot_des_prev, g.qdot_min, g.qdot_max, g.sigma,
                                            check=self._check)
            except ValueError as exc:  # non-finite data (e.g. a NaN Jacobian): LP not solvable
                glp = None
                diag.lp_status = "invalid"
                self.last_fault = f"gait LP: {exc}"
            if glp is not None:
                sol = self.lp_solver.solve(glp.lp)
                diag.lp_status = sol.status
                diag.lp_repaired = glp.repaired
                self.counters["lp_repaired"] += int(glp.repaired)
            lp_solved = glp is not None and sol.success
            if lp_solved:
                qdot_des = sol.x
                self._lp_fail_run = 0
            else:
                self.counters["lp_fail"] += 1
                self._lp_fail_run += 1
                diag.faults |= FAULT_BITS["lp_fail"]
                if glp is not None:
                    qdot_des = np.clip(self.qdot_des_prev, glp.lp.lb, glp.lp.ub)
                else:  # no LP box this tick: the previous velocity within (8b)
                    qdot_des = np.clip(self.qdot_des_prev, g.qdot_min, g.qdot_max)
                    coef = np.full(3, np.nan)  # Q̇ unknown
            times["lp"] = time.perf_counter() - t_lp0
            self.qdot_des_prev = qdot_des
            diag.qdot_des = qdot_des
            diag.qdot_rate = float(coef @ qdot_des)  # Q̇ of eq. (7), what Fig. 8 shows
            if self._lp_fail_run >= cfg.fault.lp_fail_abort_ticks and diag.gait_event != "start":
                # persistent LP failure: abort (not on the gait's first tick: its start is
                # reported); the finger presses back in the force stage
                self.counters["lp_fail_aborts"] += 1
                self._end_gait(obs.t, "abort", diag, q, c)
            else:
                tau[sl] += self._press(b, c, qdot[b], qdot_des)
                elapsed = obs.t - self.gait_since
                # the rate compared with δ is that of the LP's objective (Q̇ while the
                # clearance term is off)
                if g.termination == "achievable" and glp is not None:
                    best = self._achievable.solve(LinearProgram(
                        -obj, a, 0.0, np.full(3, g.qdot_min), np.full(3, g.qdot_max)))
                    rate = -best.objective if best.success else float("nan")
                    diag.qdot_achievable = rate
                else:  # a tick without a solved LP: its q̇_des is no optimum, the gait does not end on it
                    rate = float(obj @ qdot_des) if lp_solved else float("nan")
                done = (elapsed >= g.min_duration - _SLACK and rate < g.delta) or elapsed >= g.max_duration - _SLACK
                if done and c.in_contact[b]:
                    self._end_gait(obs.t, "end", diag, q, c)
                    # it holds from this tick on: J_bᵀ f*_b below instead of this eq. (9) torque
                    tau[sl] = kin.gravity[sl]

        # ---- manipulation controller (Sec. 5, eq. 11-12)
        t_qp0 = time.perf_counter()
        diag.desired = des
        self._desired_last = des
        diag.pose_error = e
        # the integral of eq. (11) advances by control_dt per answered tick (a tick answered
        # with the last command, see "Faults", does not advance it)
        W_des = self.impedance.desired_wrench(e, e_dot, cfg.control_dt, cfg.impedance.mass_estimate,
                                              des.acceleration, check=False)
        active = c.in_contact.copy()
        W_hold = W_des  # what the holders carry
        if self.mode == Mode.GAIT:
            active[self.breaking] = False
            if cfg.force.sliding_feedforward:
                W_hold = self._holders_wrench(c, self.breaking, qdot[self.breaking], W_des)
        fqp, sol = self._solve_forces(c, active, W_hold, diag)
        if diag.gait_event == "start" and (sol is None or not sol.success
                                           or self._holders_overloaded(kin, c, fqp.forces(sol.x))
                                           or self._converged_overloaded(kin, c, active, W_hold)):
            # the holders would be overloaded, or their forces are unknown (QP not solved):
            # the start is taken back and the tick solved again with four holders. Only that
            # solve counts (QP failures, FaultConfig.qp_fail_hold_ticks): one per tick
            b = self.breaking
            self._defer_gait(obs.t, diag)
            tau[3 * b:3 * b + 3] = kin.gravity[3 * b:3 * b + 3]  # no eq. (9) torque: it holds again
            active[b] = c.in_contact[b]
            fqp, sol = self._solve_forces(c, active, W_des, diag)
        f_star = self._apply_forces(obs, c, active, fqp, sol, diag)
        self.f_prev = f_star
        diag.forces = f_star
        times["qp"] = time.perf_counter() - t_qp0
        # τ = J_hᵀ f* + N(q) (Sec. 5, joint-level torque control) for the active fingers:
        # one batched product, bit for bit the per-finger J_kᵀ f*_k
        jtf = np.matmul(c.jacobians.transpose(0, 2, 1), f_star.reshape(4, 3, 1)).reshape(12)
        act = active.tolist()
        if all(act):
            tau += jtf
        else:
            for k in range(4):
                sl = slice(3 * k, 3 * k + 3)
                if act[k]:
                    tau[sl] += jtf[sl]
                elif self.mode == Mode.GAIT and k == self.breaking:
                    continue
                elif broken is not None and broken[k]:
                    continue  # limp: gravity only (below)
                elif far[k]:
                    self._reacquire(obs, kin, c, R, k, qdot[k], tau, diag)
                else:
                    tau[sl] += self._press(k, c, qdot[k], np.zeros(3))

        if broken is not None:  # limp: gravity only (it is out of the QP, so it must not push)
            for k in np.flatnonzero(broken).tolist():
                tau[3 * k:3 * k + 3] = kin.gravity[3 * k:3 * k + 3]
        diag.mode = self.mode
        diag.breaking = self.breaking
        return tau

    def _solve_forces(self, c: _Contacts, active: np.ndarray, W_des: np.ndarray,
                      diag: Diagnostics) -> tuple[forces.ForceQP | None, Solution | None]:
        """The force QP (eq. 12) of the fingers ``active`` for the wrench ``W_des`` and its
        solution (both ``None`` when the data make it unsolvable, e.g. non-finite); sets
        ``diag.qp_status``, counts nothing (:meth:`_apply_forces` does)."""
        f = self.config.force
        try:
            fqp = self._build_force_qp(c, active, W_des, (f.alpha1, f.alpha2, f.alpha3))
        except ValueError as exc:  # non-finite data: QP not solvable
            diag.qp_status = "invalid"
            self.last_fault = f"force QP: {exc}"
            return None, None
        sol = self.qp_solver.solve(fqp.qp)
        diag.qp_status = sol.status
        return fqp, sol

    def _build_force_qp(self, c: _Contacts, active: np.ndarray, W_des: np.ndarray,
                        alpha: tuple[float, float, float]) -> forces.ForceQP:
        """The force QP (eq. 12) of this tick's contacts for the fingers ``active``, the
        wrench ``W_des`` and the weights ``alpha`` (ValueError on data it cannot take)."""
        f = self.config.force
        return forces.build_force_qp(c.points, c.normals, self._obs_v[_OBS_SLICES["object_pos"]], active, W_des,
                                     self.f_prev, f.mu, alpha, f.f_min, check=self._check)

    def _apply_forces(self, obs: Observation, c: _Contacts, active: np.ndarray, fqp: forces.ForceQP | None,
                      sol: Solution | None, diag: Diagnostics) -> np.ndarray:
        """Contact forces f* (12,) [N] of the fingers ``active`` from the force QP's
        solution (:meth:`_solve_forces`), or the fallbacks of a failed one (see the module
        doc, "Faults"): one tick's QP outcome, counted."""
        cfg = self.config
        f = cfg.force
        if fqp is not None and sol.success:
            f_star = fqp.forces(sol.x)
            self._qp_fail_run = 0
            self.f_solved = f_star
            self.fallback_hold = False
        else:
            self.counters["qp_fail"] += 1
            self._qp_fail_run += 1
            diag.faults |= FAULT_BITS["qp_fail"]
            if not self.fallback_hold and self._qp_fail_run >= cfg.fault.qp_fail_hold_ticks:
                self.fallback_hold = True
                self.counters["fallback_holds"] += 1
                # squeeze of the fallback: the mean normal force of the last solved QP
                fn = -(self.f_solved.reshape(4, 3) * c.normals).sum(axis=1)
                self._f_squeeze = max(f.f_min, float(fn[fn > 0].mean()) if (fn > 0).any() else 0.0)
                log.warning("fallback hold at t = %.3f s: %d consecutive force-QP failures (last: %s)",
                            obs.t, self._qp_fail_run, diag.qp_status)
            if self.fallback_hold:
                self.counters["fallback_hold_ticks"] += 1
                diag.faults |= FAULT_BITS["fallback_hold"]
                if fqp is not None:
                    f_star = _wrench_forces(fqp, c.normals, active, self._f_squeeze, f.alpha1, f.alpha3)
                else:
                    f_star = self.f_prev * np.repeat(active, 3)
            else:
                f_star = self.f_prev * np.repeat(active, 3)
        return f_star

    def _holders_overloaded(self, kin: HandKinematics, c: _Contacts, f_star: np.ndarray) -> bool:
        """Whether the holders of a starting gait would need more than
        ``gait.start_torque_fraction`` of a joint's effort limit: τ = J_kᵀ f*_k + N(q)
        for every finger but the breaking one (see :class:`stack.config.GaitConfig`)."""
        limit = self.config.gait.start_torque_fraction * self.model.effort_max
        for k in range(4):
            if k == self.breaking:
                continue
            sl = slice(3 * k, 3 * k + 3)
            if (np.abs(c.jacobians[k].T @ f_star[sl] + kin.gravity[sl]) > limit[sl]).any():
                return True
        return False

    def _converged_overloaded(self, kin: HandKinematics, c: _Contacts, active: np.ndarray,
                              W_hold: np.ndarray) -> bool:
        """``gait.start_check_forces = "converged"``: whether the holders' forces that the
        force QP converges to (eq. 12 without its α2 term) overload them as in
        :meth:`_holders_overloaded`; ``False`` with ``"first_tick"`` or when that QP is
        not solved (the start tick's own QP decided then)."""
        if self._check_qp_solver is None:
            return False
        f = self.config.force
        fqp = self._build_force_qp(c, active, W_hold, (f.alpha1, 0.0, f.alpha3))
        sol = self._check_qp_solver.solve(fqp.qp)
        return sol.success and self._holders_overloaded(kin, c, fqp.forces(sol.x))

    def _defer_gait(self, t: float, diag: Diagnostics) -> None:
        """Take back this tick's gait start (the holders would be overloaded): HOLD, and
        the finger may not start a gait for ``gait.start_retry_after``."""
        self._no_start_until[self.breaking] = t + self.config.gait.start_retry_after
        self.mode = Mode.HOLD
        self.breaking = -1
        self.qdot_des_prev = np.zeros(3)
        self.counters["gaits"] -= 1
        self.counters["gait_deferrals"] += 1
        diag.gait_event = ""
        diag.faults |= FAULT_BITS["gait_deferred"]
        diag.qdot_des = np.full(3, np.nan)
        diag.qdot_rate = diag.qdot_achievable = float("nan")
        # the gait LP of this tick (eq. 8) belongs to the gait that did not start: its
        # failure or repair is not counted either
        if diag.faults & FAULT_BITS["lp_fail"]:
            self.counters["lp_fail"] -= 1
            diag.faults &= ~FAULT_BITS["lp_fail"]
        self.counters["lp_repaired"] -= int(diag.lp_repaired)
        self._lp_fail_run = 0
        diag.lp_status, diag.lp_repaired = "", False

    # ---------------------------------------------------------------- phases
    def _approach(self, obs: Observation, kin: HandKinematics, c: _Contacts, tau: np.ndarray) -> None:
        """Close the fingers: a Cartesian spring pulls each tip toward the object's axis at
        the object's height (ours, not in the paper)."""
        a = self.config.approach
        target = obs.object_pos
        for k in range(4):
            sl = slice(3 * k, 3 * k + 3)
            J = kin.tip_jacobians[k]
            v = J @ obs.qdot[sl]
            F = a.stiffness * (target - kin.tip_positions[k]) - a.damping * v
            tau[sl] += J.T @ F
        grasping = bool((c.force > a.grasp_force).all())
        if not grasping:
            self.grasp_since = None
            return
        if self.grasp_since is None:
            self.grasp_since = obs.t
        if obs.t - self.grasp_since >= a.settle_time - _SLACK:
            tk = self.config.task
            R0 = quat_to_matrix(*obs.object_quat)
            self.trajectory = Trajectory(obs.object_pos, R0, tk.lift, tk.lift_time, tk.omega,
                                         tk.rotate_delay)
            self.t_manip0 = obs.t
            self.mode = Mode.HOLD
            self.hold_since = obs.t
            self.f_prev = (-c.normals * c.force[:, None]).reshape(12)

    def _resume(self, obs: Observation, c: _Contacts) -> None:
        """Join a running task (see :meth:`join`): hold the current pose, then rotate."""
        tk = self.config.task
        R0 = quat_to_matrix(*obs.object_quat)
        self.trajectory = Trajectory(obs.object_pos, R0, 0.0, tk.lift_time, tk.omega, tk.resume_delay)
        self.t_manip0 = obs.t
        self.mode = Mode.HOLD
        self.hold_since = obs.t
        self.f_prev = (-c.normals * c.force[:, None] * c.in_contact[:, None]).reshape(12)
        self.joining = False
        self.resumed = True

    def _end_gait(self, t: float, kind: str, diag: Diagnostics, q: np.ndarray, c: _Contacts) -> None:
        b = self.breaking
        q_end = float("nan")
        if c.in_contact[quality.OTHER_FINGERS[b]].all():  # a real triangle
            try:
                q_end = self._quality(q, c, b).Q
            except ValueError:  # collinear holders (eq. 2): the gait ends all the same
                pass
        self.gait_log.append({"finger": b, "start": self.gait_since, "end": t, "kind": kind,
                              "Q_start": self._gait_q_start, "Q_end": q_end})
        if kind == "abort":  # not the same start again at once (GaitConfig.abort_retry_after)
            self.counters["gait_aborts"] += 1
            self._no_start_until[b] = t + self.config.gait.abort_retry_after
        self.mode = Mode.HOLD
        self.breaking = -1
        self.hold_since = t
        self.qdot_des_prev = np.zeros(3)
        diag.gait_event = kind
