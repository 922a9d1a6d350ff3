"""The ``fingergait`` command line.

Subcommands:
    info        build the scene, let the open hand settle without grasping, print a model summary
                and what solves each solver backend (library, version, build)
    run         one closed-loop experiment: in one process (default), or ``--transport
                lockstep|realtime``: plant and controller processes over zenoh on loopback
    demo        the default experiment as two processes over zenoh (lockstep), summary + output folder
    plant       the plant process (listens on tcp/127.0.0.1:7447 by default)
    controller  the controller process (connects to tcp/127.0.0.1:7447 by default)
    monitor     live view or JSON lines of a rig's telemetry; --record FILE.mcap records all of the rig's traffic
    replay      publish a recording (MCAP) again, in real time (--speed) or as fast as possible
    query       plant info / reset, controller settings (solver switch between runs)
    report      (re)write plots, video and report of an output folder
    video       the MP4 of an output folder (or one frame as PNG with --at)
    compare     several output folders side by side: one table, overlaid plots
    tls-profile a zenoh config with mutual TLS and access control for plant / controller / monitor
                (services/SECURITY.md)

``run`` and ``demo`` leave in their output folder: summary.json, timeseries.npz, spec.json,
the plots (services.plots), video.mp4 (services.video; --no-plots / --no-video switch them
off) and report.md / report.html (services.report). Exit code 2: bad input (an option, a
file or a setting; the message names it). Exit code 3: the run succeeded but the
requested video could not be rendered (no headless OpenGL; the message names the packages).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from .options import DEFAULT_RIG, add_network_options, add_run_options


def _info(args: argparse.Namespace) -> int:
    from stack.experiment import ExperimentSpec, start_configuration
    from stack.messages import TorqueCommand
    from stack.model import JOINT_NAMES, HandModel
    from stack.plant import ARMATURE, ObjectSpec, Plant, PlantConfig
    from stack.solvers import LP_BACKENDS, solver_libraries

    obj = ObjectSpec(shape=args.object)
    plant = Plant(PlantConfig(object=obj))
    model = HandModel(armature=ARMATURE)
    obs = plant.reset(start_configuration(ExperimentSpec(object=obj), model))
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
    for name in LP_BACKENDS:
        lib = solver_libraries(name)
        print(f"solver {name:<10}LP {lib['lp']}, QP {lib['qp']}")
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
    _output_options(p)


def _output_options(p, video_only: bool = False) -> None:
    if not video_only:
        p.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    p.add_argument("--no-video", action="store_true", help="do not render video.mp4")
    p.add_argument("--video-fps", type=float, default=30.0, help="video frame rate [1/s] (default 30)")
    p.add_argument("--video-speed", type=float, default=1.0,
                   help="run seconds per video second (default 1: real time; frames are skipped)")


def _pair_options(p) -> None:
    p.add_argument("--rig", default=DEFAULT_RIG, help=f"rig name (default {DEFAULT_RIG})")
    p.add_argument("--peer-timeout", type=float, default=60.0, help="wait for the other process at start [s]")


def _service_parsers(sub) -> None:
    from . import controller_service, monitor, plant_service, query, replay, security

    d = sub.add_parser("demo", help="plant and controller as two processes over zenoh (lockstep), like run")
    add_run_options(d)
    d.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    d.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    _pair_options(d)
    _output_options(d)
    pp = sub.add_parser("plant", help="the plant process (zenoh)")
    add_run_options(pp)
    add_network_options(pp, "listen")
    plant_service.add_arguments(pp)
    pc = sub.add_parser("controller", help="the controller process (zenoh)")
    add_run_options(pc)
    add_network_options(pc, "connect")
    controller_service.add_arguments(pc)
    pm = sub.add_parser("monitor", help="watch a rig's telemetry (--record FILE.mcap: record all its traffic)")
    add_network_options(pm, "connect")
    monitor.add_arguments(pm)
    pq = sub.add_parser("query", help="ask a rig: plant info / reset, controller config")
    add_network_options(pq, "connect")
    query.add_arguments(pq)
    pr = sub.add_parser("replay", help="publish a recording of `monitor --record` again (monitors work on it)")
    add_network_options(pr, "listen", rig_default=None,
                        rig_help="publish as this rig (key expressions and the headers' rig field are "
                                 "re-mapped; default: the recorded rig)")
    replay.add_arguments(pr)
    ps = sub.add_parser("tls-profile", help="write a zenoh config (JSON5) with mutual TLS and access control for "
                                            "a role, for --zenoh-config (services/SECURITY.md)")
    security.add_arguments(ps)


def _view_parsers(sub) -> None:
    pr = sub.add_parser("report", help="(re)write plots, video and report.md/.html of an output folder")
    pr.add_argument("run_dir", type=Path, help="output folder of run / demo (summary.json + timeseries.npz)")
    _output_options(pr)
    pv = sub.add_parser("video", help="MP4 of an output folder (replay), or one frame as PNG (--at)")
    pv.add_argument("run_dir", type=Path, help="output folder of run / demo")
    pv.add_argument("--out", type=Path, help="file to write (default RUN_DIR/video.mp4, or RUN_DIR/frame.png)")
    pv.add_argument("--at", type=float, metavar="T", help="write the frame at run time T [s] as a PNG instead")
    pv.add_argument("--fps", type=float, default=30.0, help="frame rate [1/s] (default 30)")
    pv.add_argument("--speed", type=float, default=1.0, help="run seconds per video second (default 1)")
    pv.add_argument("--width", type=int, default=640, help="frame width [pixels] (16 to 8192, default 640)")
    pv.add_argument("--height", type=int, default=480, help="frame height [pixels] (16 to 8192, default 480)")
    pc = sub.add_parser("compare", help="compare output folders: one table and overlaid plots (e.g. Fig. 5)")
    pc.add_argument("run_dirs", type=Path, nargs="+", metavar="DIR", help="output folders of run / demo")
    pc.add_argument("--out", type=Path, default=Path("runs/compare"), help="output folder (default runs/compare)")


def build_spec(args: argparse.Namespace):
    """Experiment spec from a scenario file and CLI options (CLI wins)."""
    from stack.config import ConfigError, config_from_dict, load_config, read_toml, spec_from_table
    from stack.experiment import ExperimentSpec
    from stack.plant import ContactSpec, ObjectSpec

    scen: dict = {}
    if args.scenario is not None:
        scen = read_toml(args.scenario, "scenario")
    known = {"object", "radius", "height", "semi_axes", "mass", "friction", "omega", "lift", "duration",
             "gaits", "solver", "mass_error", "disturbance", "disturbance_direction", "disturbance_at",
             "disturbance_duration", "seed", "controller", "contact"}
    unknown = sorted(set(scen) - known)
    if unknown:
        raise ConfigError(f"scenario {args.scenario}: unknown key(s) {unknown}; valid: {sorted(known)}")
    if "object" in scen and not isinstance(scen["object"], str):
        raise ConfigError(f"scenario {args.scenario}: object must be a string, 'cylinder' or 'ellipsoid', got "
                          f"{scen['object']!r}; size, mass and friction are top-level keys (radius, height, "
                          "semi_axes, mass, friction)")
    cli = {
        "object": args.object, "radius": args.radius, "height": args.height,
        "semi_axes": tuple(args.semi_axes) if args.semi_axes else None, "mass": args.mass,
        "friction": args.friction, "omega": args.omega, "lift": args.lift, "duration": args.duration,
        "gaits": False if args.no_gaits else None, "solver": args.solver, "mass_error": args.mass_error,
        "disturbance": args.disturbance,
        "disturbance_direction": tuple(args.disturbance_direction) if args.disturbance_direction else None,
        "disturbance_at": args.disturbance_at,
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
    if "contact" in v:  # the plant's MuJoCo contact settings (scenario only: a [contact] table)
        spec_kwargs["contact"] = spec_from_table(ContactSpec, v["contact"], "contact")
    for key, field in (("duration", "duration"), ("mass_error", "mass_error"), ("disturbance", "disturbance_n"),
                       ("disturbance_direction", "disturbance_direction"),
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


def _command_line() -> str:
    import shlex

    return " ".join(["fingergait", *map(shlex.quote, sys.argv[1:])]) if sys.argv else "fingergait"


def _write_spec(out: Path, spec) -> None:
    """``spec.json``: the full experiment spec (what the summary does not repeat, e.g. the
    push time), for the plots and the report."""
    import dataclasses
    import json

    out.mkdir(parents=True, exist_ok=True)
    (out / "spec.json").write_text(json.dumps(dataclasses.asdict(spec), indent=2, default=str) + "\n")


def views(out: Path, plots: bool = True, video: bool = True, fps: float = 30.0, speed: float = 1.0,
          command: str | None = None, fresh: bool = True) -> int:
    """Plots, video and report of the output folder ``out``; prints what was written.

    ``fresh``: the folder holds a new run, so plots and video of an earlier run in it are
    removed even when not remade; otherwise (``fingergait report``) those kept are linked.
    ``fps`` [1/s] and ``speed`` (run seconds per video second) are checked before anything
    is written (a ValueError naming ``--video-fps`` / ``--video-speed``). Returns 0, or 3
    when the video was requested but could not be rendered for want of a working OpenGL
    backend (:class:`~services.video.RenderUnavailable`: the report and plots are written
    all the same, and the reason is printed on stderr)."""
    from .plots import PLOTS, write_plots
    from .report import write_report
    from .video import RenderUnavailable, write_video

    out = Path(out)
    if video:
        _check_video(fps, speed, _run_time(out))
    if fresh:
        for name in [n for n, _ in PLOTS] + ["video.mp4"]:
            (out / name).unlink(missing_ok=True)
    written = []
    plot_list = None
    if plots:
        t0 = time.perf_counter()
        plot_list = write_plots(out)
        written.append(f"{len(plot_list)} plots ({time.perf_counter() - t0:.1f} s)")
    info, error, code = None, None, 0
    if video:
        try:
            info = write_video(out, fps=fps, speed=speed, progress=True)
            written.append(f"{info.path.name} ({info.frames} frames, {info.render_fps:.0f} frames/s, {info.backend})")
        except RenderUnavailable as exc:
            error, code = str(exc), 3
            (out / "video.mp4").unlink(missing_ok=True)
            print(error, file=sys.stderr)
    md, _ = write_report(out, plot_list, info, error, command)
    written.append(f"{md.name} and report.html")
    print(f"wrote in {out}: " + ", ".join(written))
    return code


def _views_of(args: argparse.Namespace) -> int:
    return views(args.out, plots=not args.no_plots, video=not args.no_video, fps=args.video_fps,
                 speed=args.video_speed, command=_command_line())


def _check_video(fps: float, speed: float, duration: float | None) -> None:
    """``--video-fps`` / ``--video-speed`` valid for a run of ``duration`` [s] (None: unknown)."""
    from .video import check_settings

    check_settings(fps, speed, duration, names=("--video-fps", "--video-speed"))


def _run_time(run_dir: Path) -> float | None:
    """The recorded run time of an output folder [s] (None: no timeseries.npz yet, or no
    ticks); a timeseries without the time series ``t`` is a ValueError."""
    path = Path(run_dir) / "timeseries.npz"
    try:
        with np.load(path) as z:
            if "t" not in z.files:
                raise ValueError(f"{path} has no time series 't' (is {run_dir} an output folder?)")
            t = z["t"]
    except FileNotFoundError:
        return None
    return float(t[-1] - t[0]) if t.size else None


def _check_outputs(args: argparse.Namespace, duration: float | None = None) -> None:
    """Before a run (of ``duration`` [s]): its output folder can be written and the video
    settings are valid (rather than finding out when the run is over)."""
    from .outputs import check_output_folder

    if not args.no_video:
        _check_video(args.video_fps, args.video_speed, duration)
    check_output_folder(Path(args.out))


def _check_pair(args: argparse.Namespace) -> None:
    """Before starting the plant and controller processes: the options they get from this
    process (``--peer-timeout``, ``--rig``) are valid, else a ValueError naming the flag."""
    from stack.codec import CodecError, check_rig

    from .options import check_number

    check_number("--peer-timeout", args.peer_timeout, unit="s")
    try:
        check_rig(args.rig)
    except CodecError as exc:
        raise ValueError(f"--rig {args.rig!r}: {exc}") from None


def _run(args: argparse.Namespace) -> int:
    from stack.experiment import run_experiment

    from .outputs import print_digest, write_run

    spec = build_spec(args)  # validate the options before starting any process
    if args.transport != "inproc":
        _check_pair(args)
    _check_outputs(args, spec.duration)
    if args.transport != "inproc":
        from .demo import run_pair

        code = run_pair(args, args.transport)
        if code == 0:
            _write_spec(Path(args.out), spec)
            code = _views_of(args)
        return code
    result = run_experiment(spec, progress=_progress(spec.duration))
    write_run(args.out, result.summary, result.series)
    _write_spec(Path(args.out), spec)
    print_digest(result.summary, args.out)
    return _views_of(args)


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_pair

    spec = build_spec(args)
    _check_pair(args)
    _check_outputs(args, spec.duration)
    code = run_pair(args, args.mode)
    if code == 0:
        _write_spec(Path(args.out), spec)
        code = _views_of(args)
    return code


def _report(args: argparse.Namespace) -> int:
    for name in ("summary.json", "timeseries.npz"):
        if not (args.run_dir / name).is_file():
            raise FileNotFoundError(f"{args.run_dir / name} not found (is {args.run_dir} an output folder?)")
    return views(args.run_dir, plots=not args.no_plots, video=not args.no_video, fps=args.video_fps,
                 speed=args.video_speed, command=None, fresh=False)


def _video(args: argparse.Namespace) -> int:
    from .options import check_number
    from .video import RenderUnavailable, check_settings, check_size, save_frame, write_video

    if not (args.run_dir / "timeseries.npz").is_file():
        raise FileNotFoundError(f"{args.run_dir / 'timeseries.npz'} not found (is {args.run_dir} an output folder?)")
    check_size(args.width, args.height)
    if args.at is not None:
        check_number("--at", args.at, zero_ok=True, unit="s")
    else:
        check_settings(args.fps, args.speed, _run_time(args.run_dir))
    try:
        if args.at is not None:
            path = save_frame(args.run_dir, args.at, args.out or args.run_dir / "frame.png", args.width, args.height)
            print(f"wrote {path}")
            return 0
        info = write_video(args.run_dir, args.out, args.fps, args.width, args.height, args.speed, progress=True)
    except RenderUnavailable as exc:
        print(exc, file=sys.stderr)
        return 3
    print(f"wrote {info.path}: {info.frames} frames at {info.fps:g} fps, {info.width}x{info.height}, "
          f"{info.render_fps:.0f} frames/s ({info.backend}, {info.wall_s:.1f} s)")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from .compare import write_compare

    md, plots, tab = write_compare(list(args.run_dirs), args.out)
    print(tab)
    print(f"wrote {md} and {len(plots)} plots in {args.out}")
    return 0


_VIEWS = {"report": _report, "video": _video, "compare": _compare}
_SERVICES = {"plant": "plant_service", "controller": "controller_service", "monitor": "monitor", "query": "query",
             "replay": "replay", "tls-profile": "security"}


def _service(args: argparse.Namespace) -> int:
    import importlib
    import logging

    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s.%(msecs)03d {args.command}[%(process)d] %(levelname)s %(message)s",
                        datefmt="%H:%M:%S")
    from .transport import TransportError

    module = importlib.import_module(f"services.{_SERVICES[args.command]}")
    try:
        return module.main(args)
    except TransportError as exc:  # at start: a bad endpoint or zenoh config file, a port in use
        print(f"fingergait {args.command}: {exc}", file=sys.stderr)
        return 1


def main(argv: list[str] | None = None) -> int:
    from stack.config import ConfigError

    parser = argparse.ArgumentParser(prog="fingergait", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    pi = sub.add_parser("info", help="build the scene, settle, print a model summary")
    pi.add_argument("--object", choices=["cylinder", "ellipsoid"], default="cylinder")
    _run_parser(sub)
    _service_parsers(sub)
    _view_parsers(sub)
    pb = sub.add_parser("bench", help="solver benchmarks (or --sweep: solver × rate × transport); "
                                      "--quick: seconds-long smoke run", add_help=False)
    pb.add_argument("bench_args", nargs=argparse.REMAINDER, help="arguments of bench/run.py (see --help)")
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["bench"]:  # all further arguments belong to bench/run.py
        from bench.run import main as bench_main

        return bench_main(argv[1:])
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            return _info(args)
        if args.command == "run":
            return _run(args)
        if args.command == "demo":
            return _demo(args)
        if args.command in _VIEWS:
            return _VIEWS[args.command](args)
        return _service(args)
    except (ConfigError, ValueError, FileNotFoundError) as exc:  # tomllib.TOMLDecodeError is a ValueError
        print(f"fingergait: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
