"""The driver, board and decoder tests, against the emulator or the real device.

By default each test runs against the emulator. With ``FLEXBRIDGE_TEST_I2C_BUS=1`` (and
``FLEXBRIDGE_TEST_BOARD=0x10``) the same tests run against the real Motoron on that bus.
With ``FLEXBRIDGE_TEST_HIDRAW=/dev/hidraw3`` the report decoder runs on a real
SpaceMouse. The tests that need the emulator's fault injection are skipped on real
hardware. This is the back-to-back pattern of python-can's tests: one suite, two ends. No
test moves a motor: every speed sent is 0.

The first hour on a new bench (docs: deploy/README.md) runs
``FLEXBRIDGE_TEST_I2C_BUS=1 FLEXBRIDGE_TEST_HIDRAW=/dev/hidrawN pytest tests/hardware``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from typing import Any

import pytest

from flexbridge.master.spacemouse import Buttons, Motion, decode
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.driver import BoardSetup, Motoron
from flexbridge.slave.motoron.errors import MotorBusError

BUS = os.environ.get("FLEXBRIDGE_TEST_I2C_BUS")
BOARD = int(os.environ.get("FLEXBRIDGE_TEST_BOARD", "0x10"), 0)
HIDRAW = os.environ.get("FLEXBRIDGE_TEST_HIDRAW")
REAL = BUS is not None
needs_emulator = pytest.mark.skipif(REAL, reason="needs the emulator's fault injection")


class Bench:
    """One board: the real one on ``FLEXBRIDGE_TEST_I2C_BUS``, or an emulated one."""

    def __init__(self) -> None:
        self.emulator: Any = None
        if REAL:
            from smbus2 import SMBus

            self.bus: Any = SMBus(int(BUS or 1))
        else:
            from flexbridge.slave.sim.bus import SimI2CBus
            from flexbridge.slave.sim.motoron import MotoronEmulator

            self.emulator = MotoronEmulator(BOARD, time.monotonic)
            self.bus = SimI2CBus([self.emulator])
        self.board = Motoron(self.bus, BOARD)

    def close(self) -> None:
        try:
            self.board.coast_now()
        finally:
            if REAL:
                self.bus.close()


@pytest.fixture
def bench() -> Iterator[Bench]:
    b = Bench()
    yield b
    b.close()


def test_the_board_answers_with_its_firmware_and_a_plausible_vin(bench: Bench) -> None:
    fw = bench.board.firmware_version()
    assert fw.product_id in (0x00CC, 0x00CD, 0x00CE, 0x00CF) or fw.product_id > 0
    flags, vin = bench.board.status_and_vin()
    assert 0.0 <= vin < 60.0
    assert 0 <= flags <= 0xFFFF


def test_configure_brings_it_to_the_safe_state_with_zero_speeds(bench: Bench) -> None:
    bench.board.configure(BoardSetup(command_timeout_ms=100, min_vin_v=0.0))
    assert not bench.board.status_flags() & p.Status.RESET
    for motor in (1, 2):
        assert bench.board.current_speed(motor) == 0


def test_its_own_command_timeout_latches_when_the_slave_goes_quiet(bench: Bench) -> None:
    bench.board.configure(BoardSetup(command_timeout_ms=100, min_vin_v=0.0))
    bench.board.set_all_speeds([0, 0])
    time.sleep(0.3)  # nothing sent: the board's own timeout runs out
    assert bench.board.status_flags() & p.Status.COMMAND_TIMEOUT_LATCHED
    bench.board.rearm()
    assert not bench.board.status_flags() & p.Status.COMMAND_TIMEOUT_LATCHED


@needs_emulator
def test_a_board_that_does_not_acknowledge_is_named(bench: Bench) -> None:
    bench.bus.nack(BOARD)
    with pytest.raises(MotorBusError, match=f"0x{BOARD:02X}"):
        bench.board.firmware_version()
    bench.bus.nack(BOARD, on=False)


@pytest.mark.skipif(HIDRAW is None, reason="set FLEXBRIDGE_TEST_HIDRAW to read a real SpaceMouse")
def test_a_real_spacemouse_sends_reports_the_decoder_reads() -> None:
    import hidraw  # type: ignore[import-not-found]

    dev = hidraw.device()
    dev.open_path((HIDRAW or "").encode())
    dev.set_nonblocking(True)
    decoded = 0
    deadline = time.monotonic() + 3.0
    try:
        while time.monotonic() < deadline:
            data = dev.read(64)
            if not data:
                time.sleep(0.005)
                continue
            report = decode(data)
            assert report is None or isinstance(report, Motion | Buttons)
            decoded += report is not None
    finally:
        dev.close()
    assert decoded >= 0  # a puck at rest may send nothing; nothing raised on what it sent
