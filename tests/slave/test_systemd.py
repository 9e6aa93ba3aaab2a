"""systemd: the notify protocol from the loop, journald priorities, units that match the config."""

from __future__ import annotations

import dataclasses
import itertools
import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from flexbridge.common.config import loads
from flexbridge.common.logs import JournalFormatter
from flexbridge.common.systemd import Notifier, journal_prefix, under_journald
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.node import Slave
from flexbridge.slave.sim.bench import SimBench
from flexbridge.tools.deploy import ip_allow, slave_unit
from tests.slave.rig import TroubledEncoders

ROOT = Path(__file__).resolve().parents[2]


class Listener:
    """A Unix datagram socket standing in for systemd's NOTIFY_SOCKET."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.got.append((time.monotonic(), data.decode()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def test_the_notifier_speaks_sd_notify_and_pings_at_a_quarter_of_the_interval(
    tmp_path: Path,
) -> None:
    listener = Listener(tmp_path / "notify")
    clock = [0.0]
    n = Notifier(
        {"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "400000"}, lambda: clock[0]
    )
    n.ready("IDLE")
    for _ in range(10):
        n.watchdog()
        clock[0] += 0.05
    n.stopping()
    time.sleep(0.3)
    listener.close()
    texts = [t for _, t in listener.got]
    assert texts[0] == "READY=1\nSTATUS=IDLE"
    assert 4 <= texts.count("WATCHDOG=1") <= 5  # 0.45 s of cycles, a ping every 0.1 s
    assert texts[-1] == "STOPPING=1"


def test_outside_systemd_nothing_is_sent() -> None:
    n = Notifier({})
    n.ready()
    n.watchdog()
    assert not n.enabled and n.sent == []
    other = Notifier(
        {"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"}
    )
    assert other.watchdog_s == 0.0  # the watchdog is another process's


def test_the_pings_come_from_the_loop_so_a_stalled_loop_stops_them(tmp_path: Path) -> None:
    listener = Listener(tmp_path / "notify")
    cfg = dataclasses.replace(SlaveConfig())
    bench = SimBench(cfg)
    encoders = TroubledEncoders(bench)
    notifier = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "200000"})
    slave = Slave(cfg, bench, encoders, notifier=notifier)
    stop = threading.Event()
    loop = threading.Thread(target=slave.run, args=(stop,))
    loop.start()
    try:
        time.sleep(0.5)
        encoders.delay_s = 1.2  # the loop hangs inside an encoder read
        time.sleep(2.0)
        encoders.delay_s = 0.0
        time.sleep(0.5)
    finally:
        stop.set()
        loop.join(timeout=10)
        listener.close()
    pings = [t for t, text in listener.got if text == "WATCHDOG=1"]
    assert any(text.startswith("READY=1") for _, text in listener.got)
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    assert max(gaps) > 1.0  # no ping while the loop hung: systemd would restart it
    assert sorted(gaps)[len(gaps) // 2] < 0.1  # otherwise a quarter of 200 ms
    assert listener.got[-1][1] == "STOPPING=1"


def test_journald_priorities() -> None:
    assert journal_prefix(logging.ERROR) == "<3>"
    assert journal_prefix(logging.WARNING) == "<4>"
    assert journal_prefix(logging.INFO) == "<6>"
    assert journal_prefix(logging.DEBUG) == "<7>"
    record = logging.LogRecord(
        "flexbridge.slave", logging.ERROR, "", 0, "FAULT: estop\nmore", None, None
    )
    text = JournalFormatter("%(name)s %(levelname)s %(message)s").format(record)
    assert text.splitlines() == ["<3>flexbridge.slave ERROR FAULT: estop", "<3>more"]
    assert not under_journald({"JOURNAL_STREAM": "1:2"}, stream_fd=2)


@pytest.mark.process
def test_under_journald_each_line_carries_its_priority(tmp_path: Path) -> None:
    """JOURNAL_STREAM names stderr's device and inode, as systemd sets it."""
    script = (
        "import logging, flexbridge.common.logs as logs\n"
        "logs.setup_logging('DEBUG')\n"
        "log = logging.getLogger('flexbridge.slave')\n"
        "log.error('FAULT: estop (estop from or1)')\n"
        "log.debug('INIT: board 0x10')\n"
        "logging.getLogger('zenoh').info('not flexbridge: stays below warning')\n"
    )
    err = tmp_path / "stderr"
    with err.open("wb") as f:
        st = os.fstat(f.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        subprocess.run([sys.executable, "-c", script], stderr=f, env=env, timeout=60, check=True)
    lines = err.read_text().splitlines()
    assert lines == [
        "<3>flexbridge.slave ERROR FAULT: estop (estop from or1)",
        "<7>flexbridge.slave DEBUG INIT: board 0x10",
    ]


def test_the_unit_follows_the_configured_bus_and_chip() -> None:
    cfg = loads(
        SlaveConfig,
        '[boards]\nbus = 3\n[encoders]\nchip = "/dev/gpiochip4"\n'
        '[zenoh]\nlisten = ["tls/192.168.1.20:7447"]\n'
        '[security]\nenabled = true\ncerts_dir = "/c"\n',
    )
    unit = slave_unit(cfg, Path("/opt/fb"), "/etc/flexbridge/slave.toml")
    assert "DeviceAllow=/dev/i2c-3 rw" in unit and "DeviceAllow=/dev/gpiochip4 rw" in unit
    assert "/dev/i2c-1" not in unit
    exec_start = "ExecStart=/opt/fb/bin/flexbridge slave --hardware motoron"
    assert f"{exec_start} --config /etc/flexbridge/slave.toml" in unit
    assert "Type=notify" in unit and "WatchdogSec=" in unit
    assert "IPAddressAllow=localhost 192.168.1.20" in unit
    wide = loads(SlaveConfig, '[zenoh]\nlisten = ["tls/0.0.0.0:7447"]\n')
    assert ip_allow(wide) == ["localhost", "any"]
    assert ip_allow(wide, ["192.168.1.0/24"]) == ["localhost", "192.168.1.0/24"]


@pytest.mark.process
def test_without_config_the_unit_follows_the_file_it_will_run_with(tmp_path: Path) -> None:
    def unit(*argv: str) -> str:
        done = subprocess.run(
            [sys.executable, "-m", "flexbridge.tools", "deploy", "unit", "slave", *argv],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr
        return done.stdout

    toml = tmp_path / "slave.toml"
    toml.write_text(
        '[boards]\nbus = 3\n[zenoh]\nlisten = ["tls/0.0.0.0:7447"]\n'
        '[security]\nenabled = true\ncerts_dir = "/c"\n'
    )
    there = unit("--venv", "/opt/fb", "--config-path", str(toml))
    assert f"# from {toml}:" in there
    assert "DeviceAllow=/dev/i2c-3 rw" in there
    assert "IPAddressAllow=localhost any" in there  # a Pi listening on tls/0.0.0.0 is reachable
    assert f"--config {toml}" in there
    absent = unit("--venv", "/opt/fb", "--config-path", str(tmp_path / "none.toml"))
    assert "from the built-in defaults" in absent and "regenerate once it is" in absent


@pytest.mark.process
@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
def test_systemd_accepts_the_unit_and_rates_it_well(tmp_path: Path) -> None:
    unit = tmp_path / "flexbridge-slave.service"
    unit.write_text(slave_unit(SlaveConfig(), Path(sys.prefix), "/etc/flexbridge/slave.toml"))
    verify = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    assert verify.returncode == 0, verify.stderr
    security = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    exposure = float(security.stdout.rsplit("exposure level for", 1)[1].split(":")[1].split()[0])
    assert exposure <= 3.0, security.stdout[-500:]


@pytest.mark.parametrize(
    ("name", "argv"),
    [
        ("flexbridge-slave.service", ["unit", "slave", "--venv", "/opt/flexbridge/venv"]),
        ("flexbridge-master.service", ["unit", "master", "--venv", "/opt/flexbridge/venv"]),
        ("70-spacemouse.rules", ["udev"]),
        ("zenohd-routed.json5", ["zenohd"]),
    ],
)
@pytest.mark.process
def test_the_shipped_deploy_files_are_what_deploy_prints(name: str, argv: list[str]) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", "deploy", *argv],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert (ROOT / "deploy" / name).read_text() == done.stdout, (
        f"regenerate: flexbridge deploy {' '.join(argv)} > deploy/{name}"
    )
