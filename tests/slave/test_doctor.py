"""``flexbridge doctor`` on the simulated bench: it passes, and names the fix for each failure.

Each failure is made real: a board that does not acknowledge and a supply brown-out are
injected into a served bench, through its socket; a bus and a chip that do not exist; a
key that others can read; a config that does not load; a port already taken; no slave to
reach; and SCHED_FIFO asked for by a user who may not have it.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from flexbridge.demos.children import free_port
from tests.processes import Proc, flexbridge


def doctor(*argv: str, user: list[str] | None = None) -> tuple[int, dict[str, dict[str, Any]]]:
    done = subprocess.run(
        [*(user or []), *flexbridge("doctor", "--json", *argv)],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert "Traceback" not in done.stderr, done.stderr
    try:
        doc = json.loads(done.stdout)
    except json.JSONDecodeError:
        raise AssertionError(
            f"not JSON (exit {done.returncode}): stdout {done.stdout!r}, stderr {done.stderr!r}"
        ) from None
    return done.returncode, {c["name"]: c for c in doc["checks"]}


@pytest.mark.process
def test_the_simulated_bench_passes() -> None:
    # a port of its own: the machine's 127.0.0.1:7447 may be another program's (a slave)
    rc, checks = doctor("--hardware", "sim", "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert rc == 0, checks
    assert {c["status"] for c in checks.values()} == {"pass"}
    assert {"board 0x10", "board 0x11", "board 0x12", "config"} <= set(checks)


@pytest.mark.parametrize(
    ("fault", "board", "words"),
    [
        (["nack", "0x11"], "board 0x11", "no acknowledge"),
        (["brownout", "6.5"], "board 0x10", "VIN"),
    ],
)
def test_an_injected_board_fault_fails_with_its_fix(
    procs: Callable[[list[str]], Proc], tmp_path: Path, fault: list[str], board: str, words: str
) -> None:
    sock = str(tmp_path / "bench.sock")
    bench = procs(flexbridge("sim", "serve", "--socket", sock))
    bench.expect("serving")
    inject = subprocess.run(
        flexbridge("sim", "inject", "--socket", sock, *fault),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert inject.returncode == 0, inject.stderr
    rc, checks = doctor("--hardware", "sim-remote", "--sim-socket", sock)
    assert rc == 1
    assert checks[board]["status"] == "fail"
    assert words in checks[board]["detail"]
    assert checks[board]["fix"]


@pytest.mark.process
def test_a_missing_bus_and_chip_are_named_with_their_fix(tmp_path: Path) -> None:
    config = tmp_path / "slave.toml"
    config.write_text('[boards]\nbus = 97\n[encoders]\nchip = "/dev/gpiochip97"\n')
    rc, checks = doctor("--hardware", "motoron", "--config", str(config))
    assert rc == 1
    assert checks["i2c bus"]["status"] == "fail" and "/dev/i2c-97" in checks["i2c bus"]["detail"]
    assert "raspi-config" in checks["i2c bus"]["fix"]
    assert (
        checks["gpio chip"]["status"] == "fail" and "[encoders] chip" in checks["gpio chip"]["fix"]
    )
    # the boards are not tried through a bus that is not there: one failure, said once
    assert "hardware" not in checks
    assert checks["boards"]["status"] == "warn" and "i2c bus failed" in checks["boards"]["detail"]
    assert sum(c["status"] == "fail" for c in checks.values()) == 2


@pytest.mark.process
def test_the_report_names_the_role_it_checked() -> None:
    out = subprocess.run(
        flexbridge("doctor", "--hardware", "sim"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.stdout.splitlines()[0] == "flexbridge doctor: this machine as the slave (--role)"


@pytest.mark.process
def test_tls_files_missing_or_readable_by_others(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    subprocess.run(
        flexbridge("certs", "init", "--dir", str(certs)), check=True, capture_output=True
    )
    args = ("--hardware", "sim", "--certs", str(certs), "--listen", "tls/127.0.0.1:1")
    rc, checks = doctor(*args)
    assert rc == 1
    assert checks["tls slave.lap1.pem"]["status"] == "fail"
    assert "flexbridge certs issue" in checks["tls slave.lap1.pem"]["fix"]
    subprocess.run(
        flexbridge("certs", "issue", "--dir", str(certs), "slave", "lap1"),
        check=True,
        capture_output=True,
    )
    os.chmod(certs / "slave.lap1.key", 0o644)
    rc, checks = doctor(*args)
    assert checks["tls slave.lap1.key"]["status"] == "fail"
    assert checks["tls slave.lap1.key"]["fix"] == f"chmod 600 {certs / 'slave.lap1.key'}"
    os.chmod(certs / "slave.lap1.key", 0o600)
    rc, checks = doctor(*args)
    assert rc == 0, checks


@pytest.mark.process
def test_a_config_that_does_not_load_is_a_failure_with_its_fix(tmp_path: Path) -> None:
    config = tmp_path / "slave.toml"
    config.write_text("[watchdog]\ncommand_timeout_ms = -5\n")
    rc, checks = doctor("--hardware", "sim", "--config", str(config))
    assert rc == 1
    assert "command_timeout_ms = -5" in checks["config"]["detail"]
    assert "flexbridge config show slave" in checks["config"]["fix"]


@pytest.mark.process
def test_a_taken_port_is_a_warning() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        rc, checks = doctor("--hardware", "sim", "--listen", f"tcp/127.0.0.1:{port}")
    assert rc == 0
    taken = checks[f"listen tcp/127.0.0.1:{port}"]
    assert taken["status"] == "warn" and "ss -ltnp" in taken["fix"]


@pytest.mark.process
def test_a_port_a_stopped_slave_left_in_time_wait_is_free() -> None:
    """A slave restarted moments ago leaves its port in TIME_WAIT: it binds it again (as
    Zenoh does, SO_REUSEADDR), so the doctor must not call the port taken."""
    with socket.socket() as server:
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        with socket.create_connection(("127.0.0.1", port)) as client:
            accepted, _ = server.accept()
            accepted.close()  # the server's side closes first: its port goes to TIME_WAIT
            client.recv(1)
    rc, checks = doctor("--hardware", "sim", "--listen", f"tcp/127.0.0.1:{port}")
    assert rc == 0
    assert checks[f"listen tcp/127.0.0.1:{port}"]["status"] == "pass"


def test_a_monitor_reaches_the_slave_or_says_how_to(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str
) -> None:
    nowhere = f"tcp/127.0.0.1:{free_port()}"
    rc, checks = doctor("--role", "monitor", "--connect", nowhere)
    assert rc == 1 and "flexbridge ctl status" in checks["slave reached"]["fix"]
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint))
    slave.expect("INIT -> IDLE")
    rc, checks = doctor("--role", "monitor", "--connect", loopback_endpoint)
    assert rc == 0
    assert "info round trip" in checks["slave reached"]["detail"]


@pytest.mark.skipif(
    shutil.which("setpriv") is None or shutil.which("prlimit") is None or os.geteuid() != 0,
    reason="needs setpriv, prlimit and root",
)
@pytest.mark.process
def test_realtime_refused_names_the_limit_to_set(tmp_path: Path) -> None:
    """Refused: root without CAP_SYS_NICE and with an rtprio limit of 0, as an ordinary user
    is. (It once ran as nobody, which cannot run the project's interpreter at all when the
    checkout sits in a directory only its owner may enter: empty stdout, a JSONDecodeError.)"""
    config = tmp_path / "slave.toml"
    config.write_text("[loop]\nrealtime_priority = 20\n")
    refused = ["prlimit", "--rtprio=0:0", "--", "setpriv", "--bounding-set=-sys_nice", "--"]
    rc, checks = doctor("--hardware", "sim", "--config", str(config), user=refused)
    assert rc == 1
    assert checks["realtime"]["status"] == "fail"
    assert "rtprio 20" in checks["realtime"]["fix"]
    rc, checks = doctor("--hardware", "sim", "--config", str(config))
    assert rc == 0 and checks["realtime"]["status"] == "pass"  # root may
