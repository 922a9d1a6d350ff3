"""MP4 of a run, rendered offscreen by *replaying* its output folder.

Nothing is simulated: for each video frame the recorded joint angles and object pose of
the nearest tick are written into ``qpos`` of the run's MuJoCo scene
(:func:`stack.plant.build_scene`) and ``mj_forward`` places the bodies (and finds the
geometric contacts, used only to place the force arrows). Drawn on top:

- the measured normal force of each fingertip as an arrow at its contact point, pointing
  into the object, :data:`FORCE_SCALE` long per newton (the object is drawn
  semi-transparent so the arrows stay visible);
- a dark stripe on the object's top face and one on its side (so its rotation shows);
- fingertip colours: blue in contact, pale when not, yellow while the finger gaits;
- a text line: time, rotation (measured / desired), mode, breaking finger, Q.

The recorded orientation is the unwrapped yaw (``object_yaw``) plus the pose error
``pose_error[3:]`` (rotation vector of ``R R_desᵀ``, ``R_des = Rz(des_yaw)``); the tilt
comes from the latter, the yaw from the former.

OpenGL: ``MUJOCO_GL`` picks the backend (``egl``, ``osmesa`` or ``glfw``). When it is
unset, EGL is tried in this process; if that fails, OSMesa in a fresh process (PyOpenGL
fixes its platform once per process); if neither works :class:`RenderUnavailable` names
the Debian packages to install (``.ci/setup-debian`` installs them). A requested video
is never skipped silently.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Debian packages of each headless OpenGL backend.
GL_PACKAGES = {"egl": ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libgbm1"), "osmesa": ("libosmesa6",)}
#: Arrow length per newton of normal force [m/N].
FORCE_SCALE = 0.010
#: Longest force arrow drawn [m].
FORCE_ARROW_MAX = 0.06
OBJECT_RGBA = (0.85, 0.45, 0.2, 0.45)
TIP_CONTACT_RGBA = (0.15, 0.3, 0.85, 1.0)
TIP_FREE_RGBA = (0.6, 0.7, 0.9, 1.0)
TIP_GAIT_RGBA = (1.0, 0.85, 0.1, 1.0)
ARROW_RGBA = (0.9, 0.05, 0.05, 1.0)
STRIPE_RGBA = (0.15, 0.1, 0.1, 1.0)
MODE_NAMES = {0: "approach", 1: "hold", 2: "gait", 3: "lost"}
#: Most frames of one video (about 55 min at 30 frames/s): a larger count is a settings error.
MAX_FRAMES = 100_000
#: Frame size limits [pixels] (per side).
MIN_SIZE, MAX_SIZE = 16, 8192


class RenderUnavailable(RuntimeError):
    """No headless OpenGL backend works on this machine."""


def missing_gl_message(errors: dict) -> str:
    tried = "; ".join(f"{b}: {e}" for b, e in errors.items())
    return ("fingergait: cannot render the video: no headless OpenGL backend works here "
            f"({tried}). On Debian/Ubuntu install EGL with `apt-get install -y {' '.join(GL_PACKAGES['egl'])}` "
            f"(or OSMesa with `apt-get install -y {' '.join(GL_PACKAGES['osmesa'])}` and MUJOCO_GL=osmesa); "
            "`bash .ci/setup-debian` does it. Or pass --no-video.")


def _gl_context_class(backend: str):
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "glfw":
        from mujoco.glfw import GLContext
    else:
        raise RenderUnavailable(f"fingergait: MUJOCO_GL={backend!r} is not supported for offscreen video; "
                                "use egl (default) or osmesa")
    return GLContext


def open_gl_context(backend: str, width: int, height: int):
    """A current OpenGL context of ``backend`` (raises on failure)."""
    ctx = _gl_context_class(backend)(width, height)
    ctx.make_current()
    return ctx


def probe_backend(backend: str, timeout: float = 60.0) -> str | None:
    """``None`` if ``backend`` opens a context in a fresh process, else the error text."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    code = ("import sys; from services.video import open_gl_context as o; c = o(sys.argv[1], 16, 16); c.free()")
    try:
        r = subprocess.run([sys.executable, "-c", code, backend], env=env, capture_output=True, text=True,
                           timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return "timed out"
    if r.returncode == 0:
        return None
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {r.returncode}"


# ----------------------------------------------------------------------------- replay

def _load_run(run_dir: Path) -> tuple[dict, dict]:
    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    with np.load(run_dir / "timeseries.npz") as z:
        series = {k: z[k] for k in z.files}
    return summary, series


def object_spec_of(summary: dict):
    """The run's :class:`stack.plant.ObjectSpec` from ``summary["object_spec"]``."""
    from stack.plant import ObjectSpec

    raw = dict(summary.get("object_spec") or {"shape": summary.get("object", "cylinder")})
    names = {f.name for f in dataclasses.fields(ObjectSpec)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in raw.items() if k in names}
    return ObjectSpec(**kw)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _expm_so3(v: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(v))
    if th < 1e-12:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def object_rotation(yaw: float, rot_error: np.ndarray, des_yaw: float) -> np.ndarray:
    """Object orientation from the recorded yaw, pose error and desired yaw."""
    if np.all(np.isfinite(rot_error)) and math.isfinite(des_yaw):
        R = _expm_so3(np.asarray(rot_error, float)) @ _rot_z(des_yaw)
        R = _rot_z(yaw - math.atan2(R[1, 0], R[0, 0])) @ R
        return R
    return _rot_z(yaw)


class Replay:
    """The run's scene, put into the state of any recorded tick."""

    def __init__(self, summary: dict, series: dict, width: int = 640, height: int = 480) -> None:
        import mujoco

        from stack.model import FINGERS, JOINT_NAMES
        from stack.plant import PlantConfig, build_scene

        self.summary, self.s = summary, series
        self.obj = object_spec_of(summary)
        m = build_scene(PlantConfig(object=self.obj))
        m.vis.global_.offwidth = max(width, m.vis.global_.offwidth)
        m.vis.global_.offheight = max(height, m.vis.global_.offheight)
        m.vis.quality.offsamples = 0
        m.vis.quality.shadowsize = 0
        self.model, self.data = m, mujoco.MjData(m)
        self.qpos_adr = np.array([m.joint(n).qposadr[0] for n in JOINT_NAMES])
        self.obj_qpos = m.joint("object_free").qposadr[0]
        self.tip_geoms = np.array([m.geom(f"{f}_tip_geom").id for f in FINGERS])
        self.tip_bodies = np.array([m.geom_bodyid[g] for g in self.tip_geoms])
        self.object_geom = m.geom("object_geom").id
        m.geom_rgba[self.object_geom] = OBJECT_RGBA
        self.t = np.asarray(series["t"], float)
        n = len(self.t)
        self._nan3 = np.full(3, np.nan)
        self.pose_error = series.get("pose_error", np.full((n, 6), np.nan))
        self.des_yaw = series.get("des_yaw", np.full(n, np.nan))
        self.mode = series.get("mode", np.zeros(n, int))
        self.breaking = series.get("breaking", np.full(n, -1))
        self.Q = series.get("Q", np.full(n, np.nan))
        self.i = 0

    def index_at(self, t: float) -> int:
        return int(min(np.searchsorted(self.t, t - 1e-9), len(self.t) - 1))

    def set_tick(self, i: int) -> None:
        import mujoco

        s, d, m = self.s, self.data, self.model
        self.i = i
        d.qpos[self.qpos_adr] = s["q"][i]
        R = object_rotation(float(s["object_yaw"][i]), self.pose_error[i, 3:], float(self.des_yaw[i]))
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, R.ravel())
        d.qpos[self.obj_qpos:self.obj_qpos + 3] = s["object_pos"][i]
        d.qpos[self.obj_qpos + 3:self.obj_qpos + 7] = quat
        gaiting = int(self.mode[i]) == 2
        for k, g in enumerate(self.tip_geoms):
            if gaiting and int(self.breaking[i]) == k:
                m.geom_rgba[g] = TIP_GAIT_RGBA
            elif s["normal_force"][i, k] > 0:
                m.geom_rgba[g] = TIP_CONTACT_RGBA
            else:
                m.geom_rgba[g] = TIP_FREE_RGBA
        mujoco.mj_forward(m, d)

    def force_arrows(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(start, end) [m] of one arrow per fingertip with a measured normal force."""
        d = self.data
        fn = self.s["normal_force"][self.i]
        points: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for c in d.contact[:d.ncon] if d.ncon else []:
            for k, g in enumerate(self.tip_geoms):
                if {c.geom1, c.geom2} == {g, self.object_geom}:
                    n = np.array(c.frame[:3]) * (1.0 if c.geom1 == g else -1.0)  # tip -> object
                    points[k] = (np.array(c.pos), n)
        out = []
        centre = d.xpos[self.model.geom_bodyid[self.object_geom]]
        for k in range(4):
            if not fn[k] > 0:
                continue
            if k in points:
                p, n = points[k]
            else:  # no geometric contact at this tick: from the tip towards the object's axis
                tip = d.xpos[self.tip_bodies[k]]
                u = centre - tip
                u[2] = 0.0
                n = u / (np.linalg.norm(u) or 1.0)
                p = tip + 0.01 * n
            length = min(FORCE_SCALE * float(fn[k]), FORCE_ARROW_MAX)
            out.append((p, p + length * n))
        return out

    def stripes(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(size, centre, rotation matrix) of the orientation stripes on the object."""
        R = self.data.xmat[self.model.geom_bodyid[self.object_geom]].reshape(3, 3)
        c = self.data.xpos[self.model.geom_bodyid[self.object_geom]]
        if self.obj.shape == "cylinder":
            r, h = self.obj.radius, self.obj.height / 2
        else:
            r, h = self.obj.semi_axes[0], self.obj.semi_axes[2]
        top = (np.array([0.45 * r, 0.0015, 0.0008]), c + R @ np.array([0.5 * r, 0, h + 0.0008]), R)
        if self.obj.shape == "cylinder":
            side = (np.array([0.0008, 0.0015, 0.45 * h]), c + R @ np.array([r + 0.0008, 0, 0]), R)
        else:
            side = (np.array([0.0008, 0.0015, 0.2 * h]), c + R @ np.array([r + 0.0008, 0, 0]), R)
        return [top, side]

    def caption(self) -> tuple[str, str]:
        i = self.i
        rot = float(self.s["object_yaw"][i])
        des = float(self.des_yaw[i])
        mode = MODE_NAMES.get(int(self.mode[i]), str(int(self.mode[i])))
        b = int(self.breaking[i])
        q = float(self.Q[i])
        left = "t\nrotation\nmode\nQ"
        right = (f"{self.t[i]:6.2f} s\n{rot:+.3f} rad" + (f" (desired {des:+.3f})" if math.isfinite(des) else "")
                 + f"\n{mode}" + (f", f{b} gaits" if mode == "gait" and b >= 0 else "")
                 + (f"\n{q * 1e3:.2f} e-3" if math.isfinite(q) else "\n-"))
        return left, right


class OffscreenRenderer:
    """MuJoCo offscreen rendering with a context of a chosen backend (no shadows, no
    multisampling), an oblique camera from above and extra scene geoms."""

    def __init__(self, model, width: int, height: int, backend: str,
                 azimuth: float = 135.0, elevation: float = -32.0, distance: float = 0.36,
                 lookat: tuple[float, float, float] = (0.0, 0.0, 0.075)) -> None:
        import mujoco

        self.mj = mujoco
        self.model, self.width, self.height = model, width, height
        self.ctx = open_gl_context(backend, width, height)
        self.scene = mujoco.MjvScene(model, maxgeom=2000)
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 0
        font = mujoco.mjtFontScale.mjFONTSCALE_150 if width >= 560 else mujoco.mjtFontScale.mjFONTSCALE_100
        self.con = mujoco.MjrContext(model, font.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.con)
        self.rect = mujoco.MjrRect(0, 0, width, height)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.azimuth, cam.elevation, cam.distance = azimuth, elevation, distance
        cam.lookat[:] = lookat
        self.camera = cam
        self.buffer = np.empty((height, width, 3), np.uint8)

    def _add_geom(self):
        if self.scene.ngeom >= self.scene.maxgeom:
            return None
        g = self.scene.geoms[self.scene.ngeom]
        self.scene.ngeom += 1
        return g

    def render(self, data, arrows=(), boxes=(), caption: tuple[str, str] | None = None) -> np.ndarray:
        mj = self.mj
        mj.mjv_updateScene(self.model, data, self.option, None, self.camera, mj.mjtCatBit.mjCAT_ALL.value,
                           self.scene)
        self.scene.flags[mj.mjtRndFlag.mjRND_SHADOW] = 0
        self.scene.flags[mj.mjtRndFlag.mjRND_REFLECTION] = 0
        for size, pos, mat in boxes:
            g = self._add_geom()
            if g is None:
                break
            mj.mjv_initGeom(g, mj.mjtGeom.mjGEOM_BOX, size, pos, mat.ravel(), np.array(STRIPE_RGBA, np.float32))
        for a, b in arrows:
            g = self._add_geom()
            if g is None:
                break
            mj.mjv_initGeom(g, mj.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                            np.array(ARROW_RGBA, np.float32))
            mj.mjv_connector(g, mj.mjtGeom.mjGEOM_ARROW, 0.004, np.asarray(a, float), np.asarray(b, float))
        self.ctx.make_current()
        mj.mjr_render(self.rect, self.scene, self.con)
        if caption is not None:
            mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL.value, mj.mjtGridPos.mjGRID_TOPLEFT.value, self.rect,
                           caption[0], caption[1], self.con)
        mj.mjr_readPixels(self.buffer, None, self.rect, self.con)
        return np.flipud(self.buffer).copy()

    def close(self) -> None:
        if self.con is not None:
            self.ctx.make_current()
            self.con.free()
            self.con = None
        if self.ctx is not None:
            self.ctx.free()
            self.ctx = None


