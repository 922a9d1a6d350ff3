"""How far can this hand turn the cylinder about z without finger gaits (Fig. 5a)?

Without gaits the four contacts stay where they are on the object while it turns, so each
fingertip centre has to follow its contact around the object's axis. This script turns
the grasp by φ in small steps and follows each fingertip centre with a continuation IK
(damped least squares from the previous step's solution, within the joint bounds). For
each finger it reports the first φ at which

- **kinematic limit**: the fingertip centre is no longer reachable within the joint
  bounds (IK residual > ``REACH_TOL``), and which joint is at its bound there;
- **collision limit**: a link of the finger other than the fingertip touches the object
  (MuJoCo ``mj_geomDistance`` ≤ 0 between the finger's proximal/distal geoms and the
  object geom, scene of :func:`stack.plant.build_scene`).

This is an analysis of the hand, not part of the controller (which never sees the object
model). It idealises the grasp: fixed contact points (no rolling, no slip) at the
lifted grasp height, fingertips at 0°, 90°, 180°, 270° on the object's surface.

Run: ``.venv/bin/python bench/no_gait_limit.py`` (writes ``bench/results/no_gait_limit.md``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from stack.experiment import ExperimentSpec, plant_config
from stack.model import FINGERS, JOINT_NAMES, HandModel
from stack.plant import Plant

#: A fingertip centre farther than this from its target is unreachable [m].
REACH_TOL = 1e-6
#: Command shown in the report when none is given (how the script is documented to run).
COMMAND = ".venv/bin/python bench/no_gait_limit.py"
#: Largest rotation of the sweep [°] (:func:`sweep`'s ``max_deg`` as :func:`main` runs it).
MAX_DEG = 180.0
#: Fingertip sphere radius of ``urdf/hand4`` [m] (URDF ``f*_tip`` collision sphere).
TIP_RADIUS = 0.010


class NoGaitLimit(NamedTuple):
    """Result of :func:`sweep` (angles [rad], lengths [m]).

    Attributes:
        phi: Rotations of the grasp about z (n,) [rad].
        targets: Fingertip-centre targets (n, 4, 3) [m].
        q: Joint angles reached (n, 12) [rad] (NaN after a finger's kinematic limit).
        residual: Distance of each fingertip centre from its target (n, 4) [m].
        link_distance: Smallest distance between the finger's non-tip links and the
            object (n, 4) [m] (negative: penetration).
        kinematic_limit: Per finger, the first φ with residual > REACH_TOL (inf: none).
        binding_joint: Per finger, the joints at their bounds at the kinematic limit, or
            "none: workspace boundary at …" with the joint angles the IK stalled at ("": no
            limit).
        collision_limit: Per finger, the first φ with link_distance ≤ 0 (inf: none).
    """

    phi: np.ndarray
    targets: np.ndarray
    q: np.ndarray
    residual: np.ndarray
    link_distance: np.ndarray
    kinematic_limit: np.ndarray
    binding_joint: tuple[str, ...]
    collision_limit: np.ndarray


def grasp_targets(spec: ExperimentSpec, phi: float) -> np.ndarray:
    """Fingertip-centre targets (4, 3) [m] of the idealised grasp turned by ``phi`` [rad]:
    on the lifted cylinder's surface at its centre height, at azimuths 0°, 90°, 180°,
    270° + φ, the tip sphere touching the surface."""
    obj = spec.object
    if obj.shape != "cylinder":
        raise ValueError(f"the no-gait limit is analysed for the cylinder (Fig. 5a), got {obj.shape!r}")
    r = obj.radius + TIP_RADIUS
    az = np.array([0.0, 0.5, 1.0, 1.5]) * math.pi + phi
    z = obj.half_height + spec.controller.task.lift
    return np.stack([obj.xy[0] + r * np.cos(az), obj.xy[1] + r * np.sin(az), np.full(4, z)], axis=1)


def _ik_finger(model: HandModel, q: np.ndarray, k: int, target: np.ndarray, iters: int = 100) -> float:
    """Move finger ``k`` of ``q`` (12,) in place toward ``target`` (3,) [m] (damped least
    squares, clipped to the joint bounds); returns the remaining distance [m]."""
    sl = slice(3 * k, 3 * k + 3)
    for _ in range(iters):
        kin = model.kinematics(q)
        err = target - kin.tip_positions[k]
        if np.linalg.norm(err) < 1e-12:
            break
        J = kin.tip_jacobians[k]
        q[sl] += J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(3), err)
        q[sl] = np.clip(q[sl], model.q_min[sl], model.q_max[sl])
    return float(np.linalg.norm(target - model.kinematics(q).tip_positions[k]))


def _link_geoms(plant: Plant) -> list[list[int]]:
    """Per finger, the ids of its proximal/distal geoms in the scene."""
    m = plant.model
    out = []
    for f in FINGERS:
        geoms = [g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name in (f"{f}_proximal", f"{f}_distal")]
        if not geoms:
            raise ValueError(f"scene has no proximal/distal geoms for finger {f}")
        out.append(geoms)
    return out


def _link_distances(plant: Plant, links: list[list[int]], spec: ExperimentSpec, q: np.ndarray,
                    phi: float) -> np.ndarray:
    """Smallest distance (4,) [m] between each finger's geoms ``links`` (from
    :func:`_link_geoms`) and the object placed at the lifted pose turned by ``phi`` [rad]."""
    m, d = plant.model, plant.data
    d.qpos[plant.qpos_adr] = q
    p = plant.obj_qpos
    d.qpos[p:p + 3] = (*spec.object.xy, spec.object.half_height + spec.controller.task.lift)
    d.qpos[p + 3:p + 7] = (math.cos(phi / 2), 0.0, 0.0, math.sin(phi / 2))
    mujoco.mj_kinematics(m, d)
    return np.array([min(mujoco.mj_geomDistance(m, d, g, plant.object_geom, 0.1, None) for g in geoms)
                     for geoms in links])


def sweep(spec: ExperimentSpec | None = None, step_deg: float = 0.5, max_deg: float = 180.0) -> NoGaitLimit:
    """Turn the idealised grasp from 0 to ``max_deg`` in steps of ``step_deg`` [°] and
    follow it (see the module doc)."""
    spec = spec or ExperimentSpec()
    if not (0 < step_deg <= max_deg):
        raise ValueError(f"need 0 < step_deg <= max_deg, got {step_deg}, {max_deg}")
    model = HandModel(plant_config(spec).urdf)
    plant = Plant(plant_config(spec))
    links = _link_geoms(plant)
    phi = np.radians(np.arange(0.0, max_deg + 1e-9, step_deg))
    n = len(phi)
    targets = np.stack([grasp_targets(spec, a) for a in phi])
    q_all = np.full((n, 12), np.nan)
    residual = np.full((n, 4), np.nan)
    dist = np.full((n, 4), np.nan)
    q = np.tile(np.radians([60.0, 0.0, 80.0]), 4)
    alive = np.ones(4, bool)
    kin_limit = np.full(4, np.inf)
    binding = [""] * 4
    for i, a in enumerate(phi):
        for k in np.flatnonzero(alive):
            sl = slice(3 * k, 3 * k + 3)
            trial = q.copy()
            residual[i, k] = _ik_finger(model, trial, k, targets[i, k])
            if residual[i, k] > REACH_TOL:
                alive[k] = False
                kin_limit[k] = a
                at_bound = (np.isclose(trial[sl], model.q_min[sl], atol=1e-9)
                            | np.isclose(trial[sl], model.q_max[sl], atol=1e-9))
                binding[k] = (", ".join(JOINT_NAMES[3 * k + j] for j in np.flatnonzero(at_bound))
                              or "none: workspace boundary at " + ", ".join(
                                  f"{n[3:]} {math.degrees(v):.1f}°" for n, v in zip(JOINT_NAMES[sl], trial[sl])))
            else:
                q[sl] = trial[sl]
        q_all[i] = q
        q_all[i].reshape(4, 3)[~alive] = np.nan
        dist[i] = _link_distances(plant, links, spec, q, a)
        dist[i, ~alive] = np.nan
        if not alive.any():
            break
    touching = dist <= 0.0
    coll = np.array([phi[np.argmax(touching[:, k])] if touching[:, k].any() else np.inf for k in range(4)])
    return NoGaitLimit(phi, targets, q_all, residual, dist, kin_limit, tuple(binding), coll)


def report(res: NoGaitLimit, spec: ExperimentSpec, command: str | None = None) -> str:
    """Markdown table of a :func:`sweep`; ``command``: the command line that ran it
    (default :data:`COMMAND`)."""
    deg = lambda a: "none" if not np.isfinite(a) else f"{math.degrees(a):.1f}°"  # noqa: E731
    step = math.degrees(res.phi[1] - res.phi[0]) if len(res.phi) > 1 else float("nan")
    obj = spec.object
    lines = [
        "# No-gait rotation limit of the hand (Fig. 5a)", "",
        f"Idealised grasp of the cylinder (r = {obj.radius * 1e3:.0f} mm, lifted {spec.controller.task.lift * 1e3:.0f} mm): "
        f"four fixed contacts turned about z in {step:.1f}° steps, each fingertip centre followed by continuation "
        "IK within the joint bounds; link–object distances from MuJoCo (`mj_geomDistance`). "
        f"Command: `{command or COMMAND}`.", "",
        "| finger | collision limit (a proximal/distal link touches the object) | kinematic limit (tip unreachable) "
        "| joints at their bounds there | joints at 90° [°] (J1, J2, J3) |",
        "|---|---|---|---|---|",
    ]
    i90 = int(np.argmin(np.abs(res.phi - math.pi / 2)))
    for k, f in enumerate(FINGERS):
        q90 = res.q[i90, 3 * k:3 * k + 3]
        lines.append(f"| {f} | {deg(res.collision_limit[k])} | {deg(res.kinematic_limit[k])} | "
                     f"{res.binding_joint[k] or '—'} | {', '.join(f'{math.degrees(v):.1f}' for v in q90)} |")
    lines += ["", f"Hand: collision limit {deg(res.collision_limit.min())}, kinematic limit "
                  f"{deg(res.kinematic_limit.min())} (smallest over the fingers).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--step", type=float, default=0.5, help=f"rotation step [°] (> 0, at most {MAX_DEG:g})")
    p.add_argument("--out", type=Path, default=Path("bench/results/no_gait_limit.md"))
    a = p.parse_args(argv)
    if not (math.isfinite(a.step) and 0 < a.step <= MAX_DEG):
        p.error(f"--step must be > 0 and <= {MAX_DEG:g} [°], got {a.step:g}")
    command = " ".join([COMMAND, *(argv if argv is not None else sys.argv[1:])])
    spec = ExperimentSpec()
    text = report(sweep(spec, a.step, MAX_DEG), spec, command)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
