"""services.transport: configuration never falls back to zenoh defaults, key scheme,
bounded inboxes, and pub/sub, queries and liveliness on loopback (in this process)."""

from __future__ import annotations

import json

import pytest

from services.options import NetworkOptions
from services.transport import Inbox, Keys, Node, ReceiveTimeout, TransportError, loopback, zenoh_config

from .conftest import free_port


def cfg_value(cfg, key):
    return json.loads(cfg.get_json(key))


def test_default_config_is_explicit_peer_loopback_without_scouting():
    cfg = zenoh_config(loopback(7447, "listen"))
    assert cfg_value(cfg, "mode") == "peer"
    assert cfg_value(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert cfg_value(cfg, "connect/endpoints") == []
    assert cfg_value(cfg, "scouting/multicast/enabled") is False
    assert cfg_value(cfg, "scouting/gossip/enabled") is False
    assert cfg_value(cfg, "connect/timeout_ms") == 1000
    assert cfg_value(cfg, "transport/link/tx/lease") == 1000
    assert cfg_value(zenoh_config(loopback(9, "connect")), "connect/endpoints") == ["tcp/127.0.0.1:9"]


def test_refuses_to_run_without_endpoints_or_with_bad_ones():
    with pytest.raises(TransportError, match="refusing zenoh's default"):
        zenoh_config(NetworkOptions())
    with pytest.raises(TransportError, match="bad zenoh endpoint"):
        zenoh_config(NetworkOptions(listen=("127.0.0.1:7447",)))
    with pytest.raises(ValueError):
        loopback(7447, "both")


def write(tmp_path, text: str):
    p = tmp_path / "zenoh.json5"
    p.write_text(text)
    return p


def test_config_file_must_set_mode_multicast_and_endpoints(tmp_path):
    with pytest.raises(TransportError, match="mode"):
        zenoh_config(NetworkOptions(config_file=write(tmp_path, '{scouting: {multicast: {enabled: false}}, '
                                                                'listen: {endpoints: ["tcp/127.0.0.1:0"]}}')))
    with pytest.raises(TransportError, match="scouting.multicast.enabled"):
        zenoh_config(NetworkOptions(config_file=write(tmp_path, '{mode: "peer", '
                                                                'listen: {endpoints: ["tcp/127.0.0.1:0"]}}')))
    with pytest.raises(TransportError, match="no listen/connect endpoints"):
        zenoh_config(NetworkOptions(config_file=write(tmp_path, '{mode: "peer", scouting: {multicast: '
                                                                '{enabled: false}}}')))
    with pytest.raises(TransportError, match="not found"):
        zenoh_config(NetworkOptions(config_file=tmp_path / "missing.json5"))


def test_config_file_is_completed_not_overridden(tmp_path):
    path = write(tmp_path, '{mode: "client", scouting: {multicast: {enabled: false}}, '
                           'connect: {endpoints: ["tcp/10.0.0.2:7447"], timeout_ms: 3000}}')
    cfg = zenoh_config(NetworkOptions(config_file=path, connect=("tcp/127.0.0.1:7447",)))
    assert cfg_value(cfg, "mode") == "client"
    assert cfg_value(cfg, "connect/endpoints") == ["tcp/10.0.0.2:7447", "tcp/127.0.0.1:7447"]
    assert cfg_value(cfg, "connect/timeout_ms") == 3000  # the file's value wins
    assert cfg_value(cfg, "scouting/gossip/enabled") is False  # unset in the file: ours


def test_key_expressions():
    k = Keys("rig0")
    assert k.observation == "fingergait/rig0/plant/observation"
    assert k.command == "fingergait/rig0/controller/command"
    assert k.plant_telemetry == "fingergait/rig0/plant/telemetry"
    assert k.controller_telemetry == "fingergait/rig0/controller/telemetry"
    assert k.telemetry == "fingergait/rig0/*/telemetry"
    assert k.plant_info == "fingergait/rig0/plant/info"
    assert k.plant_reset == "fingergait/rig0/plant/reset"
    assert k.controller_config == "fingergait/rig0/controller/config"
    assert k.alive("controller") == "fingergait/rig0/alive/controller"
    with pytest.raises(ValueError):
        Keys("a/b")


def test_inbox_is_bounded_and_drops_the_oldest():
    box = Inbox(3, "k")
    for i in range(5):
        box.push(i)
    assert box.overflow == 2
    assert box.drain(0) == [2, 3, 4]
    assert box.get(0) is None and box.drain(0.01) == []
    with pytest.raises(ReceiveTimeout, match=r"no command on k within 0.01 s; is it up\?"):
        box.recv(0.01, "command", "is it up?")
    with pytest.raises(ValueError):
        Inbox(0, "k")


def test_pub_sub_query_and_liveliness_on_loopback():
    port = free_port()
    a = Node("unit", "plant", loopback(port, "listen"))
    b = Node("unit", "controller", loopback(port, "connect"))
    try:
        inbox = a.subscribe(a.keys.command)
        queries = a.serve(a.keys.plant_info)
        a.announce()
        seen = b.presence("plant")
        seen.wait(10.0)
        pub = b.publisher(b.keys.command, lockstep=True)
        b.announce()
        a.presence("controller").wait(10.0)
        pub.put(b"hello")
        item = inbox.recv(10.0, "command")
        assert item.payload == b"hello" and item.key == a.keys.command and item.arrival > 0

        import threading

        def answer():  # the owner's loop answers queries (here: a helper thread)
            req = queries.recv(10.0, "query")
            req.reply(json.dumps(req.params).encode())

        t = threading.Thread(target=answer)
        t.start()
        reply = b.query(b.keys.plant_info, {"solver": "piqp", "x": "1"}, timeout=10.0)
        t.join(10.0)
        assert json.loads(reply) == {"solver": "piqp", "x": "1"}
        with pytest.raises(ReceiveTimeout, match="no reply to fingergait/unit/controller/config"):
            b.query(b.keys.controller_config, timeout=0.2)
    finally:
        assert b.close(5.0)
    assert seen.alive.is_set()
    gone = a.presence("controller")
    assert not gone.alive.wait(0.2)  # history: the controller's token is gone
    assert a.close(5.0) and a.close(5.0)  # closing twice is fine


def test_tls_endpoints_need_certificates_and_open_tcp_listeners_are_warned(tmp_path, caplog):
    import logging

    with pytest.raises(TransportError, match=r"listen endpoint tls/127.0.0.1:7447 needs .*listen_certificate"):
        zenoh_config(NetworkOptions(listen=("tls/127.0.0.1:7447",)))
    with pytest.raises(TransportError, match=r"root_ca_certificate; write a profile with `fingergait tls-profile`"):
        zenoh_config(NetworkOptions(connect=("tls/10.0.0.2:7447",)))
    path = write(tmp_path, '{mode: "peer", scouting: {multicast: {enabled: false}}, connect: {endpoints: '
                           '["tls/10.0.0.2:7447"]}, transport: {link: {tls: {root_ca_certificate: "/x/ca.pem"}}}}')
    assert cfg_value(zenoh_config(NetworkOptions(config_file=path)), "connect/endpoints") == ["tls/10.0.0.2:7447"]
    zenoh_config(NetworkOptions(connect=("tls/10.0.0.2:7447#root_ca_certificate=/x/ca.pem",)))  # endpoint's own
    with caplog.at_level(logging.WARNING, logger="services.transport"):
        zenoh_config(NetworkOptions(listen=("tcp/0.0.0.0:7447",)))
        zenoh_config(NetworkOptions(listen=("tcp/127.0.0.1:7447", "tcp/[::1]:7448", "tcp/localhost:7449")))
    warned = [r.getMessage() for r in caplog.records if r.name == "services.transport"]
    assert len(warned) == 1 and "listening on tcp/0.0.0.0:7447 without TLS" in warned[0], warned


def test_a_default_deny_acl_for_another_rig_is_refused(tmp_path):
    path = write(tmp_path, '{mode: "peer", scouting: {multicast: {enabled: false}}, listen: {endpoints: '
                           '["tcp/127.0.0.1:0"]}, access_control: {enabled: true, default_permission: "deny", '
                           'rules: [{id: "r", permission: "allow", messages: ["put"], key_exprs: '
                           '["fingergait/rig0/controller/command"]}], subjects: [{id: "s"}], '
                           'policies: [{rules: ["r"], subjects: ["s"]}]}}')
    with pytest.raises(TransportError, match="covers rig rig0, not rig1: start with --rig rig0"):
        Node("rig1", "plant", NetworkOptions(config_file=path))
    node = Node("rig0", "plant", NetworkOptions(config_file=path))
    assert node.close(5.0)


def test_a_query_nobody_answers_is_a_receive_timeout_with_the_hint_an_error_reply_is_not():
    """A queryable that matches but never answers: zenoh delivers an error reply
    "Timeout"; that is a ReceiveTimeout carrying the hint (bounded by the timeout), while
    a real error reply stays a TransportError."""
    import threading
    import time

    port = free_port()
    srv = Node("qto", "controller", loopback(port, "listen"))
    cli = Node("qto", "plant", loopback(port, "connect"))
    try:
        silent = srv.serve(srv.keys.controller_config)  # declared, never answered
        refusing = srv.serve(srv.keys.plant_info)
        srv.announce()
        cli.presence("controller").wait(10.0)
        t0 = time.monotonic()
        with pytest.raises(ReceiveTimeout) as err:
            cli.query(cli.keys.controller_config, timeout=0.5, hint=cli.hint("controller"))
        assert time.monotonic() - t0 < 5.0
        assert "no reply to fingergait/qto/controller/config within 0.5 s" in str(err.value)
        assert str(err.value).endswith(cli.hint("controller")), err.value
        assert silent.get(0) is not None  # it did reach the queryable

        def refuse():
            refusing.recv(10.0, "query").reply_error("not now")

        t = threading.Thread(target=refuse)
        t.start()
        with pytest.raises(TransportError) as err:
            cli.query(cli.keys.plant_info, timeout=10.0)
        t.join(10.0)
        assert not isinstance(err.value, ReceiveTimeout) and "not now" in str(err.value)
    finally:
        assert cli.close(5.0) and srv.close(5.0)


def test_the_plant_only_logs_when_a_rejoined_controller_does_not_answer(caplog):
    """plant_service._check_rejoined: an unanswered query (ReceiveTimeout) is logged, not
    kept as the error that aborts the run; a real error is kept."""
    import logging
    import types

    from services.plant_service import PlantService

    def stub(exc):
        s = types.SimpleNamespace(_check_error=None, _verify_controller=lambda info: None)

        def query():
            raise exc

        s._query_controller = query
        return s

    late = stub(ReceiveTimeout("no reply to fingergait/r/controller/config within 5 s"))
    with caplog.at_level(logging.WARNING, logger="fingergait.plant"):
        PlantService._check_rejoined(late)
    assert late._check_error is None
    assert any("could not check the settings of the rejoined controller" in r.getMessage() for r in caplog.records)
    bad = stub(TransportError("the controller runs in 'realtime' mode"))
    PlantService._check_rejoined(bad)
    assert isinstance(bad._check_error, TransportError)


def test_a_config_file_with_mode_dependent_endpoints_uses_the_entry_of_its_mode(tmp_path):
    """zenoh's `{endpoints: {peer: [...], router: [...]}}` form: the entry of the file's
    mode is used (never silently dropped), a missing entry is a clear error."""
    base = '{mode: "peer", scouting: {multicast: {enabled: false}}, '
    path = write(tmp_path, base + 'listen: {endpoints: {peer: ["tcp/127.0.0.1:17461"], router: '
                                  '["tcp/127.0.0.1:17000"]}}, connect: {endpoints: ["tcp/127.0.0.1:17462"]}}')
    cfg = zenoh_config(NetworkOptions(config_file=path))
    assert cfg_value(cfg, "listen/endpoints") == ["tcp/127.0.0.1:17461"]
    assert cfg_value(cfg, "connect/endpoints") == ["tcp/127.0.0.1:17462"]
    path = write(tmp_path, base + 'listen: {endpoints: {peer: ["tcp/127.0.0.1:17461"]}}}')  # nothing else
    cfg = zenoh_config(NetworkOptions(config_file=path, listen=("tcp/127.0.0.1:17463",)))
    assert cfg_value(cfg, "listen/endpoints") == ["tcp/127.0.0.1:17461", "tcp/127.0.0.1:17463"]
    path = write(tmp_path, base + 'connect: {endpoints: {peer: ["tcp/127.0.0.1:17462"]}}}')
    cfg = zenoh_config(NetworkOptions(config_file=path))
    assert cfg_value(cfg, "connect/endpoints") == ["tcp/127.0.0.1:17462"]
    assert cfg_value(cfg, "listen/endpoints") == []  # unset in the file: no listener (not zenoh's default)
    path = write(tmp_path, base + 'listen: {endpoints: {router: ["tcp/127.0.0.1:17461"]}}}')
    with pytest.raises(TransportError, match=r"listen.endpoints is mode-dependent \(router\) but has no entry for "
                                             r"its mode 'peer'"):
        zenoh_config(NetworkOptions(config_file=path))


def test_wait_matching_returns_when_a_subscriber_appears_and_false_after_the_timeout():
    import threading
    import time

    port = free_port()
    a = Node("match", "plant", loopback(port, "listen"))
    b = Node("match", "controller", loopback(port, "connect"))
    try:
        pub = a.publisher(a.keys.observation, lockstep=True)
        t0 = time.monotonic()
        assert pub.wait_matching(0.3) is False
        assert 0.25 <= time.monotonic() - t0 < 5.0
        timer = threading.Timer(0.2, lambda: b.subscribe(b.keys.observation))
        timer.start()
        assert pub.wait_matching(10.0) is True and pub.matching
        timer.join(5.0)
        assert pub.wait_matching(0.0) is True  # already matched: no wait
    finally:
        assert b.close(5.0) and a.close(5.0)


def test_concurrent_pushes_into_a_full_inbox_keep_the_bound_and_count_every_drop():
    import threading

    box = Inbox(4, "k")
    n, threads = 5000, 4
    start = threading.Barrier(threads)

    def push(base):
        start.wait(10.0)
        for i in range(n):
            box.push(base + i)

    workers = [threading.Thread(target=push, args=(j * n,)) for j in range(threads)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(30.0)
    left = box.drain(0)
    assert len(left) == 4 and box.overflow + len(left) == n * threads
