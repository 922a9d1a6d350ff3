"""Run options handed to child processes rebuild the same experiment; network defaults."""

import argparse

from services.cli import build_spec
from services.options import (DEFAULT_PORT, add_network_options, add_run_options, network_options, run_option_argv,
                              spec_fingerprint)


def parse(argv, role=None):
    p = argparse.ArgumentParser()
    add_run_options(p)
    if role:
        add_network_options(p, role)
    return p.parse_args(argv)


def test_run_options_round_trip_to_the_same_spec():
    argv = ["--object", "ellipsoid", "--semi-axes", "0.05", "0.042", "0.04", "--mass", "0.45", "--duration", "2.5",
            "--no-gaits", "--solver", "piqp", "--mass-error", "0.1", "--disturbance", "1.5", "--disturbance-direction", "0", "-1", "0.5",
            "--seed", "3"]
    a = parse(argv)
    assert build_spec(a).disturbance_direction == (0.0, -1.0, 0.5)
    again = parse(run_option_argv(a))
    assert build_spec(again) == build_spec(a)
    assert spec_fingerprint(build_spec(again)) == spec_fingerprint(build_spec(a))
    assert spec_fingerprint(build_spec(parse(["--duration", "3"]))) != spec_fingerprint(build_spec(a))


def test_network_defaults_by_role():
    ep = f"tcp/127.0.0.1:{DEFAULT_PORT}"
    assert network_options(parse([], "listen")).listen == (ep,)
    assert network_options(parse([], "connect")).connect == (ep,)
    o = network_options(parse(["--listen", "tcp/0.0.0.0:9000", "--connect", "tcp/10.0.0.2:7447"], "connect"))
    assert o.listen == ("tcp/0.0.0.0:9000",) and o.connect == ("tcp/10.0.0.2:7447",)
    assert "listening on tcp/0.0.0.0:9000" in o.where


def test_scenario_push_direction_and_a_zero_one_refused(tmp_path):
    import pytest

    from stack.config import ConfigError

    scen = tmp_path / "s.toml"
    scen.write_text("disturbance = 2.0\ndisturbance_direction = [0.0, 1.0, 0.0]\n")
    assert build_spec(parse(["--scenario", str(scen)])).disturbance_direction == (0.0, 1.0, 0.0)
    # the CLI wins over the scenario
    spec = build_spec(parse(["--scenario", str(scen), "--disturbance-direction", "1", "1", "0"]))
    assert spec.disturbance_direction == (1.0, 1.0, 0.0)
    with pytest.raises(ConfigError, match="disturbance_direction must be a non-zero vector"):
        build_spec(parse(["--disturbance-direction", "0", "0", "0"]))


def test_scenario_contact_table(tmp_path):
    import pytest

    from stack.config import ConfigError
    from stack.plant import ContactSpec

    scen = tmp_path / "s.toml"
    scen.write_text("[contact]\nsolref = [0.004, 1.0]\ncondim = 3\n")
    spec = build_spec(parse(["--scenario", str(scen)]))
    assert spec.contact == ContactSpec(solref=(0.004, 1.0), condim=3)
    assert build_spec(parse([])).contact == ContactSpec()  # no table: the defaults
    for text, message in (("[contact]\nsolref = [0.004]\n", r"contact.solref: expected 2 numbers"),
                          ("[contact]\nstiffness = 1.0\n", r"contact: unknown key\(s\) \['stiffness'\]"),
                          ("[contact]\nsolref = [-0.02, 1.0]\n", r"contact: .*solref"),
                          ("contact = 0.02\n", r"contact: expected a table")):
        scen.write_text(text)
        with pytest.raises(ConfigError, match=message):
            build_spec(parse(["--scenario", str(scen)]))


def test_the_bench_contact_scenario_loads():
    from pathlib import Path

    scen = Path(__file__).parents[2] / "bench" / "scenarios" / "contact_stiff.toml"
    assert build_spec(parse(["--scenario", str(scen)])).contact.solref == (0.004, 1.0)
