"""What holds with or without TLS, across real processes on 127.0.0.1.

A 200 MB put neither moves nor stalls the slave; a second slave for one instrument refuses
to start, and a running slave that meets a twin faults; a master refuses an id that is
alive; the master, the monitor and the recorder open no listener; ``flexbridge list``
tells what is on the network; behind a router with the access rules, a monitor's forged
state reaches no one.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from flexbridge.common.config import ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.messages import Diagnostics, OperatingState
from flexbridge.common.security import Profile, SecuritySettings
from flexbridge.common.session import open_session
from flexbridge.common.states import CrtkState, FsmState
from flexbridge.demos.children import free_port
from flexbridge.slave.sim.remote import RemoteBench
from tests.conftest import connector
from tests.messages import operating_state
from tests.processes import AS_DEPLOYED, Proc, flexbridge, master_command, wait_for
from tests.slave.test_secure_network import _certs

KEYS = Keys()


def listening_ports(pid: int) -> list[int]:
    """The TCP ports process ``pid`` listens on (from /proc: its sockets in LISTEN)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        m = re.fullmatch(r"socket:\[(\d+)\]", target)
        if m:
            inodes.add(m.group(1))
    ports = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if cols[3] == "0A" and cols[9] in inodes:  # 0A: LISTEN
                    ports.append(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


class Heard:
    def __init__(self, session: Any) -> None:
        self.states: list[OperatingState] = []
        self.diagnostics: list[Diagnostics] = []
        session.declare_subscriber(
            KEYS.operating_state,
            lambda s: self.states.append(OperatingState.decode(s.payload.to_bytes())),
        )
        session.declare_subscriber(
            KEYS.diagnostics,
            lambda s: self.diagnostics.append(Diagnostics.decode(s.payload.to_bytes())),
        )


def test_a_200_mb_put_neither_moves_nor_stalls_the_slave(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    sock = str(tmp_path / "bench.sock")
    # as deployed (real-time): the bound on the loop's period is the slave's under load
    procs(flexbridge("slave", "--listen", loopback_endpoint, "--sim-socket", sock, *AS_DEPLOYED))
    with open_session(connector(loopback_endpoint)) as session:
        heard = Heard(session)
        wait_for(lambda: heard.states and heard.states[-1].fsm_state == "IDLE", 15, "IDLE")
        master = procs(master_command(loopback_endpoint, 0, 0, 0, 0, extra=AS_DEPLOYED))
        master.expect("ENABLED")
        bench = RemoteBench(sock)
        before = {k: v["counts"] for k, v in bench.snapshot()["motors"].items()}
        big = b"\x00" * (200 * 1024 * 1024)
        with open_session(connector(loopback_endpoint)) as attacker:
            token = attacker.liveliness().declare_token(KEYS.alive_master("m1"))
            t0 = time.monotonic()
            for _ in range(2):
                attacker.put(KEYS.servo_jv("m1"), big)
            sent_s = time.monotonic() - t0
            token.undeclare()  # type: ignore[no-untyped-call]
        del big
        time.sleep(1.5)  # the next diagnostics cover the attack
        assert heard.states[-1].fsm_state == "TELEOP"  # no fault, no estop
        after = {k: v["counts"] for k, v in bench.snapshot()["motors"].items()}
        assert after == before
        worst = max(d.loop_period_max_ms for d in heard.diagnostics[-3:])
        assert worst < 50.0, f"the loop stalled {worst:.1f} ms (the put took {sent_s:.2f} s)"
        assert heard.diagnostics[-1].counters["rejected_malformed"] == 0  # dropped by Zenoh
        bench.close()


def test_a_second_slave_for_one_instrument_refuses_to_start(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str
) -> None:
    first = procs(flexbridge("slave", "--listen", loopback_endpoint))
    first.expect("INIT -> IDLE")
    twin = subprocess.run(
        [
            *flexbridge("slave", "--listen", f"tcp/127.0.0.1:{free_port()}"),
            *("--connect", loopback_endpoint),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert twin.returncode == 2
    assert "already has a live slave" in twin.stderr


def test_a_running_slave_that_meets_a_twin_faults_and_names_it(
    procs: Callable[[list[str]], Proc], tmp_path: Path
) -> None:
    port_a, port_b = free_port(), free_port()
    a_ep, b_ep = f"tcp/127.0.0.1:{port_a}", f"tcp/127.0.0.1:{port_b}"
    # A runs first and keeps trying to reach B's port, where nothing listens yet
    a = procs(flexbridge("slave", "--listen", a_ep, "--connect", b_ep))
    a.expect("INIT -> IDLE")
    with open_session(connector(a_ep)) as session:
        heard = Heard(session)
        b = procs(flexbridge("slave", "--listen", b_ep))
        # B either sees A at its start and refuses, or starts and both meet as twins
        outcome = wait_for(
            lambda: (
                "refused"
                if b.p.poll() == 2
                else ("twin" if any(s.fault == "twin_slave" for s in heard.states) else None)
            ),
            20,
            "the twin refused or named",
        )
        if outcome == "twin":
            fault = next(s for s in heard.states if s.fault == "twin_slave")
            assert "another slave declared itself for instrument lap1" in fault.fault_detail


def test_a_master_refuses_an_id_that_is_alive(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint))
    slave.expect("INIT -> IDLE")
    first = procs(
        flexbridge("master", "--quiet", "--connect", loopback_endpoint, "--id", "surgeon")
    )
    first.expect("master surgeon up")
    second = subprocess.run(
        flexbridge("master", "--quiet", "--connect", loopback_endpoint, "--id", "surgeon"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert second.returncode == 2
    assert "master id 'surgeon' is in use" in second.stderr
    # and no process but the slave listens
    assert listening_ports(first.p.pid) == []


@pytest.mark.parametrize("command", ["monitor", "record"])
def test_consoles_open_no_listener(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path, command: str
) -> None:
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint))
    slave.expect("INIT -> IDLE")
    extra = [str(tmp_path / "r.mcap")] if command == "record" else ["--json"]
    proc = procs(flexbridge(command, *extra, "--connect", loopback_endpoint))
    time.sleep(1.5)
    assert proc.p.poll() is None
    assert listening_ports(proc.p.pid) == []
    assert listening_ports(slave.p.pid) == [int(loopback_endpoint.rsplit(":", 1)[1])]


def test_list_tells_the_instrument_its_state_and_owner(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str
) -> None:
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint))
    slave.expect("INIT -> IDLE")
    master = procs(master_command(loopback_endpoint, 0, 0, 0, 0))
    master.expect("ENABLED")
    done = subprocess.run(
        flexbridge("list", "--json", "--connect", loopback_endpoint),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    (lap1,) = [i for i in doc["instruments"] if i["id"] == "lap1"]
    assert lap1["fsm_state"] == "TELEOP" and lap1["state"] == "ENABLED"
    assert lap1["owner"] == "m1"
    assert len(lap1["slaves"]) == 1
    text = subprocess.run(
        flexbridge("list", "--connect", loopback_endpoint),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert text.stdout.startswith("lap1: TELEOP (CRTK ENABLED), owner m1")


def _behind_router(router_ep: str, certs: Path, roster: str) -> str:
    """A slave's TOML behind a router with the security profile, ``roster`` its roster."""
    return f"""
[zenoh]
mode = "client"
connect = ["{router_ep}"]
listen = []

[security]
enabled = true
certs_dir = "{certs}"

[security.roster]
routers = ["router"]
{roster}
"""


def test_behind_a_router_the_rules_stop_a_monitors_forged_state(
    procs: Callable[[list[str]], Proc], tmp_path: Path
) -> None:
    """A router deployment: the rules live on the router, which every process reaches."""
    certs = tmp_path / "certs"
    _certs(
        certs,
        ("router", "router"),
        ("slave", "lap1"),
        ("master", "m1"),
        ("monitor", "nurse"),
        ("monitor", "other"),
    )
    config = tmp_path / "slave.toml"
    router_ep = f"tls/127.0.0.1:{free_port()}"
    config.write_text(
        _behind_router(router_ep, certs, 'masters = ["m1"]\nmonitors = ["nurse", "other"]')
    )
    router = procs(flexbridge("router", "--config", str(config), "--listen", router_ep))
    router.expect("listening on")
    slave = procs(flexbridge("slave", "--config", str(config), *AS_DEPLOYED))
    slave.expect("INIT -> IDLE")

    def session(identity: str) -> Any:
        profile = Profile(SecuritySettings(enabled=True, certs_dir=str(certs)), identity)
        return open_session(
            ZenohSettings(mode="client", connect=(router_ep,), lease_ms=1000), "console", profile
        )

    with session("monitor.other") as watcher, session("monitor.nurse") as forger:
        heard = Heard(watcher)
        wait_for(lambda: heard.states, 10, "the slave's state through the router")
        forged = operating_state(
            seq=10**9, state=CrtkState.ENABLED, fsm_state=FsmState.TELEOP, owner="m1"
        )
        for _ in range(20):
            forger.put(KEYS.operating_state, forged.encode())
            time.sleep(0.02)
        time.sleep(0.5)
        assert heard.states and all(s.fsm_state == "IDLE" for s in heard.states)
        master = procs(
            master_command(router_ep, 0, 0, 0, 0, extra=("--certs", str(certs), *AS_DEPLOYED))
        )
        master.expect("ENABLED")  # the rostered master commands through the router
        wait_for(lambda: heard.states[-1].fsm_state == "TELEOP", 5, "TELEOP")
        # behind a router every token is seen: list names the monitor and the master
        secure = ("--certs", str(certs), "--mode", "client", "--connect", router_ep)
        monitor = procs(flexbridge("monitor", "--json", *secure, "--identity", "monitor.nurse"))
        time.sleep(1.0)
        done = subprocess.run(
            flexbridge(
                "list",
                "--json",
                "--instrument",
                "lap1",
                "--timeout",  # it stops at the slave's state: a bound for a busy machine
                "10",
                *secure,
                "--identity",
                "monitor.other",
            ),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr
        (lap1,) = json.loads(done.stdout)["instruments"]
        assert lap1["masters"] == ["m1"] and "nurse" in lap1["monitors"]
        assert lap1["owner"] == "m1" and len(lap1["slaves"]) == 1, lap1
        assert json.loads(done.stdout)["routers"]
        monitor.kill()


def test_one_router_two_instruments_each_masters_certificate_bound_to_its_own(
    procs: Callable[[list[str]], Proc], tmp_path: Path
) -> None:
    """Two hands: the router carries lap1 and lap2, each with its own roster's rules."""
    from flexbridge.common.client import NoReplyError, request_state
    from flexbridge.common.messages import ServoJv
    from flexbridge.common.session import command_qos
    from flexbridge.common.states import Command

    certs = tmp_path / "certs"
    _certs(
        certs,
        ("router", "router"),
        ("slave", "lap1"),
        ("slave", "lap2"),
        ("master", "left"),
        ("master", "right"),
    )
    router_ep = f"tls/127.0.0.1:{free_port()}"
    configs = {}
    for inst, hand in (("lap1", "left"), ("lap2", "right")):
        configs[inst] = tmp_path / f"{inst}.toml"
        configs[inst].write_text(
            f'[instrument]\nid = "{inst}"\n'
            + _behind_router(router_ep, certs, f'masters = ["{hand}"]')
        )
    router = procs(
        flexbridge(
            "router",
            "--config",
            str(configs["lap1"]),
            "--config",
            str(configs["lap2"]),
            "--listen",
            router_ep,
        )
    )
    router.expect("listening on")
    # slaves and masters real-time, as deployed: beside the LeRobot judge an ordinary
    # pair let lap2 fall into FAULT before the right hand's check
    for cfg in configs.values():
        procs(flexbridge("slave", "--config", str(cfg), *AS_DEPLOYED)).expect("INIT -> IDLE")
    secure = ("--certs", str(certs))
    for inst, hand in (("lap1", "left"), ("lap2", "right")):  # each hand on its own
        master = procs(
            master_command(
                router_ep,
                0,
                0,
                0,
                0,
                master_id=hand,
                extra=(*secure, "--instrument", inst, *AS_DEPLOYED),
            )
        )
        master.expect("ENABLED")
    profile = Profile(SecuritySettings(enabled=True, certs_dir=str(certs)), "master.left")
    lap2 = Keys("lap2")
    with open_session(
        ZenohSettings(mode="client", connect=(router_ep,), lease_ms=1000), "console", profile
    ) as left:
        heard = []
        left.declare_subscriber(
            lap2.operating_state,
            lambda s: heard.append(OperatingState.decode(s.payload.to_bytes())),
        )
        # the left hand's certificate asks lap2 to stop, and streams motion at it: the
        # router drops all of it (no key of lap2 is granted to master.left)
        with pytest.raises(NoReplyError):
            request_state(left, lap2, Command.DISABLE, "left", timeout_s=1.0)
        pub = left.declare_publisher(lap2.servo_jv("left"), **command_qos())
        for seq in range(1, 50):
            cmd = ServoJv(
                seq=seq,
                stamp_mono=time.monotonic(),
                master="left",
                velocity=(0.0, 1.0, 0.0, 0.0),
                deadman=True,
            )
            pub.put(cmd.encode())
            time.sleep(0.005)
        time.sleep(0.5)
        assert heard == []  # it does not even hear lap2's state: not its instrument
    with open_session(
        ZenohSettings(mode="client", connect=(router_ep,), lease_ms=1000),
        "console",
        Profile(SecuritySettings(enabled=True, certs_dir=str(certs)), "master.right"),
    ) as right:
        states: list[OperatingState] = []
        right.declare_subscriber(
            lap2.operating_state,
            lambda s: states.append(OperatingState.decode(s.payload.to_bytes())),
        )
        wait_for(lambda: states, 5, "lap2's state for its own hand")
        last = states[-1]
        assert last.fsm_state == "TELEOP" and last.owner == "right", (last.fault, last.fault_detail)
