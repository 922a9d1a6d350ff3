"""The ``fingergait`` command line.

Subcommands:
    info        build the scene, let the open hand settle without grasping, print a model summary
    run         one closed-loop experiment: in one process (default), or ``--transport
                lockstep|realtime``: plant and controller processes over zenoh on loopback
    demo        the default experiment as two processes over zenoh (lockstep), summary + output folder
    plant       the plant process (listens on tcp/127.0.0.1:7447 by default)
    controller  the controller process (connects to tcp/127.0.0.1:7447 by default)
    monitor     live view or JSON lines of a rig's telemetry
    query       plant info / reset, controller settings (solver switch between runs)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from .options import DEFAULT_RIG, add_network_options, add_run_options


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
    p = sub.add_parser("run", help="run one closed-loop experiment (in one process, or two over zenoh)")
    add_run_options(p)
    p.add_argument("--out", type=Path, default=Path("runs/default"), help="output folder")
    p.add_argument("--transport", choices=["inproc", "lockstep", "realtime"], default="inproc",
                   help="inproc: one process (default); lockstep / realtime: plant and controller processes "
                        "over zenoh on loopback (like demo)")
    _pair_options(p)


def _pair_options(p) -> None:
    p.add_argument("--rig", default=DEFAULT_RIG, help=f"rig name (default {DEFAULT_RIG})")
    p.add_argument("--peer-timeout", type=float, default=60.0, help="wait for the other process at start [s]")


def _service_parsers(sub) -> None:
    from . import controller_service, monitor, plant_service, query

    d = sub.add_parser("demo", help="plant and controller as two processes over zenoh (lockstep), like run")
    add_run_options(d)
    d.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    d.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    _pair_options(d)
    pp = sub.add_parser("plant", help="the plant process (zenoh)")
    add_run_options(pp)
    add_network_options(pp, "listen")
    plant_service.add_arguments(pp)
    pc = sub.add_parser("controller", help="the controller process (zenoh)")
    add_run_options(pc)
    add_network_options(pc, "connect")
    controller_service.add_arguments(pc)
    pm = sub.add_parser("monitor", help="watch a rig's telemetry")
    add_network_options(pm, "connect")
    monitor.add_arguments(pm)
    pq = sub.add_parser("query", help="ask a rig: plant info / reset, controller config")
    add_network_options(pq, "connect")
    query.add_arguments(pq)


def build_spec(args: argparse.Namespace):
    """Experiment spec from a scenario file and CLI options (CLI wins)."""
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

    from .outputs import print_digest, write_run

    spec = build_spec(args)  # validate the options before starting any process
    if args.transport != "inproc":
        from .demo import run_pair

        return run_pair(args, args.transport)
    result = run_experiment(spec, progress=_progress(spec.duration))
    write_run(args.out, result.summary, result.series)
    print_digest(result.summary, args.out)
    return 0


_SERVICES = {"plant": "plant_service", "controller": "controller_service", "monitor": "monitor", "query": "query"}


def _service(args: argparse.Namespace) -> int:
    import importlib
    import logging

    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s.%(msecs)03d {args.command}[%(process)d] %(levelname)s %(message)s",
                        datefmt="%H:%M:%S")
    module = importlib.import_module(f"services.{_SERVICES[args.command]}")
    return module.main(args)


def main(argv: list[str] | None = None) -> int:
    from stack.config import ConfigError

    parser = argparse.ArgumentParser(prog="fingergait", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    pi = sub.add_parser("info", help="build the scene, settle, print a model summary")
    pi.add_argument("--object", choices=["cylinder", "ellipsoid"], default="cylinder")
    _run_parser(sub)
    _service_parsers(sub)
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            return _info(args)
        if args.command == "run":
            return _run(args)
        if args.command == "demo":
            from .demo import run_pair

            build_spec(args)
            return run_pair(args, args.mode)
        return _service(args)
    except (ConfigError, ValueError, FileNotFoundError, tomllib.TOMLDecodeError) as exc:
        print(f"fingergait: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
