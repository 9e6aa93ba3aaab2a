"""The secure profile against an attacker: real TLS sessions on 127.0.0.1, real processes.

A CA and the certificates of a slave, two masters, an operator and a monitor are made by
``flexbridge certs`` in a temporary folder; a slave runs with ``[security]`` on and that
roster. Each attack of the threat list is tried with a plain Zenoh session, as an
attacker would, and must end with zero motion, an unchanged state, and (where the slave
hears it at all) a named counter.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from flexbridge.common.client import NoReplyError, request_info, request_state
from flexbridge.common.config import ZenohSettings
from flexbridge.common.errors import SessionError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import (
    AuditEntry,
    Diagnostics,
    MeasuredJs,
    OperatingState,
    ServoJv,
)
from flexbridge.common.security import Profile, SecuritySettings
from flexbridge.common.session import command_qos, open_session
from flexbridge.common.states import Command
from flexbridge.demos.children import free_port
from flexbridge.slave.sim.remote import RemoteBench
from tests.bridges.foxglove_ws import FoxgloveClient
from tests.processes import AS_DEPLOYED, Proc, flexbridge, master_command, wait_for

KEYS = Keys()


def _certs(folder: Path, *identities: tuple[str, str]) -> None:
    def run(*args: str) -> None:
        done = subprocess.run(
            [sys.executable, "-m", "flexbridge.tools", "certs", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr

    run("init", "--dir", str(folder))
    for role, ident in identities:
        run("issue", "--dir", str(folder), role, ident)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Certificates of the roster, and a stranger's made by another CA."""
    root = tmp_path_factory.mktemp("pki")
    good = root / "good"
    _certs(
        good,
        ("slave", "lap1"),
        ("master", "m1"),
        ("master", "m2"),
        ("master", "intruder"),
        ("operator", "or1"),
        ("monitor", "nurse"),
        ("router", "router"),
    )
    other = root / "other"
    _certs(other, ("master", "m1"))
    # the stranger trusts the real CA (it can verify the slave) but its own certificate
    # comes from another CA: only the slave's check of client certificates can stop it
    rogue = root / "rogue"
    rogue.mkdir()
    shutil.copy(good / "ca.pem", rogue / "ca.pem")
    for suffix in (".pem", ".key"):
        shutil.copy(other / f"master.m1{suffix}", rogue / f"master.m1{suffix}")
    return root


@pytest.fixture
def secure_slave(
    procs: Callable[[list[str]], Proc], pki: Path, tmp_path: Path
) -> Iterator[tuple[str, RemoteBench]]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = tmp_path / "slave.toml"
    config.write_text(
        f"""
[zenoh]
listen = ["{endpoint}"]

[security]
enabled = true
certs_dir = "{pki / "good"}"

[security.roster]
masters = ["m1", "m2"]
operators = ["or1"]
monitors = ["nurse"]
"""
    )
    sock = str(tmp_path / "bench.sock")
    # as deployed: real-time, so that a busy machine (the suite beside the LeRobot judge and
    # CPU hogs) does not stall its loop into a loop_overrun the attacks did not cause
    slave = procs(flexbridge("slave", "--config", str(config), "--sim-socket", sock, *AS_DEPLOYED))
    slave.expect("INIT -> IDLE")
    bench = RemoteBench(sock)
    yield endpoint, bench
    bench.close()


def _session(endpoint: str, certs: Path | None, identity: str) -> Any:
    profile = Profile(
        SecuritySettings(enabled=certs is not None, certs_dir=str(certs or "")), identity
    )
    return open_session(ZenohSettings(connect=(endpoint,), lease_ms=1000), "console", profile)


def _counts(bench: RemoteBench) -> dict[str, int]:
    return {k: v["counts"] for k, v in bench.snapshot()["motors"].items()}


def _speeds(bench: RemoteBench) -> list[int]:
    return [s for b in bench.snapshot()["boards"].values() for s in b["speed"]]


class Reader:
    """The states and diagnostics a session hears."""

    def __init__(self, session: Any) -> None:
        self.states: list[OperatingState] = []
        self.diagnostics: list[Diagnostics] = []
        self.subs = [
            session.declare_subscriber(
                KEYS.operating_state,
                lambda s: self.states.append(OperatingState.decode(s.payload.to_bytes())),
            ),
            session.declare_subscriber(
                KEYS.diagnostics,
                lambda s: self.diagnostics.append(Diagnostics.decode(s.payload.to_bytes())),
            ),
        ]

    def counter(self, name: str) -> int:
        wait_for(lambda: self.diagnostics, 5, "diagnostics")
        return self.diagnostics[-1].counters[name]


