"""A process whose peer never shows up exits with 1 and a message saying what to check;
a controller refuses a bad solver switch."""

from __future__ import annotations

import pytest

from stack.config import ControllerConfig

from services.options import NetworkOptions
from services.transport import Node, TransportError
from stack import codec

from .conftest import endpoint, free_port

TIMEOUT = 60.0  # [s]


def test_lonely_plant_and_controller_time_out_with_a_useful_message(spawn, tmp_path):
    p1, p2 = free_port(), free_port()
    plant = spawn("plant", ["plant", "--rig", "alone", "--duration", "1", "--listen", endpoint(p1), "--out",
                            str(tmp_path / "p"), "--peer-timeout", "1"])
    ctrl = spawn("controller", ["controller", "--rig", "alone", "--duration", "1", "--connect", endpoint(p2),
                                "--peer-timeout", "1"])
    assert plant.wait(TIMEOUT) == 1
    assert ctrl.wait(TIMEOUT) == 1
    assert ("no controller (liveliness token fingergait/alone/alive/controller) within 1 s; is `fingergait "
            f"controller --rig alone` running and connected to {endpoint(p1)}") in plant.stderr, plant.stderr
    assert ("no observation from plant on fingergait/alone/plant/observation within 1 s; is `fingergait plant "
            f"--rig alone` running and reachable at {endpoint(p2)}?") in ctrl.stderr, ctrl.stderr
    assert not (tmp_path / "p" / "summary.json").exists()


def test_controller_config_query_switches_the_solver_or_refuses(spawn):
    port = free_port()
    ctrl = spawn("controller", ["controller", "--rig", "cfg-t", "--duration", "1", "--listen", endpoint(port),
                                "--peer-timeout", "30"])
    node = Node("cfg-t", "test", NetworkOptions(connect=(endpoint(port),)))
    try:
        node.presence("controller").wait(TIMEOUT)
        info = codec.decode(node.query(node.keys.controller_config, {"solver": "exact"}, timeout=10.0), "cfg-t").info
        default = ControllerConfig().solver
        assert info["solver"] == default and info["next_solver"] == "exact" and info["mode"] == "lockstep"
        with pytest.raises(TransportError, match="cplex"):
            node.query(node.keys.controller_config, {"solver": "cplex"}, timeout=10.0)
        with pytest.raises(TransportError, match="unknown parameter"):
            node.query(node.keys.controller_config, {"gain": "2"}, timeout=10.0)
    finally:
        node.close(2.0)
    ctrl.kill()
