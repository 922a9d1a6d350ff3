"""The monitor's view of a telemetry message (NaN before the grasp → null)."""

import json

import numpy as np

from services.monitor import line, view
from stack import codec
from stack.controller import Diagnostics


def test_view_is_strict_json_and_the_line_shows_the_fields():
    d = Diagnostics().to_vector()  # APPROACH: Q and pose error are NaN
    data = codec.encode_telemetry(d, {"rtt_s": 3e-4, "late_ticks": 2, "rejected": 1, "realtime": 1}, "r", 5, 0.01)
    v = view(codec.decode(data, "r"), "plant")
    json.dumps(v, allow_nan=False)
    assert v["mode"] == "approach" and v["Q"] is None and v["tick"] == 5 and v["source"] == "plant"
    assert v["late_ticks"] == 2 and v["rejected"] == 1 and v["transport"] == "realtime"
    assert np.isclose(v["rtt_us"], 300.0)
    text = line(v)
    assert "approach" in text and "late=2" in text and "rej=1" in text and "Q=—" in text