def _audit(session: Any) -> list[AuditEntry]:
    """The audit entries ``session`` hears from now on (appended as they arrive)."""
    heard: list[AuditEntry] = []
    session.declare_subscriber(
        KEYS.audit, lambda x: heard.append(AuditEntry.decode(x.payload.to_bytes()))
    )
    return heard


def _stream(session: Any, master: str, key_id: str, n: int, velocity: tuple[float, ...]) -> None:
    pub = session.declare_publisher(KEYS.servo_jv(key_id), **command_qos())
    for seq in range(1, n + 1):
        msg = ServoJv(
            seq=seq, stamp_mono=time.monotonic(), master=master, velocity=velocity, deadman=True
        )
        pub.put(msg.encode())
        time.sleep(0.005)


def _no_answer(session: Any, command: Command, sender: str) -> bool:
    try:
        request_state(session, KEYS, command, sender, timeout_s=1.0)
    except NoReplyError:
        return True
    return False


OPEN = (0.0, 0.0, 0.001, 0.0)


def test_the_rostered_master_commands_over_mutual_tls(
    procs: Callable[[list[str]], Proc], secure_slave: tuple[str, RemoteBench], pki: Path
) -> None:
    endpoint, bench = secure_slave
    master = procs(master_command(endpoint, *OPEN, extra=("--certs", str(pki / "good"))))
    master.expect("ENABLED")
    wait_for(lambda: bench.snapshot()["motors"]["gripper"]["travel"] > 0.1, 5, "the jaws open")
    with _session(endpoint, pki / "good", "monitor.nurse") as s:
        info = request_info(s, KEYS)  # a monitor may read info
        assert info.config["security"]["enabled"] is True
        reader = Reader(s)
        wait_for(lambda: reader.states, 5, "a monitor hears the state")
        assert reader.states[-1].owner == "m1"


@pytest.mark.parametrize("how", ["plain tcp", "tls without a certificate", "another CA"])
def test_strangers_are_refused_at_the_link(
    secure_slave: tuple[str, RemoteBench], pki: Path, tmp_path: Path, how: str
) -> None:
    endpoint, bench = secure_slave
    before = _counts(bench)
    port = endpoint.rsplit(":", 1)[1]
    if how == "plain tcp":
        settings = ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",), lease_ms=1000)
        profile = None
    elif how == "tls without a certificate":
        own = tmp_path / "z.json5"
        own.write_text(
            '{ transport: { link: { tls: { root_ca_certificate: "'
            + str(pki / "good" / "ca.pem")
            + '" } } } }'
        )
        settings = ZenohSettings(connect=(endpoint,), config_file=str(own), lease_ms=1000)
        profile = None
    else:
        settings = ZenohSettings(connect=(endpoint,), lease_ms=1000)
        profile = Profile(SecuritySettings(enabled=True, certs_dir=str(pki / "rogue")), "master.m1")
    try:
        with open_session(settings, "console", profile) as s:
            token = s.liveliness().declare_token(KEYS.alive_master("m1"))
            _stream(s, "m1", "m1", 60, (0.0, 0.0, 0.0, 0.0))
            assert _no_answer(s, Command.ENABLE, "m1")
            with pytest.raises(NoReplyError):
                request_info(s, KEYS, timeout_s=1.0)
            assert not [r for r in s.liveliness().get(KEYS.alive_slaves, timeout=1) if r.ok]
            _stream(s, "m1", "m1", 40, OPEN)
            token.undeclare()  # type: ignore[no-untyped-call]
    except SessionError:
        pass  # refused before a session even opened: refused all the same
    assert _counts(bench) == before
    assert _speeds(bench) == [0] * 6


