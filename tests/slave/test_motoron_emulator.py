"""The Motoron emulator answers the bytes a real board would, bad input included."""

from __future__ import annotations

import errno
import io
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st
from smbus2 import i2c_msg

from flexbridge.slave.i2c import LoggingBus
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.protocol import Cmd, MotorVar, Status, Var
from flexbridge.slave.sim.bus import SimI2CBus
from flexbridge.slave.sim.motoron import MotoronEmulator


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def board(clock: FakeClock) -> MotoronEmulator:
    return MotoronEmulator(0x10, clock)


def status(board: MotoronEmulator) -> int:
    board.write(p.get_variables(0, Var.STATUS_FLAGS, 2))
    return int.from_bytes(p.check_response(board.read(3)), "little")


def ready(board: MotoronEmulator) -> None:
    """The set-up the slave does: clear the reset flag, the careful mask, 100 ms timeout."""
    board.write(p.clear_latched_status_flags(Status.RESET))
    board.write(p.set_variable(0, Var.ERROR_MASK, p.SAFE_ERROR_MASK))
    board.write(p.set_variable(0, Var.COMMAND_TIMEOUT, p.command_timeout_value(100)))


def test_powers_up_with_the_reset_flag_stopping_the_motors(board: MotoronEmulator) -> None:
    # the reset flag is in the default error mask, so the error-active bit is set too
    assert status(board) == Status.RESET | Status.ERROR_ACTIVE


def test_status_read_answers_the_reference_vector(board: MotoronEmulator) -> None:
    board.write(p.set_variable(0, Var.ERROR_MASK, 0))  # unmask: only the reset flag shows
    board.write(bytes.fromhex("9A 00 01 02 55"))
    assert board.read(3) == bytes.fromhex("00 02 13")  # status 0x0200 (docs/motoron.md)


def test_vin_reads_back_the_reference_raw_value(board: MotoronEmulator) -> None:
    board.write(bytes.fromhex("9A 00 03 02 0E"))
    assert board.read(3) == bytes.fromhex("A7 00 6B")  # raw 167, about 12.0 V


def test_read_with_nothing_pending_returns_0xaa(board: MotoronEmulator) -> None:
    assert board.read(3) == b"\xaa\xaa\xaa"
    board.write(p.get_variables(0, Var.STATUS_FLAGS, 2))
    assert len(board.read(5)) == 5 and board.read(5)[-1] == 0xAA


def test_response_can_be_read_in_pieces_and_any_write_discards_it(board: MotoronEmulator) -> None:
    board.write(p.set_variable(0, Var.ERROR_MASK, 0))
    board.write(p.get_variables(0, Var.STATUS_FLAGS, 2))
    assert board.read(1) + board.read(2) == bytes.fromhex("00 02 13")
    board.write(p.get_variables(0, Var.STATUS_FLAGS, 2))
    board.write(p.simple(Cmd.RESET_COMMAND_TIMEOUT))
    assert board.read(3) == b"\xaa\xaa\xaa"


def test_bad_crc_is_ignored_and_flagged(board: MotoronEmulator) -> None:
    ready(board)
    bad = bytearray(p.set_speed(1, 800))
    bad[-1] ^= 0x01
    board.write(bytes(bad))
    assert board.target_speed(1) == 0
    assert status(board) & Status.CRC_ERROR


@pytest.mark.parametrize(
    "frame",
    [
        bytes([0x80, 0x00]),  # unknown command
        p.frame(Cmd.SET_SPEED, (3, 0, 0)),  # motor 3 on a dual board
        p.frame(Cmd.SET_PROTOCOL_OPTIONS, (0x04, 0x04)),  # second byte not the inverse
        p.frame(Cmd.SET_VARIABLE, (0, 6, 0, 0)),  # offset 6 is the middle of a variable
        p.frame(Cmd.GET_VARIABLES, (3, 0, 1)),
        bytes([Cmd.SET_SPEED, 0x01]) + p.simple(Cmd.COAST_NOW),  # cut short by a command
    ],
)
def test_bad_bytes_set_the_protocol_error_flag(board: MotoronEmulator, frame: bytes) -> None:
    ready(board)
    board.write(frame)
    assert status(board) & Status.PROTOCOL_ERROR


