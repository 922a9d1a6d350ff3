"""ForceConfig.sliding_feedforward (ours, on by default): during a gait the holders also
carry the sliding finger's measured normal push, low-pass filtered, and (model "full", the
default) the friction it drags the object with and the moment of both."""

from __future__ import annotations

import numpy as np
import pytest

from stack.config import ConfigError, ControllerConfig, config_from_dict
from stack.controller import DualStageController, Mode
from stack.experiment import ExperimentSpec, controller_config, plant_config, start_configuration
from stack.model import HandModel
from stack.plant import Plant


def _first_pushing_tick(feedforward: dict):
    """Two controllers, one with ``feedforward`` (closing the loop) and one without (fed
    the same observations), up to the first gait tick whose sliding finger presses:
    (observation, controller with, its diagnostics, the other's diagnostics, model)."""
    spec = ExperimentSpec()
    plant = Plant(plant_config(spec))
    model = HandModel(plant.config.urdf, armature=spec.armature)
    base = controller_config(spec)
    on = DualStageController(config_from_dict({"force": {"sliding_feedforward": True, **feedforward}}, base=base),
                             model)
    off = DualStageController(config_from_dict({"force": {"sliding_feedforward": False}}, base=base),
                              HandModel(plant.config.urdf, armature=spec.armature))
    obs = plant.reset(start_configuration(spec, model))
    thr = base.force.contact_threshold
    while obs.t < 8.0:
        cmd_on, d_on = on.step(obs)
        _, d_off = off.step(obs)
        b = on.breaking
        if on.mode == Mode.GAIT and obs.tactile.in_contact[b] and obs.tactile.normal_force[b] > thr:
            assert off.mode == Mode.GAIT and off.breaking == b
            return obs, on, d_on, d_off, model
        np.testing.assert_array_equal(d_on.forces, d_off.forces)  # it acts only on such ticks
        obs = plant.step(cmd_on)
    pytest.fail("no gait tick with the sliding finger pressing in 8 s")


def _normal(kin, obs, k: int) -> np.ndarray:
    """Outward surface normal at finger k from its tactile location (as the controller)."""
    u = kin.tip_rotations[k] @ np.asarray(obs.tactile.location[k], dtype=float)
    return -u / np.linalg.norm(u)


def test_on_by_default_with_the_full_model():
    force = ControllerConfig().force
    assert force.sliding_feedforward is True and force.sliding_feedforward_model == "full"


def _expected_drag(obs, model, b: int, n_b: np.ndarray, f: float, mu: float, r: float) -> np.ndarray:
    """μ f v_t/‖v_t‖ [N]: v_t the tangential velocity of finger b's contact point (tip − r n)
    relative to the object's point there (joint sensors, vision)."""
    kin = model.kinematics(obs.q)
    p = kin.tip_positions[b] - r * n_b
    v_finger = kin.point_jacobian(b, p) @ np.asarray(obs.qdot, float)[3 * b:3 * b + 3]
    v_object = np.asarray(obs.object_linvel, float) + np.cross(obs.object_angvel, p - np.asarray(obs.object_pos))
    v = v_finger - v_object
    v_t = v - (v @ n_b) * n_b
    assert np.linalg.norm(v_t) > 1e-4  # it slides
    return mu * f * v_t / np.linalg.norm(v_t)


@pytest.mark.parametrize("model_name", ["push", "full"])
@pytest.mark.parametrize("time_constant", [0.002, 0.05])
def test_holders_take_over_the_filtered_push(time_constant, model_name):
    """On the first tick the sliding finger presses in a gait, the filter (reset at the
    gait's start) holds (Δt/T)·f_n (all of f_n for T = Δt), and the holders' forces differ
    from those without the feedforward by that push along the finger's normal and, with
    the full model, minus as much (Δt/T) of its friction drag μ f_n along its sliding."""
    obs, on, d_on, d_off, model = _first_pushing_tick({"sliding_feedforward_time": time_constant,
                                                       "sliding_feedforward_model": model_name})
    b = on.breaking
    f_n = float(obs.tactile.normal_force[b])
    assert f_n > 0.05  # a push worth measuring [N]
    alpha = min(1.0, on.config.control_dt / time_constant)
    expected = alpha * f_n
    assert on._push_b == pytest.approx(expected, rel=1e-12)
    df = (d_on.forces - d_off.forces).reshape(4, 3)
    np.testing.assert_array_equal(df[b], 0.0)  # the sliding finger is in no QP
    net = df[[k for k in range(4) if k != b]].sum(axis=0)
    n_b = _normal(model.kinematics(obs.q), obs, b)
    # the sliding finger pushes the object with −f n_b (inward, f its filtered push) and
    # drags it with +d, so the holders' net force changes by +f n_b − d; the QP meets its
    # target up to its regularisation (α1, α2 ≪ α3)
    drag = np.zeros(3)
    if model_name == "full":
        drag = alpha * _expected_drag(obs, model, b, n_b, f_n, on.config.force.mu, on.config.tip_radius)
        np.testing.assert_allclose(on._drag_b, drag, rtol=1e-9, atol=1e-12)
        assert abs(drag @ n_b) < 1e-12 * np.linalg.norm(drag)  # tangential
    target = expected * n_b - drag
    np.testing.assert_allclose(net, target, rtol=0, atol=2e-3 * np.linalg.norm(target) + 1e-6)
    # their moment about the object's position: minus that of the sliding finger's force
    # F = d − f n_b at its contact point with the full model, unchanged with the push only
    kin = model.kinematics(obs.q)
    x = np.asarray(obs.object_pos, float)
    point = {k: kin.tip_positions[k] - on.config.tip_radius * _normal(kin, obs, k) for k in range(4)}
    moment = sum(np.cross(point[k] - x, df[k]) for k in range(4) if k != b)
    F = drag - expected * n_b
    want = -np.cross(point[b] - x, F) if model_name == "full" else np.zeros(3)
    # (the QP weighs a moment residual [N·m] like a force one [N], so it meets the moment
    # less closely: within a tenth of the sliding finger's |r||F|, far from the other model)
    scale = np.linalg.norm(point[b] - x) * np.linalg.norm(F)
    np.testing.assert_allclose(moment, want, rtol=0, atol=0.1 * scale)
    if model_name == "full":
        assert np.linalg.norm(want) > 0.5 * scale  # it is worth telling apart


def test_unknown_feedforward_model_is_refused():
    with pytest.raises(ConfigError, match="sliding_feedforward_model"):
        config_from_dict({"force": {"sliding_feedforward_model": "drag"}})
