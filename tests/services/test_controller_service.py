"""The controller service's choice of observations, in process (one loopback zenoh
session, no peers): which observation it answers, counts as stale or joins on."""

from __future__ import annotations

import dataclasses

import pytest

from services.controller_service import ControllerOptions, ControllerService
from services.options import NetworkOptions
from services.transport import Node
from stack import codec
from stack.codec import Kind
from stack.experiment import ExperimentSpec, plant_config, start_configuration
from stack.model import HandModel
from stack.plant import Plant

from .conftest import endpoint, free_port

RIG = "svc-t"


@pytest.fixture
def service():
    node = Node(RIG, "controller", NetworkOptions(listen=(endpoint(free_port()),)))
    try:
        yield ControllerService(ExperimentSpec(duration=1.0), ControllerOptions(), node)
    finally:
        node.close(2.0)


@pytest.fixture(scope="module")
def observation():
    spec = ExperimentSpec(duration=1.0)
    plant = Plant(plant_config(spec))
    return plant.reset(start_configuration(spec, HandModel(plant.config.urdf, armature=spec.armature)))


def _msg(obs, tick: int, epoch: int = 0) -> codec.ObservationMessage:
    data = codec.encode_observation(dataclasses.replace(obs, tick=tick, t=tick * 0.002), RIG, epoch=epoch)
    return codec.decode(data, RIG, Kind.OBSERVATION)


@pytest.mark.parametrize("stray", [dict(tick=2**62), dict(tick=3, epoch=2**32 - 1)])
def test_a_stray_observation_ahead_of_the_stream_costs_a_few_ticks_not_the_run(service, observation, stray):
    """One valid observation far ahead (a huge tick, or another epoch) makes the real
    ones look old; after ``stale_rejoin`` of them in a row the service takes it for a
    stray and joins the stream again, answering from then on."""
    for k in range(3):
        service.handle(_msg(observation, k))
    assert service.answered == 3
    service.handle(_msg(observation, **stray))  # answered: it looks like the newest
    assert service.answered == 4
    n = service.opt.stale_rejoin
    for k in range(3, 3 + n - 1):
        service.handle(_msg(observation, k))
    assert service.answered == 4 and service.stale == n - 1 and service.rejoins == 0
    service.handle(_msg(observation, 3 + n - 1))  # the n-th in a row: rejoin and answer it
    assert service.rejoins == 1 and service.answered == 5
    assert (service.epoch, service.last_tick) == (0, 3 + n - 1)
    for k in range(3 + n, 3 + n + 5):
        service.handle(_msg(observation, k))
    assert service.answered == 10 and service.stale == n - 1 and service.rejoins == 1


def test_interleaved_old_observations_do_not_rejoin(service, observation):
    """Old observations between current ones (re-sent, reordered) stay stale: the count
    of stale ones in a row restarts with every answered one."""
    n = service.opt.stale_rejoin
    for k in range(10, 10 + 4 * n):
        service.handle(_msg(observation, k))
        for _ in range(n - 1):
            service.handle(_msg(observation, k - 5))
    assert service.rejoins == 0 and service.answered == 4 * n and service.stale == 4 * n * (n - 1)


def test_a_burst_of_copies_of_an_old_observation_stays_stale(service, observation):
    """Old observations re-sent as a burst (copies of one, or old ticks out of order) are
    not a live stream: stale, no rejoin, the run goes on."""
    for k in range(50):
        service.handle(_msg(observation, k), arrival=100.0 + 0.002 * k)
    for k in (40, 40, 40, 40, 38, 36):
        service.handle(_msg(observation, k), arrival=100.2)
    assert service.rejoins == 0 and service.stale == 6 and service.last_tick == 49
    service.handle(_msg(observation, 50), arrival=100.21)
    assert service.answered == 51


def test_lockstep_resends_after_a_stray_rejoin(service, observation):
    """In lockstep the plant re-sends its unanswered observation every 0.5 s: the same
    tick again, later: that is a live stream, and the run's counters carry over."""
    for k in range(10):
        service.handle(_msg(observation, k), arrival=10.0 + 0.002 * k)
    service.controller.counters["lp_fail"] = 7  # a count of this run so far
    service.handle(_msg(observation, 2**62), arrival=10.02)  # the stray, answered
    n = service.opt.stale_rejoin
    for i in range(n):
        service.handle(_msg(observation, 10), arrival=10.03 + 0.5 * i)  # the real tick 10, re-sent
    assert service.rejoins == 1 and service.stale == n - 1 and service.last_tick == 10
    assert service.answered == 12  # 0-9, the stray, and tick 10 once it rejoined
    assert service.counters()["lp_fail"] == 7  # carried over the resync and the rejoin, not reset
    service.handle(_msg(observation, 10), arrival=11.6)
    assert service.duplicates == 1  # answered from the cache: a duplicate, not stale


