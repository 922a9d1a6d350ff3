"""bench/reproduce.py renders its report from summaries, old ones (no 'sliding') too."""

from bench import reproduce

META = {"solvers": ["piqp"], "duration": 40.0, "machine": "x86_64", "cores": 2, "python": "3.11", "jobs": 2,
        "when": "now"}


def _summary(**extra):
    s = {"rotation_tracked_rad": 7.6, "rotation_rad": 7.61, "dropped": False, "first_lost_s": None,
         "max_position_error_m": 0.0038, "max_orientation_error_rad": 0.0048, "gait_count": 35,
         "qdot_positive_fraction": 0.999, "quality_gain_mean": 3.2e-4, "quality_gain_positive_fraction": 0.91,
         "own_quality_gain_positive_fraction": 1.0, "tick_us": {"p50": 539.0, "p99": 821.0},
         "tick_cpu_us": {"p99": 802.0}, "push": None}
    s.update(extra)
    return s


def test_the_touching_column():
    new = _summary(sliding={"contact_fraction": 0.694, "separations": 1646})
    row = next(line for line in reproduce.render(META, [("cyl", new)], {}).splitlines() if line.startswith("| cyl"))
    assert row.split(" | ")[10] == "0.69"
    old = next(line for line in reproduce.render(META, [("cyl", _summary())], {}).splitlines()
               if line.startswith("| cyl"))
    assert old.split(" | ")[10] == "—"


def test_the_reacquire_table_lists_rows_with_a_reacquire_only():
    quiet = _summary(reacquire_ticks=0)
    stuck = _summary(reacquire_ticks=2411, reacquire_s_max=4.79, reacquire_returns=4, wound_s=10.1)
    text = reproduce.render(META, [("quiet", quiet), ("stuck", stuck)], {})
    rows = [line for line in text.splitlines() if line.startswith("| stuck | 2411")]
    assert rows == ["| stuck | 2411 | 4.79 | 4 | 10.10 |"]
    assert not any(line.startswith("| quiet | 0") for line in text.splitlines())
    assert "re-acquire ticks" not in reproduce.render(META, [("quiet", quiet)], {})


def test_rerun_rows_are_named_in_the_report():
    meta = {**META, "reruns": [{"when": "2026-12-18 05:47 UTC", "jobs": 2, "rows": ["stuck"]}]}
    text = reproduce.render(meta, [("stuck", _summary())], {})
    assert ("Re-run on 2026-12-18 05:47 UTC with `--merge` (2 runs in parallel), after a change that only they "
            "exercise: stuck.") in text
    assert "Re-run on" not in reproduce.render(META, [("stuck", _summary())], {})
    # a re-run recorded with its machine and package versions names them
    rerun = {"when": "w", "jobs": 1, "rows": ["stuck"], "command": "c", "machine": "AMD EPYC",
             "versions": {"mujoco": "9.9.9", "pin": None}}
    text = reproduce.render({**META, "reruns": [rerun]}, [("stuck", _summary())], {})
    assert ("Re-run on w with `c` (1 run in parallel; on AMD EPYC, mujoco 9.9.9, pin not installed), after a change "
            "that only they exercise: stuck.") in text


def test_merge_needs_rows_and_an_existing_report(tmp_path, monkeypatch, capsys):
    import pytest

    for argv in (["--merge", "--out", str(tmp_path / "r.md")],
                 ["--merge", "--only", "cylinder, 90 s", "--out", str(tmp_path / "r.md")]):
        monkeypatch.setattr("sys.argv", ["reproduce.py", *argv])
        with pytest.raises(SystemExit):
            reproduce.main()
        assert "--merge needs --only and an existing" in capsys.readouterr().err


