"""A controller that joins a running task (restart after a fault) resumes it without a drop."""

import numpy as np

from stack.config import ControllerConfig
from stack.controller import DualStageController, Mode
from stack.experiment import ExperimentSpec, plant_config, start_configuration
from stack.messages import TorqueCommand
from stack.model import HandModel
from stack.plant import Plant

HOLD_KP = 10.0  # joint stiffness of the stand-in position hold while no controller runs [N·m/rad]
HOLD_D = 0.05  # its damping [N·m·s/rad]


def _yaw(q) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def test_joined_controller_resumes_hold_and_rotation():
    spec = ExperimentSpec()
    cfg = plant_config(spec)
    plant = Plant(cfg)
    model = HandModel(cfg.urdf, armature=spec.armature)
    obs = plant.reset(start_configuration(spec, model))
    first = DualStageController(ControllerConfig(solver="exact"), model)
    for _ in range(1500):  # 3 s: grasped, lifted, rotating
        cmd, diag = first.step(obs)
        obs = plant.step(cmd)
    assert diag.mode == Mode.HOLD or diag.mode == Mode.GAIT
    # the controller dies: 0.3 s of a position hold at the last configuration
    tau, q_hold = cmd.tau.copy(), obs.q.copy()
    for _ in range(150):
        obs = plant.step(TorqueCommand(obs.tick, tau + HOLD_KP * (q_hold - obs.q) - HOLD_D * obs.qdot))
    p_join, yaw_join = obs.object_pos.copy(), _yaw(obs.object_quat)

    second = DualStageController(ControllerConfig(solver="exact"), model)
    second.join()
    errors, yaws = [], [yaw_join]
    for i in range(1500):  # 3 s after the restart
        cmd, diag = second.step(obs)
        obs = plant.step(cmd)
        yaws.append(_yaw(obs.object_quat))
        if i == 0:
            assert diag.mode == Mode.HOLD  # no approach, no second lift
        errors.append(np.abs(diag.pose_error))
    assert second.resumed
    assert int(obs.tactile.in_contact.sum()) >= 3
    errors = np.array(errors)
    assert errors[:, :3].max() < 0.005  # [m]
    assert errors[:, 3:].max() < 0.02  # [rad]
    assert abs(obs.object_pos[2] - p_join[2]) < 0.005  # held at the height where it was joined [m]
    turned = np.unwrap(yaws)[-1] - yaw_join
    expected = spec.controller.task.omega * (3.0 - spec.controller.task.resume_delay - 0.25)
    assert abs(turned - expected) < 0.1


def test_join_with_fewer_than_three_contacts_runs_the_approach():
    spec = ExperimentSpec()
    cfg = plant_config(spec)
    plant = Plant(cfg)
    model = HandModel(cfg.urdf, armature=spec.armature)
    obs = plant.reset(start_configuration(spec, model))  # fingers open: no contact yet
    ctrl = DualStageController(ControllerConfig(solver="exact"), model)
    ctrl.join()
    cmd, diag = ctrl.step(obs)
    assert diag.mode == Mode.APPROACH and not ctrl.resumed
    # decided on that first tick: the fingers' first touch (an impact of several N) does
    # not resume the task; the normal approach grasps, settles and lifts 11 mm
    z0 = float(obs.object_pos[2])
    while obs.t < 2.5:
        obs = plant.step(cmd)
        cmd, diag = ctrl.step(obs)
    assert not ctrl.resumed and diag.mode != Mode.APPROACH
    assert ctrl.trajectory.lift == spec.controller.task.lift
    assert float(obs.object_pos[2]) - z0 > 0.8 * spec.controller.task.lift