def test_a_monitor_certificate_cannot_move_enable_reset_or_pose_as_a_master(
    secure_slave: tuple[str, RemoteBench], pki: Path
) -> None:
    endpoint, bench = secure_slave
    before = _counts(bench)
    with _session(endpoint, pki / "good", "monitor.nurse") as s:
        reader = Reader(s)
        token = s.liveliness().declare_token(KEYS.alive_master("m1"))  # denied at the slave
        _stream(s, "m1", "m1", 60, (0.0, 0.0, 0.0, 0.0))
        for command, sender in [
            (Command.ENABLE, "m1"),
            (Command.ENABLE, "nurse"),
            (Command.RESET, "nurse"),
            (Command.ESTOP, "nurse"),
        ]:
            assert _no_answer(s, command, sender), (command, sender)
        _stream(s, "m1", "m1", 40, OPEN)
        # a fake state on the slave's key reaches no one through the slave
        s.put(KEYS.operating_state, b"fake")
        time.sleep(0.3)
        assert reader.states and all(st.fsm_state == "IDLE" for st in reader.states)
        assert reader.counter("rejected_malformed") == 0  # nothing of it even arrived
        assert reader.counter("rejected_no_token") == 0
        token.undeclare()
    assert _counts(bench) == before
    assert _speeds(bench) == [0] * 6


def test_master_a_cannot_command_as_master_b(
    secure_slave: tuple[str, RemoteBench], pki: Path
) -> None:
    endpoint, bench = secure_slave
    before = _counts(bench)
    with _session(endpoint, pki / "good", "master.m1") as s:
        reader = Reader(s)
        # on m2's keys: the rules drop it at the slave's door
        token = s.liveliness().declare_token(KEYS.alive_master("m2"))
        _stream(s, "m2", "m2", 60, (0.0, 0.0, 0.0, 0.0))
        assert _no_answer(s, Command.ENABLE, "m2")
        # on its own key, claiming m2 in the payload: heard, refused by identity, counted
        _stream(s, "m2", "m1", 20, OPEN)
        wait_for(lambda: reader.counter("rejected_identity") >= 20, 5, "rejected_identity")
        # and an operator's command from a master's certificate
        assert _no_answer(s, Command.RESET, "or1")
        token.undeclare()
        assert all(st.fsm_state == "IDLE" for st in reader.states)
    assert _counts(bench) == before
    assert _speeds(bench) == [0] * 6


def test_the_operator_resets_and_estops_but_cannot_enable(
    procs: Callable[[list[str]], Proc], secure_slave: tuple[str, RemoteBench], pki: Path
) -> None:
    endpoint, bench = secure_slave
    master = procs(master_command(endpoint, 0, 0, 0, 0, extra=("--certs", str(pki / "good"))))
    master.expect("ENABLED")
    with _session(endpoint, pki / "good", "operator.or1") as s:
        assert _no_answer(s, Command.ENABLE, "or1")
        assert _no_answer(s, Command.DISABLE, "m1")  # the master's key: not the operator's
        reply = request_state(s, KEYS, Command.ESTOP, "or1")
        assert reply.accepted and reply.fsm_state == "FAULT"
        master.kill()
        time.sleep(0.3)
        reply = request_state(s, KEYS, Command.RESET, "or1")
        assert reply.accepted and reply.fsm_state == "IDLE"
    assert _speeds(bench) == [0] * 6


