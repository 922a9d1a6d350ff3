"""pytest options and JSON post-processing for the solver benchmarks (``pytest bench/``).

Options (all optional; defaults = the full benchmark):

- ``--bench-problems N``: use only the first N recorded problems of each stream (0: all);
- ``--bench-duration S``: simulated seconds of each closed-loop stage-timing run;
- ``--bench-problem-dir DIR``: recorded problems (default ``bench/problems``).

After the run, :func:`pytest_benchmark_update_json` adds to every solver benchmark's
``extra_info`` its ratio to the fastest backend of its group (same problem kind and
start, same run): ``ratio_to_fastest_sgm`` (shifted geometric mean, shift 10 µs) and
``ratio_to_fastest_median``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bench import problemset

#: Simulated seconds of each closed-loop stage-timing run (full benchmark).
DEFAULT_DURATION_S = 20.0


def pytest_addoption(parser) -> None:
    g = parser.getgroup("fingergait bench")
    g.addoption("--bench-problems", type=int, default=0,
                help="recorded problems per stream to benchmark (0: all)")
    g.addoption("--bench-duration", type=float, default=DEFAULT_DURATION_S,
                help="simulated seconds of each closed-loop stage-timing run")
    g.addoption("--bench-problem-dir", type=Path, default=problemset.PROBLEM_DIR,
                help="folder with gait_lp.npz and force_qp.npz")


@pytest.fixture(scope="session")
def bench_options(request) -> dict:
    cfg = request.config
    n = cfg.getoption("--bench-problems")
    return {
        "limit": n if n and n > 0 else None,
        "duration": cfg.getoption("--bench-duration"),
        "problem_dir": cfg.getoption("--bench-problem-dir"),
    }


def add_ratios(benchmarks: list[dict]) -> None:
    """Add ``ratio_to_fastest_sgm`` / ``ratio_to_fastest_median`` to each solver
    benchmark's ``extra_info`` (group: same kind and start)."""
    groups: dict[tuple, list[dict]] = {}
    for b in benchmarks:
        info = b.get("extra_info", {})
        if (info.get("bench") == "solver" and info.get("sgm_us") is not None
                and info.get("median_us") is not None):
            groups.setdefault((info["kind"], info["start"]), []).append(info)
    for infos in groups.values():
        best_sgm = min(i["sgm_us"] for i in infos)
        best_med = min(i["median_us"] for i in infos)
        for i in infos:
            i["ratio_to_fastest_sgm"] = i["sgm_us"] / best_sgm
            i["ratio_to_fastest_median"] = i["median_us"] / best_med


def pytest_benchmark_update_json(config, benchmarks, output_json) -> None:
    add_ratios(output_json.get("benchmarks", []))
