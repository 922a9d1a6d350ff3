"""A short closed-loop run in CI: grasp, lift, at least one gait, the object held.

The long runs of the paper's experiments (40 s) are `fingergait run` invocations; see
the reproduction issue's note for their figures.
"""

import dataclasses

import numpy as np
import pytest

from stack.config import ControllerConfig, config_from_dict
from stack.controller import DualStageController, Mode
from stack.experiment import ExperimentSpec, initial_configuration, run_experiment
from stack.messages import Tactile
from stack.model import HandModel
from stack.plant import ARMATURE, Plant, PlantConfig
from stack.solvers.problems import Solution

DURATION = 6.0  # [s] simulated: grasp ≈ 0.24 s, lift 1 s, rotation from 1.7 s, first gait ≈ 4.7 s
LIFT_TOL = 0.004  # object at least lift − 4 mm above its start at the end [m]
ORIENTATION_TOL = 0.03  # max orientation error after settling [rad]
POSITION_TOL = 0.008  # max position error after settling [m]


@pytest.fixture(scope="module", params=["exact", "proxsuite", "piqp"])
def short_run(request):
    spec = ExperimentSpec(duration=DURATION, controller=ControllerConfig(solver=request.param))
    return spec, run_experiment(spec)


def test_short_run_grasps_lifts_gaits_and_holds(short_run):
    spec, result = short_run
    s, series = result.summary, result.series
    assert not s["dropped"]
    assert s["gait_count"] >= 1
    assert s["lp_failures"] == 0 and s["qp_failures"] == 0
    z = series["object_pos"][:, 2]
    assert z[-1] >= spec.object.half_height + spec.controller.task.lift - LIFT_TOL
    assert s["max_orientation_error_rad"] <= ORIENTATION_TOL
    assert s["max_position_error_m"] <= POSITION_TOL
    assert s["rotation_rad"] > 0.5 * s["desired_rotation_rad"] > 0
    assert s["qdot_positive_fraction"] >= 0.95
    assert s["push"] is None  # no disturbance configured


def test_mode_sequence(short_run):
    _, result = short_run
    mode = result.series["mode"]
    # collapse repeats: APPROACH → HOLD → GAIT → HOLD ...
    seq = [int(mode[0])] + [int(m) for a, m in zip(mode[:-1], mode[1:]) if m != a]
    assert seq[:4] == [Mode.APPROACH, Mode.HOLD, Mode.GAIT, Mode.HOLD]
    assert Mode.LOST not in seq
    breaking = result.series["breaking"]
    assert ((breaking >= 0) == (mode == Mode.GAIT)).all()


def test_gait_start_with_overloaded_holders_is_deferred():
    """With start_torque_fraction = 0.05 (0.1 N·m, less than any holder needs) every gait
    start is taken back the same tick: no GAIT tick, each deferral flagged, a deferred
    finger not tried again for start_retry_after, and the four fingers keep the object."""
    from stack.controller import FAULT_BITS

    cfg = config_from_dict({"solver": "exact", "gait": {"start_torque_fraction": 0.05, "start_retry_after": 0.2}})
    result = run_experiment(ExperimentSpec(duration=DURATION, controller=cfg))
    s, series = result.summary, result.series
    assert not s["dropped"] and s["gait_count"] == 0
    assert not (series["mode"] == Mode.GAIT).any() and (series["breaking"] == -1).all()
    deferred = series["t"][(series["faults"].astype(int) & FAULT_BITS["gait_deferred"]) != 0]
    assert s["gait_deferrals"] == deferred.size >= 4
    # 4 fingers, each blocked for 0.2 s after its deferral: at most 4 deferrals in any 0.2 s
    for t0 in deferred:
        assert ((deferred >= t0) & (deferred < t0 + 0.2 - 1e-9)).sum() <= 4


def _run_until(ctrl, plant, obs, predicate, max_ticks):
    for _ in range(max_ticks):
        cmd, diag = ctrl.step(obs)
        if predicate(diag):
            return obs, diag
        obs = plant.step(cmd)
    raise AssertionError("condition not reached")


def _setup(solver="exact"):
    plant = Plant(PlantConfig())
    model = HandModel(armature=ARMATURE)
    ctrl = DualStageController(ControllerConfig(solver=solver), model)
    az = np.arange(4) * np.pi / 2
    targets = np.stack([0.065 * np.cos(az), 0.065 * np.sin(az), np.full(4, 0.05)], 1)
    return ctrl, plant, plant.reset(initial_configuration(model, targets))