def test_the_ctl_command_carries_the_identity_and_the_audit_names_its_certificate(
    secure_slave: tuple[str, RemoteBench], pki: Path
) -> None:
    endpoint, _ = secure_slave
    with _session(endpoint, pki / "good", "monitor.nurse") as s:
        audit = _audit(s)
        time.sleep(0.3)
        ctl = subprocess.run(
            [
                *flexbridge("ctl", "estop", "--connect", endpoint),
                *("--certs", str(pki / "good"), "--identity", "operator.or1"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert ctl.returncode == 0, ctl.stdout + ctl.stderr
        assert "estop: accepted" in ctl.stdout
        wait_for(lambda: audit, 5, "the audit entry")
        entry = audit[-1]
        assert (entry.command, entry.sender, entry.accepted) == ("estop", "or1", True)
        assert entry.identity == "operator.or1"
        assert entry.fsm_state == "FAULT"


@pytest.mark.process
def test_console_commands_need_an_identity_with_certificates(pki: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", "ctl", "status", "--certs", str(pki / "good")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "--certs needs --identity NAME" in done.stderr


@pytest.mark.process
def test_a_slave_beyond_loopback_without_tls_refuses_to_start(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", "slave", "--listen", "tcp/0.0.0.0:7447"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "without TLS" in done.stderr and "flexbridge certs" in done.stderr
    assert "--insecure" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_a_twin_slave_with_the_slave_certificate_is_refused_under_the_profile(
    secure_slave: tuple[str, RemoteBench], pki: Path, tmp_path: Path
) -> None:
    endpoint, _bench = secure_slave
    config = tmp_path / "twin.toml"
    config.write_text(
        f"""
[zenoh]
connect = ["{endpoint}"]
listen = ["tls/127.0.0.1:{free_port()}"]

[security]
enabled = true
certs_dir = "{pki / "good"}"

[security.roster]
masters = ["m1"]
"""
    )
    twin = subprocess.run(
        flexbridge("slave", "--config", str(config)), capture_output=True, text=True, timeout=60
    )
    assert twin.returncode == 2, twin.stdout + twin.stderr
    assert "instrument 'lap1' already has a live slave" in twin.stderr


def test_the_telemetry_process_publishes_under_the_profile_through_a_router(
    procs: Callable[[list[str]], Proc], pki: Path, tmp_path: Path
) -> None:
    """``--publisher process``: its own session presents the slave's certificate, and the
    router's rules let a rostered monitor hear it (not the loop's fallback)."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = tmp_path / "slave.toml"
    config.write_text(
        f"""
[zenoh]
mode = "client"
connect = ["{endpoint}"]
listen = []

[security]
enabled = true
certs_dir = "{pki / "good"}"

[security.roster]
masters = ["m1"]
monitors = ["nurse"]
routers = ["router"]
"""
    )
    router = procs(
        flexbridge("router", "--config", str(config), "--listen", endpoint,
                   "--certs", str(pki / "good"), *AS_DEPLOYED)
    )  # fmt: skip
    router.expect("listening on")
    slave = procs(
        flexbridge("slave", "--config", str(config), "--publisher", "process", *AS_DEPLOYED)
    )
    slave.expect("telemetry: process")
    slave.expect("INIT -> IDLE")
    heard: list[float] = []
    with _session(endpoint, pki / "good", "monitor.nurse") as monitor:
        monitor.declare_subscriber(
            KEYS.measured_js,
            lambda s: heard.append(MeasuredJs.decode(bytes(s.payload.to_bytes())).stamp_mono),
        )
        wait_for(lambda: len(heard) >= 20, 15, "measured_js from the telemetry process")
    slave.kill(signal.SIGTERM)
    assert slave.p.wait(timeout=20) == 0
    assert "the telemetry process exited" not in slave.output()


def test_a_policy_drives_only_as_a_rostered_master_over_mutual_tls(
    secure_slave: tuple[str, RemoteBench], pki: Path
) -> None:
    from flexbridge.learning.policy import (
        DriveLink,
        DriveSettings,
        Observer,
        PolicyLinkError,
        Where,
    )

    endpoint, bench = secure_slave
    where = Where((endpoint,), certs=str(pki / "good"), identity="monitor.nurse")
    observer = Observer(where, camera=False)
    observer.open(wait_s=10)  # a monitor's certificate sees the state
    try:
        link = DriveLink(where, DriveSettings(master_id="m2", certs=str(pki / "good")))
        link.start()  # master.m2's certificate, rostered: enable accepted
        try:
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                link.send(OPEN)
                time.sleep(1 / 30)
            assert bench.snapshot()["motors"]["gripper"]["travel"] > 0.05
            state = observer.state()
            assert state is not None and state.owner == "m2"
        finally:
            link.stop()
        time.sleep(0.5)  # the motors coast to rest
        before = _counts(bench)
        # a certificate from the right CA, but not in the roster: it may not even enable
        stranger = DriveLink(
            where, DriveSettings(master_id="intruder", certs=str(pki / "good"), enable_timeout_s=2)
        )
        with pytest.raises(PolicyLinkError, match="not in its roster"):
            stranger.start()
        assert _counts(bench) == before and not any(_speeds(bench))
    finally:
        observer.close()


def test_ros2_commands_only_as_a_rostered_master_over_mutual_tls(
    secure_slave: tuple[str, RemoteBench], pki: Path, procs: Callable[[list[str]], Proc]
) -> None:
    from tests.bridges.crtk_client import CrtkClient

    endpoint, bench = secure_slave
    here = f"tcp/127.0.0.1:{free_port()}"  # where zenoh-bridge-ros2dds listens, on loopback
    with open_session(ZenohSettings(listen=(here,), lease_ms=1000)) as ros_side:
        client = CrtkClient(ros_side)

        def inbound(master: str) -> Proc:
            proc = procs(
                flexbridge(
                    "ros2", "--inbound", "--id", master, "--replay-window-ms", "300",
                    "--certs", str(pki / "good"), "--connect", endpoint, "--ros-connect", here,
                )
            )  # fmt: skip
            proc.expect("ros2: inbound and republishing")
            time.sleep(0.4)
            return proc

        def stream(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                client.servo_jv([0.0, 0.0, 0.001, 0.0])
                time.sleep(0.01)

        # a certificate from the right CA, not in the roster: no enable, no motion
        stranger = inbound("intruder")
        assert not client.enable(2.0)
        stream(0.5)
        assert not any(_speeds(bench)) and bench.snapshot()["motors"]["gripper"]["travel"] == 0
        stranger.kill(2)
        stranger.expect("refused none")
        # the same bridge as a rostered master (master.m2): enabled, it moves
        rostered = inbound("m2")
        assert client.enable(5.0)
        assert client.state is not None and client.state.state == "ENABLED"
        stream(0.5)
        assert bench.snapshot()["motors"]["gripper"]["travel"] > 0.05
        assert client.disable(5.0)
        rostered.kill(2)
        rostered.expect("flexbridge/lap1: accepted")


def _foxglove(
    procs: Callable[[list[str]], Proc], endpoint: str, certs: Path, identity: str
) -> tuple[Proc, int, str]:
    port = free_port()
    proc = procs(
        [
            *flexbridge("foxglove", "--listen", f"127.0.0.1:{port}", "--connect", endpoint),
            *("--estop-service", "--certs", str(certs), "--identity", identity),
        ]
    )
    decided = proc.expect("foxglove: estop service", timeout=30)
    return proc, port, decided


def test_foxglove_offers_no_estop_to_an_identity_the_rules_do_not_grant_it(
    procs: Callable[[list[str]], Proc], secure_slave: tuple[str, RemoteBench], pki: Path
) -> None:
    endpoint, _ = secure_slave
    _, port, decided = _foxglove(procs, endpoint, pki / "good", "monitor.nurse")
    assert "not offered: the slave's access rules do not grant monitor.nurse estop" in decided
    with FoxgloveClient(f"ws://127.0.0.1:{port}") as fox:
        assert fox.pump(lambda: "/flexbridge/lap1/state" in fox.channels, 15)
        fox.pump(lambda: False, 1.0)  # anything advertised would be here by now
        assert fox.services == {}
        state = fox.get_parameters(["/flexbridge/lap1/estop_service"])
        assert state["/flexbridge/lap1/estop_service"].startswith("not offered")


def test_foxglove_estops_as_a_granted_operator_and_the_audit_names_it(
    procs: Callable[[list[str]], Proc], secure_slave: tuple[str, RemoteBench], pki: Path
) -> None:
    endpoint, bench = secure_slave
    with _session(endpoint, pki / "good", "monitor.nurse") as s:
        audit = _audit(s)
        server, port, decided = _foxglove(procs, endpoint, pki / "good", "operator.or1")
        assert "offered: /flexbridge/lap1/estop, as operator.or1" in decided
        with FoxgloveClient(f"ws://127.0.0.1:{port}") as fox:
            assert fox.pump(lambda: "/flexbridge/lap1/estop" in fox.services, 15)
            assert list(fox.services) == ["/flexbridge/lap1/estop"]  # estop, never enable
            assert fox.pump(lambda: "/flexbridge/lap1/state" in fox.channels, 15)
            fox.subscribe(["/flexbridge/lap1/state"])
            assert fox.pump(lambda: bool(fox.data.get("/flexbridge/lap1/state")), 15)
            assert fox.data["/flexbridge/lap1/state"][-1]["fsm_state"] == "IDLE"
            refused = fox.call_service("/flexbridge/lap1/estop", ["not", "an", "object"])
            assert "a JSON object" in refused["failure"]
            reply = fox.call_service("/flexbridge/lap1/estop", {})
            assert (reply["command"], reply["accepted"], reply["fsm_state"]) == (
                "estop",
                True,
                "FAULT",
            )
            assert fox.pump(
                lambda: any(
                    m["fsm_state"] == "FAULT" and m["fault"] == "estop"
                    for m in fox.data["/flexbridge/lap1/state"]
                ),
                15,
            )
        wait_for(lambda: [a for a in audit if a.command == "estop"], 10, "the audit entry")
    entry = next(a for a in audit if a.command == "estop")
    assert (entry.sender, entry.identity, entry.accepted) == ("or1", "operator.or1", True)
    assert entry.fsm_state == "FAULT"
    assert len([a for a in audit if a.command == "estop"]) == 1  # the refused call sent none
    server.expect("estop for lap1 from Foxglove client")
    assert all(speed == 0 for speed in _speeds(bench))  # the motors are stopped
