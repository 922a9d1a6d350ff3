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


def test_plain_build_runs_are_bit_reproducible(tmp_path):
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
])
def test_bad_arguments_are_usage_errors(args, message):
    proc = subprocess.run([sys.executable, "-m", "bench.proxsuite_determinism", *args],
                          cwd=pd.ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr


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