def test_the_reset_flag_stops_motors_until_cleared(
    board: MotoronEmulator, clock: FakeClock
) -> None:
    board.write(p.set_speed(1, 400, now=True))
    clock.advance(0.01)
    board.advance()
    assert board.current_speed(1) == 0  # reset flag is in the default error mask
    board.write(p.clear_latched_status_flags(Status.RESET))
    clock.advance(0.01)
    board.advance()
    assert board.current_speed(1) == 400
    board.write(p.simple(Cmd.REINITIALIZE))
    assert status(board) & Status.RESET and board.current_speed(1) == 0


def test_command_timeout_with_the_latched_bit_keeps_the_board_stopped(
    board: MotoronEmulator, clock: FakeClock
) -> None:
    ready(board)
    board.write(p.set_speed(1, 600, now=True))
    clock.advance(0.05)
    assert board.current_speed(1) == 600
    clock.advance(0.06)  # 110 ms without a command
    board.advance()
    assert board.current_speed(1) == 0
    flags = status(board)  # a valid command: clears the live bit, not the latched one
    assert flags & Status.COMMAND_TIMEOUT_LATCHED and flags & Status.ERROR_ACTIVE
    board.write(p.set_speed(1, 600))
    clock.advance(0.05)
    board.advance()
    assert board.current_speed(1) == 0  # still stopped: the host has not re-armed it
    board.write(p.clear_latched_status_flags(Status.COMMAND_TIMEOUT_LATCHED))
    clock.advance(0.01)
    board.advance()
    assert board.current_speed(1) == 600


def test_default_mask_resumes_after_a_timeout(board: MotoronEmulator, clock: FakeClock) -> None:
    """The trap motoron.md warns about: with Pololu's default mask, motion resumes by itself."""
    board.write(p.clear_latched_status_flags(Status.RESET))
    board.write(p.set_speed(2, -300, now=True))
    clock.advance(1.6)
    board.advance()
    assert board.current_speed(2) == 0
    status(board)
    clock.advance(0.01)
    board.advance()
    assert board.current_speed(2) == -300


def test_acceleration_and_deceleration_limits(board: MotoronEmulator, clock: FakeClock) -> None:
    ready(board)
    board.write(p.set_variable(1, MotorVar.MAX_ACCEL_FORWARD, 100))
    board.write(p.set_variable(1, MotorVar.MAX_DECEL_FORWARD, 200))
    board.write(p.set_speed(1, 800))
    clock.advance(0.05)  # 5 x 10 ms at 100 per 10 ms
    board.advance()
    assert board.current_speed(1) == 500
    clock.advance(0.05)
    board.write(p.set_speed(1, 0))
    assert board.current_speed(1) == 800
    clock.advance(0.02)  # 2 x 10 ms at 200
    board.advance()
    assert board.current_speed(1) == 400


def test_reversal_decelerates_through_zero(board: MotoronEmulator, clock: FakeClock) -> None:
    ready(board)
    for off in (MotorVar.MAX_DECEL_FORWARD, MotorVar.MAX_ACCEL_REVERSE):
        board.write(p.set_variable(1, off, 100))
    board.write(p.set_speed(1, 300, now=True))
    board.write(p.set_speed(1, -300))
    speeds = []
    for _ in range(8):
        clock.advance(0.01)
        board.advance()
        speeds.append(board.current_speed(1))
    assert speeds[:3] == [200, 100, 0]
    assert speeds[-1] == -300


def test_coast_now_and_variables_round_trip(board: MotoronEmulator) -> None:
    ready(board)
    board.write(p.set_all_speeds([500, -500], now=True))
    board.write(p.get_variables(1, MotorVar.TARGET_SPEED, 2))
    assert int.from_bytes(p.check_response(board.read(3)), "little", signed=True) == 500
    board.write(p.simple(Cmd.COAST_NOW))
    assert (board.current_speed(1), board.current_speed(2)) == (0, 0)


