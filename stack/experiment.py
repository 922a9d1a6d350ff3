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

import numpy as np

from .config import ControllerConfig, config_from_dict
from .controller import DualStageController, Mode, quat_to_matrix
from .messages import TorqueCommand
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
        disturbance_n: Magnitude of a horizontal push on the object [N] (0: none).
        disturbance_at: Start of the push [s].
        disturbance_duration: Duration of the push [s].
        seed: Random seed (sensor noise).
        open_radius: Horizontal distance of the fingertip centres from the object's axis
            at the start [m].
        physics_dt: Plant time step [s].
        contact: MuJoCo contact settings of the plant.
    """

    object: ObjectSpec = field(default_factory=ObjectSpec)
    duration: float = 40.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    mass_error: float = 0.0
    disturbance_n: float = 0.0
    disturbance_at: float = 10.0
    disturbance_duration: float = 1.0
    seed: int = 0
    open_radius: float = 0.065
    physics_dt: float = 0.0005
    contact: ContactSpec = field(default_factory=ContactSpec)
    armature: float = ARMATURE
    actuator: ActuatorSpec = field(default_factory=ActuatorSpec)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be > 0 [s], got {self.duration}")
        if not (math.isfinite(self.mass_error) and self.mass_error > -1):
            raise ValueError(f"mass_error must be > -1, got {self.mass_error}")
        for name in ("disturbance_n", "disturbance_at", "disturbance_duration"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")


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


def run_experiment(spec: ExperimentSpec, progress=None) -> RunResult:
    """Run one closed-loop experiment in process (plant + controller in lockstep)."""
    cc = spec.controller
    true_mass = spec.object.mass
    cc = config_from_dict({"impedance": {"mass_estimate": true_mass * (1.0 + spec.mass_error)}}, base=cc)
    dist = Disturbance(
        force=(spec.disturbance_n, 0.0, 0.0), start=spec.disturbance_at,
        duration=spec.disturbance_duration if spec.disturbance_n > 0 else 0.0)
    pc = PlantConfig(physics_dt=spec.physics_dt, control_dt=cc.control_dt, object=spec.object,
                     disturbance=dist, seed=spec.seed, contact=spec.contact, armature=spec.armature,
                     actuator=spec.actuator)
    plant = Plant(pc)
    model = HandModel(pc.urdf, armature=spec.armature)
    ctrl = DualStageController(cc, model)
    z_c = spec.object.half_height
    az = np.array([0.0, 0.5, 1.0, 1.5]) * math.pi
    targets = np.stack([spec.open_radius * np.cos(az) + spec.object.xy[0],
                        spec.open_radius * np.sin(az) + spec.object.xy[1], np.full(4, z_c)], axis=1)
    q0 = initial_configuration(model, targets)
    obs = plant.reset(q0)
    n = int(round(spec.duration / cc.control_dt))
    rec = {k: [] for k in ("t", "mode", "breaking", "Q", "Q_o", "Q_h", "qdot_rate", "tick_s",
                           "lp_ok", "qp_ok")}
    arr = {k: np.full((n, d), np.nan) for k, d in (
        ("object_pos", 3), ("object_yaw", 1), ("des_pos", 3), ("des_yaw", 1), ("pose_error", 6),
        ("q", 12), ("qdot", 12), ("qdot_des", 3), ("normal_force", 4), ("forces", 12), ("tau", 12))}
    yaw_prev, yaw_unwrapped = None, 0.0
    t_manip0 = None
    for i in range(n):
        cmd, diag = ctrl.step(obs)
        rec["t"].append(obs.t)
        rec["mode"].append(int(diag.mode))
        rec["breaking"].append(diag.breaking)
        rec["Q"].append(diag.Q)
        rec["Q_o"].append(diag.Q_o)
        rec["Q_h"].append(diag.Q_h)
        rec["qdot_rate"].append(diag.qdot_rate)
        rec["tick_s"].append(diag.times["total"])
        rec["lp_ok"].append(diag.lp_status in ("", "solved", "off-surface"))
        rec["qp_ok"].append(diag.qp_status in ("", "solved"))
        R = quat_to_matrix(*obs.object_quat)
        yaw = _yaw(R)
        if yaw_prev is not None:
            yaw_unwrapped += (yaw - yaw_prev + math.pi) % (2 * math.pi) - math.pi
        yaw_prev = yaw
        arr["object_pos"][i] = obs.object_pos
        arr["object_yaw"][i] = yaw_unwrapped
        if diag.desired is not None:
            if t_manip0 is None:
                t_manip0 = obs.t
            arr["des_pos"][i] = diag.desired.position
            arr["des_yaw"][i] = diag.desired.yaw
            arr["pose_error"][i] = diag.pose_error
        arr["q"][i] = obs.q
        arr["qdot"][i] = obs.qdot
        arr["qdot_des"][i] = diag.qdot_des
        arr["normal_force"][i] = obs.tactile.normal_force
        arr["forces"][i] = diag.forces
        arr["tau"][i] = cmd.tau
        obs = plant.step(cmd)
        if progress is not None:
            progress(obs.t, yaw_unwrapped, ctrl.counters["gaits"])
    series = {k: np.asarray(v) for k, v in rec.items()}
    series.update({k: (v[:, 0] if v.shape[1] == 1 else v) for k, v in arr.items()})
    summary = summarize(spec, cc, series, ctrl, t_manip0)
    return RunResult(summary, series)


def summarize(spec: ExperimentSpec, cc: ControllerConfig, s: dict, ctrl: DualStageController,
              t_manip0: float | None) -> dict:
    t = s["t"]
    mode = s["mode"]
    tick_us = s["tick_s"] * 1e6
    if t_manip0 is None:
        settle = float("nan")
        after = np.zeros_like(t, bool)
    else:
        settle = t_manip0 + cc.task.lift_time + 0.5
        after = t >= settle
    err = s["pose_error"]
    pos_err = np.linalg.norm(err[:, :3], axis=1)
    ori_err = np.linalg.norm(err[:, 3:], axis=1)
    z0 = spec.object.half_height
    fell = bool((s["object_pos"][:, 2] < z0 - 0.02).any())
    manip = mode != int(Mode.APPROACH)
    lost = (mode == int(Mode.LOST)) & manip
    # dropped: fell, or fewer than 3 fingers held it for more than 0.1 s
    lost_long = False
    run = 0
    for flag in lost:
        run = run + 1 if flag else 0
        if run * cc.control_dt > 0.1:
            lost_long = True
            break
    gait_ticks = mode == int(Mode.GAIT)
    qd = s["qdot_rate"][gait_ticks]
    ended = [g for g in ctrl.gait_log if g["kind"] == "end" and math.isfinite(g["Q_end"])]
    gains = [g["Q_end"] - g["Q_start"] for g in ended]
    return {
        "object": spec.object.shape,
        "object_spec": dataclasses.asdict(spec.object),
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
        "gait_count": int(ctrl.counters["gaits"]),
        "gait_aborts": int(ctrl.counters["gait_aborts"]),
        "qdot_positive_fraction": float((qd > 0).mean()) if qd.size else float("nan"),
        "quality_gain_mean": float(np.mean(gains)) if gains else float("nan"),
        "quality_gain_positive_fraction": float(np.mean(np.array(gains) > 0)) if gains else float("nan"),
        "lp_failures": int(ctrl.counters["lp_fail"]),
        "qp_failures": int(ctrl.counters["qp_fail"]),
        "lp_repaired": int(ctrl.counters["lp_repaired"]),
        "tick_us": {"p50": float(np.percentile(tick_us, 50)), "p99": float(np.percentile(tick_us, 99)),
                    "max": float(tick_us.max())},
        "mass_error": spec.mass_error,
        "disturbance_n": spec.disturbance_n,
        "seed": spec.seed,
    }
