"""`fingergait compare` puts runs side by side (e.g. with and without gaits, Fig. 5)."""

from __future__ import annotations

import pytest

from services import cli
from services.compare import run_names
from services.outputs import write_run
from stack.config import config_from_dict
from stack.experiment import ExperimentSpec, run_experiment


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    dirs = []
    for name, gaits in (("gaits", True), ("nogaits", False)):
        spec = ExperimentSpec(duration=1.0, controller=config_from_dict({"solver": "exact", "task": {"gaits": gaits}}))
        res = run_experiment(spec)
        write_run(root / name, res.summary, res.series)
        dirs.append(root / name)
    return dirs


def test_compare_writes_one_table_and_overlaid_plots(two_runs, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert cli.main(["compare", *map(str, two_runs), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    lines = [ln for ln in printed.splitlines() if ln.startswith("| ")]
    assert lines[0].startswith("| run | object |") and len(lines) == 3
    assert lines[1].startswith("| gaits | cylinder | exact | yes |")
    assert lines[2].startswith("| nogaits | cylinder | exact | no |")
    md = (out / "compare.md").read_text()
    for name in ("compare_orientation_error.png", "compare_rotation.png", "compare_quality.png",
                 "compare_position_error.png"):
        assert (out / name).stat().st_size > 10_000 and f"({name})" in md


def test_compare_rejects_a_folder_without_a_run(tmp_path, capsys):
    assert cli.main(["compare", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "not an output folder" in capsys.readouterr().err


def test_run_names_are_unique(tmp_path):
    assert run_names([tmp_path / "a" / "x", tmp_path / "b" / "x"]) == ["a/x", "b/x"]
    assert run_names([tmp_path / "a", tmp_path / "b"]) == ["a", "b"]
