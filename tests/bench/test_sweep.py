"""Smoke test of the closed-loop sweep (bench/sweep.py): one inproc and one lockstep cell
(a real controller + plant pair on loopback, solver set through controller/config)
produce a row with the expected fields, and the report is built from them (≈ 5 s)."""

from __future__ import annotations

import pytest

from bench import sweep

#: Fields every completed cell has.
FIELDS = {"solver", "rate_hz", "control_dt_s", "transport", "duration_s", "ticks", "status", "completed",
          "dropped", "max_position_error_m", "max_orientation_error_rad", "rotation_rad", "gait_count",
          "tick_compute_us", "round_trip_us", "late_ticks", "late_pct", "late_budget_us", "real_time_factor",
          "cell_wall_s"}


def _check(row: dict, cell: sweep.Cell) -> None:
    assert row["status"] == "ok", row.get("error")
    assert FIELDS <= set(row)
    assert row["completed"] and row["ticks"] == cell.ticks == 250
    assert (row["solver"], row["rate_hz"], row["transport"]) == (cell.solver, 250, cell.transport)
    assert row["control_dt_s"] == 0.004 and row["late_budget_us"] == pytest.approx(3400.0)
    assert not row["dropped"]
    assert row["tick_compute_us"]["p50"] > 0 and row["tick_compute_us"]["p99"] >= row["tick_compute_us"]["p50"]
    assert 0 <= row["late_ticks"] <= row["ticks"]
    assert row["late_pct"] == pytest.approx(100 * row["late_ticks"] / row["ticks"])


def test_one_inproc_and_one_lockstep_cell(tmp_path):
    inproc = sweep.Cell("piqp", 250, "inproc", 1.0)
    lockstep = sweep.Cell("exact", 250, "lockstep", 1.0)  # not the default solver: set through the queryable
    r_in = sweep.run_cell(inproc, tmp_path / "inproc")
    r_ls = sweep.run_cell(lockstep, tmp_path / "lockstep", rig="sweep-test", cell_timeout=60.0)
    _check(r_in, inproc)
    _check(r_ls, lockstep)
    assert r_in["round_trip_us"] is None and r_in["real_time_factor"] > 0
    assert r_ls["round_trip_us"]["p50"] > 0 and r_ls["round_trip_us"]["p99"] >= r_ls["round_trip_us"]["p50"]
    assert r_ls["solver_confirmed"] is True and r_ls["rejected"] == 0
    assert r_ls["real_time_factor"] is None or r_ls["real_time_factor"] > 0
    # the same closed loop: lockstep over zenoh equals the in-process run with exact (bitwise solver)
    assert r_ls["rotation_rad"] == sweep.run_inproc(sweep.Cell("exact", 250, "inproc", 1.0),
                                                    tmp_path / "inproc-exact")["rotation_rad"]

    sus = sweep.sustained([r_in, r_ls])
    assert set(sus) == {"inproc", "lockstep"}
    md = sweep.markdown({"mode": "test", "cells": [r_in, r_ls], "sustained": sus, "complete": True})
    assert "| piqp | 250 Hz | inproc |" in md and "| exact | 250 Hz | lockstep |" in md


def test_rates_must_be_multiples_of_the_physics_step():
    assert [c.control_dt for c in sweep.grid(["piqp"], sweep.RATES_HZ, ["inproc"], 1.0)] == [
        0.004, 0.002, 0.001, 0.0005]
    with pytest.raises(ValueError, match="multiple"):
        sweep.Cell("piqp", 300, "inproc", 1.0)
