"""The Pololu Motoron I2C protocol: frames, CRC-7, status flags (``docs/motoron.md``).

Pure functions: they build the exact bytes a command puts on the bus and check the bytes
a board sends back. The driver (:mod:`flexbridge.slave.motoron.driver`) and the emulator
(:mod:`flexbridge.slave.sim.motoron`) both use them, so the two cannot disagree about
framing; the tests pin both to the vectors in the reference, byte for byte.

Framing: a command byte (MSB set), data bytes (MSB clear, values packed 7 bits at a
time, low part first), then, while command CRC is on, one CRC-7 byte over all of them.
A response is its data bytes followed, while response CRC is on, by a CRC-7 byte over
the data bytes only.

Every command of the board's set has its builder here, also those the slave never sends
(buffered speeds, setting latched flags): the emulator must answer each as a board does,
and the reference's test vectors pin each builder byte for byte.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Sequence

# --- CRC-7: polynomial 0x91 as Pololu writes it (LSB first), init 0, no final XOR ---


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc ^ 0x91) if crc & 1 else crc) >> 1
        table.append(crc)
    return tuple(table)


CRC_TABLE = _crc_table()


def crc7(data: Iterable[int]) -> int:
    """The Motoron CRC-7 of ``data``, 0..0x7F."""
    crc = 0
    for byte in data:
        crc = CRC_TABLE[crc ^ byte]
    return crc


# --- commands ---


class Cmd(enum.IntEnum):
    """Command bytes."""

    GET_FIRMWARE_VERSION = 0x87
    SET_PROTOCOL_OPTIONS = 0x8B
    REINITIALIZE = 0x96
    RESET = 0x99
    GET_VARIABLES = 0x9A
    SET_VARIABLE = 0x9C
    COAST_NOW = 0xA5
    CLEAR_MOTOR_FAULT = 0xA6
    CLEAR_LATCHED_STATUS_FLAGS = 0xA9
    SET_LATCHED_STATUS_FLAGS = 0xAC
    SET_BRAKING = 0xB1
    SET_BRAKING_NOW = 0xB2
    SET_SPEED = 0xD1
    SET_SPEED_NOW = 0xD2
    SET_BUFFERED_SPEED = 0xD4
    SET_ALL_SPEEDS = 0xE1
    SET_ALL_SPEEDS_NOW = 0xE2
    SET_ALL_BUFFERED_SPEEDS = 0xE4
    SET_ALL_SPEEDS_USING_BUFFERS = 0xF0
    SET_ALL_SPEEDS_NOW_USING_BUFFERS = 0xF3
    RESET_COMMAND_TIMEOUT = 0xF5


MOTORS_PER_BOARD = 2
"""The M2H18v18 is a dual-channel controller."""

DATA_LENGTH: dict[int, int] = {
    Cmd.GET_FIRMWARE_VERSION: 0,
    Cmd.SET_PROTOCOL_OPTIONS: 2,
    Cmd.REINITIALIZE: 0,
    Cmd.RESET: 0,
    Cmd.GET_VARIABLES: 3,
    Cmd.SET_VARIABLE: 4,
    Cmd.COAST_NOW: 0,
    Cmd.CLEAR_MOTOR_FAULT: 1,
    Cmd.CLEAR_LATCHED_STATUS_FLAGS: 2,
    Cmd.SET_LATCHED_STATUS_FLAGS: 2,
    Cmd.SET_BRAKING: 3,
    Cmd.SET_BRAKING_NOW: 3,
    Cmd.SET_SPEED: 3,
    Cmd.SET_SPEED_NOW: 3,
    Cmd.SET_BUFFERED_SPEED: 3,
    Cmd.SET_ALL_SPEEDS: 2 * MOTORS_PER_BOARD,
    Cmd.SET_ALL_SPEEDS_NOW: 2 * MOTORS_PER_BOARD,
    Cmd.SET_ALL_BUFFERED_SPEEDS: 2 * MOTORS_PER_BOARD,
    Cmd.SET_ALL_SPEEDS_USING_BUFFERS: 0,
    Cmd.SET_ALL_SPEEDS_NOW_USING_BUFFERS: 0,
    Cmd.RESET_COMMAND_TIMEOUT: 0,
}
"""Data bytes each command takes on an M2H (before the CRC byte)."""

PROTOCOL_CRC_FOR_COMMANDS = 0x01
PROTOCOL_CRC_FOR_RESPONSES = 0x02
PROTOCOL_I2C_GENERAL_CALL = 0x04
DEFAULT_PROTOCOL_OPTIONS = 0x07

SPEED_MAX = 800
"""Speeds run -800..800; +-800 is 100 % duty."""
BRAKE_MAX = 800
ACCEL_MAX = 6400
COMMAND_TIMEOUT_UNIT_MS = 4
COMMAND_TIMEOUT_MAX_MS = 65_000
VALUE14_MAX = 0x3FFF
NO_RESPONSE_BYTE = 0xAA
"""What a board returns for every byte read with no response pending."""


class Var(enum.IntEnum):
    """General variable offsets (Get variables with motor 0)."""

    PROTOCOL_OPTIONS = 0
    STATUS_FLAGS = 1
    VIN_VOLTAGE = 3
    COMMAND_TIMEOUT = 5
    ERROR_RESPONSE = 7
    ERROR_MASK = 8
    JUMPER_STATE = 10
    UART_FAULTS = 11


GENERAL_VAR_BYTES = 12


class MotorVar(enum.IntEnum):
    """Motor variable offsets (Get/Set variables with motor 1 or 2)."""

    PWM_MODE = 1
    TARGET_SPEED = 2
    TARGET_BRAKE_AMOUNT = 4
    CURRENT_SPEED = 6
    BUFFERED_SPEED = 8
    MAX_ACCEL_FORWARD = 10
    MAX_ACCEL_REVERSE = 12
    MAX_DECEL_FORWARD = 14
    MAX_DECEL_REVERSE = 16
    STARTING_SPEED_FORWARD = 18
    STARTING_SPEED_REVERSE = 20
    DIRECTION_CHANGE_DELAY_FORWARD = 22
    DIRECTION_CHANGE_DELAY_REVERSE = 23
    MAX_DECEL_TEMPORARY = 24
    CURRENT_LIMIT = 26
    CURRENT_SENSE_RAW = 28
    CURRENT_SENSE_SPEED = 30
    CURRENT_SENSE_PROCESSED = 32
    CURRENT_SENSE_OFFSET = 34
    CURRENT_SENSE_MINIMUM_DIVISOR = 35


MOTOR_VAR_BYTES = 36


class ErrorResponse(enum.IntEnum):
    """What a board does when a masked error is active."""

    COAST = 0
    BRAKE = 1
    COAST_NOW = 2
    BRAKE_NOW = 3


class Status(enum.IntFlag):
    """Status-flag bits (general variable 1). Bits 0-9 latch; 10-15 are live."""

    PROTOCOL_ERROR = 1 << 0
    CRC_ERROR = 1 << 1
    COMMAND_TIMEOUT_LATCHED = 1 << 2
    MOTOR_FAULT_LATCHED = 1 << 3
    NO_POWER_LATCHED = 1 << 4
    UART_ERROR = 1 << 5
    RESET = 1 << 9
    COMMAND_TIMEOUT = 1 << 10
    MOTOR_FAULTING = 1 << 11
    NO_POWER = 1 << 12
    ERROR_ACTIVE = 1 << 13
    MOTOR_OUTPUT_ENABLED = 1 << 14
    MOTOR_DRIVING = 1 << 15


LATCHED_MASK = 0x03FF
DEFAULT_ERROR_MASK = int(Status.COMMAND_TIMEOUT | Status.RESET)  # 0x0600
ERROR_MASK_MAX = 0x07FF

SAFE_ERROR_MASK = int(
    Status.PROTOCOL_ERROR
    | Status.CRC_ERROR
    | Status.COMMAND_TIMEOUT_LATCHED
    | Status.MOTOR_FAULT_LATCHED
    | Status.NO_POWER_LATCHED
    | Status.RESET
    | Status.COMMAND_TIMEOUT
)
"""0x061F: Pololu's careful mask. The latched timeout bit keeps a timed-out board stopped
until the host deliberately clears it, instead of resuming on the next valid command."""


# --- packing ---


def pack14(value: int) -> tuple[int, int]:
    """A 14-bit value (two's complement when negative) as two 7-bit bytes, low first."""
    return value & 0x7F, (value >> 7) & 0x7F


def unpack14(low: int, high: int, *, signed: bool = False) -> int:
    """The inverse of :func:`pack14`."""
    value = (low & 0x7F) | ((high & 0x7F) << 7)
    if signed and value & 0x2000:
        value -= 0x4000
    return value


def frame(command: int, data: Sequence[int] = (), *, crc: bool = True) -> bytes:
    """The bytes of one command: command byte, data bytes, CRC byte if ``crc``."""
    if not 0x80 <= command <= 0xFF:
        raise ValueError(f"command byte 0x{command:02X}: must have its MSB set")
    if any(not 0 <= b <= 0x7F for b in data):
        raise ValueError(f"data bytes {list(data)}: each must be 0..0x7F")
    body = bytes([command, *data])
    return body + bytes([crc7(body)]) if crc else body


def _check_motor(motor: int) -> None:
    if not 1 <= motor <= MOTORS_PER_BOARD:
        raise ValueError(f"motor {motor}: must be 1..{MOTORS_PER_BOARD}")


def _check_speed(speed: int) -> None:
    if not -SPEED_MAX <= speed <= SPEED_MAX:
        raise ValueError(f"speed {speed}: must be between -{SPEED_MAX} and {SPEED_MAX}")


def set_speed(motor: int, speed: int, *, now: bool = False, crc: bool = True) -> bytes:
    """Set one motor's target speed (-800..800); ``now`` skips the acceleration limits."""
    _check_motor(motor)
    _check_speed(speed)
    return frame(Cmd.SET_SPEED_NOW if now else Cmd.SET_SPEED, (motor, *pack14(speed)), crc=crc)


def set_buffered_speed(motor: int, speed: int, *, crc: bool = True) -> bytes:
    """Store one motor's buffered speed without moving it."""
    _check_motor(motor)
    _check_speed(speed)
    return frame(Cmd.SET_BUFFERED_SPEED, (motor, *pack14(speed)), crc=crc)


def _all_speeds(command: Cmd, speeds: Sequence[int], crc: bool) -> bytes:
    if len(speeds) != MOTORS_PER_BOARD:
        raise ValueError(f"speeds {list(speeds)}: an M2H takes exactly {MOTORS_PER_BOARD}")
    for s in speeds:
        _check_speed(s)
    return frame(command, [b for s in speeds for b in pack14(s)], crc=crc)


def set_all_speeds(speeds: Sequence[int], *, now: bool = False, crc: bool = True) -> bytes:
    """Set both motors' target speeds in one command (motor 1 first)."""
    return _all_speeds(Cmd.SET_ALL_SPEEDS_NOW if now else Cmd.SET_ALL_SPEEDS, speeds, crc)


def set_all_buffered_speeds(speeds: Sequence[int], *, crc: bool = True) -> bytes:
    """Store both motors' buffered speeds."""
    return _all_speeds(Cmd.SET_ALL_BUFFERED_SPEEDS, speeds, crc)


def set_braking(motor: int, amount: int, *, now: bool = False, crc: bool = True) -> bytes:
    """Brake one motor (0 coast .. 800 full brake), decelerating first unless ``now``."""
    _check_motor(motor)
    if not 0 <= amount <= BRAKE_MAX:
        raise ValueError(f"braking amount {amount}: must be 0..{BRAKE_MAX}")
    return frame(Cmd.SET_BRAKING_NOW if now else Cmd.SET_BRAKING, (motor, *pack14(amount)), crc=crc)


def get_variables(motor: int, offset: int, length: int, *, crc: bool = True) -> bytes:
    """Ask for ``length`` (1..32) bytes of motor ``motor``'s variables (0: general)."""
    if not 0 <= motor <= MOTORS_PER_BOARD:
        raise ValueError(f"motor {motor}: must be 0 (general) or 1..{MOTORS_PER_BOARD}")
    if not 0 <= offset <= 0x7F or not 1 <= length <= 32:
        raise ValueError(f"offset {offset}, length {length}: need 0..127 and 1..32")
    return frame(Cmd.GET_VARIABLES, (motor, offset, length), crc=crc)


def set_variable(motor: int, offset: int, value: int, *, crc: bool = True) -> bytes:
    """Write one 14-bit variable (the firmware clamps it to the variable's range)."""
    if not 0 <= motor <= MOTORS_PER_BOARD:
        raise ValueError(f"motor {motor}: must be 0 (general) or 1..{MOTORS_PER_BOARD}")
    if not 0 <= offset <= 0x7F or not 0 <= value <= VALUE14_MAX:
        raise ValueError(f"offset {offset}, value {value}: need 0..127 and 0..0x3FFF")
    return frame(Cmd.SET_VARIABLE, (motor, offset, *pack14(value)), crc=crc)


def set_protocol_options(options: int) -> bytes:
    """Set the protocol options; always sent with a CRC, which works in either mode."""
    if not 0 <= options <= 0x7F:
        raise ValueError(f"protocol options 0x{options:X}: must be 0..0x7F")
    return frame(Cmd.SET_PROTOCOL_OPTIONS, (options & 0x7F, ~options & 0x7F), crc=True)


def clear_latched_status_flags(flags: int, *, crc: bool = True) -> bytes:
    """Clear the given latched status bits (10-bit mask)."""
    if not 0 <= flags <= LATCHED_MASK:
        raise ValueError(f"flags 0x{flags:X}: only the latched bits 0x000..0x3FF")
    return frame(Cmd.CLEAR_LATCHED_STATUS_FLAGS, (flags & 0x7F, (flags >> 7) & 0x07), crc=crc)


def set_latched_status_flags(flags: int, *, crc: bool = True) -> bytes:
    """Set the given latched status bits (10-bit mask)."""
    if not 0 <= flags <= LATCHED_MASK:
        raise ValueError(f"flags 0x{flags:X}: only the latched bits 0x000..0x3FF")
    return frame(Cmd.SET_LATCHED_STATUS_FLAGS, (flags & 0x7F, (flags >> 7) & 0x07), crc=crc)


def clear_motor_fault(*, unconditional: bool = False, crc: bool = True) -> bytes:
    """Retry the motor drivers after a fault."""
    return frame(Cmd.CLEAR_MOTOR_FAULT, (1 if unconditional else 0,), crc=crc)


def simple(command: Cmd, *, crc: bool = True) -> bytes:
    """A command without data: firmware version, coast now, reset command timeout, ...

    Reinitialize and Reset are always sent with a CRC (Pololu's practice), so that they
    work whatever the board's CRC setting is.
    """
    if DATA_LENGTH[command] != 0:
        raise ValueError(f"{command.name} takes data bytes")
    return frame(command, (), crc=crc or command in (Cmd.REINITIALIZE, Cmd.RESET))


def command_timeout_value(timeout_ms: int) -> int:
    """The command-timeout variable for ``timeout_ms`` (4 ms units, rounded up)."""
    if not 1 <= timeout_ms <= COMMAND_TIMEOUT_MAX_MS:
        raise ValueError(f"command timeout {timeout_ms} ms: must be 1..{COMMAND_TIMEOUT_MAX_MS}")
    return -(-timeout_ms // COMMAND_TIMEOUT_UNIT_MS)


# --- responses ---


class ResponseError(ValueError):
    """A response whose CRC does not match its data (or all 0xAA: nothing was pending)."""


def check_response(raw: bytes, *, crc: bool = True) -> bytes:
    """The data bytes of a response, its CRC checked when ``crc``.

    Raises:
        ResponseError: the CRC does not match; the message says when every byte is 0xAA,
            which is what a board returns when no response was pending.
    """
    if not crc:
        return raw
    if len(raw) < 2:
        raise ResponseError(f"response {raw.hex(' ')}: too short to carry a CRC")
    data, got = raw[:-1], raw[-1]
    want = crc7(data)
    if got != want:
        hint = " (all 0xAA: no response was pending)" if set(raw) == {NO_RESPONSE_BYTE} else ""
        raise ResponseError(
            f"response {raw.hex(' ')}: CRC 0x{got:02X}, expected 0x{want:02X}{hint}"
        )
    return data


def response(data: bytes, *, crc: bool = True) -> bytes:
    """The bytes a board sends for response ``data`` (with its CRC when ``crc``)."""
    return data + bytes([crc7(data)]) if crc else data


# --- units (M2H18v18 on 3.3 V logic) ---

LOGIC_MV = 3300
VIN_DIVIDER = 1047 / 47
CURRENT_MA_PER_COUNT = LOGIC_MV * 25 / 512  # 161.13 mA per processed count (18v18, k = 1)


def vin_volts(raw: int, logic_mv: float = LOGIC_MV) -> float:
    """Supply voltage from the 10-bit VIN reading (raw 167 is about 12.0 V)."""
    return raw * logic_mv / 1024 * VIN_DIVIDER / 1000


def vin_raw(volts: float, logic_mv: float = LOGIC_MV) -> int:
    """The 10-bit VIN reading a board shows at ``volts`` (for the emulator)."""
    return max(0, min(1023, round(volts * 1000 / VIN_DIVIDER * 1024 / logic_mv)))


RAMP_PERIOD_S = 0.010
"""The acceleration and deceleration limits are speed change per 10 ms."""


def ramp(
    speed: float,
    target: float,
    dt: float,
    *,
    accel: tuple[int, int],
    decel: tuple[int, int],
) -> float:
    """A motor's speed after ``dt`` seconds toward ``target``, as the board's limits ramp it.

    ``accel`` and ``decel`` are (forward, reverse) limits in speed units per 10 ms; 0 is
    no limit. Deceleration applies while the speed shrinks toward zero, acceleration while
    it grows; a change of sign decelerates to zero first.
    """
    if speed == target:
        return speed
    same_side = (speed > 0 and target > 0) or (speed < 0 and target < 0)
    if speed != 0 and not (same_side and abs(target) > abs(speed)):
        limit = decel[0] if speed > 0 else decel[1]
        goal = target if same_side else 0.0
    else:
        limit = accel[0] if target > 0 else accel[1]
        goal = target
    if limit == 0:
        return goal
    step = limit * max(0.0, dt) / RAMP_PERIOD_S
    return min(goal, speed + step) if goal > speed else max(goal, speed - step)