def _open_renderer(model, width: int, height: int) -> tuple[OffscreenRenderer, str]:
    """Renderer in this process with ``MUJOCO_GL`` (set to ``egl`` when unset); raises
    :class:`RenderUnavailable` with the package names when it cannot open a context."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not backend:
        os.environ["MUJOCO_GL"] = backend = "egl"
    try:
        return OffscreenRenderer(model, width, height, backend), backend
    except RenderUnavailable:
        raise
    except Exception as exc:  # noqa: BLE001 - any backend failure becomes one clear error
        raise RenderUnavailable(missing_gl_message({backend: f"{type(exc).__name__}: {exc}"})) from exc


@dataclass
class VideoInfo:
    """What :func:`write_video` produced."""

    path: Path
    frames: int
    fps: float
    width: int
    height: int
    backend: str
    wall_s: float

    @property
    def render_fps(self) -> float:
        """Frames rendered and encoded per wall-clock second."""
        return self.frames / self.wall_s if self.wall_s > 0 else float("nan")


def check_size(width, height, names: tuple[str, str] = ("--width", "--height")) -> None:
    """A frame size of integers in [:data:`MIN_SIZE`, :data:`MAX_SIZE`] pixels; else a
    ValueError naming the option (``names``)."""
    for name, v in zip(names, (width, height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not MIN_SIZE <= v <= MAX_SIZE:
            raise ValueError(f"{name} must be an integer from {MIN_SIZE} to {MAX_SIZE} [pixels], got {v!r}")


def check_settings(fps: float, speed: float, duration: float | None = None,
                   names: tuple[str, str] = ("--fps", "--speed")) -> None:
    """Video settings: ``fps`` [1/s] and ``speed`` (run seconds per video second) finite
    and > 0, and with ``duration`` (run time [s]) at most :data:`MAX_FRAMES` frames; else
    a ValueError naming the options (``names``: the flags of fps and speed)."""
    from .options import check_number

    check_number(names[0], fps, unit="1/s")
    check_number(names[1], speed)
    if duration is not None and math.isfinite(duration):
        frames = duration * fps / speed + 1
        if frames > MAX_FRAMES:
            raise ValueError(f"{names[0]} {fps:g} and {names[1]} {speed:g} make {frames:.3g} frames of a "
                             f"{duration:g} s run, more than {MAX_FRAMES}: lower {names[0]} or raise {names[1]}")


def frame_indices(t: np.ndarray, fps: float, speed: float = 1.0) -> np.ndarray:
    """Tick index of each video frame: one frame every ``speed / fps`` seconds of run time
    (settings checked by :func:`check_settings`)."""
    t = np.asarray(t, float)
    if t.size == 0:
        return np.zeros(0, int)
    check_settings(fps, speed, float(t[-1] - t[0]), names=("fps", "speed"))
    times = np.arange(t[0], t[-1] + 1e-9, speed / fps)
    return np.minimum(np.searchsorted(t, times - 1e-9), t.size - 1)


def render_frames(run_dir: Path, times, width: int = 640, height: int = 480) -> list[np.ndarray]:
    """RGB frames (H, W, 3) uint8 of the run at the run times ``times`` [s] (this process);
    a time outside the recorded ones, or a size outside [:data:`MIN_SIZE`,
    :data:`MAX_SIZE`] pixels, is a ValueError."""
    check_size(width, height, ("width", "height"))
    summary, series = _load_run(run_dir)
    rp = Replay(summary, series, width, height)
    if rp.t.size == 0:
        raise ValueError(f"{run_dir}: no ticks recorded, nothing to render")
    end = rp.t[-1] + (rp.t[-1] - rp.t[-2] if rp.t.size > 1 else 0.0)  # the end of the last tick
    outside = [float(t) for t in times if not rp.t[0] - 1e-9 <= float(t) <= end + 1e-9]
    if outside:
        raise ValueError(f"{run_dir}: run time(s) {outside} outside the run's {rp.t[0]:g}–{end:g} s")
    r, _ = _open_renderer(rp.model, width, height)
    try:
        out = []
        for t in times:
            rp.set_tick(rp.index_at(float(t)))
            out.append(r.render(rp.data, rp.force_arrows(), rp.stripes(), rp.caption()))
        return out
    finally:
        r.close()


def save_frame(run_dir: Path, t: float, path: Path, width: int = 640, height: int = 480) -> Path:
    """One frame of the run at run time ``t`` [s] as a PNG."""
    import imageio.v2 as imageio

    (frame,) = render_frames(run_dir, [t], width, height)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, frame)
    return path


def _write_video_here(run_dir: Path, path: Path, fps: float, width: int, height: int, speed: float,
                      progress=None) -> VideoInfo:
    import imageio.v2 as imageio

    t0 = time.perf_counter()
    summary, series = _load_run(run_dir)
    rp = Replay(summary, series, width, height)
    idx = frame_indices(rp.t, fps, speed)
    if idx.size == 0:
        raise ValueError(f"{run_dir}: no ticks recorded, nothing to render")
    r, backend = _open_renderer(rp.model, width, height)
    tmp = path.with_name(path.stem + ".part" + path.suffix)
    try:
        writer = imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", quality=6,
                                    pixelformat="yuv420p", macro_block_size=2, ffmpeg_log_level="error",
                                    output_params=["-preset", "veryfast"])
        try:
            for n, i in enumerate(idx, 1):
                rp.set_tick(int(i))
                writer.append_data(r.render(rp.data, rp.force_arrows(), rp.stripes(), rp.caption()))
                if progress is not None:
                    progress(n)
        finally:
            writer.close()
    except BaseException:
        tmp.unlink(missing_ok=True)  # no half-written video (error, Ctrl-C)
        raise
    finally:
        r.close()
    os.replace(tmp, path)
    return VideoInfo(path, len(idx), fps, width, height, backend, time.perf_counter() - t0)


def write_video(run_dir: Path, path: Path | None = None, fps: float = 30.0, width: int = 640, height: int = 480,
                speed: float = 1.0, progress: bool = False) -> VideoInfo:
    """Write ``video.mp4`` (or ``path``) of the run in ``run_dir``; returns what was written.

    ``fps`` [1/s]; ``speed`` is run seconds per video second (frames are skipped, never
    interpolated); ``progress``: a bar on stderr when it is a terminal. Raises
    :class:`RenderUnavailable` when no OpenGL backend works, ValueError on bad settings
    (:func:`check_settings`, :func:`check_size`) or a run without ticks.
    """
    run_dir = Path(run_dir)
    path = Path(path) if path is not None else run_dir / "video.mp4"
    check_settings(fps, speed, names=("fps", "speed"))
    check_size(width, height, ("width", "height"))
    bar = None
    if progress:
        from .progress import counter_bar

        with np.load(run_dir / "timeseries.npz") as z:
            bar = counter_bar(len(frame_indices(z["t"], fps, speed)), "video")
    if "MUJOCO_GL" in os.environ:
        return _write_video_here(run_dir, path, fps, width, height, speed, bar)
    try:
        return _write_video_here(run_dir, path, fps, width, height, speed, bar)
    except RenderUnavailable as exc_egl:
        errors = {"egl": str(exc_egl.__cause__ or exc_egl)}
        del os.environ["MUJOCO_GL"]
    # EGL failed in this process: OSMesa needs a fresh process (PyOpenGL's platform is per process)
    err = probe_backend("osmesa")
    if err is not None:
        errors["osmesa"] = err
        raise RenderUnavailable(missing_gl_message(errors))
    t0 = time.perf_counter()
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    r = subprocess.run([sys.executable, "-m", "services.video", str(run_dir), "--out", str(path), "--fps", str(fps),
                        "--width", str(width), "--height", str(height), "--speed", str(speed), "--json"],
                       env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if r.returncode != 0:
        raise RenderUnavailable(f"fingergait: video with osmesa failed: {r.stderr.strip()[-2000:]}")
    info = json.loads(r.stdout.strip().splitlines()[-1])
    return VideoInfo(Path(info["path"]), info["frames"], fps, width, height, "osmesa", time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.video", description="MP4 of a run folder (replay).")
    p.add_argument("run_dir", type=Path)
    p.add_argument("--out", type=Path)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    try:
        info = write_video(a.run_dir, a.out, a.fps, a.width, a.height, a.speed)
    except RenderUnavailable as exc:
        print(exc, file=sys.stderr)
        return 3
    if a.json:
        print(json.dumps({"path": str(info.path), "frames": info.frames, "wall_s": info.wall_s,
                          "backend": info.backend}))
    else:
        print(f"wrote {info.path}: {info.frames} frames, {info.render_fps:.0f} frames/s ({info.backend})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
