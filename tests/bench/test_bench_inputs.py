"""Command-line input of the bench scripts: nonsense is refused before any work starts
(argparse usage error, exit 2, the option named on stderr), and the reports record the
command that was actually run. Everything is written under ``tmp_path`` (≈ 15 s)."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from bench import load, no_gait_limit, run, solver_timing, sweep

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT = 60  # [s] per subprocess

MAINS = {"sweep": sweep.main, "no_gait_limit": no_gait_limit.main, "solver_timing": solver_timing.main,
         "run": run.main, "load": load.main}

#: (script, arguments, option the message must name); ``{tmp}`` is replaced by tmp_path.
BAD = [
    ("sweep", ["--rates", "0"], "--rates"),
    ("sweep", ["--rates", "-500"], "--rates"),
    ("sweep", ["--rates", "300"], "--rates"),
    ("sweep", ["--report-only", "{tmp}/missing.json"], "--report-only"),
    ("sweep", ["--report-only", "{tmp}/not-json.json"], "--report-only"),
    ("sweep", ["--cell-timeout", "-1"], "--cell-timeout"),
    ("sweep", ["--cell-timeout", "0"], "--cell-timeout"),
    ("sweep", ["--cell-timeout", "nan"], "--cell-timeout"),
    ("sweep", ["--duration", "0"], "--duration"),
    ("sweep", ["--duration", "-2"], "--duration"),
    ("sweep", ["--duration", "nan"], "--duration"),
    ("sweep", ["--duration", "inf"], "--duration"),
    ("no_gait_limit", ["--step", "0"], "--step"),
    ("no_gait_limit", ["--step", "-1"], "--step"),
    ("no_gait_limit", ["--step", "nan"], "--step"),
    ("no_gait_limit", ["--step", "200"], "--step"),
    ("solver_timing", ["--ticks", "0"], "--ticks"),
    ("solver_timing", ["--ticks", "-5"], "--ticks"),
    ("solver_timing", ["--seed", "-1"], "--seed"),
    ("run", ["--problems", "-5"], "--problems"),
    ("run", ["--duration", "0"], "--duration"),
    ("run", ["--duration", "-1"], "--duration"),
    ("run", ["--duration", "nan"], "--duration"),
    ("run", ["--report-only", "{tmp}/missing.json"], "--report-only"),
    ("run", ["--sweep", "--duration", "-1"], "--duration"),
    ("load", ["--no-soak", "--no-monitors"], "nothing to run"),
    ("load", ["--monitors", "0"], "--monitors"),
    ("load", ["--reps", "0"], "--reps"),
    ("load", ["--duration", "-1"], "--duration"),
    ("load", ["--soak-seconds", "0"], "--soak-seconds"),
    ("load", ["--sample-seconds", "nan"], "--sample-seconds"),
    ("load", ["--monitor-rate", "-1"], "--monitor-rate"),
    ("load", ["--monitor-rate", "nan"], "--monitor-rate"),
    ("load", ["--report-only", "{tmp}/missing.json"], "--report-only"),
    ("load", ["--report-only", "{tmp}/not-json.json"], "--report-only"),
]


@pytest.mark.parametrize("script, args, option", BAD, ids=[f"{s}:{' '.join(a)}" for s, a, _ in BAD])
def test_bad_input_is_a_usage_error(script, args, option, tmp_path, capsys):
    (tmp_path / "not-json.json").write_text("{not json")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args] + (
        [] if script in ("solver_timing", "no_gait_limit") or "--report-only" in args
        else ["--out", str(tmp_path / "out")])
    if script == "no_gait_limit":
        argv += ["--out", str(tmp_path / "out.md")]
    with pytest.raises(SystemExit) as exc:
        MAINS[script](argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and option in lines[0], err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not-json.json"]  # nothing written


def test_sweep_records_command_and_titles_a_custom_grid(tmp_path):
    args = ["--solvers", "piqp", "--rates", "250", "--transports", "inproc", "--duration", "0.1",
            "--out", str(tmp_path / "sweep")]
    proc = subprocess.run([sys.executable, "-m", "bench.sweep", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["command"] == "python -m bench.sweep " + " ".join(args)
    assert data["mode"] == "custom: piqp × 250 Hz × inproc, 0.1 s"
    md = (tmp_path / "sweep.md").read_text()
    assert md.splitlines()[0].endswith("(custom: piqp × 250 Hz × inproc, 0.1 s)")
    assert f"`{data['command']}`" in md


def test_sweep_title_is_full_or_quick_only_for_those_grids():
    assert sweep.grid_mode(sweep.grid()) == "full"
    q = sweep.QUICK
    assert sweep.grid_mode(sweep.grid(q["solvers"], q["rates"][::-1], q["transports"], q["duration"])) == "quick"
    assert sweep.grid_mode(sweep.grid(sweep.SOLVERS, sweep.RATES_HZ, sweep.TRANSPORTS, 4.0)).startswith("custom: ")
    assert sweep.grid_mode(sweep.grid(["exact"], [500], ["realtime"], 8.0)) == \
        "custom: exact × 500 Hz × realtime, 8 s"


def test_no_gait_limit_records_command(tmp_path, capsys):
    out = tmp_path / "ngl.md"
    argv = ["--step", "90", "--out", str(out)]
    assert no_gait_limit.main(argv) == 0
    text = out.read_text()
    assert "Command: `.venv/bin/python bench/no_gait_limit.py --step 90 --out " + str(out) + "`." in text
    # a report built without a command keeps the documented one
    spec = no_gait_limit.ExperimentSpec()
    res = no_gait_limit.sweep(spec, 90.0)
    assert "Command: `.venv/bin/python bench/no_gait_limit.py`." in no_gait_limit.report(res, spec)


def test_run_records_command_and_problems(tmp_path, capsys):
    prefix = tmp_path / "solvers"
    argv = ["--quick", "--problems", "1", "--duration", "0.1", "--out", str(prefix),
            "--", "-k", "lp and warm and exact"]
    assert run.main(argv) == 0, capsys.readouterr()
    info = json.loads(prefix.with_suffix(".json").read_text())["fingergait"]
    assert info["command"].endswith(" " + shlex.join(argv))
    assert info["problems_per_stream"] == 1 and info["closed_loop_duration_s"] == 0.1
    assert f"Generated by `{info['command']}`" in prefix.with_suffix(".md").read_text()


def test_load_command_line():
    argv = ["--no-monitors", "--soak-seconds", "0.2", "--out", "/tmp/x"]
    assert load.command_line(argv) == "python -m bench.load --no-monitors --soak-seconds 0.2 --out /tmp/x"
    assert load.command_line([]) == "python -m bench.load"


def test_solver_timing_smallest_valid_run(capsys):
    assert solver_timing.main(["--ticks", "1", "--seed", "0"]) == 0
    assert capsys.readouterr().out.startswith("1-tick streams, seed 0")


def test_load_title_names_a_custom_run():
    from bench.load import FULL, QUICK, load_mode

    assert load_mode(False, dict(FULL), False, False) == "full"
    assert load_mode(True, dict(QUICK), False, False) == "quick"
    assert load_mode(False, {**FULL, "soak": 0.2}, False, True) == "custom (full but soak 0.2, no monitors)"
    assert load_mode(True, dict(QUICK), True, False) == "custom (quick but no soak)"
