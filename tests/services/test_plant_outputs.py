"""``fingergait plant --out``: checked before anything runs, and a failure to write the
results at the end is one clear error naming ``--out``, not a traceback. Real processes
on loopback, every wait bounded."""

from __future__ import annotations

from .conftest import endpoint, free_port

TIMEOUT = 60.0  # [s] bound of every wait on a child


def test_an_unusable_out_is_refused_before_the_plant_starts(spawn, tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("")
    plant = spawn("plant", ["plant", "--rig", "out-t", "--duration", "0.1", "--listen", endpoint(free_port()),
                            "--out", str(blocker / "out"), "--peer-timeout", "30"])
    assert plant.wait(TIMEOUT) == 2, plant.stderr  # at once: it does not wait 30 s for a controller
    assert f"fingergait: error: --out {blocker / 'out'}: cannot create the output folder" in plant.stderr
    assert "Traceback" not in plant.stderr and "plant ready" not in plant.stderr


def test_results_that_cannot_be_written_are_an_error_naming_out(spawn, tmp_path):
    out = tmp_path / "out"
    (out / "summary.json").mkdir(parents=True)  # the folder is writable, the file cannot be written
    port = free_port()
    run = ["--rig", "outw-t", "--duration", "0.1", "--solver", "exact"]
    plant = spawn("plant", ["plant", *run, "--listen", endpoint(port), "--out", str(out), "--quiet"])
    ctrl = spawn("controller", ["controller", *run, "--connect", endpoint(port)])
    assert plant.wait(TIMEOUT) == 1, plant.stderr
    assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr  # the run itself ended normally
    assert f"--out {out}: cannot write the run: [Errno 21] Is a directory" in plant.stderr, plant.stderr
    assert "Traceback" not in plant.stderr
