"""Headless video of a run: frames are not blank and show the object; the MP4 has the
expected frames; a missing OpenGL backend is a clear error, never a silent skip."""

from __future__ import annotations

import numpy as np
import pytest

from services import video
from services.outputs import write_run
from stack.experiment import ExperimentSpec, run_experiment


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("video_run")
    res = run_experiment(ExperimentSpec(duration=1.0))
    write_run(out, res.summary, res.series)
    return out


def orange_fraction(img: np.ndarray) -> float:
    """Share of pixels with the object's orange (semi-transparent over grey)."""
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return float(((r - b > 40) & (r > g) & (g > b)).mean())


def test_frames_render_headless_and_show_the_object(run_dir):
    frames = video.render_frames(run_dir, [0.0, 0.5, 1.0], width=320, height=240)
    assert len(frames) == 3
    for f in frames:
        assert f.shape == (240, 320, 3) and f.dtype == np.uint8
        assert f.std() > 20  # not blank
        assert orange_fraction(f) > 0.01  # the object is in view
    assert np.abs(frames[0].astype(int) - frames[2].astype(int)).mean() > 0.1  # the hand moved


def test_video_has_one_frame_per_period(run_dir):
    import imageio.v2 as imageio

    info = video.write_video(run_dir, fps=10.0, width=320, height=240)
    assert info.path == run_dir / "video.mp4" and info.path.stat().st_size > 1000
    assert info.frames == 10 and info.render_fps > 0
    reader = imageio.get_reader(info.path)
    try:
        assert reader.count_frames() == 10
        assert orange_fraction(reader.get_data(5)) > 0.01
    finally:
        reader.close()
    assert not list(run_dir.glob("*.part.mp4"))


def test_frame_indices_skip_ticks():
    t = np.arange(0, 2.0, 0.002)
    idx = video.frame_indices(t, fps=30.0)
    assert len(idx) == 60 and idx[0] == 0 and np.all(np.diff(idx) > 0)
    assert np.allclose(t[idx], np.arange(60) / 30.0, atol=0.002)
    assert len(video.frame_indices(t, fps=30.0, speed=2.0)) == 30


def test_object_rotation_keeps_the_recorded_yaw():
    R = video.object_rotation(2.5, np.array([0.01, -0.02, 0.003]), 2.49)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.arctan2(R[1, 0], R[0, 0]), 2.5)
    assert np.allclose(video.object_rotation(0.3, np.full(3, np.nan), np.nan)[:2, :2],
                       [[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])


def test_an_unusable_backend_is_a_clear_error(run_dir, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    with pytest.raises(video.RenderUnavailable, match="MUJOCO_GL='nonsense'"):
        video.write_video(run_dir, run_dir / "never.mp4")
    assert not (run_dir / "never.mp4").exists()


def test_the_missing_gl_message_names_the_debian_packages():
    msg = video.missing_gl_message({"egl": "no display", "osmesa": "no libOSMesa"})
    for pkg in (*video.GL_PACKAGES["egl"], *video.GL_PACKAGES["osmesa"]):
        assert pkg in msg
    assert "--no-video" in msg and ".ci/setup-debian" in msg


def test_when_egl_fails_osmesa_is_tried_or_the_error_says_what_to_install(run_dir, tmp_path):
    """PYOPENGL_PLATFORM=osmesa makes EGL unusable in the child: it must then render with
    OSMesa (if libosmesa6 is installed) or fail with exit 3 naming the packages."""
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    env["PYOPENGL_PLATFORM"] = "osmesa"
    out = tmp_path / "v.mp4"
    r = subprocess.run([sys.executable, "-m", "services.video", str(run_dir), "--out", str(out), "--fps", "5",
                        "--width", "160", "--height", "120", "--json"], env=env, capture_output=True, text=True,
                       timeout=120, stdin=subprocess.DEVNULL)
    if r.returncode == 0:
        info = json.loads(r.stdout.strip().splitlines()[-1])
        assert info["backend"] == "osmesa" and info["frames"] == 5 and out.stat().st_size > 0
    else:
        assert r.returncode == 3, r.stderr
        assert "apt-get install -y libegl1" in r.stderr and "libosmesa6" in r.stderr
        assert not out.exists()


def test_a_frame_outside_the_run_is_a_clear_error(run_dir):
    for t in (-0.5, 1.5):
        with pytest.raises(ValueError, match=r"outside the run's 0–1 s"):
            video.render_frames(run_dir, [t], width=64, height=48)
