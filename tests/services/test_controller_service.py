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