def test_holding_contact_lost_aborts_gait():
    ctrl, plant, obs = _setup()
    obs, diag = _run_until(ctrl, plant, obs, lambda d: d.mode == Mode.GAIT, 4000)
    b = diag.breaking
    holder = (b + 1) % 4
    obs = plant.step(ctrl.step(obs)[0])
    tac = obs.tactile
    flags = tac.in_contact.copy()
    flags[holder] = False
    force = tac.normal_force.copy()
    force[holder] = 0.0
    lost = dataclasses.replace(obs, tactile=Tactile(flags, force, tac.location))
    cmd, diag = ctrl.step(lost)
    # the gait is aborted; with fewer than three contacts left (the sliding finger may be
    # off the surface at this tick) the controller is LOST rather than HOLD
    assert diag.mode == (Mode.HOLD if flags.sum() >= 3 else Mode.LOST)
    assert diag.gait_event == "abort"
    assert ctrl.gait_log[-1]["kind"] == "abort"
    assert np.isfinite(cmd.tau).all()
    # the finger without contact is excluded from the force QP
    assert np.all(diag.forces[3 * holder: 3 * holder + 3] == 0)


def test_fewer_than_three_contacts_is_lost_mode():
    ctrl, plant, obs = _setup()
    obs, _ = _run_until(ctrl, plant, obs, lambda d: d.mode == Mode.HOLD, 1000)
    tac = obs.tactile
    flags = np.array([True, False, True, False])
    lost = dataclasses.replace(obs, tactile=Tactile(flags, tac.normal_force * flags, tac.location))
    cmd, diag = ctrl.step(lost)
    assert diag.mode == Mode.LOST
    assert np.isfinite(cmd.tau).all()
    cmd, diag = ctrl.step(obs)  # contacts back
    assert diag.mode == Mode.HOLD


class _FailingSolver:
    name = "failing"

    def solve(self, problem):
        return Solution(x=None, status="error", solver=self.name, message="forced failure")

    def reset(self):
        pass


