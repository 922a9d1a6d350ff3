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
        ({"gait": {"sigma": "fast"}}, r"gait.sigma: expected a finite number in \(0, inf\)"),
        ({"gait": {"sigma": -1.0}}, r"gait: GaitConfig.sigma must be finite and in \(0, inf\), got -1.0"),
        ({"gait": {"kv": [1, 2]}}, r"gait.kv: expected 3 numbers"),
        ({"task": {"gaits": 1}}, r"task.gaits: expected true or false, got 1"),
        ({"solver": "cvxpy"}, r"unknown solver 'cvxpy'; valid: \['exact', 'piqp', 'proxsuite'\]"),
        ({"gait": {"qdot_min": 0.5}}, r"GaitConfig.qdot_min must be finite and in \(-inf, 0\)"),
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


# ------------------------------------------------ every field (issue #8, bad configuration)
import dataclasses  # noqa: E402
import math  # noqa: E402
import typing  # noqa: E402

from stack.config import Range, solver_names  # noqa: E402
from stack.experiment import ExperimentSpec  # noqa: E402
from stack.plant import ActuatorSpec, ContactSpec, Disturbance, ObjectSpec, PlantConfig  # noqa: E402


def _leaves(cls, path=()):
    """(TOML path, owning class, field, type hint) of every non-dataclass field."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _leaves(hints[f.name], path + (f.name,))
        else:
            yield path + (f.name,), cls, f, hints[f.name]


def _valid(f):
    v = f.metadata.get("valid")
    return tuple(v()) if callable(v) else v


def _scalar_hint(hint):
    args = typing.get_args(hint)
    if type(None) in args:
        return next(a for a in args if a is not type(None))
    return hint


def _bad_values(f, hint):
    """(label, bad value, text the error must contain) for one field."""
    hint = _scalar_hint(hint)
    valid = _valid(f)
    is_tuple = typing.get_origin(hint) is tuple
    elem = typing.get_args(hint)[0] if is_tuple else hint
    n = len(getattr(f, "default", ()) or ()) if is_tuple else 0
    if elem not in (float, int, str, bool):
        return  # Path, tuples of dataclasses: not user-set numbers
    wrap = (lambda x: [x] * n) if is_tuple else (lambda x: x)
    if elem is str:
        yield "type", 3, "one of" if isinstance(valid, tuple) else "string"
        if isinstance(valid, tuple):
            yield "name", "bogus", str(list(valid))
        return
    if elem is bool:
        yield "type", 1, "true or false"
        return
    allowed = str(valid) if isinstance(valid, Range) else str(list(valid))
    yield "type", "fast", allowed
    if elem is int:
        yield "fraction", 1.5, allowed
    if elem is float:
        yield "nan", wrap(float("nan")), "finite"
        yield "inf", wrap(float("inf")), "finite"
    if isinstance(valid, Range):
        if math.isfinite(valid.lo):
            yield "below", wrap(valid.lo if not valid.lo_closed else valid.lo - 1), str(valid)
        if math.isfinite(valid.hi):
            yield "above", wrap(valid.hi if not valid.hi_closed else valid.hi + 1), str(valid)
    elif isinstance(valid, tuple):
        yield "name", max(valid) + 1, str(list(valid))
    if is_tuple:
        yield "length", [1.0] * (n + 1), f"{n}"


CONTROLLER_CASES = [
    pytest.param(path, value, text, id=f"{'.'.join(path)}-{label}")
    for path, cls, f, hint in _leaves(ControllerConfig)
    for label, value, text in _bad_values(f, hint)
]


def test_every_controller_field_is_covered():
    covered = {c.values[0] for c in CONTROLLER_CASES}
    assert covered == {path for path, *_ in _leaves(ControllerConfig)}
    for path, cls, f, hint in _leaves(ControllerConfig):  # each declares what it accepts
        assert _valid(f) is not None or _scalar_hint(hint) is bool, path


@pytest.mark.parametrize("path, value, text", CONTROLLER_CASES)
def test_bad_controller_field_is_named_with_what_is_valid(path, value, text):
    data = value
    for key in reversed(path):
        data = {key: data}
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    msg = str(info.value)
    assert path[-1] in msg and text in msg, msg
    if len(path) > 1:
        assert msg.startswith(path[0]), msg  # the TOML table is named first


@pytest.mark.parametrize("table", [None, "quality", "gait", "force", "impedance", "task", "approach", "fault"])
def test_unknown_key_in_every_table_lists_the_valid_ones(table):
    data = {"bogus_key": 1} if table is None else {table: {"bogus_key": 1}}
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['bogus_key'\]; valid: \[") as info:
        config_from_dict(data)
    cls = ControllerConfig if table is None else typing.get_type_hints(ControllerConfig)[table]
    for f in dataclasses.fields(cls):
        assert repr(f.name) in str(info.value)


def test_unknown_solver_lists_the_registry():
    for bad in ("cvxpy", "", 3, None):
        with pytest.raises(ConfigError) as info:
            config_from_dict({"solver": bad})
        assert str(solver_names()) in str(info.value)


SPECS = (ObjectSpec, ActuatorSpec, ContactSpec, Disturbance, PlantConfig, ExperimentSpec)
SPEC_CASES = [
    pytest.param(cls, f.name, value, text, id=f"{cls.__name__}.{f.name}-{label}")
    for cls in SPECS
    for f in dataclasses.fields(cls)
    if not dataclasses.is_dataclass(typing.get_type_hints(cls)[f.name])
    for label, value, text in _bad_values(f, typing.get_type_hints(cls)[f.name])
]


@pytest.mark.parametrize("cls, name, value, text", SPEC_CASES)
def test_bad_spec_field_is_named_with_what_is_valid(cls, name, value, text):
    """Plant / object / experiment fields that users set from the CLI or a scenario TOML."""
    with pytest.raises(ConfigError) as info:  # a ValueError too
        cls(**{name: value})
    msg = str(info.value)
    assert f"{cls.__name__}.{name}" in msg and text in msg, msg


@pytest.mark.parametrize("kwargs, match", [
    ({"mass": -0.1}, r"ObjectSpec.mass must be finite and in \(0, inf\)"),
    ({"radius": 0.0}, r"ObjectSpec.radius must be finite and in \(0, inf\)"),
    ({"friction": 0.0}, r"ObjectSpec.friction must be finite and in \(0, inf\)"),
    ({"friction": -1.0}, r"ObjectSpec.friction"),
    ({"height": float("nan")}, r"ObjectSpec.height must be finite"),
    ({"semi_axes": (0.05, 0.0, 0.04)}, r"ObjectSpec.semi_axes must be .* in \(0, inf\)"),
    ({"shape": "cube"}, r"ObjectSpec.shape: unknown value 'cube'; valid: \['cylinder', 'ellipsoid'\]"),
])
def test_bad_object(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ObjectSpec(**kwargs)


def test_cross_field_checks():
    with pytest.raises(ConfigError, match="min_duration <= max_duration"):
        config_from_dict({"gait": {"min_duration": 2.0, "max_duration": 1.0}})
    with pytest.raises(ConfigError, match="multiple of physics_dt"):
        ExperimentSpec(physics_dt=0.0003)
    with pytest.raises(ConfigError, match="solimp"):
        ContactSpec(solimp=(0.95, 1.5, 0.001, 0.5, 2.0))
    with pytest.raises(ConfigError, match="PlantConfig.disturbance.body must be 'object'"):
        PlantConfig(disturbance=Disturbance(body="f0_tip"))


def test_lists_become_tuples_and_defaults_stay():
    o = ObjectSpec(semi_axes=[0.05, 0.04, 0.04], xy=[0.01, 0.0])  # from JSON (services.video)
    assert o.semi_axes == (0.05, 0.04, 0.04) and o.xy == (0.01, 0.0)
    assert ExperimentSpec() == ExperimentSpec() and ControllerConfig() == config_from_dict({})


def test_config_file_edge_cases(tmp_path):
    big = tmp_path / "big.toml"
    big.write_text("[quality]\nw1 = " + "9" * 400 + "\n")  # TOML integers have any size
    with pytest.raises(ConfigError, match=r"quality.w1: an integer of 400 digits is beyond the float range"):
        load_config(big)
    big.write_text("[gait]\nkv = [1, 2, " + "9" * 400 + "]\n")
    with pytest.raises(ConfigError, match=r"gait.kv: .* beyond the float range"):
        load_config(big)
    raw = tmp_path / "raw.toml"
    raw.write_bytes(b'solver = "\xff"\n')
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(raw)
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_config(deep)
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['x', 1\]"):
        config_from_dict({1: 2, "solver": "exact", "x": 3})
    with pytest.raises(ConfigError, match="expected a table"):
        config_from_dict([("solver", "exact")])