def test_crc_can_be_turned_off(board: MotoronEmulator) -> None:
    board.write(bytes.fromhex("8B 04 7B 43"))
    board.write(p.get_variables(0, Var.STATUS_FLAGS, 2, crc=False))
    assert board.read(2) == bytes.fromhex("00 22")  # reset + error active, no CRC byte
    board.write(p.simple(Cmd.REINITIALIZE))  # always sent with a CRC: still works
    assert board.crc_commands


def test_injected_faults(board: MotoronEmulator, clock: FakeClock) -> None:
    ready(board)
    board.write(p.set_speed(1, 400, now=True))
    board.inject_motor_fault(1)
    board.advance()
    assert board.current_speed(1) == 0 and status(board) & Status.MOTOR_FAULTING
    board.write(p.clear_motor_fault())
    assert status(board) & Status.MOTOR_FAULTING  # the cause is still there
    board.inject_motor_fault(1, active=False)
    board.write(p.clear_motor_fault())
    assert not status(board) & Status.MOTOR_FAULTING
    board.inject_brown_out(3.0)
    assert status(board) & Status.NO_POWER
    board.corrupt_replies = True
    board.write(p.get_variables(0, Var.STATUS_FLAGS, 2))
    with pytest.raises(p.ResponseError):
        p.check_response(board.read(3))
    board.inject_reset()
    board.corrupt_replies = False
    assert status(board) & Status.RESET


def test_bus_routes_nacks_and_general_call(clock: FakeClock) -> None:
    a, b = MotoronEmulator(0x10, clock), MotoronEmulator(0x11, clock)
    bus = SimI2CBus([a, b])
    bus.i2c_rdwr(i2c_msg.write(0, p.clear_latched_status_flags(Status.RESET)))
    assert not a.latched & Status.RESET and not b.latched & Status.RESET
    with pytest.raises(OSError) as e:
        bus.i2c_rdwr(i2c_msg.write(0x12, p.simple(Cmd.COAST_NOW)))
    assert e.value.errno == errno.EREMOTEIO
    bus.nack(0x11)
    with pytest.raises(OSError):
        bus.i2c_rdwr(i2c_msg.write(0x11, p.simple(Cmd.COAST_NOW)))
    bus.i2c_rdwr(i2c_msg.write(0x10, p.get_variables(0, Var.STATUS_FLAGS, 2)))
    msg = i2c_msg.read(0x10, 3)
    bus.i2c_rdwr(msg)
    assert bytes(msg) == bytes.fromhex("00 00 00")


def test_logging_bus_writes_json_lines(clock: FakeClock) -> None:
    out = io.StringIO()
    bus = LoggingBus(SimI2CBus([MotoronEmulator(0x10, clock)]), out, clock=clock)
    bus.i2c_rdwr(i2c_msg.write(0x10, p.set_variable(0, Var.ERROR_MASK, 0)))
    bus.i2c_rdwr(i2c_msg.write(0x10, bytes.fromhex("9A 00 01 02 55")))
    bus.i2c_rdwr(i2c_msg.read(0x10, 3))
    with pytest.raises(OSError):
        bus.i2c_rdwr(i2c_msg.write(0x20, b"\xa5\x3d"))
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert lines[1] == {"t": 1000.0, "addr": 16, "op": "write", "data": "9a 00 01 02 55"}
    assert lines[2] == {"t": 1000.0, "addr": 16, "op": "read", "data": "00 02 13"}
    assert lines[3]["addr"] == 0x20 and "error" in lines[3]


@given(st.lists(st.tuples(st.booleans(), st.binary(max_size=12)), max_size=30))
def test_arbitrary_traffic_never_breaks_the_emulator(traffic: list[tuple[bool, bytes]]) -> None:
    """Garbage on the bus sets flags, as on a board; it never raises and never corrupts state."""
    t = [0.0]
    board = MotoronEmulator(0x10, lambda: t[0])
    for is_read, data in traffic:
        t[0] += 0.001
        if is_read:
            assert len(board.read(len(data) + 1)) == len(data) + 1
        else:
            board.write(data)
    assert 0 <= board.status <= 0xFFFF
    assert all(-800 <= board.current_speed(i) <= 800 for i in (1, 2))
