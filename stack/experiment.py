"""One experiment in one process: plant and controller in lockstep (no transport).

:func:`run_experiment` builds the scene, opens the hand around the object, runs the
controller for ``duration`` seconds and returns a :class:`RunResult` with the summary of
issue #4 and the time series.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import quality
from .config import (FINITE, INDEX, NON_NEGATIVE, POSITIVE, ConfigError, ControllerConfig, Range, check_fields,
                     config_from_dict, spec_field)
from .controller import DIAG_FIELDS, DIAG_SIZE, FAULT_BITS, GAIT_EVENTS, DualStageController, Mode, quat_to_matrix
from .messages import Observation
from .model import HandModel
from .plant import ARMATURE, ActuatorSpec, ContactSpec, Disturbance, ObjectSpec, Plant, PlantConfig


@dataclass(frozen=True)
class ExperimentSpec:
    """What to run.

    Attributes:
        object: The object (shape, size, mass, friction).
        duration: Simulated time [s].
        controller: Controller configuration (solver, gains, task).
        mass_error: The controller's mass belief is (1 + mass_error)·true mass [1].
        disturbance_n: Magnitude of a push on the object [N] (0: none).
        disturbance_direction: Direction of the push in the world frame (any length but
            zero; normalised): default world +x, horizontal.
        disturbance_at: Start of the push [s].
        disturbance_duration: Duration of the push [s].
        seed: Random seed (sensor noise).
        open_radius: Horizontal distance of the fingertip centres from the object's axis
            at the start [m].
        physics_dt: Plant time step [s].
        contact: MuJoCo contact settings of the plant.
        armature: Reflected rotor inertia of every joint [kg·m²], in the plant and in the
            controller's Pinocchio model alike.
        actuator: The plant's joint-level torque loop (PID on the torque sensor).
    """

    object: ObjectSpec = field(default_factory=ObjectSpec)
    duration: float = spec_field(40.0, POSITIVE)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    mass_error: float = spec_field(0.0, Range(-1.0))
    disturbance_n: float = spec_field(0.0, NON_NEGATIVE)
    disturbance_direction: tuple[float, float, float] = spec_field((1.0, 0.0, 0.0), FINITE)
    disturbance_at: float = spec_field(10.0, NON_NEGATIVE)
    disturbance_duration: float = spec_field(1.0, NON_NEGATIVE)
    seed: int = spec_field(0, INDEX)
    open_radius: float = spec_field(0.065, POSITIVE)
    physics_dt: float = spec_field(0.0005, POSITIVE)
    contact: ContactSpec = field(default_factory=ContactSpec)
    armature: float = spec_field(ARMATURE, NON_NEGATIVE)
    actuator: ActuatorSpec = field(default_factory=ActuatorSpec)

    def __post_init__(self) -> None:
        check_fields(self)  # ConfigError (a ValueError) naming the field and its range
        if not math.hypot(*self.disturbance_direction) > 0.0:
            raise ConfigError(f"ExperimentSpec.disturbance_direction must be a non-zero vector, got "
                              f"{self.disturbance_direction!r}")
        n = round(self.controller.control_dt / self.physics_dt)
        if n < 1 or abs(n * self.physics_dt - self.controller.control_dt) > 1e-12:
            raise ConfigError(f"ExperimentSpec: controller.control_dt {self.controller.control_dt} [s] must be a "
                              f"multiple of physics_dt {self.physics_dt} [s]")

    @property
    def push_direction(self) -> tuple[float, float, float]:
        """``disturbance_direction`` normalised (unit vector, world frame)."""
        norm = math.hypot(*self.disturbance_direction)
        return tuple(x / norm for x in self.disturbance_direction)


def initial_configuration(model: HandModel, targets: np.ndarray, iters: int = 200) -> np.ndarray:
    """Joint angles (12,) [rad] putting the fingertip centres at ``targets`` (4, 3) [m]
    (damped least squares, within joint limits)."""
    q = np.tile(np.radians([30.0, 0.0, 60.0]), 4)
    for _ in range(iters):
        kin = model.kinematics(q)
        err = targets - kin.tip_positions
        if np.abs(err).max() < 1e-10:
            break
        for k in range(4):
            J = kin.tip_jacobians[k]
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(3), err[k])
            q[3 * k : 3 * k + 3] += dq
        q = np.clip(q, model.q_min, model.q_max)
    return q


@dataclass
class RunResult:
    summary: dict
    series: dict


def _yaw(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def direction_label(direction=None) -> str:
    """Short text of a push direction (world frame): ``"+x"`` … ``"-z"`` along an axis,
    else the normalised components, e.g. ``"(0.71, 0.71, 0)"``; ``None`` (a summary
    from before :attr:`ExperimentSpec.disturbance_direction`) is the default ``"+x"``."""
    if direction is None:
        return "+x"
    d = [float(x) for x in direction]
    norm = math.hypot(*d)
    if len(d) != 3 or not norm > 0.0 or not math.isfinite(norm):
        raise ValueError(f"direction_label: expected a finite non-zero 3-vector, got {direction!r}")
    d = [x / norm for x in d]
    for i, axis in enumerate("xyz"):
        if abs(abs(d[i]) - 1.0) < 1e-12:
            return ("+" if d[i] > 0 else "-") + axis
    return "(" + ", ".join(f"{x:.2g}" if abs(x) >= 5e-3 else "0" for x in d) + ")"


def controller_config(spec: ExperimentSpec) -> ControllerConfig:
    """The controller configuration of a run: ``spec.controller`` with the mass belief
    set from the true mass and ``spec.mass_error``."""
    return config_from_dict(
        {"impedance": {"mass_estimate": spec.object.mass * (1.0 + spec.mass_error)}}, base=spec.controller)


def plant_config(spec: ExperimentSpec) -> PlantConfig:
    """The plant configuration of a run."""
    dist = Disturbance(
        force=tuple(spec.disturbance_n * u for u in spec.push_direction), start=spec.disturbance_at,
        duration=spec.disturbance_duration if spec.disturbance_n > 0 else 0.0)
    return PlantConfig(physics_dt=spec.physics_dt, control_dt=spec.controller.control_dt, object=spec.object,
                       disturbance=dist, seed=spec.seed, contact=spec.contact, armature=spec.armature,
                       actuator=spec.actuator)


def start_configuration(spec: ExperimentSpec, model: HandModel) -> np.ndarray:
    """Open hand around the object: tip centres ``open_radius`` from its axis at its
    centre's height (joint angles (12,) [rad])."""
    az = np.array([0.0, 0.5, 1.0, 1.5]) * math.pi
    targets = np.stack([spec.open_radius * np.cos(az) + spec.object.xy[0],
                        spec.open_radius * np.sin(az) + spec.object.xy[1],
                        np.full(4, spec.object.half_height)], axis=1)
    return initial_configuration(model, targets)


