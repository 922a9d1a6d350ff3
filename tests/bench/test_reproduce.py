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
