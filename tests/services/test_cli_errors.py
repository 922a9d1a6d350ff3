"""Bad command-line input is one clear line and exit code 2 (1: a zenoh session that
cannot be opened), before any run starts; never a traceback. In process (``main``)."""

from __future__ import annotations

import pytest

from services.cli import main


def _fails(argv: list[str], capsys, code: int = 2) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip()


def test_scenario_and_config_files_that_cannot_be_read(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[object\n")
    table = tmp_path / "table.toml"
    table.write_text('[object]\nmass = "heavy"\n')
    cases = [
        (["run", "--scenario", str(tmp_path)], f"scenario {tmp_path}: Is a directory"),
        (["run", "--config", str(tmp_path)], f"{tmp_path}: Is a directory"),
        (["run", "--scenario", str(tmp_path / "nope.toml")], "No such file or directory"),
        (["run", "--config", str(tmp_path / "nope.toml")], "No such file or directory"),
        (["run", "--scenario", str(bad)], f"scenario {bad}: invalid TOML"),
        (["run", "--scenario", str(table)], "object must be a string, 'cylinder' or 'ellipsoid'"),
    ]
    for argv, words in cases:
        err = _fails(argv, capsys)
        assert err.startswith("fingergait: error:") and words in err, (argv, err)


def test_outputs_and_video_settings_are_checked_before_the_run(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    err = _fails(["run", "--duration", "60", "--out", str(blocker / "x")], capsys)
    assert "cannot create the output folder" in err
    for opt in ("--video-speed", "--video-fps"):
        for v in ("0", "-1", "nan"):
            err = _fails(["run", "--duration", "60", "--out", str(tmp_path / "o"), opt, v], capsys)
            assert f"{opt} must be a finite number > 0" in err
    assert not (tmp_path / "o").exists()  # refused before running, nothing created


@pytest.mark.parametrize("argv, words", [
    (["monitor", "--wait", "-1"], "--wait must be a finite number > 0"),
    (["monitor", "--rate", "-5"], "--rate must be a finite number >= 0"),
    (["monitor", "--duration", "-1"], "--duration must be a finite number > 0"),
    (["monitor", "--duration", "nan"], "--duration must be a finite number > 0"),
    (["query", "info", "--timeout", "-1"], "--timeout must be > 0 and <= 3600"),
    (["query", "info", "--timeout", "1e300"], "--timeout must be > 0 and <= 3600"),
])
def test_bad_service_numbers(argv, words, capsys):
    assert words in _fails(argv, capsys)


@pytest.mark.parametrize("argv, words", [
    (["monitor", "--connect", "foo", "--wait", "1"], "bad zenoh endpoint 'foo'"),
    (["query", "info", "--connect", "garbage"], "bad zenoh endpoint 'garbage'"),
    (["monitor", "--connect", "tls/127.0.0.1:17447", "--wait", "1"], "needs transport.link.tls.root_ca_certificate"),
])
def test_endpoints_that_cannot_be_used(argv, words, capsys):
    err = _fails(argv, capsys, code=1)
    assert err.startswith(f"fingergait {argv[0]}:") and words in err, err


@pytest.mark.parametrize("opt, v", [("--wait", "-1"), ("--linger", "nan"), ("--speed", "0")])
def test_bad_replay_numbers(tmp_path, opt, v, capsys):
    err = _fails(["replay", str(tmp_path / "r.mcap"), opt, v], capsys)
    assert f"{opt} must be" in err


@pytest.mark.parametrize("command", [["demo"], ["run", "--transport", "lockstep"], ["run", "--transport", "realtime"]])
@pytest.mark.parametrize("opt, v, words", [
    ("--peer-timeout", "-1", "--peer-timeout must be a finite number > 0 [s], got -1.0"),
    ("--peer-timeout", "nan", "--peer-timeout must be a finite number > 0 [s], got nan"),
    ("--rig", "a/b", "--rig 'a/b': rig: rig name must match"),
])
def test_demo_and_run_transport_check_what_the_children_get_before_starting_them(tmp_path, capsys, command, opt,
                                                                                  v, words):
    out = tmp_path / "o"
    err = _fails([*command, "--duration", "0.1", "--no-video", "--no-plots", "--out", str(out), opt, v], capsys)
    assert words in err and "plant pid" not in err, err
    assert not out.exists()  # refused before anything ran or was created


def _run_folder(path, duration: float = 1.0):
    """A minimal output folder (enough for the option checks of report / video)."""
    import numpy as np

    from services.outputs import write_run

    write_run(path, {"duration_s": duration}, {"t": np.arange(0.0, duration, 0.002)})
    return path


@pytest.mark.parametrize("argv, words", [
    (["--fps", "inf"], "--fps must be a finite number > 0 [1/s], got inf"),
    (["--fps", "0"], "--fps must be a finite number > 0"),
    (["--speed", "nan"], "--speed must be a finite number > 0, got nan"),
    (["--speed", "1e-300"], "--fps 30 and --speed 1e-300 make"),
    (["--fps", "1e9"], "lower --fps or raise --speed"),
    (["--width", "0"], "--width must be an integer from 16 to 8192 [pixels], got 0"),
    (["--height", "100000"], "--height must be an integer from 16 to 8192 [pixels], got 100000"),
    (["--at", "0.05", "--width", "0"], "--width must be an integer from 16 to 8192"),
    (["--at", "nan"], "--at must be a finite number >= 0 [s], got nan"),
])
def test_video_options_are_checked_naming_the_flag(tmp_path, capsys, argv, words):
    run = _run_folder(tmp_path / "run")
    err = _fails(["video", str(run), *argv], capsys)
    assert err.startswith("fingergait: error:") and words in err, err
    assert not (run / "video.mp4").exists() and not (run / "frame.png").exists()


@pytest.mark.parametrize("argv, words", [
    (["--video-fps", "inf"], "--video-fps must be a finite number > 0 [1/s], got inf"),
    (["--video-speed", "-2"], "--video-speed must be a finite number > 0, got -2.0"),
    (["--video-speed", "1e-300"], "lower --video-fps or raise --video-speed"),
])
def test_report_video_options_are_bad_input_not_a_missing_renderer(tmp_path, capsys, argv, words):
    """Exit code 2 naming the flag before anything is written; 3 is only for a video
    that could not be rendered (no OpenGL)."""
    run = _run_folder(tmp_path / "run")
    err = _fails(["report", str(run), "--no-plots", *argv], capsys)
    assert words in err, err
    assert not (run / "report.md").exists() and not (run / "video.mp4").exists()


def test_run_checks_the_video_frame_count_before_the_run(tmp_path, capsys):
    err = _fails(["run", "--duration", "60", "--out", str(tmp_path / "o"), "--video-fps", "1e6"], capsys)
    assert "--video-fps 1e+06 and --video-speed 1 make" in err and "60 s run" in err, err
    assert not (tmp_path / "o").exists()