def n_ticks(spec: ExperimentSpec) -> int:
    return int(round(spec.duration / spec.controller.control_dt))


class Recorder:
    """Per-tick time series of a run, from the observation, the command and the
    controller's diagnostics vector (:data:`stack.controller.DIAG_FIELDS`) alone, so the
    same recorder serves the in-process run and runs over a transport."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.i = 0
        self.t = np.full(n, np.nan)
        self.object_pos = np.full((n, 3), np.nan)
        self.object_yaw = np.full(n, np.nan)
        self.q = np.full((n, 12), np.nan)
        self.qdot = np.full((n, 12), np.nan)
        self.normal_force = np.full((n, 4), np.nan)
        self.tau = np.full((n, 12), np.nan)
        self.diag = np.full((n, DIAG_SIZE), np.nan)
        self._yaw_prev: float | None = None
        self._yaw = 0.0

    @property
    def rotation(self) -> float:
        """Unwrapped object rotation about z so far [rad]."""
        return self._yaw

    def record(self, obs: Observation, tau: np.ndarray, diag_vector: np.ndarray) -> None:
        i = self.i
        if i >= self.n:
            raise IndexError(f"recorder is full ({self.n} ticks)")
        yaw = _yaw(quat_to_matrix(*obs.object_quat))
        if self._yaw_prev is not None:
            self._yaw += (yaw - self._yaw_prev + math.pi) % (2 * math.pi) - math.pi
        self._yaw_prev = yaw
        self.t[i] = obs.t
        self.object_pos[i] = obs.object_pos
        self.object_yaw[i] = self._yaw
        self.q[i] = obs.q
        self.qdot[i] = obs.qdot
        self.normal_force[i] = obs.tactile.normal_force
        self.tau[i] = tau
        self.diag[i] = diag_vector
        self.i += 1

    def series(self) -> dict:
        n = self.i
        out = {"t": self.t[:n], "object_pos": self.object_pos[:n], "object_yaw": self.object_yaw[:n],
               "q": self.q[:n], "qdot": self.qdot[:n], "normal_force": self.normal_force[:n],
               "tau": self.tau[:n]}
        col = 0
        for name, width in DIAG_FIELDS:
            v = self.diag[:n, col:col + width]
            out[name] = v[:, 0] if width == 1 else v
            col += width
        for name in ("mode", "breaking", "gait_event", "faults"):
            out[name] = out[name].astype(int)
        for name in ("lp_ok", "qp_ok", "lp_repaired", "manipulating"):
            out[name] = out[name].astype(bool)
        return out


def run_experiment(spec: ExperimentSpec, progress=None, prepare=None) -> RunResult:
    """Run one closed-loop experiment in process (plant + controller in lockstep).

    Args:
        spec: What to run.
        progress: Called after every tick as ``progress(t, rotation, gaits)``.
        prepare: Called once with the controller before the first tick (e.g. to wrap its
            solver objects for recording).
    """
    cc = controller_config(spec)
    plant = Plant(plant_config(spec))
    model = HandModel(plant.config.urdf, armature=spec.armature)
    ctrl = DualStageController(cc, model)
    if prepare is not None:
        prepare(ctrl)
    obs = plant.reset(start_configuration(spec, model))
    rec = Recorder(n_ticks(spec))
    for _ in range(rec.n):
        cmd, diag = ctrl.step(obs)
        rec.record(obs, cmd.tau, diag.to_vector())
        obs = plant.step(cmd)
        if progress is not None:
            progress(obs.t, rec.rotation, ctrl.counters["gaits"])
    series = rec.series()
    return RunResult(summarize(spec, series), series)


#: Orientation error beyond which the object no longer counts as tracked [rad].
TRACKING_LOST_RAD = 0.1


#: The paper's tracking targets (Fig. 7): after a push the errors count as recovered once
#: they are back within these for the rest of the run [m], [rad].
RECOVERED_POSITION_M = 0.005
RECOVERED_ORIENTATION_RAD = 0.02
#: How long both errors must stay within the bounds to count as the first recovery [s].
RECOVERED_HOLD_S = 1.0


def push_recovery(t: np.ndarray, pos_err: np.ndarray, ori_err: np.ndarray, start: float,
                  duration: float) -> dict:
    """How a run rode out the push of ``duration`` [s] from ``start`` [s] (paper Fig. 9).

    Args:
        t: Tick times (n,) [s].
        pos_err, ori_err: Position [m] and orientation [rad] error norms (n,).
        start, duration: The push [s].

    Returns:
        ``max_position_error_m`` / ``max_orientation_error_rad``: maxima from the push's
        start to the end of the run; ``recovered``: both errors are within
        :data:`RECOVERED_POSITION_M` / :data:`RECOVERED_ORIENTATION_RAD` at the run's last
        tick and the push has ended; ``recovery_s``: time from the end of the push to the
        first tick from which they stay within for the rest of the run (0: never outside
        after the push; ``None``: not recovered); ``first_recovery_s``: time from the end
        of the push to the first tick from which they stay within for
        :data:`RECOVERED_HOLD_S` (or to the end of the run), ``None`` if never;
        ``excursion_s``: the time [s] of the first tick outside again after that first
        recovery (a later excursion, e.g. a gait gone wrong long after the push), ``None``
        if none; ``push_s`` ``[start, end]``. (No "maximum after recovery": by this
        definition it is just under the bound.)
    """
    end = start + duration
    during = t >= start
    out = {"push_s": [float(start), float(end)],
           "max_position_error_m": float(pos_err[during].max()) if during.any() else None,
           "max_orientation_error_rad": float(ori_err[during].max()) if during.any() else None,
           "recovered": False, "recovery_s": None, "first_recovery_s": None, "excursion_s": None}
    after = np.flatnonzero(t >= end)
    if after.size == 0:
        return out
    outside = (pos_err[after] > RECOVERED_POSITION_M) | (ori_err[after] > RECOVERED_ORIENTATION_RAD)
    # first recovery: the first run of ticks within the bounds that lasts RECOVERED_HOLD_S
    # or reaches the end of the run (runs begin at the first tick and after each outside one)
    ta = t[after]
    bad = np.flatnonzero(outside)
    for i0 in [0] + (bad + 1).tolist():
        if i0 >= ta.size:
            break
        if outside[i0]:
            continue
        k = int(np.searchsorted(bad, i0))  # the next outside tick: bad[k] > i0
        if k == bad.size or ta[bad[k]] - ta[i0] >= RECOVERED_HOLD_S - 1e-9:
            out["first_recovery_s"] = float(ta[i0] - end) if i0 > 0 else 0.0
            out["excursion_s"] = float(ta[bad[k]]) if k < bad.size else None
            break
    if outside[-1]:
        return out
    first = after[bad[-1] + 1] if bad.size else after[0]
    out["recovered"] = True
    out["recovery_s"] = float(t[first] - end) if bad.size else 0.0
    return out


def _gaits(s: dict) -> list[tuple[int, int, int]]:
    """(start index, end index, event code at the end) of every gait in the series."""
    ev = s["gait_event"]
    out = []
    start = None
    for i in np.flatnonzero(ev):
        if ev[i] == GAIT_EVENTS["start"]:
            start = i
        elif start is not None:
            out.append((start, i, int(ev[i])))
            start = None
    return out


def _runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs (end exclusive) of the runs of True in ``flag``."""
    f = np.concatenate(([False], np.asarray(flag, bool), [False]))
    edges = np.flatnonzero(f[1:] != f[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def sliding_contact(mode: np.ndarray, breaking: np.ndarray, normal_force: np.ndarray, control_dt: float) -> dict:
    """How well the sliding (breaking) finger kept its contact during gaits (eq. 9).

    Eq. (9)'s force term is meant to keep the gaiting fingertip on the surface; the paper
    allows "short-range jumps" (Sec. 4.2). Measured from the plant's tactile force of the
    breaking finger on every gait tick.

    Args:
        mode: Controller mode per tick (n,) (:class:`stack.controller.Mode` values).
        breaking: Breaking finger per tick (n,).
        normal_force: Tactile normal force per tick and finger (n, 4) [N].
        control_dt: Controller period [s].

    Returns:
        ``contact_fraction``: share of gait ticks on which the breaking finger touched
        (force > 0; NaN without gait ticks); ``separations``: runs of consecutive gait
        ticks of one finger without touch; ``separation_s_p50`` / ``separation_s_max``:
        their median / longest duration [s] (``None`` without separations).
    """
    breaking = np.asarray(breaking)
    idx = np.flatnonzero((np.asarray(mode) == int(Mode.GAIT)) & (breaking >= 0))
    if idx.size == 0:
        return {"contact_fraction": float("nan"), "separations": 0, "separation_s_p50": None,
                "separation_s_max": None}
    b = breaking[idx]
    off = ~(np.asarray(normal_force)[idx, b] > 0)
    # stretches of consecutive ticks of one finger's gait; separations are the runs of
    # ``off`` within each (a gap spanning two gaits counts in both)
    cut = np.flatnonzero((np.diff(idx) != 1) | (b[1:] != b[:-1])) + 1
    lengths = [e - a for part in np.split(off, cut) for a, e in _runs(part)]
    dur = np.array(lengths, float) * control_dt
    return {"contact_fraction": float((~off).mean()), "separations": len(lengths),
            "separation_s_p50": float(np.median(dur)) if dur.size else None,
            "separation_s_max": float(dur.max()) if dur.size else None}


def fault_summary(s: dict, control_dt: float) -> dict:
    """Contact and solver/numeric fault figures of a run (issue #8), from the series
    alone (so a run over a transport gets the same): see the "Faults" part of
    :mod:`stack.controller`.

    - ``lost_episodes``: entries into LOST (< 3 fingers in contact), ``regrasps``: LOST
      episodes that ended with ≥ 3 contacts (HOLD), ``lost_s_max``: longest LOST
      episode [s] (0 without any);
    - ``fallback_holds``: FALLBACK HOLD episodes (persistent force-QP failure),
      ``fallback_hold_s``: their total duration [s];
    - ``nonfinite_obs``, ``math_faults``, ``nonfinite_guards``: ticks answered with the
      last finite command (non-finite observation, invalid data in the math), ticks
      whose torque had non-finite entries replaced and ticks whose torque was saturated
      to the joint effort limits;
    - ``kinematics_faults``, ``tactile_faults``: ticks with a limp finger (non-finite
      contact Jacobian) and with a finger in contact at a zero tactile location;
    - ``reacquire_ticks``: ticks in which a finger off the surface for too long moved
      back toward where it last touched the object, ``reacquire_s_max``: the longest
      stretch of such ticks [s] (0 without any); ``reacquire_returns``: stretches in
      which a stuck one returned to the posture of its last touch
      (``GaitConfig.reacquire_stall``), ``reacquire_return_ticks``: their ticks;
    - ``gait_deferrals``: gait starts taken back because the holders would have needed
      too much joint torque (``GaitConfig.start_torque_fraction``);
    - ``off_track_ticks``, ``off_track_s``: ticks (and their time [s]) with the object
      off its trajectory (``GaitConfig.track_*``: no gait then, and by default the
      desired motion pauses);
    - ``wound_ticks``, ``wound_s``: ticks (and their time [s]) in which the desired
      motion waited because the hand was wound up (``TaskConfig.pause_wound``).
    """
    mode = s["mode"]
    lost = mode == int(Mode.LOST)
    lost_runs = _runs(lost)
    n = len(mode)
    faults = s.get("faults", np.zeros(n, int))
    hold = (faults & FAULT_BITS["fallback_hold"]) != 0
    off_track = int(((faults & FAULT_BITS["off_track"]) != 0).sum())
    wound = int(((faults & FAULT_BITS["wound"]) != 0).sum())
    reacquire = (faults & FAULT_BITS["reacquire"]) != 0
    returning = (faults & FAULT_BITS["reacquire_return"]) != 0
    return {
        "lost_episodes": len(lost_runs),
        "regrasps": int(sum(e < n and mode[e] == int(Mode.HOLD) for _, e in lost_runs)),
        "lost_s_max": max(((e - b) * control_dt for b, e in lost_runs), default=0.0),
        "fallback_holds": len(_runs(hold)),
        "fallback_hold_s": float(hold.sum() * control_dt),
        "nonfinite_obs": int(((faults & FAULT_BITS["nonfinite_obs"]) != 0).sum()),
        "math_faults": int(((faults & FAULT_BITS["math_fault"]) != 0).sum()),
        "nonfinite_guards": int(((faults & FAULT_BITS["nonfinite_guard"]) != 0).sum()),
        "torque_clips": int(((faults & FAULT_BITS["torque_clip"]) != 0).sum()),
        "kinematics_faults": int(((faults & FAULT_BITS["kinematics_fault"]) != 0).sum()),
        "tactile_faults": int(((faults & FAULT_BITS["tactile_fault"]) != 0).sum()),
        "reacquire_ticks": int(reacquire.sum()),
        "reacquire_s_max": max(((e - b) * control_dt for b, e in _runs(reacquire)), default=0.0),
        "reacquire_returns": len(_runs(returning)),
        "reacquire_return_ticks": int(returning.sum()),
        "gait_deferrals": int(((faults & FAULT_BITS["gait_deferred"]) != 0).sum()),
        "off_track_ticks": off_track,
        "off_track_s": off_track * control_dt,
        "wound_ticks": wound,
        "wound_s": wound * control_dt,
    }


class BreakingFingerGains(NamedTuple):
    """Per completed gait, the change from its start to its end of the parts of Q (eq. 3)
    that eq. (5)-(8) optimise: Q as a function of the breaking finger's state.

    Attributes:
        manipulability: The breaking finger's own term of Q_h (eq. 1),
            ``−½ Σ_i ((q_b^i − q̄_b^i)/(q_max^i − q_min^i))²`` [dimensionless].
        quality: ``w1 ΔQ_o + w2 Δ(own term)``: eq. (3) restricted to the breaking finger.
            Q_o (eq. 2) only depends on the contact points relative to each other, which
            the three holders keep while they turn rigidly with the object, so its change
            over a gait is the breaking finger's doing; the holders' own terms of Q_h do
            change (they turn with the object) and are left out.
    """

    manipulability: np.ndarray
    quality: np.ndarray


def breaking_finger_gains(spec: ExperimentSpec, s: dict, gaits: list) -> BreakingFingerGains:
    """The :class:`BreakingFingerGains` of every gait of ``gaits`` (from :func:`_gaits`)
    that ended normally, from the recorded series ``s`` (``q``, ``breaking``, ``Q_o``).

    The Q recorded at the end of a gait also contains the change of the three holders'
    manipulability, which keeps changing with the object's rotation; these gains isolate
    what the breaking finger did (the quantity eq. (5) drives up)."""
    if not gaits:
        return BreakingFingerGains(np.zeros(0), np.zeros(0))
    cc = controller_config(spec)
    model = HandModel(plant_config(spec).urdf, armature=spec.armature)
    lo, hi = model.q_min.reshape(4, 3), model.q_max.reshape(4, 3)
    q = s["q"].reshape(-1, 4, 3)
    manip, qual = [], []
    for b, e, code in gaits:
        finger = int(s["breaking"][min(b + 1, e)])
        if code != GAIT_EVENTS["end"] or finger < 0:
            continue
        # eq. (1)'s term of this finger: ½ of the finger manipulability (which has no ½)
        own = [0.5 * quality.finger_manipulability(q[i, finger], lo[finger], hi[finger]) for i in (b, e)]
        d_own = own[1] - own[0]
        manip.append(d_own)
        qual.append(cc.quality.w1 * (s["Q_o"][e] - s["Q_o"][b]) + cc.quality.w2 * d_own)
    return BreakingFingerGains(np.array(manip), np.array(qual))


def summarize(spec: ExperimentSpec, s: dict) -> dict:
    """The run summary (issue #4 fields and the issue #8 fault figures of
    :func:`fault_summary`, SI units) from the recorded series."""
    cc = controller_config(spec)
    t = s["t"]
    mode = s["mode"]
    tick_us = s["tick_s"] * 1e6
    cpu_us = s["tick_cpu_s"] * 1e6
    manip = s["manipulating"]
    if manip.any():
        t_manip0 = float(t[np.argmax(manip)])
        settle = t_manip0 + cc.task.lift_time + 0.5
        after = t >= settle
    else:
        t_manip0 = settle = float("nan")
        after = np.zeros_like(t, bool)
    err = s["pose_error"]
    pos_err = np.linalg.norm(err[:, :3], axis=1)
    ori_err = np.linalg.norm(err[:, 3:], axis=1)
    z0 = spec.object.half_height
    fell = bool((s["object_pos"][:, 2] < z0 - 0.02).any())
    lost = (mode == int(Mode.LOST)) & manip
    # dropped: fell, or fewer than 3 fingers held it for more than 0.1 s
    run, lost_long = 0, False
    for flag in lost:
        run = run + 1 if flag else 0
        if run * cc.control_dt > 0.1:
            lost_long = True
            break
    # rotation while tracking: up to the first time after settling that the orientation
    # error exceeds TRACKING_LOST_RAD (the whole run if it never does)
    off = np.flatnonzero(after & (ori_err > TRACKING_LOST_RAD))
    i_track = off[0] if off.size else len(t) - 1
    lost_idx = np.flatnonzero(lost)
    gait_ticks = mode == int(Mode.GAIT)
    qd = s["qdot_rate"][gait_ticks]
    gaits = _gaits(s)
    gains = [s["Q"][e] - s["Q"][b] for b, e, code in gaits
             if code == GAIT_EVENTS["end"] and np.isfinite(s["Q"][e]) and np.isfinite(s["Q"][b])]
    own = breaking_finger_gains(spec, s, gaits)
    own_q = own.quality[np.isfinite(own.quality)]
    mode_names = {int(m): m.name.lower() for m in Mode}
    pct = lambda a, q: float(np.percentile(a, q)) if a.size else float("nan")  # noqa: E731
    return {
        "object": spec.object.shape,
        "object_spec": dataclasses.asdict(spec.object),
        "contact_spec": dataclasses.asdict(spec.contact),
        "solver": cc.solver,
        "gaits": cc.task.gaits,
        "duration_s": spec.duration,
        "grasp_s": t_manip0,
        "settle_s": settle,
        "rotation_rad": float(s["object_yaw"][-1]),
        "desired_rotation_rad": float(np.nanmax(s["des_yaw"])) if manip.any() else 0.0,
        "max_position_error_m": float(pos_err[after].max()) if after.any() else float("nan"),
        "max_orientation_error_rad": float(ori_err[after].max()) if after.any() else float("nan"),
        "rms_position_error_m": float(np.sqrt((pos_err[after] ** 2).mean())) if after.any() else float("nan"),
        "dropped": fell or lost_long,
        "rotation_tracked_rad": float(s["object_yaw"][i_track]),
        "tracking_lost_s": float(t[off[0]]) if off.size else None,
        "first_lost_s": float(t[lost_idx[0]]) if lost_idx.size else None,
        "time_in_mode_s": {mode_names[m]: float((mode == m).sum() * cc.control_dt) for m in mode_names},
        "gait_count": int((s["gait_event"] == GAIT_EVENTS["start"]).sum()),
        "gait_aborts": sum(code == GAIT_EVENTS["abort"] for _, _, code in gaits),
        "qdot_positive_fraction": float((qd > 0).mean()) if qd.size else float("nan"),
        "quality_gain_mean": float(np.mean(gains)) if gains else float("nan"),
        "quality_gain_positive_fraction": float(np.mean(np.array(gains) > 0)) if gains else float("nan"),
        "own_manipulability_gain_positive_fraction": (float(np.mean(own.manipulability > 0))
                                                      if own.manipulability.size else float("nan")),
        "own_quality_gain_mean": float(np.mean(own_q)) if own_q.size else float("nan"),
        "own_quality_gain_positive_fraction": float(np.mean(own_q > 0)) if own_q.size else float("nan"),
        "sliding": sliding_contact(mode, s["breaking"], s["normal_force"], cc.control_dt),
        "lp_failures": int((~s["lp_ok"]).sum()),
        "qp_failures": int((~s["qp_ok"]).sum()),
        "lp_repaired": int(s["lp_repaired"].sum()),
        **fault_summary(s, cc.control_dt),
        "tick_us": {"p50": pct(tick_us, 50), "p99": pct(tick_us, 99), "max": float(tick_us.max())},
        "tick_cpu_us": {"p50": pct(cpu_us, 50), "p99": pct(cpu_us, 99), "max": float(cpu_us.max())},
        "stage_us_p50": {k: pct(s[f"t_{k}"] * 1e6, 50) for k in ("kinematics", "quality", "lp", "qp")},
        "mass_error": spec.mass_error,
        "disturbance_n": spec.disturbance_n,
        "disturbance_direction": list(spec.push_direction),
        "push": (push_recovery(t, pos_err, ori_err, spec.disturbance_at, spec.disturbance_duration)
                 if spec.disturbance_n > 0 and spec.disturbance_duration > 0 else None),
        "seed": spec.seed,
    }