def test_solver_failures_fall_back_and_are_counted():
    ctrl, plant, obs = _setup()
    obs, diag = _run_until(ctrl, plant, obs, lambda d: d.mode == Mode.GAIT, 4000)
    f_before = diag.forces.copy()
    ctrl.qp_solver = _FailingSolver()
    ctrl.lp_solver = _FailingSolver()
    qdot_prev = ctrl.qdot_des_prev.copy()
    obs = plant.step(ctrl.step(obs)[0])
    cmd, diag = ctrl.step(obs)
    assert diag.qp_status == "error" and diag.lp_status == "error"
    assert ctrl.counters["qp_fail"] == 2 and ctrl.counters["lp_fail"] == 2
    # previous forces for the still-active contacts, previous velocity clipped to the box
    active = np.repeat(diag.in_contact, 3) & (np.arange(12) // 3 != diag.breaking)
    np.testing.assert_allclose(diag.forces[active], f_before[active])
    assert np.isfinite(cmd.tau).all()
    assert np.abs(ctrl.qdot_des_prev - qdot_prev).max() <= ctrl.config.gait.sigma * 2 + 1e-12


def _off_track_invariants(spec, series):
    """No GAIT tick with the object off track, every gait start preceded by
    ``track_dwell`` on track, and the desired pose standing still from an off-track tick
    to the next (the trajectory pauses)."""
    from stack.controller import FAULT_BITS, GAIT_EVENTS

    off = (series["faults"] & FAULT_BITS["off_track"]) != 0
    assert off.any()  # the push did take the object off its trajectory
    assert not (off & (series["mode"] == Mode.GAIT)).any()
    t = series["t"]
    dwell = spec.controller.gait.track_dwell
    for i in np.flatnonzero(series["gait_event"] == GAIT_EVENTS["start"]):
        assert not off[(t > t[i] - dwell) & (t <= t[i])].any()
    i = np.flatnonzero(off[:-1])
    np.testing.assert_array_equal(series["des_yaw"][i + 1], series["des_yaw"][i])
    np.testing.assert_array_equal(series["des_pos"][i + 1], series["des_pos"][i])
    on = np.flatnonzero(~off[:-1] & (series["des_yaw"][:-1] > 0))  # on track, once the rotation began
    assert on.size and (series["des_yaw"][on + 1] > series["des_yaw"][on]).all()  # it rotates on


def test_push_with_a_mass_error_is_ridden_out_and_recovered():
    """Paper Fig. 9 in short: the controller believes the mass 25 % off and a 2 N push
    along x (0.5 s, during the rotation) moves the object by centimetres; the object is
    held and the errors come back within the paper's 5 mm / 0.02 rad for good (measured:
    35.0 mm in the push, recovered 1.70 s after it; off track 0.48-1.54 s while the
    integral term lifts the sagging object and 2.52-4.17 s in the push). Fingers 1 and 3,
    sliding under the push, read 0 N together for single ticks (5 one-tick LOST episodes);
    no gait runs then (without the off-track gate gaits started 23 and 33 mm off)."""
    spec = ExperimentSpec(duration=6.0, controller=ControllerConfig(solver="piqp"), mass_error=0.25,
                          disturbance_n=2.0, disturbance_at=2.5, disturbance_duration=0.5)
    result = run_experiment(spec)
    s, p = result.summary, result.summary["push"]
    assert not s["dropped"] and s["lost_s_max"] <= spec.controller.control_dt + 1e-9
    assert p["push_s"] == [2.5, 3.0]
    assert p["max_position_error_m"] > 0.02  # the push is felt
    assert p["recovered"] and p["recovery_s"] <= 2.5
    _off_track_invariants(spec, result.series)


def test_push_during_a_gait_aborts_it():
    """A 2 N push 0.3 s long that comes while a gait runs (measured: finger 1's, from
    4.44 s): once the object is off track (here 18 ms into the push: measured), the gait
    is aborted and no other starts until the object has been back on track for
    track_dwell."""
    from stack.controller import FAULT_BITS, GAIT_EVENTS

    spec = ExperimentSpec(duration=6.0, controller=ControllerConfig(solver="piqp"), disturbance_n=2.0,
                          disturbance_at=4.5, disturbance_duration=0.3)
    result = run_experiment(spec)
    series = result.series
    assert not result.summary["dropped"]
    ev, t = series["gait_event"], series["t"]
    off = (series["faults"] & FAULT_BITS["off_track"]) != 0
    starts = np.flatnonzero(ev == GAIT_EVENTS["start"])
    assert any(t[i] < 4.5 for i in starts)  # a gait is running when the push comes
    aborts = np.flatnonzero(ev == GAIT_EVENTS["abort"])
    assert any(4.5 <= t[i] <= 4.8 and off[i] for i in aborts)
    _off_track_invariants(spec, series)


def test_wound_hand_pauses_the_rotation_and_gaits_go_on():
    """TaskConfig.pause_wound: with the floor just below 0, the hand is 'wound' as soon
    as manipulation starts (Q_h ≈ −0.05 at the grasp), so the desired motion stands still
    (after the one tick that sets the flag) while gaits still start; the flag has
    hysteresis; without gaits it never pauses (nothing would unwind the hand)."""
    from stack.controller import FAULT_BITS, GAIT_EVENTS

    spec = ExperimentSpec(duration=5.0, controller=config_from_dict({"task": {"pause_wound": -1e-4}}))
    result = run_experiment(spec)
    s, series = result.summary, result.series
    wound = (series["faults"] & FAULT_BITS["wound"]) != 0
    assert not s["dropped"] and s["wound_s"] > 2.0
    i = np.flatnonzero(wound[:-1])
    np.testing.assert_array_equal(series["des_yaw"][i + 1], series["des_yaw"][i])  # standing still
    assert abs(s["rotation_rad"]) < 0.05 and np.nanmax(series["des_yaw"]) < 0.01
    assert (series["gait_event"] == GAIT_EVENTS["start"]).any()  # gaits go on meanwhile
    q_h = series["Q_h"]
    # the flag follows Q_h with hysteresis: set below the floor, cleared only above floor + margin
    floor, margin = spec.controller.task.pause_wound, spec.controller.task.pause_wound_hysteresis
    cleared = np.flatnonzero(wound[:-1] & ~wound[1:])
    assert all(q_h[j] >= floor + margin for j in cleared)

    spec = ExperimentSpec(duration=3.0, controller=config_from_dict(
        {"task": {"pause_wound": -1e-4, "gaits": False}}))
    result = run_experiment(spec)
    assert result.summary["wound_ticks"] == 0 and result.summary["rotation_rad"] > 0.05
