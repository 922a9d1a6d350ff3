"""The ``fingergait`` command line.

Subcommands:
    info   build the scene, let the open hand settle without grasping, print a model summary
    run    one closed-loop experiment in one process (plant + controller in lockstep)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np


def _info(args: argparse.Namespace) -> int:
    from stack.experiment import initial_configuration
    from stack.messages import TorqueCommand
    from stack.model import JOINT_NAMES, HandModel
    from stack.plant import ARMATURE, ObjectSpec, Plant, PlantConfig

    obj = ObjectSpec(shape=args.object)
    plant = Plant(PlantConfig(object=obj))
    model = HandModel(armature=ARMATURE)
    az = np.arange(4) * math.pi / 2
    targets = np.stack([0.065 * np.cos(az), 0.065 * np.sin(az), np.full(4, obj.half_height)], 1)
    obs = plant.reset(initial_configuration(model, targets))
    for _ in range(500):
        obs = plant.step(TorqueCommand(obs.tick, model.kinematics(obs.q).gravity))
    kin = model.kinematics(obs.q)
    print(f"URDF            {model.urdf}")
    print(f"joints (hand order) {', '.join(JOINT_NAMES)}")
    print(f"limits [deg]    J1 {np.degrees(model.q_min[0]):.0f}..{np.degrees(model.q_max[0]):.0f}, "
          f"J2 {np.degrees(model.q_min[1]):.0f}..{np.degrees(model.q_max[1]):.0f}, "
          f"J3 {np.degrees(model.q_min[2]):.0f}..{np.degrees(model.q_max[2]):.0f}")
    print(f"MuJoCo          nbody {plant.model.nbody}, ngeom {plant.model.ngeom}, "
          f"physics dt {plant.config.physics_dt * 1e3:.1f} ms, control dt {plant.config.control_dt * 1e3:.1f} ms")
    print(f"object          {obj.shape}, mass {obj.mass} kg, friction {obj.friction}")
    print(f"after 1 s settle (gravity compensation only): t = {obs.t:.3f} s, "
          f"object z = {obs.object_pos[2]:.4f} m, contacts = {obs.tactile.in_contact.astype(int).tolist()}")
    for k in range(4):
        print(f"  tip f{k} at {np.round(kin.tip_positions[k], 4).tolist()} m, "
              f"q = {np.round(np.degrees(obs.q[3 * k:3 * k + 3]), 1).tolist()} deg")
    return 0


def _run_parser(sub) -> None:
    p = sub.add_parser("run", help="run one closed-loop experiment in one process")
    p.add_argument("--scenario", type=Path, help="TOML scenario file (CLI options win)")
    p.add_argument("--object", choices=["cylinder", "ellipsoid"])
    p.add_argument("--radius", type=float, help="cylinder radius [m]")
    p.add_argument("--height", type=float, help="cylinder height [m]")
    p.add_argument("--semi-axes", type=float, nargs=3, metavar=("A", "B", "C"), help="ellipsoid [m]")
    p.add_argument("--mass", type=float, help="object mass [kg]")
    p.add_argument("--friction", type=float, help="friction coefficient")
    p.add_argument("--omega", type=float, help="rotation rate about z [rad/s] (default 0.2)")
    p.add_argument("--lift", type=float, help="lift height [m] (default 0.011)")
    p.add_argument("--duration", type=float, help="simulated time [s] (default 40)")
    p.add_argument("--no-gaits", action="store_true", help="disable finger gaiting (Fig. 5a)")
    p.add_argument("--solver", choices=["proxsuite", "piqp", "exact"])
    p.add_argument("--mass-error", type=float, help="controller's mass belief off by FRAC")
    p.add_argument("--disturbance", type=float, help="push on the object [N]")
    p.add_argument("--disturbance-at", type=float, help="push start [s]")
    p.add_argument("--disturbance-duration", type=float, help="push duration [s]")
    p.add_argument("--seed", type=int)
    p.add_argument("--config", type=Path, help="controller configuration TOML")
    p.add_argument("--out", type=Path, default=Path("runs/default"), help="output folder")


def build_spec(args: argparse.Namespace):
    """Experiment spec from a scenario file and CLI options (CLI wins)."""
    import dataclasses

    from stack.config import ConfigError, config_from_dict, load_config
    from stack.experiment import ExperimentSpec
    from stack.plant import ObjectSpec

    scen: dict = {}
    if args.scenario is not None:
        with open(args.scenario, "rb") as fh:
            scen = tomllib.load(fh)
    known = {"object", "radius", "height", "semi_axes", "mass", "friction", "omega", "lift", "duration",
             "gaits", "solver", "mass_error", "disturbance", "disturbance_at", "disturbance_duration",
             "seed", "controller"}
    unknown = sorted(set(scen) - known)
    if unknown:
        raise ConfigError(f"scenario {args.scenario}: unknown key(s) {unknown}; valid: {sorted(known)}")
    cli = {
        "object": args.object, "radius": args.radius, "height": args.height,
        "semi_axes": tuple(args.semi_axes) if args.semi_axes else None, "mass": args.mass,
        "friction": args.friction, "omega": args.omega, "lift": args.lift, "duration": args.duration,
        "gaits": False if args.no_gaits else None, "solver": args.solver, "mass_error": args.mass_error,
        "disturbance": args.disturbance, "disturbance_at": args.disturbance_at,
        "disturbance_duration": args.disturbance_duration, "seed": args.seed,
    }
    v = {**scen, **{k: x for k, x in cli.items() if x is not None}}
    base = load_config(args.config) if args.config else None
    ctrl = dict(v.get("controller", {}))
    task = dict(ctrl.get("task", {}))
    for key in ("omega", "lift", "gaits"):
        if key in v:
            task[key] = v[key]
    if task:
        ctrl["task"] = task
    if "solver" in v:
        ctrl["solver"] = v["solver"]
    cc = config_from_dict(ctrl, base=base)
    obj_kwargs = {k: v[k] for k in ("radius", "height", "mass", "friction") if k in v}
    if "object" in v:
        obj_kwargs["shape"] = v["object"]
    if "semi_axes" in v:
        obj_kwargs["semi_axes"] = tuple(v["semi_axes"])
    spec_kwargs = {"object": ObjectSpec(**obj_kwargs), "controller": cc}
    for key, field in (("duration", "duration"), ("mass_error", "mass_error"), ("disturbance", "disturbance_n"),
                       ("disturbance_at", "disturbance_at"), ("disturbance_duration", "disturbance_duration"),
                       ("seed", "seed")):
        if key in v:
            spec_kwargs[field] = v[key]
    return ExperimentSpec(**spec_kwargs)


def _progress(duration: float):
    if not sys.stderr.isatty():
        return None
    last = [0.0]

    def cb(t: float, rot: float, gaits: int) -> None:
        if time.monotonic() - last[0] < 0.2 and t < duration - 1e-9:
            return
        last[0] = time.monotonic()
        frac = min(1.0, t / duration)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r[{bar:<30}] t={t:6.2f}/{duration:.0f} s  rotation={rot:6.2f} rad  gaits={gaits}")
        if t >= duration - 1e-9:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return cb


def _run(args: argparse.Namespace) -> int:
    from stack.experiment import run_experiment

    spec = build_spec(args)
    result = run_experiment(spec, progress=_progress(spec.duration))
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2, default=float) + "\n")
    np.savez_compressed(out / "timeseries.npz", **result.series)
    s = result.summary
    print(json.dumps({k: s[k] for k in ("object", "solver", "gaits", "duration_s", "rotation_rad",
                                        "max_position_error_m", "max_orientation_error_rad", "dropped",
                                        "gait_count", "qdot_positive_fraction", "quality_gain_mean",
                                        "tick_us")}, indent=2, default=float))
    print(f"wrote {out}/summary.json and {out}/timeseries.npz")
    return 0


def main(argv: list[str] | None = None) -> int:
    from stack.config import ConfigError

    parser = argparse.ArgumentParser(prog="fingergait", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    pi = sub.add_parser("info", help="build the scene, settle, print a model summary")
    pi.add_argument("--object", choices=["cylinder", "ellipsoid"], default="cylinder")
    _run_parser(sub)
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            return _info(args)
        return _run(args)
    except (ConfigError, ValueError, FileNotFoundError, tomllib.TOMLDecodeError) as exc:
        print(f"fingergait: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
