"""bench/proxsuite_determinism.py: the shim really loads ProxSuite's plain build, its runs
are bit-reproducible, and bad arguments are usage errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bench import proxsuite_determinism as pd

#: Recorded force QPs each worker solves here (the full stream is 2000).
LIMIT = 300


def test_shim_holds_only_the_plain_build(tmp_path):
    pd.make_shim(tmp_path)
    names = sorted(p.name for p in (tmp_path / "proxsuite").iterdir())
    assert names[0] == "__init__.py" and len(names) == 3
    assert any(n.startswith("instructionset") for n in names)
    assert any(n.startswith("proxsuite_pywrap.") for n in names)
    assert not any("avx" in n for n in names)
    with pytest.raises(RuntimeError, match="already exists"):
        pd.make_shim(tmp_path)


def test_plain_build_loads_and_two_runs_agree(tmp_path):
    prefix, env = pd.condition_runner("plain", pd.make_shim(tmp_path))
    a, b = (pd.run_worker(prefix, env, "qp", LIMIT, 1.0) for _ in range(2))
    assert a["module"] == b["module"] == "proxsuite.proxsuite_pywrap.proxqp"
    assert a["n"] == LIMIT and a["failed"] == 0
    assert a["hash"] == b["hash"] and a["iterations"] == b["iterations"]


def test_auto_condition_loads_the_package_choice(tmp_path):
    prefix, env = pd.condition_runner("auto", pd.make_shim(tmp_path))
    r = pd.run_worker(prefix, env, "lp", 50, 1.0)
    from proxsuite import proxqp

    assert r["module"] == proxqp.__name__ and r["n"] == 50 and r["failed"] == 0


def test_worker_failure_is_an_error_with_its_stderr(tmp_path):
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"}
    (tmp_path / "bench").mkdir()
    (tmp_path / "bench" / "__init__.py").write_text("raise ImportError('no bench here')\n")
    with pytest.raises(RuntimeError, match="no bench here"):
        pd.run_worker([], env | {"PYTHONSAFEPATH": "1"}, "qp", 1, 1.0)


@pytest.mark.parametrize("args, message", [
    (["--runs", "1"], "--runs must be >= 2"),
    (["--jobs", "qp", "bogus"], "unknown job"),
    (["--duration", "0"], "--duration must be finite and > 0 [s]"),
    (["--duration", "nan"], "--duration must be finite and > 0 [s]"),
    (["--out", "x.md"], "is a folder"),
    (["--out", "{file}"], "is a folder"),
    (["--limit", "-1"], "--limit must be finite and >= 0 (0: all)"),
    (["--shim", "{file}"], "--shim"),
])
def test_bad_arguments_are_usage_errors(tmp_path, args, message):
    (tmp_path / "a_file").write_text("")
    args = [a.format(file=tmp_path / "a_file") for a in args]
    proc = subprocess.run([sys.executable, "-m", "bench.proxsuite_determinism", *args],
                          cwd=pd.ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_workers_do_not_inherit_the_callers_pythonpath_or_hash_seed(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "elsewhere"))
    monkeypatch.setenv("PYTHONHASHSEED", "5")
    shim = tmp_path / "s"
    shim.mkdir()
    _, auto = pd.condition_runner("auto", shim)
    assert auto["PYTHONPATH"] == str(pd.ROOT) and "PYTHONHASHSEED" not in auto
    _, plain = pd.condition_runner("plain", shim)
    assert plain["PYTHONPATH"].split(":") == [str(shim), str(pd.ROOT)]
    fixed = pd.condition_runner("auto, fixed layout", shim)
    if fixed is not None:  # no setarch: the condition is skipped
        assert fixed[1]["PYTHONHASHSEED"] == "0" and fixed[0][1] == "-R"


def test_a_shim_on_the_path_is_not_taken_for_the_installed_package(tmp_path):
    pd.make_shim(tmp_path)
    proc = subprocess.run([sys.executable, "-c", "from bench.proxsuite_determinism import make_shim; "
                           f"make_shim(__import__('pathlib').Path({str(tmp_path / 'again')!r}))"],
                          cwd=pd.ROOT, env={"PYTHONPATH": f"{tmp_path}:{pd.ROOT}", "PATH": "/usr/bin:/bin"},
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "finds the shim" in proc.stderr, proc.stderr


def test_the_hash_tells_a_failed_solve_and_shapes_apart():
    import numpy as np

    assert pd._hash_arrays([None]) != pd._hash_arrays([np.array([np.nan])])
    assert pd._hash_arrays([np.zeros(2)]) != pd._hash_arrays([np.zeros((1, 2))])
    assert pd._hash_arrays([np.zeros(2), np.ones(1)]) == pd._hash_arrays([np.zeros(2), np.ones(1)])


def test_markdown_names_skipped_conditions_and_counts():
    report = {"command": "c", "started_utc": "t", "wall_s": 1.0, "load_after": 0.1, "runs": 2,
              "limit": 0, "duration_s": 5.0, "cells": [
                  {"job": "qp", "condition": "auto, fixed layout", "skipped": "setarch not found"},
                  {"job": "qp", "condition": "auto", "distinct": 2, "modules": ["proxsuite.x.proxqp"],
                   "runs": [{"iterations": 5, "failed": 0, "median_us": 50.0, "p99_us": 90.0},
                            {"iterations": 6, "failed": 0, "median_us": 52.0, "p99_us": 95.0}]}]}
    md = pd.markdown(report)
    assert "not run: setarch not found" in md
    assert "| qp | auto | x | **2** of 2 | 5–6 | 0 | 50.0–52.0 | 90.0–95.0 |" in md


@pytest.mark.parametrize("condition", ["auto", "plain"])
def test_fingergait_info_names_the_proxsuite_build_in_use(tmp_path, condition):
    """The README's recipe: ``PYTHONPATH=DIR fingergait info`` shows the plain build."""
    from importlib import metadata

    from proxsuite import proxqp

    prefix, env = pd.condition_runner(condition, pd.make_shim(tmp_path))
    proc = subprocess.run([*prefix, sys.executable, "-c", "from services.cli import main; raise SystemExit(main(['info']))"],
                          cwd=pd.ROOT, env=env, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("solver proxsuite"))
    build = "proxsuite_pywrap" if condition == "plain" else proxqp.__name__.split(".")[1]
    version = metadata.version("proxsuite")
    assert f"LP proxsuite {version} ({build}), QP proxsuite {version} ({build})" in line, line
    assert any(ln.startswith("solver piqp      LP piqp ") for ln in proc.stdout.splitlines())
