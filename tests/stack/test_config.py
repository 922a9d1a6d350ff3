"""Configuration: paper defaults, file override, and clear errors naming the field."""

import pytest

from stack.config import ConfigError, ControllerConfig, config_from_dict, load_config


def test_paper_defaults():
    c = ControllerConfig()
    # w2 deviates from the paper's 0.01 (documented in QualityConfig): our object's Q_o scale
    assert (c.quality.w1, c.quality.w2) == (0.99, 0.06)
    assert (c.gait.qdot_min, c.gait.qdot_max, c.gait.sigma, c.gait.delta) == (-1.0, 1.0, 0.002, 1e-5)
    assert c.gait.kv == (0.1, 0.1, 0.1) and c.gait.kf == (1.0, 1.0, 1.0)
    assert (c.force.alpha1, c.force.alpha2, c.force.alpha3) == (0.01, 0.01, 1000.0)
    assert c.impedance.K == (50.0, 50.0, 50.0, 10.0, 10.0, 2.5)
    assert c.impedance.B == (5.0, 5.0, 5.0, 0.1, 0.1, 0.025)
    assert c.impedance.I == (50.0, 50.0, 50.0, 1.0, 1.0, 0.25)
    assert c.task.lift == 0.011 and c.task.omega == 0.2


def test_toml_override(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('solver = "piqp"\n[gait]\nsigma = 0.004\n[impedance]\nK = [1, 2, 3, 4, 5, 6]\n')
    c = load_config(f)
    assert c.solver == "piqp" and c.gait.sigma == 0.004 and c.impedance.K == (1, 2, 3, 4, 5, 6)
    assert c.gait.delta == 1e-5  # untouched fields keep their defaults


@pytest.mark.parametrize(
    "data, match",
    [
        ({"gait": {"sigmaa": 1}}, r"gait: unknown key\(s\) \['sigmaa'\]"),
        ({"bogus": 1}, r"unknown key\(s\) \['bogus'\]"),
        ({"gait": {"sigma": "fast"}}, r"gait.sigma: expected a number"),
        ({"gait": {"sigma": -1.0}}, r"GaitConfig.sigma must be finite and > 0"),
        ({"gait": {"kv": [1, 2]}}, r"gait.kv: expected 3 numbers"),
        ({"task": {"gaits": 1}}, r"task.gaits: expected true/false"),
        ({"solver": "cvxpy"}, r"unknown solver 'cvxpy'; valid: \['exact', 'piqp', 'proxsuite'\]"),
        ({"gait": {"qdot_min": 0.5}}, r"qdot_min < 0 < qdot_max"),
        ({"impedance": {"K": [1, 2, 3]}}, r"ImpedanceConfig.K must have 6 entries"),
        ({"force": {"mu": float("nan")}}, r"ForceConfig.mu must be finite"),
    ],
)
def test_bad_config_names_the_field(data, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(data)


def test_invalid_toml(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("solver = \n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(f)
