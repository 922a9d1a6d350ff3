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


def test_nan_and_huge_entries_are_null_not_a_crash():
    """The codec lets diagnostics carry NaN, and any field huge finite values: the view
    turns what is not a finite number into null (a monitor never dies on one message)."""
    from stack.controller import DIAG_FIELDS

    d = Diagnostics().to_vector()
    start = 0
    for name, n in DIAG_FIELDS:
        if name in ("mode", "breaking"):
            d[start] = np.nan
        if name == "forces":
            d[start:start + n] = 1e308  # finite, but their norms overflow
        start += n
    data = codec.encode_telemetry(d, {"rtt_s": 1e305, "late_ticks": 3}, "r", 5, 0.01)  # transport: finite only
    v = view(codec.decode(data, "r"), "controller")
    json.dumps(v, allow_nan=False)
    assert v["breaking"] is None and v["mode"] is None and v["rtt_us"] is None
    assert v["late_ticks"] == 3 and v["forces_n"] == [None] * 4
    text = line(v)
    assert "brk=—" in text and "rtt=—µs" in text and "late=3 " in text


def test_the_live_line_is_plain_lines_into_a_pipe_and_one_refreshed_line_on_a_terminal():
    import io

    from services.monitor import Monitor

    class Tty(io.StringIO):
        def isatty(self):
            return True

    d = Diagnostics().to_vector()
    v = view(codec.decode(codec.encode_telemetry(d, {"rtt_s": 3e-4}, "r", 5, 0.01), "r"), "plant")
    for out, want in ((io.StringIO(), line(v) + "\n"), (Tty(), "\r" + line(v) + "\x1b[K")):
        m = Monitor.__new__(Monitor)  # only what _show needs: no zenoh session
        m.as_json, m.out, m.shown = False, out, 0
        m._tty = bool(out.isatty())
        m._show(v)
        assert out.getvalue() == want


def test_contact_flags_that_are_nan_are_unknown_not_true():
    from stack.controller import DIAG_FIELDS

    d = Diagnostics().to_vector()
    start = 0
    for name, n in DIAG_FIELDS:
        if name == "in_contact":
            d[start:start + n] = [1.0, 0.0, np.nan, 1.0]
        start += n
    v = view(codec.decode(codec.encode_telemetry(d, {}, "r", 5, 0.01), "r"), "controller")
    json.dumps(v, allow_nan=False)
    assert v["in_contact"] == [True, False, None, True]
