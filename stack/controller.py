"""The dual-stage controller (paper Fig. 1): grasp quality → gait planner for the
breaking finger (Sec. 4), force optimisation for the holding fingers (Sec. 5).

:class:`DualStageController` takes an :class:`~stack.messages.Observation` and returns a
:class:`~stack.messages.TorqueCommand` plus :class:`Diagnostics`. It never sees the
object's shape or mass: contacts come from the fingertip tactile readings through the
known fingertip sphere, the object's pose and twist from "vision".

Gait state machine (explicit, see :class:`Mode`)::

    APPROACH --all 4 fingers press for settle_time--> HOLD
    APPROACH --joining a running task (join()), >= 3 fingers in contact--> HOLD (resumed)
    HOLD --Q < δ_Q, all 4 in contact, gaits on, held ≥ min_hold_time--> GAIT(k)
    GAIT(k) --Q̇* < δ after min_duration, or max_duration, and k in contact--> HOLD
    GAIT(k) --a holding finger loses contact--> HOLD (gait aborted, k presses back)
    HOLD/GAIT --fewer than 3 fingers in contact--> LOST (all fingers press back)
    LOST --≥ 3 in contact--> HOLD

A finger out of contact while not gaiting is driven back onto the surface along its
last sensed normal by the force part of eq. (9) (with q̇_des = 0).
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import forces, planner, quality
from .config import ControllerConfig
from .messages import Observation, TorqueCommand
from .model import HandKinematics, HandModel
from .solvers import make_lp_solver, make_qp_solver
from .solvers.exact import ExactLP
from .solvers.problems import LinearProgram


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
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class DesiredMotion:
    """Desired object motion at one instant (world frame)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    rotation: np.ndarray
    angular_velocity: np.ndarray
    yaw: float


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
        qdot_rate: LP optimum Q̇* = cᵀq̇_des of the gait LP (eq. 8) [1/s], NaN outside gaits.
        qdot_des: Planned joint velocity of the breaking finger (3,) [rad/s], NaN outside gaits.
        qdot_achievable: Best Q̇ over (8b)+(8c) without (8d) [1/s], NaN outside gaits.
        lp_status, qp_status: Solver status strings ("" when not solved this tick).
        lp_repaired: Whether the gait LP box was repaired (see planner.build_gait_lp).
        pose_error: Object pose error x_o − x_des (6,) [m, rad].
        forces: Optimised contact forces f* (12,) [N] (force on the object).
        in_contact: Contact flags used (4,).
        desired: Desired object motion this tick (None before manipulation).
        times: Per-stage compute time [s]: kinematics, quality, lp, qp, total.
        gait_event: "start" / "end" / "abort" when a gait started/ended this tick.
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

    def to_vector(self) -> np.ndarray:
        """Flat float64 vector in the :data:`DIAG_FIELDS` layout."""
        d = self.desired
        t = self.times
        parts = [
            self.mode, self.breaking, self.Q, self.Q_o, self.Q_h, self.qdot_rate, self.qdot_des,
            self.lp_status in ("", "solved"), self.qp_status in ("", "solved"), self.lp_repaired,
            GAIT_EVENTS[self.gait_event], d is not None, self.pose_error,
            d.position if d is not None else np.full(3, np.nan), d.yaw if d is not None else np.nan,
            self.forces, self.in_contact, t.get("kinematics", 0.0), t.get("quality", 0.0),
            t.get("lp", 0.0), t.get("qp", 0.0), t.get("total", 0.0),
        ]
        return np.hstack([np.asarray(x, dtype=float).ravel() for x in parts])


#: Layout of :meth:`Diagnostics.to_vector`: (name, length). This is what telemetry carries
#: and what :class:`stack.experiment.Recorder` stores per tick.
DIAG_FIELDS: tuple[tuple[str, int], ...] = (
    ("mode", 1), ("breaking", 1), ("Q", 1), ("Q_o", 1), ("Q_h", 1), ("qdot_rate", 1),
    ("qdot_des", 3), ("lp_ok", 1), ("qp_ok", 1), ("lp_repaired", 1), ("gait_event", 1),
    ("manipulating", 1), ("pose_error", 6), ("des_pos", 3), ("des_yaw", 1), ("forces", 12),
    ("in_contact", 4), ("t_kinematics", 1), ("t_quality", 1), ("t_lp", 1), ("t_qp", 1), ("tick_s", 1),
)
DIAG_SIZE = sum(n for _, n in DIAG_FIELDS)
#: gait_event codes in :data:`DIAG_FIELDS`.
GAIT_EVENTS = {"": 0, "start": 1, "end": 2, "abort": 3}


