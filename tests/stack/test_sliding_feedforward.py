"""ForceConfig.sliding_feedforward (ours, off by default): during a gait the holders also
carry the sliding finger's measured normal push, low-pass filtered."""

from __future__ import annotations

import numpy as np
import pytest

from stack.config import ControllerConfig, config_from_dict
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
    off = DualStageController(base, HandModel(plant.config.urdf, armature=spec.armature))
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


def test_off_by_default():
    assert ControllerConfig().force.sliding_feedforward is False


@pytest.mark.parametrize("time_constant", [0.002, 0.05])
def test_holders_take_over_the_filtered_push(time_constant):
    """On the first tick the sliding finger presses in a gait, the filter (reset at the
    gait's start) holds (Δt/T)·f_n (all of f_n for T = Δt), and the holders' forces differ
    from those without the feedforward by that push along the finger's normal."""
    obs, on, d_on, d_off, model = _first_pushing_tick({"sliding_feedforward_time": time_constant})
    b = on.breaking
    f_n = float(obs.tactile.normal_force[b])
    assert f_n > 0.05  # a push worth measuring [N]
    expected = min(1.0, on.config.control_dt / time_constant) * f_n
    assert on._push_b == pytest.approx(expected, rel=1e-12)
    df = (d_on.forces - d_off.forces).reshape(4, 3)
    np.testing.assert_array_equal(df[b], 0.0)  # the sliding finger is in no QP
    net = df[[k for k in range(4) if k != b]].sum(axis=0)
    n_b = _normal(model.kinematics(obs.q), obs, b)
    # the sliding finger pushes the object with −f n_b (inward, f its filtered push), so
    # the holders' net force changes by +f n_b; the QP meets its target up to its
    # regularisation (α1, α2 ≪ α3)
    np.testing.assert_allclose(net, expected * n_b, rtol=0, atol=2e-3 * expected + 1e-6)
