"""The Motoron driver over the simulated bus: the bytes it sends and what it makes of replies."""

from __future__ import annotations

import errno

import pytest
from smbus2 import i2c_msg

from flexbridge.common.states import FaultCause
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.driver import BoardSetup, Motoron
from flexbridge.slave.motoron.errors import BoardCheckError, MotorBusError
from flexbridge.slave.motoron.protocol import Status
from flexbridge.slave.sim.bus import SimI2CBus
from flexbridge.slave.sim.motoron import FIRMWARE, PRODUCT_ID, MotoronEmulator


class Recorder:
    """A bus that records the bytes written and passes everything on."""

    def __init__(self, inner: SimI2CBus) -> None:
        self.inner = inner
        self.writes: list[bytes] = []

    def i2c_rdwr(self, *msgs: i2c_msg) -> None:
        self.writes += [bytes(m) for m in msgs if not m.flags & 1]
        self.inner.i2c_rdwr(*msgs)


@pytest.fixture
def rig() -> tuple[Motoron, MotoronEmulator, Recorder]:
    t = [0.0]
    board = MotoronEmulator(0x10, lambda: t[0])
    bus = Recorder(SimI2CBus([board]))
    return Motoron(bus, 0x10), board, bus


def test_driver_sends_the_reference_frames(rig: tuple[Motoron, MotoronEmulator, Recorder]) -> None:
    m, _, bus = rig
    m.set_speed(1, 800)
    m.set_all_speeds([800, -800])
    m.clear_latched_status_flags(int(Status.RESET))
    m.set_command_timeout_ms(100)
    m.set_error_mask(p.SAFE_ERROR_MASK)
    m.coast_now()
    m.status_flags()
    assert [w.hex(" ").upper() for w in bus.writes] == [
        "D1 01 20 06 4E",
        "E1 20 06 60 79 65",
        "A9 00 04 06",
        "9C 00 05 19 00 2A",
        "9C 00 08 1F 0C 56",
        "A5 3D",
        "9A 00 01 02 55",
    ]


def test_reads_decode(rig: tuple[Motoron, MotoronEmulator, Recorder]) -> None:
    m, board, _ = rig
    fw = m.firmware_version()
    assert (fw.product_id, fw.major, fw.minor) == (PRODUCT_ID, *FIRMWARE)
    assert str(fw) == "1.04"
    assert m.status_flags() == Status.RESET | Status.ERROR_ACTIVE
    assert m.vin_volts() == pytest.approx(12.0, abs=0.05)
    m.clear_latched_status_flags(int(Status.RESET))
    m.set_speed(2, -250)
    board.advance()
    assert m.current_speed(2) == -250


def test_without_crc_the_driver_frames_and_reads_accordingly(
    rig: tuple[Motoron, MotoronEmulator, Recorder],
) -> None:
    m, _, bus = rig
    m.set_protocol_options(p.PROTOCOL_I2C_GENERAL_CALL)
    m.set_speed(1, 800)
    assert bus.writes[-1] == bytes.fromhex("D1 01 20 06")
    assert m.status_flags() == Status.RESET | Status.ERROR_ACTIVE
    m.reinitialize()
    assert m.protocol_options == p.DEFAULT_PROTOCOL_OPTIONS


def test_nack_names_address_and_command(rig: tuple[Motoron, MotoronEmulator, Recorder]) -> None:
    m, _, bus = rig
    bus.inner.nack(0x10)
    with pytest.raises(MotorBusError, match=r"Motoron 0x10: set speed 1 = 5: no acknowledge") as e:
        m.set_speed(1, 5)
    assert e.value.address == 0x10
    assert e.value.command == "set speed 1 = 5"
    m.reset()  # a NACK on reset is what a resetting board does: not an error


def test_corrupt_reply_is_a_bus_error(rig: tuple[Motoron, MotoronEmulator, Recorder]) -> None:
    m, board, _ = rig
    board.corrupt_replies = True
    with pytest.raises(MotorBusError, match=r"Motoron 0x10: get variables 0/1/2: response .* CRC"):
        m.status_flags()


def test_other_io_errors_on_reset_are_reported() -> None:
    class Broken:
        def i2c_rdwr(self, *msgs: i2c_msg) -> None:
            raise OSError(errno.ETIMEDOUT, "Connection timed out")

    with pytest.raises(MotorBusError, match="reset: Connection timed out"):
        Motoron(Broken(), 0x10).reset()


def test_address_must_be_valid() -> None:
    with pytest.raises(ValueError, match="0x80"):
        Motoron(SimI2CBus(), 0x80)


def test_configure_brings_the_board_to_the_safe_state(
    rig: tuple[Motoron, MotoronEmulator, Recorder],
) -> None:
    m, board, bus = rig
    vin = m.configure(BoardSetup(command_timeout_ms=100, accel=140, decel=300, min_vin_v=9.0))
    assert vin == pytest.approx(12.0, abs=0.05)
    assert bus.writes[:5] == [
        bytes.fromhex(x)
        for x in (
            "96 74",
            "A9 00 04 06",
            "9C 00 07 00 00 3F",
            "9C 00 08 1F 0C 56",
            "9C 00 05 19 00 2A",
        )
    ]
    assert bytes.fromhex("9C 01 0A 0C 01 11") in bus.writes  # motor 1 accel 140
    assert bytes.fromhex("9C 01 0E 2C 02 3F") in bus.writes  # motor 1 decel 300
    assert board.error_mask == p.SAFE_ERROR_MASK and not board.latched & Status.RESET


def test_a_configured_board_stops_by_itself_when_commands_stop() -> None:
    """What happens when the slave process dies: the board's own timeout stops the motor,
    and the latched bit keeps it stopped until the host re-arms it."""
    t = [0.0]
    board = MotoronEmulator(0x10, lambda: t[0])
    m = Motoron(SimI2CBus([board]), 0x10)
    m.configure(BoardSetup(command_timeout_ms=100, accel=0, decel=0))
    m.set_speed(1, 700)
    t[0] += 0.05
    board.advance()
    assert board.current_speed(1) == 700
    t[0] += 0.06  # the slave is gone: no command for 110 ms
    board.advance()
    assert board.current_speed(1) == 0
    m.set_speed(1, 700)  # a late command does not restart it
    board.advance()
    assert board.current_speed(1) == 0
    m.rearm()
    m.set_speed(1, 700)
    board.advance()
    assert board.current_speed(1) == 700


@pytest.mark.parametrize(
    ("inject", "cause"),
    [
        (lambda b: b.inject_brown_out(7.0), FaultCause.LOW_VIN),
        (lambda b: b.inject_brown_out(3.0), FaultCause.NO_POWER),
        (lambda b: b.inject_motor_fault(2), FaultCause.MOTOR_FAULT),
    ],
)
def test_configure_refuses_a_board_that_fails_its_checks(inject: object, cause: FaultCause) -> None:
    t = [0.0]
    board = MotoronEmulator(0x11, lambda: t[0])
    inject(board)  # type: ignore[operator]
    with pytest.raises(BoardCheckError, match=r"Motoron 0x11: ") as e:
        Motoron(SimI2CBus([board]), 0x11).configure(BoardSetup(min_vin_v=9.0))
    assert e.value.cause is cause