def test_a_config_file_is_named_in_the_report_with_what_it_changes():
    from pathlib import Path

    from stack.config import load_config

    path = Path(reproduce.__file__).parent / "configs" / "stiff.toml"
    overrides = reproduce.config_overrides(load_config(path))
    assert overrides == {"impedance": {"K": [200.0, 200.0, 200.0, 10.0, 10.0, 2.5],
                                       "B": [10.0, 10.0, 10.0, 0.1, 0.1, 0.025],
                                       "I": [200.0, 200.0, 200.0, 1.0, 1.0, 0.25]}}
    text = reproduce.render({**META, "config": "bench/configs/stiff.toml", "config_overrides": overrides},
                            [("cyl", _summary())], {})
    assert "Controller configuration: `bench/configs/stiff.toml` on top of the defaults" in text
    assert '"K": [200.0, 200.0, 200.0, 10.0, 10.0, 2.5]' in text
    assert "Controller configuration" not in reproduce.render(META, [("cyl", _summary())], {})


def test_the_stiff_config_file_is_the_push_maps_stiff_variant():
    from pathlib import Path

    from bench.disturbance import VARIANTS
    from stack.config import config_from_dict, load_config

    path = Path(reproduce.__file__).parent / "configs" / "stiff.toml"
    assert load_config(path) == config_from_dict(VARIANTS["stiff"])
    assert reproduce.config_overrides(config_from_dict({})) == {}


def test_a_bad_config_file_is_a_clear_error(tmp_path, monkeypatch, capsys):
    import pytest

    bad = tmp_path / "bad.toml"
    bad.write_text("[impedance]\nK = [1.0]\n")
    for path, words in ((bad, "impedance"), (tmp_path / "missing.toml", "No such file")):
        monkeypatch.setattr("sys.argv", ["reproduce.py", "--config", str(path), "--out", str(tmp_path / "r.md")])
        with pytest.raises(SystemExit) as exc:
            reproduce.main()
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert f"--config {path}:" in err and words in err
    assert not (tmp_path / "r.md").exists()


def test_merge_refuses_another_controller_configuration(tmp_path, monkeypatch, capsys):
    import json

    import pytest

    out = tmp_path / "r.md"
    meta = {**META, "rows": ["cylinder, 90 s"], "config": "bench/configs/stiff.toml",
            "config_overrides": {"impedance": {"K": [200.0] * 3 + [10.0, 10.0, 2.5]}},
            "solvers": ["piqp", "proxsuite", "exact"]}
    out.with_suffix(".json").write_text(json.dumps({"_meta": meta, "cylinder, 90 s": _summary()}))
    ran = []
    monkeypatch.setattr(reproduce, "_one", lambda args: ran.append(args[0]) or (args[0], _summary()))
    monkeypatch.setattr(reproduce.mp, "Pool", _SerialPool)
    monkeypatch.setattr("sys.argv", ["reproduce.py", "--merge", "--only", "cylinder, 90 s", "--out", str(out)])
    with pytest.raises(SystemExit):
        reproduce.main()
    assert "was run with the controller configuration bench/configs/stiff.toml" in capsys.readouterr().err
    assert ran == []  # refused before running any row


def test_a_config_that_sets_the_solver_is_refused(tmp_path, monkeypatch, capsys):
    import pytest

    cfg = tmp_path / "c.toml"
    cfg.write_text('solver = "exact"\n')
    monkeypatch.setattr("sys.argv", ["reproduce.py", "--config", str(cfg), "--out", str(tmp_path / "r.md")])
    with pytest.raises(SystemExit):
        reproduce.main()
    assert "sets the solver; the rows' solvers are --solvers" in capsys.readouterr().err


class _SerialPool:
    """mp.Pool stand-in: maps in this process."""

    def __init__(self, n):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, items):
        return [fn(x) for x in items]