def test_stale_rejoin_must_be_a_positive_integer():
    for bad in (0, -1, 1.5, "3"):
        with pytest.raises(ValueError, match="stale_rejoin must be an integer >= 1"):
            ControllerOptions(stale_rejoin=bad)


# ---------------------------------------------------------------------- extreme observations
def _diag_at(name: str) -> int:
    from stack.controller import DIAG_FIELDS

    start = 0
    for field, n in DIAG_FIELDS:
        if field == name:
            return start
        start += n
    raise KeyError(name)


def _answer(service) -> codec.CommandMessage:
    return codec.decode(service._cached, RIG, Kind.COMMAND)


def test_an_extreme_joint_angle_is_answered_not_the_end_of_the_controller(service, observation):
    """A valid observation with |q| ~ 1e155 rad makes Q overflow to -inf (found by the
    review's fuzzing): the tick is still answered with finite torques and no ±inf on the
    wire, and the service goes on."""
    import numpy as np

    for k in range(3):
        service.handle(_msg(observation, k))
    q = observation.q.copy()
    q[0] = 1e155
    service.handle(_msg(dataclasses.replace(observation, q=q), 3))
    cmd = _answer(service)
    assert cmd.header.tick == 3 and np.isfinite(cmd.command.tau).all()
    assert not np.isinf(cmd.diag).any()
    service.handle(_msg(observation, 4))
    assert service.answered == 5 and service.last_tick == 4 and service.encode_errors == 0


def test_infinite_diagnostics_are_sent_as_nan_counted_and_logged_naming_the_observation(service, observation,
                                                                                        caplog):
    """The service itself maps ±inf diagnostics to NaN (it does not rely on
    Diagnostics.to_vector doing so): counted in diag_sanitised, logged once with the
    observation's epoch and tick, then only every 1000th."""
    import logging
    import types

    import numpy as np

    service.handle(_msg(observation, 0, epoch=2))
    real_step = service.controller.step

    def step(obs):  # a controller whose diagnostics hold ±inf (Q, Q_h)
        cmd, diag = real_step(obs)
        v = diag.to_vector()
        v[_diag_at("Q")], v[_diag_at("Q_h")] = -np.inf, np.inf
        return cmd, types.SimpleNamespace(to_vector=lambda: v)

    service.controller.step = step
    with caplog.at_level(logging.WARNING, logger="fingergait.controller"):
        service.handle(_msg(observation, 1, epoch=2))
        service.handle(_msg(observation, 2, epoch=2))
    cmd = _answer(service)
    assert np.isnan(cmd.diag[_diag_at("Q")]) and np.isnan(cmd.diag[_diag_at("Q_h")])
    assert np.isfinite(cmd.command.tau).all() and not np.isinf(cmd.diag).any()
    assert service.diag_sanitised == 2 and service.answered == 3
    assert service.settings()["diag_sanitised"] == 2 and service.counters()["diag_sanitised"] == 2
    logged = [r.getMessage() for r in caplog.records if "are ±inf" in r.getMessage()]
    assert len(logged) == 1, logged  # the first only
    assert "observation epoch 2, tick 1" in logged[0] and "Q, Q_h" in logged[0], logged
    service.diag_sanitised = 998
    with caplog.at_level(logging.WARNING, logger="fingergait.controller"):
        caplog.clear()
        service.handle(_msg(observation, 3, epoch=2))  # the 999th: counted only
        service.handle(_msg(observation, 4, epoch=2))  # the 1000th: logged
    logged = [r.getMessage() for r in caplog.records if "are ±inf" in r.getMessage()]
    assert len(logged) == 1 and "tick 4" in logged[0] and "1000 such ticks" in logged[0], logged


