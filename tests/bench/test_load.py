"""Smoke test of the load benchmark (bench/load.py) through ``bench.run --load --quick``:
one realtime run without and one with 2 real ``fingergait monitor`` processes (1 s
simulated each), then a 2 s soak; checks the report's structure and that every monitor
received telemetry (≈ 15 s, dominated by starting the processes)."""

from __future__ import annotations

import json

from bench import load, run

RUN_FIELDS = {"status", "monitors", "rep", "order", "ticks", "completed", "loop_period_us", "round_trip_us",
              "late_ticks", "late_pct", "safe_hold_ticks", "hold_counters", "max_late_streak", "dropped",
              "load_1min", "cpu_cores", "monitor_stats", "monitor_rate_hz", "real_time_factor"}
SOAK_FIELDS = {"status", "duration_s", "ticks", "completed", "memory", "cpu", "late_ticks", "late_pct",
               "late_per_minute", "max_late_streak", "safe_hold_ticks", "lost", "dropped", "first_lost_s",
               "load_1min", "loop_period_us", "round_trip_us"}


def test_quick_load_report(tmp_path):
    prefix = tmp_path / "load"
    code = run.main(["--load", "--quick", "--duration", "1", "--out", str(prefix),
                     "--", "--soak-seconds", "2", "--sample-seconds", "0.5"])
    data = json.loads(prefix.with_suffix(".json").read_text())
    md = prefix.with_suffix(".md").read_text()
    runs = data["monitors"]["runs"]
    assert code == 0, [r.get("error") for r in runs] + [data["soak"].get("error")]
    assert data["complete"] and data["settings"]["monitors"] == 2
    assert data["machine"]["versions"]["eclipse-zenoh"] and data["load"]["before_1_5_15min"]

    # (a): one run per condition, in the schedule's order
    assert [r["monitors"] for r in runs] == [0, 2] == [2 if x else 0 for x in load.schedule(1)]
    for r in runs:
        assert r["status"] == "ok" and RUN_FIELDS <= set(r)
        assert r["completed"] and r["ticks"] == 500
        assert r["loop_period_us"]["p50"] > 0 and r["round_trip_us"]["p99"] >= r["round_trip_us"]["p50"] > 0
        assert 0 <= r["late_ticks"] <= r["ticks"] and isinstance(r["dropped"], bool)
        assert r["cpu_cores"]["plant"] > 0 and r["cpu_cores"]["controller"] > 0
    off, on = runs
    assert off["monitor_stats"] == [] and len(on["monitor_stats"]) == 2
    for m in on["monitor_stats"]:  # every monitor received the plant's telemetry
        assert m["lines"] > 0 and m["plant_ticks"] > 0 and m["rate_hz"] > 0 and m["bad_lines"] == 0
        assert m["exit"] == 0
    assert on["monitors_all_received"] and on["cpu_cores"]["monitors_total"] > 0
    cond = data["monitors"]["conditions"]
    assert cond["without"]["runs"] == cond["with"]["runs"] == 1
    assert set(cond["ratio_with_over_without"]) >= {"period_p99_us", "rtt_p99_us", "late_pct"}

    # (b): the soak
    soak = data["soak"]
    assert soak["status"] == "ok" and SOAK_FIELDS <= set(soak)
    assert soak["ticks"] == 1000 and soak["completed"]
    assert soak["memory"]["plant"]["start_mb"] > 0 and soak["memory"]["controller"]["max_mb"] > 0
    assert soak["lost"]["no_gaps"] and soak["lost"]["ticks_recorded"] == 1000
    assert soak["lost"]["controller_answered"] is not None  # parsed from the controller's log
    assert sum(soak["late_per_minute"]) == soak["late_ticks"]

    assert "## (a) 2 monitors vs none" in md and "## (b) Soak" in md and "nothing lost" in md
