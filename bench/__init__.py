"""Benchmarks and reproduction scripts (not part of the installed package).

- :mod:`bench.record_problems` records the controller's per-tick LPs and QPs from a real
  closed-loop run into ``bench/problems/``;
- :mod:`bench.problemset` loads them and compares solutions with the exact backend;
- ``bench/test_bench_solvers.py`` are the pytest-benchmark benchmarks;
- :mod:`bench.run` runs them and writes ``bench/results/solvers.{json,md}``.
"""
