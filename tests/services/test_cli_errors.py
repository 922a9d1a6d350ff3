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
