"""Real Zenoh sessions on 127.0.0.1: config building, QoS, latest-only, and the router."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flexbridge.common.args import add_zenoh_arguments, settings_from_args
from flexbridge.common.config import ZenohSettings
from flexbridge.common.errors import ConfigError, SessionError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import MeasuredJs, ServoJv
from flexbridge.common.security import Profile, SecuritySettings
from flexbridge.common.session import (
    build_config,
    command_qos,
    effective_endpoints,
    latest_only,
    open_session,
    port_taken,
    state_qos,
)
from flexbridge.common.states import JOINT_NAMES
from flexbridge.demos.children import free_port
from tests.conftest import connector, has_subscribers, listener
from tests.processes import wait_for

KEYS = Keys("test")


def servo(seq: int) -> ServoJv:
    return ServoJv(
        seq=seq, stamp_mono=float(seq), master="m1", velocity=(0.0, 0.0, 0.0, 0.1), deadman=True
    )


def test_config_turns_multicast_off_and_sets_endpoints(loopback_endpoint: str) -> None:
    conf = build_config(ZenohSettings(mode="client", connect=(loopback_endpoint,), lease_ms=500))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == [loopback_endpoint]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 500


def test_multicast_only_when_asked() -> None:
    conf = build_config(ZenohSettings(multicast_scouting=True))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True


def test_json5_file_is_applied_first_and_its_multicast_choice_kept(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ scouting: { multicast: { enabled: true } }, mode: "client" }')
    conf = build_config(ZenohSettings(mode="peer", config_file=str(path)))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True
    assert json.loads(conf.get_json("mode")) == "peer"  # flags and TOML win over the file


def test_what_the_users_file_sets_is_never_overridden_by_a_default(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text(
        '{ mode: "client", connect: { endpoints: ["tls/10.9.9.9:7447"] },'
        " transport: { link: { tx: { lease: 3000 } } } }"
    )
    for role in ("slave", "master", "console"):
        conf = build_config(ZenohSettings(config_file=str(path)), role)
        assert json.loads(conf.get_json("mode")) == "client"
        assert json.loads(conf.get_json("connect/endpoints")) == ["tls/10.9.9.9:7447"]
        assert json.loads(conf.get_json("transport/link/tx/lease")) == 3000
    # a client (behind a router) opens no listener of its own
    slave = build_config(ZenohSettings(config_file=str(path)), "slave")
    assert json.loads(slave.get_json("listen/endpoints")) == []
    peer = build_config(ZenohSettings(config_file=str(path), mode="peer"), "slave")
    assert json.loads(peer.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_zenoh_config_in_the_environment_is_honoured(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:7999"] } }')
    monkeypatch.setenv("ZENOH_CONFIG", str(path))
    conf = build_config(ZenohSettings(), "master")
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7999"]
    monkeypatch.setenv("ZENOH_CONFIG", str(tmp_path / "gone.json5"))
    with pytest.raises(ConfigError, match="no such file"):
        build_config(ZenohSettings(), "master")


@pytest.mark.parametrize("role", ["master", "console"])
def test_roles_other_than_slave_and_router_open_no_listener_and_gossip_off(role: str) -> None:
    conf = build_config(ZenohSettings(), role)
    assert json.loads(conf.get_json("listen/endpoints")) == []
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_the_slaves_telemetry_process_listens_nowhere(mode: str) -> None:
    """Told only where to connect, in peer mode too: it publishes, so it needs no listener
    (as the slave's role it listened on the slave's own endpoint, 127.0.0.1:7447)."""
    told = ZenohSettings(mode=mode, connect=("tcp/127.0.0.1:7999",))
    assert effective_endpoints(told, "telemetry") == ([], ["tcp/127.0.0.1:7999"])
    assert effective_endpoints(ZenohSettings(), "telemetry") == ([], [])


def test_the_slave_caps_what_it_reassembles_and_has_no_shared_memory() -> None:
    conf = build_config(ZenohSettings(), "slave")
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == 65_536
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("role", ["slave", "router"])
@pytest.mark.parametrize(
    "endpoint", ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/192.168.1.20:7447", "udp/pi.local:1"]
)
def test_a_listener_beyond_loopback_without_tls_is_refused(role: str, endpoint: str) -> None:
    with pytest.raises(ConfigError, match=r"without TLS.*flexbridge certs.*--insecure"):
        build_config(ZenohSettings(listen=(endpoint,)), role)
    insecure = Profile(SecuritySettings(insecure=True))
    build_config(ZenohSettings(listen=(endpoint,)), role, insecure)  # told so: allowed


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:1"])
def test_loopback_listeners_need_no_tls(endpoint: str) -> None:
    build_config(ZenohSettings(listen=(endpoint,)), "slave")


def test_bad_json5_file_and_bad_endpoint_are_config_errors(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text("{ this is not json5 ")
    with pytest.raises(ConfigError, match="not a valid Zenoh JSON5"):
        build_config(ZenohSettings(config_file=str(path)))
    with pytest.raises(ConfigError, match="no such file"):
        build_config(ZenohSettings(config_file=str(tmp_path / "absent.json5")))
    with pytest.raises(ConfigError, match="rejected by Zenoh"):
        build_config(ZenohSettings(listen=("bogus",)))


def test_command_line_flags_override_the_file() -> None:
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    base = ZenohSettings(listen=("tcp/127.0.0.1:1",))
    args = parser.parse_args(
        ["--mode", "client", "-e", "tcp/10.1.1.1:7447", "-e", "tcp/10.1.1.2:7447"]
    )
    s = settings_from_args(args, base)
    assert s.mode == "client"
    assert s.connect == ("tcp/10.1.1.1:7447", "tcp/10.1.1.2:7447")
    assert s.listen == base.listen
    assert settings_from_args(parser.parse_args([]), base) == base
    with pytest.raises(ConfigError, match=r"--connect 10\.0\.0\.1: must be a Zenoh endpoint"):
        settings_from_args(parser.parse_args(["--connect", "10.0.0.1"]), base)


def test_two_peers_pass_a_message(loopback_endpoint: str) -> None:
    with (
        open_session(listener(loopback_endpoint)) as a,
        open_session(connector(loopback_endpoint)) as b,
    ):
        sub = b.declare_subscriber(KEYS.measured_js)
        msg = MeasuredJs(
            stamp_mono=1.0,
            stamp_epoch=1.0,
            name=JOINT_NAMES,
            position=(0.1, 0.2, 0.001, 0.3),
            velocity=(),
            effort=(),
        )
        received: list[MeasuredJs] = []

        pub = a.declare_publisher(KEYS.measured_js, **state_qos())

        def try_once() -> bool:
            pub.put(msg.encode())
            sample = sub.try_recv()
            if sample is not None:
                received.append(MeasuredJs.decode(sample.payload.to_bytes()))
            return bool(received)

        wait_for(try_once, 10.0, "the sample received")
        assert received[0] == msg


def test_command_subscriber_keeps_only_the_latest(loopback_endpoint: str) -> None:
    with (
        open_session(listener(loopback_endpoint)) as a,
        open_session(connector(loopback_endpoint)) as b,
    ):
        sub = b.declare_subscriber(KEYS.servo_jv("m1"), latest_only())
        seen: list[int] = []  # a second subscriber on the same session sees every sample
        probe = b.declare_subscriber(
            KEYS.servo_jv("m1"), lambda s: seen.append(ServoJv.decode(s.payload.to_bytes()).seq)
        )
        pub = a.declare_publisher(KEYS.servo_jv("m1"), **command_qos())
        wait_for(lambda: has_subscribers(pub), 10.0, "the subscriber")
        for seq in range(1, 51):
            pub.put(servo(seq).encode())
        # only once the burst has settled at session b is the ring looked at, however
        # slowly a busy machine delivers it (the command QoS may drop some of a burst:
        # the ring must then hold the newest that arrived)
        wait_for(lambda: bool(seen), 10.0, "the sample")
        settled = -1
        while len(seen) != settled:
            settled = len(seen)
            time.sleep(0.3)
        sample = sub.try_recv()
        assert sample is not None
        assert ServoJv.decode(sample.payload.to_bytes()).seq == max(seen)  # only the newest
        assert sub.try_recv() is None
        assert len(seen) > 1  # and it was a burst that arrived, not one sample
        probe.undeclare()  # type: ignore[no-untyped-call]


def test_session_is_closed_after_the_block(loopback_endpoint: str) -> None:
    with open_session(listener(loopback_endpoint)) as s:
        assert not s.is_closed()
    assert s.is_closed()


def _start_router(endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "flexbridge.tools", "router", "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "RUST_LOG": "error"},
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if "listening on " + endpoint not in line:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"router did not start: {line!r} {err}")
    return proc


@pytest.mark.process
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_router_process_forwards_between_clients_and_stops_cleanly(sig: signal.Signals) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _start_router(endpoint)
    try:
        with (
            open_session(connector(endpoint, "client")) as a,
            open_session(connector(endpoint, "client")) as b,
        ):
            sub = b.declare_subscriber(KEYS.servo_jv("m1"))
            pub = a.declare_publisher(KEYS.servo_jv("m1"), **command_qos())
            wait_for(lambda: has_subscribers(pub), 10.0, "the subscriber")
            pub.put(servo(1).encode())
            sample = sub.recv()
            assert ServoJv.decode(sample.payload.to_bytes()) == servo(1)
        router.send_signal(sig)
        out, err = router.communicate(timeout=20)
        assert router.returncode == 0, err
        assert "router closed" in out
    finally:
        if router.poll() is None:
            router.kill()
            router.wait()


@pytest.mark.process
def test_router_rejects_a_bad_endpoint() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", "router", "--listen", "nonsense"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert "--listen nonsense: must be a Zenoh endpoint" in proc.stderr


@pytest.mark.process
def test_router_reports_a_listen_endpoint_in_use() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "flexbridge.tools",
                "router",
                "--listen",
                f"tcp/127.0.0.1:{port}",
            ],
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert proc.returncode == 1
    assert "cannot listen on" in proc.stderr and "the port is taken" in proc.stderr


def test_open_session_failure_is_a_session_error() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        with (
            pytest.raises(SessionError, match="the port is taken"),
            open_session(listener(endpoint)),
        ):
            pass


def test_console_defaults_apply_only_when_no_endpoint_is_given() -> None:
    from flexbridge.common.args import (
        CONSOLE_DEFAULT_CONNECT,
        add_zenoh_arguments,
        console_settings_from_args,
    )

    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)

    def built(*argv: str) -> tuple[list[str], list[str]]:
        conf = build_config(console_settings_from_args(parser.parse_args(list(argv))))
        return (
            json.loads(conf.get_json("connect/endpoints")),
            json.loads(conf.get_json("listen/endpoints")),
        )

    assert built() == ([CONSOLE_DEFAULT_CONNECT], [])
    assert built("--listen", "tcp/127.0.0.1:9") == ([], ["tcp/127.0.0.1:9"])
    assert built("-e", "tcp/10.0.0.2:7447") == (["tcp/10.0.0.2:7447"], [])


def test_reconnect_settings_reach_zenoh() -> None:
    conf = build_config(ZenohSettings(reconnect_ms=800))
    retry = json.loads(conf.get_json("connect/retry"))
    assert retry["period_max_ms"] == 800
    assert retry["period_init_ms"] == 200
    assert json.loads(conf.get_json("transport/unicast/open_timeout")) == 800


def test_a_taken_port_is_one_line_naming_it_who_holds_it_and_the_way_out(
    loopback_endpoint: str,
) -> None:
    port = int(loopback_endpoint.rsplit(":", 1)[1])
    with (
        open_session(listener(loopback_endpoint), "router"),
        pytest.raises(SessionError) as caught,
        open_session(listener(loopback_endpoint)),
    ):
        pass
    text = str(caught.value)
    assert text.startswith(f"cannot listen on {loopback_endpoint}: the port is taken; ")
    assert f"pid {os.getpid()} (" in text  # this very process holds it
    assert "--listen" in text
    assert ".rs:" not in text and "zenoh-link" not in text  # none of Zenoh's build paths
    assert effective_endpoints(listener(f"tcp/127.0.0.1:{port}"), "slave")[0] == [
        f"tcp/127.0.0.1:{port}"
    ]


def test_the_effective_endpoints_are_the_roles_defaults_when_none_is_given() -> None:
    listen, connect = effective_endpoints(ZenohSettings(), "slave")
    assert listen == ["tcp/127.0.0.1:7447"]  # what the slave's up line names
    assert connect == []
    assert effective_endpoints(ZenohSettings(), "console")[0] == []  # a console never listens
    assert port_taken("some other failure", ["tcp/127.0.0.1:1"]) is None