@dataclass
class _Contacts:
    """Contact estimate from tactile readings and the known fingertip sphere."""

    points: np.ndarray  # (4, 3) [m]
    normals: np.ndarray  # (4, 3) outward object normals
    jacobians: np.ndarray  # (4, 3, 3) contact-point Jacobians [m/rad]
    in_contact: np.ndarray  # (4,) bool
    force: np.ndarray  # (4,) [N]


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
        self.last_normals = np.full((4, 3), np.nan)
        self.impedance.reset()
        self.lp_solver.reset()
        self.qp_solver.reset()
        self.counters = {"lp_fail": 0, "qp_fail": 0, "lp_repaired": 0, "gaits": 0, "gait_aborts": 0}
        self.gait_log: list[dict] = []
        self.q_ref: float | None = None
        self._gait_q_start = float("nan")
        self.joining = False
        self.resumed = False

    def join(self) -> None:
        """Resume a task that is already running instead of starting one (a restarted
        controller, or one that lost track of the plant for a while).

        The next :meth:`step` that sees ≥ 3 fingers in contact skips the approach and the
        lift: it takes the object's *current* pose as the reference, holds it there for
        ``task.resume_delay`` and then rotates about z at ``task.omega`` from the current
        yaw on (the original reference is not known to a fresh controller). With fewer
        than 3 contacts it runs the normal approach (re-grasp and lift from where the
        object is).
        """
        self.reset()
        self.joining = True

    # -------------------------------------------------------------- sensing
    def _contacts(self, obs: Observation, kin: HandKinematics) -> _Contacts:
        r = self.config.tip_radius
        tac = obs.tactile
        force = np.asarray(tac.normal_force, dtype=float)
        in_contact = np.asarray(tac.in_contact, bool) & (force > self.config.force.contact_threshold)
        last = self.last_normals
        for k, touching in enumerate(in_contact.tolist()):
            if touching:
                u = kin.tip_rotations[k] @ tac.location[k]
                u = u / math.sqrt(u.dot(u))  # == u / np.linalg.norm(u)
                last[k] = -u
            elif math.isnan(last[k, 0]):
                # never touched: assume the surface faces the tip from the object's axis
                d = kin.tip_positions[k] - obs.object_pos
                d[2] = 0.0
                last[k] = d / max(np.linalg.norm(d), 1e-9)
        normals = last.copy()
        points = kin.tip_positions - r * normals
        jac = kin.point_jacobians(points)
        return _Contacts(points, normals, jac, in_contact, force)

    # ---------------------------------------------------------------- helpers
    def _press(self, k: int, c: _Contacts, qdot: np.ndarray, qdot_des: np.ndarray) -> np.ndarray:
        """Eq. (9) torque for finger k (without gravity)."""
        g = self.config.gait
        return planner.velocity_force_torque(
            qdot_des, qdot, c.jacobians[k], c.normals[k], g.f_des, c.force[k], self.kv, self.kf
        )

    def _quality(self, q: np.ndarray, c: _Contacts, free: int) -> quality.GraspQuality:
        w = self.config.quality
        return quality.grasp_quality(q, self.q_min, self.q_max, c.points, free, w1=w.w1, w2=w.w2)

    # ------------------------------------------------------------------ step
    def step(self, obs: Observation) -> tuple[TorqueCommand, Diagnostics]:
        """One control tick: observation in, torque command and diagnostics out."""
        t_start = time.perf_counter()
        cfg = self.config
        diag = Diagnostics()
        q = obs.q.reshape(4, 3)
        qdot = obs.qdot.reshape(4, 3)
        kin = self.model.kinematics(obs.q)
        c = self._contacts(obs, kin)
        t_kin = time.perf_counter()
        diag.in_contact = c.in_contact.copy()
        tau = kin.gravity.copy()
        n_contact = int(c.in_contact.sum())
        times = {"kinematics": t_kin - t_start, "quality": 0.0, "lp": 0.0, "qp": 0.0}

        if self.mode == Mode.APPROACH and self.joining and n_contact >= 3:
            self._resume(obs, c)
        if self.mode == Mode.APPROACH:
            self._approach(obs, kin, c, tau)
            if self.mode == Mode.APPROACH:
                diag.mode = self.mode
                times["total"] = time.perf_counter() - t_start
                diag.times = times
                return TorqueCommand(obs.tick, tau), diag

        # ---- mode transitions on contact loss
        if self.mode == Mode.GAIT:
            holders = [k for k in range(4) if k != self.breaking]
            if not c.in_contact[holders].all():
                self._end_gait(obs.t, "abort", diag, q, c)
        if n_contact < 3:
            self.mode = Mode.LOST
        elif self.mode == Mode.LOST:
            self.mode = Mode.HOLD
            self.hold_since = obs.t

        # ---- grasp quality (Sec. 3) and gait trigger
        t_q0 = time.perf_counter()
        if self.mode == Mode.HOLD:
            cand = quality.select_breaking_finger(q, self.q_min, self.q_max, c.points,
                                                  cfg.quality.w1, cfg.quality.w2)
            gq = self._quality(q, c, cand)
            if self.q_ref is None and n_contact == 4:
                self.q_ref = gq.Q
            delta_q = (cfg.quality.delta_q if cfg.quality.delta_q is not None
                       else (self.q_ref if self.q_ref is not None else -np.inf) - cfg.quality.delta_q_drop)
            if (cfg.task.gaits and n_contact == 4 and gq.Q < delta_q
                    and obs.t - self.hold_since >= cfg.quality.min_hold_time):
                self.mode = Mode.GAIT
                self.breaking = cand
                self.gait_since = obs.t
                self.qdot_des_prev = np.zeros(3)
                self._gait_q_start = gq.Q
                self.counters["gaits"] += 1
                diag.gait_event = "start"
        elif self.mode == Mode.GAIT:
            gq = self._quality(q, c, self.breaking)
        else:
            gq = self._quality(q, c, 0) if n_contact >= 3 else None
        if gq is not None:
            diag.Q, diag.Q_o, diag.Q_h = gq.Q, gq.Q_o, gq.Q_h
        times["quality"] = time.perf_counter() - t_q0

        # ---- gait planner for the breaking finger (Sec. 4.2, eq. 6-9)
        if self.mode == Mode.GAIT:
            b = self.breaking
            sl = slice(3 * b, 3 * b + 3)
            t_lp0 = time.perf_counter()
            p_static = np.delete(c.points, b, axis=0)
            coef = quality.quality_rate_coefficients(
                p_static, c.points[b], c.jacobians[b], q[b], self.q_min[b], self.q_max[b],
                self.q_thres[b], cfg.quality.w1, cfg.quality.w2)
            a = c.jacobians[b].T @ c.normals[b]
            g = cfg.gait
            glp = planner.build_gait_lp(coef, a, self.qdot_des_prev, g.qdot_min, g.qdot_max, g.sigma)
            sol = self.lp_solver.solve(glp.lp)
            diag.lp_status = sol.status
            diag.lp_repaired = glp.repaired
            self.counters["lp_repaired"] += int(glp.repaired)
            if sol.success:
                qdot_des = sol.x
            else:
                self.counters["lp_fail"] += 1
                qdot_des = np.clip(self.qdot_des_prev, glp.lp.lb, glp.lp.ub)
            times["lp"] = time.perf_counter() - t_lp0
            self.qdot_des_prev = qdot_des
            diag.qdot_des = qdot_des
            diag.qdot_rate = float(coef @ qdot_des)
            tau[sl] += self._press(b, c, qdot[b], qdot_des)
            elapsed = obs.t - self.gait_since
            if g.termination == "achievable":
                best = self._achievable.solve(LinearProgram(
                    -coef, a, 0.0, np.full(3, g.qdot_min), np.full(3, g.qdot_max)))
                rate = -best.objective if best.success else float("nan")
                diag.qdot_achievable = rate
            else:
                rate = diag.qdot_rate
            done = (elapsed >= g.min_duration and rate < g.delta) or elapsed >= g.max_duration
            if done and c.in_contact[b]:
                self._end_gait(obs.t, "end", diag, q, c)

        # ---- manipulation controller (Sec. 5, eq. 11-12)
        t_qp0 = time.perf_counter()
        des = self.trajectory(obs.t - self.t_manip0)
        diag.desired = des
        R = quat_to_matrix(*obs.object_quat)
        e = np.concatenate([obs.object_pos - des.position, forces.rotation_error(R, des.rotation)])
        e_dot = np.concatenate([obs.object_linvel - des.velocity, obs.object_angvel - des.angular_velocity])
        diag.pose_error = e
        W_des = self.impedance.desired_wrench(e, e_dot, cfg.control_dt, cfg.impedance.mass_estimate,
                                              des.acceleration)
        active = c.in_contact.copy()
        if self.mode == Mode.GAIT:
            active[self.breaking] = False
        f = cfg.force
        fqp = forces.build_force_qp(c.points, c.normals, obs.object_pos, active, W_des, self.f_prev,
                                    f.mu, (f.alpha1, f.alpha2, f.alpha3), f.f_min)
        sol = self.qp_solver.solve(fqp.qp)
        diag.qp_status = sol.status
        if sol.success:
            f_star = fqp.forces(sol.x)
        else:
            self.counters["qp_fail"] += 1
            f_star = self.f_prev * np.repeat(active, 3)
        self.f_prev = f_star
        diag.forces = f_star
        times["qp"] = time.perf_counter() - t_qp0
        for k in range(4):
            sl = slice(3 * k, 3 * k + 3)
            if active[k]:
                tau[sl] += c.jacobians[k].T @ f_star[sl]  # τ = J_hᵀ f* + N(q)
            elif not (self.mode == Mode.GAIT and k == self.breaking):
                tau[sl] += self._press(k, c, qdot[k], np.zeros(3))

        diag.mode = self.mode
        diag.breaking = self.breaking
        times["total"] = time.perf_counter() - t_start
        diag.times = times
        return TorqueCommand(obs.tick, tau), diag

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
        if obs.t - self.grasp_since >= a.settle_time:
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
        q_end = self._quality(q, c, b).Q if c.in_contact.sum() >= 3 else float("nan")
        self.gait_log.append({"finger": b, "start": self.gait_since, "end": t, "kind": kind,
                              "Q_start": self._gait_q_start, "Q_end": q_end})
        if kind == "abort":
            self.counters["gait_aborts"] += 1
        self.mode = Mode.HOLD
        self.breaking = -1
        self.hold_since = t
        self.qdot_des_prev = np.zeros(3)
        diag.gait_event = kind
