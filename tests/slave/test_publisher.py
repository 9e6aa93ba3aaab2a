"""Who publishes the telemetry: the snapshot's wire form, and a telemetry process's harm."""

from __future__ import annotations

import os
import re
import signal
import time
import zlib
from collections.abc import Callable
from typing import Any

import pytest

from flexbridge.common.counters import Counter
from flexbridge.common.messages import MeasuredJs
from flexbridge.common.session import open_session
from flexbridge.slave.counters import Counters
from flexbridge.slave.publisher import (
    HEADER_BYTES,
    InProcess,
    read_errors,
    read_newest,
    snapshot_from_wire,
    snapshot_to_wire,
    write_errors,
)
from tests.conftest import connector
from tests.processes import AS_DEPLOYED, Proc, flexbridge, master_command, wait_for
from tests.slave.rig import Rig

KEYS_MEASURED = "flexbridge/lap1/measured_js"


def test_a_snapshot_crosses_to_a_process_whole() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = (0.2, 0.0, 0.001, -0.3)
    rig.run(0.2)
    snap = rig.slave.snapshot(rig.clock.t, health=True)
    assert snap.applied_cmd is not None and snap.estimate is not None
    assert snap.estimate.jaw is not None and snap.health is not None
    assert snapshot_from_wire(snapshot_to_wire(snap)) == snap
    idle = Rig().slave.snapshot(0.0)  # before INIT: no estimate, no command, no health
    assert snapshot_from_wire(snapshot_to_wire(idle)) == idle


def test_a_torn_snapshot_is_never_read() -> None:
    """A copy that a write overlapped, or that saw the stores out of order, is dropped."""
    data = snapshot_to_wire(Rig().slave.snapshot(0.0))
    buf = memoryview(bytearray(1024))
    buf[0:8] = (2).to_bytes(8, "little")  # two writes done: even, whole
    buf[8:12] = len(data).to_bytes(4, "little")
    buf[12:16] = zlib.crc32(data).to_bytes(4, "little")
    buf[HEADER_BYTES : HEADER_BYTES + len(data)] = data
    assert read_newest(buf, 0) == (2, data)
    assert read_newest(buf, 2) == (2, None)  # nothing new since the last read
    buf[HEADER_BYTES] ^= 0xFF  # a payload byte from another write: the CRC says so
    assert read_newest(buf, 0) == (0, None)
    buf[HEADER_BYTES] ^= 0xFF
    buf[0:8] = (3).to_bytes(8, "little")  # odd: a write is under way
    assert read_newest(buf, 0) == (0, None)


@pytest.mark.process
def test_the_processs_publish_errors_are_the_slaves(loopback_endpoint: str) -> None:
    """What the process reports in the header is raised in the slave's ``publish_errors``,
    even once the process is gone; a snapshot written over the header leaves the count."""
    rig = Rig()
    counters = Counters()
    child = InProcess(
        rig.cfg,
        connector(loopback_endpoint),
        None,
        hardware="sim",
        slider_limits_m=rig.slave.reports.slider_limits_m,
        fallback=rig.slave.publisher,
        counters=counters,
    )
    try:
        buf = child._buf  # the process's side of the seam: its count in the header
        write_errors(buf, 3)
        child.submit(rig.slave.snapshot(0.0))
        assert read_errors(buf) == 3  # the snapshot went in beside it
        assert counters[Counter.PUBLISH_ERRORS] == 3
        write_errors(buf, 5)
        child.submit(rig.slave.snapshot(0.005))
        assert counters[Counter.PUBLISH_ERRORS] == 5  # the new ones only
        write_errors(buf, 7)
    finally:
        child.close()
    assert counters[Counter.PUBLISH_ERRORS] == 7  # taken at the close too


@pytest.mark.process
def test_a_stopped_or_killed_telemetry_process_never_holds_the_loop(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str
) -> None:
    """Stopped, it delays only the telemetry (the silence still faults on time); killed,
    the loop takes the telemetry over."""
    router = procs(flexbridge("router", "--listen", loopback_endpoint))
    router.expect("listening on")
    slave = procs(
        flexbridge(
            "slave", "--mode", "client", "--connect", loopback_endpoint,
            "--publisher", "process", *AS_DEPLOYED,
        )
    )  # fmt: skip
    found = re.search(r"telemetry: process (\d+) publishes", slave.expect("telemetry: process"))
    assert found
    child = int(found.group(1))
    slave.expect("INIT -> IDLE")
    heard: list[float] = []

    def on_measured(sample: Any) -> None:
        heard.append(MeasuredJs.decode(bytes(sample.payload.to_bytes())).stamp_mono)

    with open_session(connector(loopback_endpoint, "client"), "console") as session:
        session.declare_subscriber(KEYS_MEASURED, on_measured)
        wait_for(lambda: len(heard) >= 20, 15, "measured_js from the telemetry process")
        os.kill(child, signal.SIGSTOP)
        try:
            master = procs(master_command(loopback_endpoint, extra=AS_DEPLOYED))
            master.expect("ENABLED", timeout=20)  # the loop answers: it is not held
            time.sleep(0.3)
            master.kill()  # silent from now on: the slave must fault, publisher or not
            killed = time.monotonic()
            slave.expect("FAULT: ", timeout=5)
            assert time.monotonic() - killed < 2.0
        finally:
            os.kill(child, signal.SIGCONT)
        os.kill(child, signal.SIGKILL)
        slave.expect("the telemetry process exited", timeout=10)
        before = len(heard)
        wait_for(lambda: len(heard) >= before + 20, 10, "measured_js from the loop itself")
    slave.kill(signal.SIGTERM)
    assert slave.p.wait(timeout=20) == 0
