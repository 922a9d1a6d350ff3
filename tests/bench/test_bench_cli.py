"""`fingergait bench --quick` (the smoke version CI runs) writes its JSON and Markdown."""

import json
import subprocess
import sys
from pathlib import Path

TIMEOUT = 300  # [s]


def test_bench_quick_writes_report(tmp_path):
    out = tmp_path / "solvers-quick"
    exe = Path(sys.executable).with_name("fingergait")
    proc = subprocess.run([str(exe), "bench", "--quick", "--out", str(out)], capture_output=True, text=True,
                          timeout=TIMEOUT, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = out.with_suffix(".md").read_text()
    for backend in ("exact", "proxsuite", "piqp"):
        assert backend in report
    data = json.loads(out.with_suffix(".json").read_text())
    assert data, "empty benchmark JSON"
