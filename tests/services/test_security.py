"""Security of the zenoh transport, with real processes on loopback:

* open sockets: plant, controller and monitor (default network options, and explicit
  loopback ports) listen on 127.0.0.1 only and have no UDP socket (no multicast scouting);
* TLS profiles (:mod:`services.security`): certificates made here with ``openssl`` (a CA;
  plant, controller, monitor and an intruder signed by it; a forged "controller" signed by
  another CA); a lockstep run over mutual TLS with access control equals the in-process run
  while an intruder answers every observation with valid-looking commands (none reaches
  the plant); the monitor role sees the telemetry; sessions without a client certificate,
  with a certificate of another CA or over plain TCP cannot connect; the intruder can neither
  pose as the controller (its liveliness token is dropped) nor reset the plant.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from services import security
from services.cli import main as cli_main
from services.options import DEFAULT_PORT, NetworkOptions
from services.transport import Node, ReceiveTimeout, zenoh_config
from stack import codec
from stack.controller import Diagnostics
from stack.messages import TorqueCommand

from .conftest import assert_equals_in_process, endpoint, free_port, wait_matching

TIMEOUT = 90.0  # [s] bound of every wait on a child or a peer
OPENSSL = shutil.which("openssl")


# ---------------------------------------------------------------------- open sockets
@dataclass(frozen=True)
class Sock:
    proto: str  # tcp, tcp6, udp, udp6, raw, raw6, packet
    local: tuple[str, int]
    remote: tuple[str, int]
    state: str  # /proc/net hex state; TCP: 0A LISTEN, 01 ESTABLISHED

    @property
    def listening(self) -> bool:
        return self.proto.startswith("tcp") and self.state == "0A"

    @property
    def established(self) -> bool:
        return self.proto.startswith("tcp") and self.state == "01"


def _addr(text: str) -> tuple[str, int]:
    """``0100007F:1D17`` (IPv4) or 32 hex digits (IPv6, 32-bit words in host order) → (ip, port)."""
    hexip, hexport = text.split(":")
    raw = bytes.fromhex(hexip)
    if len(raw) == 4:
        ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
    else:
        ip = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
    return ip, int(hexport, 16)


def socket_inodes(pid: int) -> set[int]:
    """Inodes of the sockets ``pid`` holds open (``/proc/<pid>/fd`` → ``socket:[N]``)."""
    out = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except FileNotFoundError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def sockets_of(pid: int) -> list[Sock]:
    """The internet (and packet) sockets of ``pid``, from ``/proc/<pid>/net/*`` and its fds."""
    inodes = socket_inodes(pid)
    socks = []
    for proto in ("tcp", "tcp6", "udp", "udp6", "raw", "raw6"):
        table = Path(f"/proc/{pid}/net/{proto}")
        if not table.exists():  # e.g. IPv6 disabled
            continue
        for line in table.read_text().splitlines()[1:]:
            f = line.split()
            if int(f[9]) in inodes:
                socks.append(Sock(proto, _addr(f[1]), _addr(f[2]), f[3]))
    packet = Path(f"/proc/{pid}/net/packet")
    if packet.exists():
        for line in packet.read_text().splitlines()[1:]:
            f = line.split()
            if int(f[8]) in inodes:
                socks.append(Sock("packet", ("", 0), ("", 0), ""))
    return socks


def _loopback_ip(ip: str) -> bool:
    return ip.startswith("127.") or ip in ("::1",) or ip.startswith("::ffff:127.")


def check_loopback_only(pid: int, name: str, listen_ports: list[int]) -> list[Sock]:
    """Every listener of ``pid`` on 127.0.0.1 (exactly ``listen_ports``), every TCP
    connection between loopback addresses, no UDP / raw / packet socket."""
    socks = sockets_of(pid)
    problems = []
    for s in socks:
        if not s.proto.startswith("tcp"):
            problems.append(f"{s.proto} socket {s.local[0]}:{s.local[1]} (multicast scouting or another "
                            "zenoh default?)")
        elif s.listening and s.local[0] != "127.0.0.1":
            problems.append(f"listener on {s.local[0]}:{s.local[1]} (zenoh's default listener is tcp/[::]:0)")
        elif not s.listening and not (_loopback_ip(s.local[0]) and _loopback_ip(s.remote[0])):
            problems.append(f"connection {s.local} -> {s.remote} off loopback")
    assert not problems, f"{name} (pid {pid}): " + "; ".join(problems) + f"\nall sockets: {socks}"
    ports = sorted(s.local[1] for s in socks if s.listening)
    assert ports == sorted(listen_ports), f"{name} (pid {pid}) listens on {ports}, expected {listen_ports}: {socks}"
    return socks


def port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT leftovers do not count
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def wait_for_stdout_line(child, timeout: float) -> str:
    """The first stdout line of ``child`` (fails after ``timeout`` [s] or if it exits)."""
    tick = threading.Event()
    deadline = time.monotonic() + timeout
    while not child.stdout_lines:
        if child.proc.poll() is not None:
            pytest.fail(f"{child.name} exited with {child.proc.returncode} before printing:\n{child.stderr}")
        if time.monotonic() > deadline:
            pytest.fail(f"{child.name}: no stdout line within {timeout} s:\n{child.stderr}")
        tick.wait(0.02)
    return child.stdout_lines[0]


@pytest.mark.parametrize("ports", ["defaults", "explicit"])
def test_plant_controller_and_monitor_listen_on_loopback_only_and_have_no_udp_socket(spawn, tmp_path, ports):
    """Default network options as a user types them (port 7447), and explicit loopback ports:
    the test fails if zenoh's defaults (listener on [::], multicast scouting on UDP) come back."""
    rig = f"sockets-{ports}"
    run = ["--rig", rig, "--duration", "60"]  # much longer than the test: killed at the end
    if ports == "defaults":
        if not port_is_free(DEFAULT_PORT):
            pytest.skip(f"port {DEFAULT_PORT} (the default) is in use on 127.0.0.1 by another program")
        port, plant_net, peer_net = DEFAULT_PORT, [], []
    else:
        port = free_port()
        plant_net, peer_net = ["--listen", endpoint(port)], ["--connect", endpoint(port)]
    plant = spawn("plant", ["plant", *run, *plant_net, "--out", str(tmp_path / "p"), "--quiet",
                            "--peer-timeout", str(TIMEOUT)])
    ctrl = spawn("controller", ["controller", *run, *peer_net, "--peer-timeout", str(TIMEOUT)])
    monitor = spawn("monitor", ["monitor", "--rig", rig, *peer_net, "--json", "--rate", "0",
                                "--wait", str(TIMEOUT)])
    json.loads(wait_for_stdout_line(monitor, TIMEOUT))  # the run is going and the monitor is connected
    plant_socks = check_loopback_only(plant.pid, "plant", [port])
    ctrl_socks = check_loopback_only(ctrl.pid, "controller", [])
    mon_socks = check_loopback_only(monitor.pid, "monitor", [])
    assert sum(s.established for s in plant_socks) >= 2, plant_socks  # the controller's and the monitor's links
    for socks, name in ((ctrl_socks, "controller"), (mon_socks, "monitor")):
        assert any(s.established and s.remote == ("127.0.0.1", port) for s in socks), (name, socks)
    assert plant.proc.poll() is None and ctrl.proc.poll() is None, plant.stderr + ctrl.stderr


# ---------------------------------------------------------------------- certificates
def openssl(cwd: Path, *args: str) -> None:
    r = subprocess.run([OPENSSL, *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise AssertionError(f"openssl {' '.join(args)} failed ({r.returncode}): {r.stderr}")


def make_ca(d: Path, name: str) -> None:
    openssl(d, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
            "-keyout", f"{name}.key", "-out", f"{name}.pem", "-days", "2", "-subj", f"/CN={name}",
            "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")


def make_cert(d: Path, ca: str, file: str, cn: str) -> None:
    """``file``.pem/.key with common name ``cn``, signed by ``ca``; valid for 127.0.0.1 / localhost."""
    (d / f"{file}.ext").write_text("basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                                   "extendedKeyUsage=serverAuth,clientAuth\n"
                                   "subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    openssl(d, "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
            f"{file}.key", "-out", f"{file}.csr", "-subj", f"/CN={cn}")
    openssl(d, "x509", "-req", "-in", f"{file}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
            "-out", f"{file}.pem", "-days", "2", "-extfile", f"{file}.ext")


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    """CA + plant, controller, monitor, intruder (same CA); ``forged`` (CN controller) of ``rogue-ca``."""
    if OPENSSL is None:
        pytest.skip("needs the openssl command line tool to make test certificates")
    d = tmp_path_factory.mktemp("pki")
    make_ca(d, "ca")
    for name in ("plant", "controller", "monitor", "intruder"):
        make_cert(d, "ca", name, name)
    make_ca(d, "rogue-ca")
    make_cert(d, "rogue-ca", "forged", "controller")
    return d


def profile_file(pki: Path, out: Path, role: str, who: str, rig: str, port: int, **kwargs) -> Path:
    ep = f"tls/127.0.0.1:{port}"
    places = {"listen": [ep]} if role == "plant" else {"connect": [ep]}
    cfg = security.profile(role, pki / "ca.pem", pki / f"{who}.pem", pki / f"{who}.key", rig=rig, **places, **kwargs)
    return security.write_profile(out / f"{who}-{role}.json5", cfg)


def tls_of(path: Path) -> dict:
    cfg = zenoh_config(NetworkOptions(config_file=path))
    return json.loads(cfg.get_json("transport/link/tls"))


def test_tls_profile_command_writes_configs_zenoh_config_accepts(pki, tmp_path, capsys):
    out = tmp_path / "plant.json5"
    assert cli_main(["tls-profile", "--role", "plant", "--ca", str(pki / "ca.pem"), "--cert", str(pki / "plant.pem"),
                     "--key", str(pki / "plant.key"), "--listen", "tls/0.0.0.0:7447", "--rig", "r1",
                     "--controller-cn", "ctl-a", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    cfg = zenoh_config(NetworkOptions(config_file=out))
    get = lambda k: json.loads(cfg.get_json(k))  # noqa: E731
    assert get("mode") == "peer" and get("listen/endpoints") == ["tls/0.0.0.0:7447"]
    assert get("scouting/multicast/enabled") is False and get("scouting/gossip/enabled") is False
    assert get("transport/link/protocols") == ["tls"]
    tls = get("transport/link/tls")
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["root_ca_certificate"] == str((pki / "ca.pem").resolve())
    acl = get("access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["command"]["key_exprs"][0] == "fingergait/r1/controller/command"
    assert all(r["permission"] == "allow" for r in rules.values())
    by_policy = {p["id"]: p for p in acl["policies"]}
    assert "command" in by_policy["controller"]["rules"] and "command" not in by_policy["readers"]["rules"]
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["controller"]["cert_common_names"] == ["ctl-a"]
    assert subjects["readers"].get("cert_common_names") is None  # every certificate of the CA reads
    restricted = security.plant_acl("r1", ["ctl-a"], reader_cns=["mon"])
    assert {s["id"]: s for s in restricted["subjects"]}["readers"]["cert_common_names"] == ["ctl-a", "mon"]

    ctrl = security.profile("controller", pki / "ca.pem", pki / "controller.pem", pki / "controller.key")
    assert ctrl["connect"]["endpoints"] == [f"tls/127.0.0.1:{DEFAULT_PORT}"] and ctrl["listen"]["endpoints"] == []
    assert ctrl["access_control"]["subjects"] == [{"id": "peers", "cert_common_names": ["plant"]}]
    assert ctrl["access_control"]["rules"][0]["messages"] == list(security.ALL_MESSAGES)

    bad = ["tls-profile", "--role", "controller", "--ca", str(pki / "ca.pem"), "--cert", str(pki / "controller.pem"),
           "--key", str(pki / "controller.key")]
    assert cli_main([*bad, "--connect", "tcp/10.0.0.2:7447", "--out", str(tmp_path / "c.json5")]) == 2
    assert "tls/HOST:PORT endpoints only" in capsys.readouterr().err
    with pytest.raises(security.ProfileError, match="not a PEM file"):
        security.profile("controller", pki / "ca.pem", pki / "controller.pem", pki / "controller.ext")
    with pytest.raises(security.ProfileError, match="not found"):
        security.profile("monitor", pki / "missing.pem", pki / "monitor.pem", pki / "monitor.key")
    with pytest.raises(security.ProfileError, match="role"):
        security.profile("router", pki / "ca.pem", pki / "monitor.pem", pki / "monitor.key")
    with pytest.raises(security.ProfileError, match=".json5"):
        security.write_profile(tmp_path / "x.toml", ctrl)


# ---------------------------------------------------------------------- end to end
RIG = "tls-t"
RUN = ["--duration", "1.0", "--solver", "piqp"]  # grasp ≈ 0.24 s: approach, hold and lift; PIQP: reproducible
#: What the intruder asks for: a valid command, other torques than the controller's.
INTRUDER_TAU = np.full(12, 0.05)


def intruder_command(obs_payload: bytes) -> bytes:
    """A well-formed command answering ``obs_payload`` (right rig, tick, epoch, time)."""
    h = codec.decode(obs_payload, RIG, codec.Kind.OBSERVATION).header
    return codec.encode_command(TorqueCommand(h.tick, INTRUDER_TAU), Diagnostics().to_vector(), RIG,
                                sim_time=h.sim_time, epoch=h.epoch)


def test_lockstep_over_mutual_tls_equals_a_clean_run_while_an_intruder_sends_commands(spawn, pki, tmp_path):
    port = free_port()
    out = tmp_path / "run"
    cfg = {who: profile_file(pki, tmp_path, role, who, RIG, port)
           for role, who in (("plant", "plant"), ("controller", "controller"), ("monitor", "monitor"),
                             ("controller", "intruder"))}
    plant = spawn("plant", ["plant", "--rig", RIG, "--mode", "lockstep", *RUN, "--zenoh-config", str(cfg["plant"]),
                            "--out", str(out), "--quiet", "--peer-timeout", str(TIMEOUT)])
    monitor = spawn("monitor", ["monitor", "--rig", RIG, "--zenoh-config", str(cfg["monitor"]), "--json",
                                "--rate", "0", "--wait", str(TIMEOUT)])
    # the intruder: certificate of the same CA, common name "intruder", named like the controller
    intruder = Node(RIG, "controller", NetworkOptions(config_file=cfg["intruder"]))
    sent = 0
    try:
        intruder.presence("plant").wait(TIMEOUT, "the intruder (same CA) should reach the plant")
        observations = intruder.subscribe(intruder.keys.observation, capacity=256)
        pub = intruder.publisher(intruder.keys.command, lockstep=True)
        intruder.announce()
        wait_matching(pub, TIMEOUT)  # the plant's command subscriber is visible: the intruder's puts go out
        ctrl = spawn("controller", ["controller", "--rig", RIG, "--mode", "lockstep", *RUN, "--zenoh-config",
                                    str(cfg["controller"]), "--peer-timeout", str(TIMEOUT)])
        deadline = time.monotonic() + TIMEOUT
        while plant.proc.poll() is None:  # answer every observation the intruder sees, as fast as it can
            assert time.monotonic() < deadline, "the plant did not finish in time"
            item = observations.get(0.1)
            if item is not None:
                pub.put(intruder_command(item.payload))
                sent += 1
                if sent == 100:  # mid-run: ask the plant to restart the run (only the controller may)
                    with pytest.raises(ReceiveTimeout):
                        intruder.query(intruder.keys.plant_reset, timeout=0.5)
        assert plant.wait(TIMEOUT) == 0, plant.stderr
        assert ctrl.wait(TIMEOUT) == 0, ctrl.stderr
    finally:
        intruder.close(2.0)
    os.kill(monitor.pid, signal.SIGTERM)
    assert monitor.wait(TIMEOUT) == 0, monitor.stderr

    n = 500
    assert sent >= n // 2, f"the intruder answered only {sent} observations"
    summary = json.loads((out / "summary.json").read_text())
    t = summary["transport"]
    assert summary["completed"] is True and t["commands"] >= n
    assert t["rejected"]["total"] == 0, t["rejected"]
    assert t["stale"] <= t["resends"], t  # the only stale commands are answers to re-sent observations
    assert t["epoch"] == 0 and t["controller_joins"] == 1, t  # no reset; only the controller's token counted
    # the monitor role subscribes to the plant's telemetry over mutual TLS
    seen = [json.loads(line) for line in monitor.stdout_lines]
    assert len(seen) >= 10 and {v["rig"] for v in seen} == {RIG} and {v["source"] for v in seen} == {"plant"}
    assert max(v["tick"] for v in seen) >= n // 2 and all(v["rejected"] == 0 for v in seen)
    # what the plant applied and recorded is the clean in-process run: no intruder command was applied
    series = dict(np.load(out / "timeseries.npz"))
    assert_equals_in_process(summary, series, RUN)
    assert len(series["t"]) == n


def test_sessions_without_a_valid_client_certificate_cannot_connect_nor_pose_as_the_controller(spawn, pki,
                                                                                               tmp_path):
    port = free_port()
    plant_cfg = profile_file(pki, tmp_path, "plant", "plant", RIG, port)
    plant = spawn("plant", ["plant", "--rig", RIG, "--duration", "1", "--zenoh-config", str(plant_cfg), "--out",
                            str(tmp_path / "p"), "--peer-timeout", "15"])
    nocert = json.loads(profile_file(pki, tmp_path, "controller", "controller", RIG, port).read_text())
    tls = nocert["transport"]["link"]["tls"]
    for key in ("connect_certificate", "connect_private_key", "listen_certificate", "listen_private_key"):
        del tls[key]
    tls["enable_mtls"] = False
    (tmp_path / "nocert.json5").write_text(json.dumps(nocert))
    nodes = []

    def node(process: str, options: NetworkOptions) -> Node:
        nodes.append(Node(RIG, process, options))
        return nodes[-1]

    try:
        reader = node(f"monitor-{os.getpid()}", NetworkOptions(config_file=profile_file(
            pki, tmp_path, "monitor", "monitor", RIG, port)))
        reader.presence("plant").wait(TIMEOUT, "the plant with its TLS profile did not come up")
        opened = time.monotonic()
        strangers = {
            "no client certificate": node("controller", NetworkOptions(config_file=tmp_path / "nocert.json5")),
            "certificate (CN controller) of another CA": node("controller", NetworkOptions(
                config_file=profile_file(pki, tmp_path, "controller", "forged", RIG, port))),
            "plain TCP": node("controller", NetworkOptions(connect=(endpoint(port),))),
        }
        presences = {name: n.presence("plant") for name, n in strangers.items()}
        # the intruder (same CA) connects, claims the controller's token, serves its config and commands
        intruder = node("controller", NetworkOptions(config_file=profile_file(pki, tmp_path, "controller",
                                                                              "intruder", RIG, port)))
        intruder.presence("plant").wait(TIMEOUT, "the intruder (same CA) should reach the plant")
        config_queries = intruder.serve(intruder.keys.controller_config)
        pub = intruder.publisher(intruder.keys.command, lockstep=True)
        intruder.announce()
        wait_matching(pub, TIMEOUT)
        for k in range(20):
            pub.put(codec.encode_command(TorqueCommand(k, INTRUDER_TAU), Diagnostics().to_vector(), RIG,
                                         sim_time=0.002 * k))
        info = codec.decode(reader.query(reader.keys.plant_info, timeout=10.0), RIG, codec.Kind.INFO).info
        assert info["controller_present"] is False, info  # the intruder's alive/controller token was dropped
        for name, seen in presences.items():
            assert not seen.alive.wait(max(0.0, opened + 3.0 - time.monotonic())), f"{name}: reached the plant"
            assert list(strangers[name].session.info.peers_zid()) == [], f"{name}: has a zenoh session"
        check_loopback_only(plant.pid, "plant (TLS profile)", [port])
        assert plant.wait(TIMEOUT) == 1, plant.stderr  # no controller ever showed up
        assert "no controller (liveliness token fingergait/tls-t/alive/controller) within 15 s" in plant.stderr
        assert config_queries.get(0) is None  # the plant never asked the intruder for its settings
        assert not (tmp_path / "p" / "summary.json").exists()
    finally:
        for n in nodes:
            n.close(2.0)


def test_reader_common_names_restrict_who_reads_the_rig(pki, tmp_path):
    """``--reader-cn monitor``: the intruder (same CA) opens a session but sees nothing of the rig."""
    port = free_port()
    plant = Node(RIG, "plant", NetworkOptions(config_file=profile_file(pki, tmp_path, "plant", "plant", RIG, port,
                                                                       reader_cns=["monitor"])))
    nodes = [plant]
    try:
        telemetry = plant.publisher(plant.keys.plant_telemetry, telemetry=True)
        plant.announce()
        monitor = Node(RIG, "monitor-1", NetworkOptions(config_file=profile_file(pki, tmp_path, "monitor", "monitor",
                                                                                   RIG, port)))
        nodes.append(monitor)
        intruder = Node(RIG, "monitor-2", NetworkOptions(config_file=profile_file(pki, tmp_path, "monitor",
                                                                                    "intruder", RIG, port)))
        nodes.append(intruder)
        opened = time.monotonic()
        inboxes = {"monitor": monitor.subscribe(monitor.keys.telemetry),
                   "intruder": intruder.subscribe(f"fingergait/{RIG}/**")}
        intruder_sees_plant = intruder.presence("plant")
        monitor.presence("plant").wait(TIMEOUT)
        wait_matching(telemetry, TIMEOUT)
        telemetry.put(b"telemetry")
        assert inboxes["monitor"].recv(TIMEOUT, "telemetry").payload == b"telemetry"
        assert not intruder_sees_plant.alive.wait(max(0.0, opened + 3.0 - time.monotonic()))
        assert list(intruder.session.info.peers_zid()) != []  # mutual TLS passed: the ACL keeps it blind
        assert inboxes["intruder"].get(0) is None
    finally:
        for n in nodes[::-1]:
            n.close(2.0)