def test_render_only_refuses_a_missing_or_meta_less_json(tmp_path, monkeypatch, capsys):
    import pytest

    out = tmp_path / "r.md"
    monkeypatch.setattr("sys.argv", ["reproduce.py", "--render-only", "--out", str(out)])
    with pytest.raises(SystemExit) as exc:
        reproduce.main()
    assert exc.value.code == 2 and "r.json does not exist" in capsys.readouterr().err
    out.with_suffix(".json").write_text('{"cyl": {}}')
    with pytest.raises(SystemExit) as exc:
        reproduce.main()
    assert exc.value.code == 2 and "has no '_meta' entry" in capsys.readouterr().err
    assert not out.exists()


def test_a_config_file_that_cannot_be_read_names_it(tmp_path, monkeypatch, capsys):
    import pytest

    cfg = tmp_path / "c.toml"
    cfg.write_text("[impedance\n")
    monkeypatch.setattr("sys.argv", ["reproduce.py", "--config", str(cfg), "--out", str(tmp_path / "r.md")])
    with pytest.raises(SystemExit) as exc:
        reproduce.main()
    assert exc.value.code == 2 and f"--config {cfg}:" in capsys.readouterr().err


import json as _json

import pytest as _pytest


@_pytest.mark.parametrize("argv, message", [
    (["--duration", "-1"], "--duration must be finite and > 0"),
    (["--duration", "nan"], "--duration must be finite and > 0"),
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--solvers", "piqp", "gurobi"], "invalid choice: 'gurobi'"),
    (["--only"], "--only needs at least one row name"),
    (["--only", "nosuchrow"], "no row matches ['nosuchrow']"),
    (["--only", "mass error", "--duration", "8"], "does not end before the run does (--duration 8)"),
])
def test_bad_arguments_are_refused_before_anything_runs(argv, message, tmp_path, capsys):
    out = tmp_path / "sub" / "r.md"
    with _pytest.raises(SystemExit) as exc:
        reproduce.main([*argv, "--out", str(out)])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.parent.exists()  # nothing written


def test_the_report_names_the_command_it_ran(tmp_path):
    out = tmp_path / "r.md"
    argv = ["--only", "cylinder, gaits, piqp", "--duration", "0.4", "--solvers", "piqp", "--jobs", "1", "--out", str(out)]
    assert reproduce.main(argv) == 0
    meta = _json.loads(out.with_suffix(".json").read_text())["_meta"]
    assert meta["command"] == " ".join([".venv/bin/python bench/reproduce.py", *argv])
    assert f"Command: `{meta['command']}`" in out.read_text()
    # a report written before reports recorded their command keeps the old text
    del meta["command"]
    assert "Command: `.venv/bin/python bench/reproduce.py`" in reproduce.render(meta, [], {})


def test_the_report_names_the_package_versions_it_ran_with(tmp_path):
    from importlib import metadata

    out = tmp_path / "r.md"
    argv = ["--only", "cylinder, gaits, piqp", "--duration", "0.2", "--solvers", "piqp", "--jobs", "1", "--out", str(out)]
    assert reproduce.main(argv) == 0
    meta = _json.loads(out.with_suffix(".json").read_text())["_meta"]
    assert meta["versions"]["mujoco"] == metadata.version("mujoco")
    assert meta["versions"]["pin"] == metadata.version("pin")
    first = next(line for line in out.read_text().splitlines() if line.startswith("Machine:"))
    assert f", mujoco {metadata.version('mujoco')}, pin {metadata.version('pin')}, piqp " in first
    # a report written before reports recorded versions keeps the old sentence
    assert reproduce.machine_line(META) == "Machine: x86_64, 2 cores, Python 3.11; 2 runs in parallel; now."
    # a row merged in later records where and with what it ran
    assert reproduce.main([*argv, "--merge"]) == 0
    rerun = _json.loads(out.with_suffix(".json").read_text())["_meta"]["reruns"][-1]
    assert rerun["versions"] == meta["versions"] and rerun["machine"] == meta["machine"]
    assert f"; on {meta['machine']}, mujoco {metadata.version('mujoco')}, " in out.read_text()
