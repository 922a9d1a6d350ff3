"""The committed URDF is exactly what urdf/hand4/generate.py produces."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_committed_urdf_matches_generator():
    spec = importlib.util.spec_from_file_location("hand4_generate", ROOT / "urdf/hand4/generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert (ROOT / "urdf/hand4/hand4.urdf").read_text() == mod.urdf()