def test_a_command_that_cannot_be_encoded_is_counted_logged_and_still_answered(service, observation, caplog,
                                                                               monkeypatch):
    """Second line of defence: a CodecError of the encoder does not end the process; the
    tick is answered with all diagnostics NaN, counted in encode_errors and logged naming
    the observation."""
    import logging

    import numpy as np

    service.handle(_msg(observation, 0))
    real = codec.encode_command
    calls = []

    def encode_command(cmd, diag, *args, **kwargs):  # refuses any diagnostics that are not all NaN
        calls.append(diag)
        if not np.isnan(diag).all():
            raise codec.CodecError("nonfinite", "command.diag: injected")
        return real(cmd, diag, *args, **kwargs)

    monkeypatch.setattr(codec, "encode_command", encode_command)
    with caplog.at_level(logging.ERROR, logger="fingergait.controller"):
        service.handle(_msg(observation, 1))
    monkeypatch.setattr(codec, "encode_command", real)
    assert len(calls) == 2 and service.encode_errors == 1 and service.answered == 2
    cmd = _answer(service)
    assert cmd.header.tick == 1 and np.isnan(cmd.diag).all() and np.isfinite(cmd.command.tau).all()
    assert service.settings()["encode_errors"] == 1
    (msg,) = [r.getMessage() for r in caplog.records if "cannot encode" in r.getMessage()]
    assert "observation epoch 0, tick 1: cannot encode the command" in msg and "injected" in msg, msg
    service.handle(_msg(observation, 2))
    assert service.encode_errors == 1 and not np.isnan(_answer(service).diag).all()


# ---------------------------------------------------------------------- solver per run
def test_a_rejoin_or_a_returning_plant_keeps_the_solver_only_a_new_run_switches(service, observation):
    """``config?solver=`` applies from the next run (epoch) on: a stray-rejoin or a plant
    that comes back within the same epoch keeps the solver in use."""
    first = service.solver
    other = next(s for s in ("exact", "piqp", "proxsuite") if s != first)
    for k in range(3):
        service.handle(_msg(observation, k))
    service.next_solver = other  # what `fingergait query config --solver OTHER` does
    service.handle(_msg(observation, 2**62))  # a stray far ahead
    for k in range(3, 3 + service.opt.stale_rejoin):
        service.handle(_msg(observation, k))
    assert service.rejoins == 1 and service.epoch == 0
    assert service.solver == first and service.controller.config.solver == first
    service._plant_lost()  # the plant went away and resumes the same run
    service.handle(_msg(observation, 40))
    assert service.controller is not None and service.epoch == 0 and service.solver == first
    assert service.controller.config.solver == first
    service.handle(_msg(observation, 0, epoch=1))  # a reset: the next run
    assert service.epoch == 1 and service.solver == other and service.controller.config.solver == other
    service._plant_lost()
    service.handle(_msg(observation, 7, epoch=1))  # epoch 1 resumed: keeps its solver
    assert service.solver == other


def test_the_config_reply_names_the_library_of_the_solver_in_use(service, observation):
    from stack.solvers import solver_libraries

    assert service.settings()["solver_library"] == solver_libraries(service.solver)
    other = next(s for s in ("exact", "piqp", "proxsuite") if s != service.solver)
    service.next_solver = other
    service.handle(_msg(observation, 0, epoch=1))  # the next run switches
    assert service.settings()["solver_library"] == solver_libraries(other)


def test_a_stray_of_another_epoch_does_not_switch_the_solver_of_the_run(service, observation):
    first = service.solver
    other = next(s for s in ("exact", "piqp", "proxsuite") if s != first)
    for k in range(3):
        service.handle(_msg(observation, k))
    service.next_solver = other
    service.handle(_msg(observation, 3, epoch=2**32 - 1))  # a stray of a far epoch
    for k in range(3, 3 + service.opt.stale_rejoin):
        service.handle(_msg(observation, k))
    assert service.rejoins == 1 and service.epoch == 0 and service.solver == first


# ---------------------------------------------------------------------- events
def _event(service, event, epoch: int) -> None:
    import time

    from services.transport import Received

    data = codec.encode_event(event, RIG, tick=5, sim_time=0.01, epoch=epoch)
    service.events.push(Received(data, time.monotonic(), service.keys.event))


def test_an_event_of_another_epoch_is_ignored_counted_and_logged(service, observation, caplog):
    """An EVENT whose epoch is not the current run's (a replay onto the rig, a stray) does
    not end the controller; one of the current run does. With no run going any event
    counts (a plant that aborts before its first observation was answered)."""
    import logging

    _event(service, codec.Event.RUN_ABORT, epoch=9)
    assert service._event() == codec.Event.RUN_ABORT  # no run yet: accepted
    service.handle(_msg(observation, 0, epoch=3))
    with caplog.at_level(logging.WARNING, logger="fingergait.controller"):
        _event(service, codec.Event.RUN_END, epoch=2)
        _event(service, codec.Event.RUN_ABORT, epoch=4)
        assert service._event() is None
    assert service.ignored_events == 2 and service.settings()["ignored_events"] == 2
    logged = [r.getMessage() for r in caplog.records if "ignoring event" in r.getMessage()]
    assert len(logged) == 1 and "RUN_END of epoch 2" in logged[0] and "run is epoch 3" in logged[0], logged
    _event(service, codec.Event.RUN_END, epoch=3)
    assert service._event() == codec.Event.RUN_END
