"""MuJoCo plant: every scene compiles and steps, the torque loop tracks, tactile is right."""

import math

import mujoco
import numpy as np
import pytest

from stack.messages import TorqueCommand
from stack.model import HandModel
from stack.plant import ARMATURE, ActuatorSpec, ObjectSpec, Plant, PlantConfig, TorqueLoop

SCENES = {
    "cylinder": ObjectSpec(shape="cylinder"),
    "ellipsoid": ObjectSpec(shape="ellipsoid"),
    "cylinder_small_light": ObjectSpec(shape="cylinder", radius=0.032, height=0.08, mass=0.3, friction=0.7),
    "cylinder_large_heavy": ObjectSpec(shape="cylinder", radius=0.048, height=0.12, mass=0.7, friction=1.2),
}
# Step response of the torque loop (motor lag 10 ms, kp 5, ki 50/s at 2 kHz), measured:
# rise (10 % → 90 %) 3.0 ms, overshoot 1.3 %, error 1.1 % of the step at 30 ms.
RISE_TIME_MAX = 0.004  # [s]
OVERSHOOT_MAX = 0.02  # fraction of the step
SETTLE_ERR = 0.015  # |τ − τ_cmd| / step from 30 ms on
# Against a joint turning at 1 rad/s (back-EMF 0.02 N·m·s/rad) the integral removes the
# steady-state error: < 0.5 % of the step after 0.3 s.
EMF_ERR = 0.005


def open_configuration(model, obj):
    from stack.experiment import initial_configuration

    az = np.arange(4) * math.pi / 2
    r = 0.07
    targets = np.stack([r * np.cos(az), r * np.sin(az), np.full(4, obj.half_height)], axis=1)
    return initial_configuration(model, targets)


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_compiles_and_steps_without_warnings(name):
    plant = Plant(PlantConfig(object=SCENES[name]))
    model = HandModel(armature=ARMATURE)
    obs = plant.reset(open_configuration(model, SCENES[name]))
    rng = np.random.default_rng(0)
    for _ in range(1000):  # 2 s at 500 Hz
        tau = model.kinematics(obs.q).gravity + rng.normal(0.0, 0.02, 12)
        obs = plant.step(TorqueCommand(obs.tick, tau))
        obs.validate()
    assert obs.t == pytest.approx(2.0)
    assert obs.tick == 1000
    for i, w in enumerate(plant.data.warning):
        assert w.number == 0, f"MuJoCo warning {mujoco.mjtWarning(i).name}"
    # the object still stands on the table
    assert abs(obs.object_pos[2] - SCENES[name].half_height) < 2e-3


def test_torque_loop_step_response():
    spec = ActuatorSpec()
    loop = TorqueLoop(spec, n=1)
    dt = 0.0005
    step = 0.5
    t = np.arange(0, 0.1, dt)
    y = np.array([loop.step(np.array([step]), dt)[0] for _ in t])
    t10 = t[np.argmax(y >= 0.1 * step)]
    t90 = t[np.argmax(y >= 0.9 * step)]
    rise = t90 - t10
    overshoot = max(0.0, y.max() / step - 1.0)
    assert rise <= RISE_TIME_MAX, rise
    assert overshoot <= OVERSHOOT_MAX, overshoot
    assert abs(y[t >= 0.03] - step).max() <= SETTLE_ERR * step
    loop.reset()
    y = [loop.step(np.array([step]), dt, qdot=1.0)[0] for _ in range(600)]
    assert abs(y[-1] - step) <= EMF_ERR * step


def test_torque_loop_saturates_at_effort():
    loop = TorqueLoop(ActuatorSpec(effort=1.0), n=2)
    for _ in range(400):
        out = loop.step(np.array([5.0, -5.0]), 0.0005)
    np.testing.assert_allclose(out, [1.0, -1.0])
    # no wind-up: back to a small command quickly
    for _ in range(100):
        out = loop.step(np.array([0.1, -0.1]), 0.0005)
    np.testing.assert_allclose(out, [0.1, -0.1], atol=0.01)


def test_tactile_matches_contact_force_and_touch_sensor():
    plant = Plant()
    model = HandModel(armature=ARMATURE)
    obs = plant.reset(open_configuration(model, plant.config.object))
    # squeeze: pull every tip toward the object's axis with a Cartesian spring
    for _ in range(500):
        kin = model.kinematics(obs.q)
        tau = kin.gravity.copy()
        for k in range(4):
            J = kin.tip_jacobians[k]
            F = 30.0 * (obs.object_pos - kin.tip_positions[k]) - 0.5 * J @ obs.qdot[3 * k : 3 * k + 3]
            tau[3 * k : 3 * k + 3] += J.T @ F
        obs = plant.step(TorqueCommand(obs.tick, tau))
    tac = obs.tactile
    assert tac.in_contact.all()
    assert (tac.normal_force > 0.3).all()
    # against MuJoCo's own touch sensor on the fingertip site
    np.testing.assert_allclose(tac.normal_force, plant.touch_sensors(), rtol=1e-6, atol=1e-9)
    # the contact location points from the tip centre to the object's axis (cylinder)
    kin = model.kinematics(obs.q)
    for k in range(4):
        u = kin.tip_rotations[k] @ tac.location[k]
        radial = obs.object_pos - kin.tip_positions[k]
        radial[2] = 0
        radial /= np.linalg.norm(radial)
        assert abs(np.linalg.norm(u) - 1) < 1e-9
        assert u @ radial > 0.999
    # and against mj_contactForce summed over contacts directly
    m, d = plant.model, plant.data
    f6 = np.zeros(6)
    for k in range(4):
        total = 0.0
        for i in range(d.ncon):
            if plant.tip_geoms[k] in (d.contact[i].geom1, d.contact[i].geom2):
                mujoco.mj_contactForce(m, d, i, f6)
                total += f6[0]
        assert total == pytest.approx(tac.normal_force[k], rel=1e-9)


def test_observation_has_no_object_geometry():
    plant = Plant()
    obs = plant.reset(np.zeros(12))
    fields = set(vars(obs))
    assert fields == {"tick", "t", "q", "qdot", "tau", "tactile", "object_pos", "object_quat",
                      "object_linvel", "object_angvel"}


def test_bad_object_and_config_rejected():
    with pytest.raises(ValueError, match="shape"):
        ObjectSpec(shape="cube")
    with pytest.raises(ValueError, match="mass"):
        ObjectSpec(mass=-1.0)
    with pytest.raises(ValueError, match="multiple"):
        Plant(PlantConfig(control_dt=0.0021))
    plant = Plant()
    plant.reset(np.zeros(12))
    with pytest.raises(ValueError, match="finite"):
        plant.step(TorqueCommand(0, np.full(12, np.nan)))
