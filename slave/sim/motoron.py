"""A Motoron M2H18v18 emulator that parses and produces the bytes a real board does.

It is fed the bytes of I2C writes and answers I2C reads, exactly as a board on the bus:

* command framing and CRC-7 from :mod:`flexbridge.slave.motoron.protocol`; a command
  whose CRC is wrong is ignored and sets the CRC-error flag; a bad byte (an unknown
  command, a command byte inside a command, a bad motor number, offset or inverted
  byte) sets the protocol-error flag;
* a read with no response pending, or past its end, returns 0xAA bytes; writing any
  byte discards a pending response;
* the status flags, error mask and error response: while ``status & error_mask`` is
  non-zero the motors are stopped (decelerating within limits, or at once for the
  ``*_NOW`` responses) and restart toward their targets once it clears;
* the command timeout: no valid command for the timeout sets the live and the latched
  timeout bits; the next valid command clears the live one only, so with the latched
  bit in the error mask a timed-out board stays stopped until the host clears it;
* acceleration and deceleration limits (speed change per 10 ms, 0 = none), the reset
  flag after power-up, Reinitialize and Reset, and the no-power flag under low VIN.

Time comes from an injected clock (seconds); the emulator catches up on every bus access
and whenever :meth:`advance` is called by the plant. Faults are injected through the
``inject_*`` methods and :attr:`corrupt_replies`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.protocol import Cmd, MotorVar, Status, Var

# The status bits as plain ints: IntFlag arithmetic was a quarter of the bench's CPU.
_COMMAND_TIMEOUT = int(Status.COMMAND_TIMEOUT)
_COMMAND_TIMEOUT_LATCHED = int(Status.COMMAND_TIMEOUT_LATCHED)
_CRC_ERROR = int(Status.CRC_ERROR)
_ERROR_ACTIVE = int(Status.ERROR_ACTIVE)
_MOTOR_DRIVING = int(Status.MOTOR_DRIVING)
_MOTOR_FAULTING = int(Status.MOTOR_FAULTING)
_MOTOR_FAULT_LATCHED = int(Status.MOTOR_FAULT_LATCHED)
_MOTOR_OUTPUT_ENABLED = int(Status.MOTOR_OUTPUT_ENABLED)
_NO_POWER = int(Status.NO_POWER)
_NO_POWER_LATCHED = int(Status.NO_POWER_LATCHED)
_PROTOCOL_ERROR = int(Status.PROTOCOL_ERROR)
_RESET = int(Status.RESET)


Clock = Callable[[], float]

PRODUCT_ID = 0x00CC
"""Product id this emulator reports (the M2H's real id is not in the reference)."""
FIRMWARE = (1, 4)
"""Firmware version (major, minor) reported, BCD-encoded on the wire."""
NO_POWER_BELOW_V = 4.5
"""VIN under which the board reports no power."""

# Motor variables the emulator stores: offset -> (size in bytes, signed, max value).
_MOTOR_VARS: dict[int, tuple[int, bool, int]] = {
    MotorVar.PWM_MODE: (1, False, 8),
    MotorVar.TARGET_SPEED: (2, True, p.SPEED_MAX),
    MotorVar.TARGET_BRAKE_AMOUNT: (2, False, p.BRAKE_MAX),
    MotorVar.CURRENT_SPEED: (2, True, p.SPEED_MAX),
    MotorVar.BUFFERED_SPEED: (2, True, p.SPEED_MAX),
    MotorVar.MAX_ACCEL_FORWARD: (2, False, p.ACCEL_MAX),
    MotorVar.MAX_ACCEL_REVERSE: (2, False, p.ACCEL_MAX),
    MotorVar.MAX_DECEL_FORWARD: (2, False, p.ACCEL_MAX),
    MotorVar.MAX_DECEL_REVERSE: (2, False, p.ACCEL_MAX),
    MotorVar.STARTING_SPEED_FORWARD: (2, False, p.SPEED_MAX),
    MotorVar.STARTING_SPEED_REVERSE: (2, False, p.SPEED_MAX),
    MotorVar.DIRECTION_CHANGE_DELAY_FORWARD: (1, False, 250),
    MotorVar.DIRECTION_CHANGE_DELAY_REVERSE: (1, False, 250),
    MotorVar.MAX_DECEL_TEMPORARY: (2, False, p.ACCEL_MAX),
    MotorVar.CURRENT_LIMIT: (2, False, 1000),
    MotorVar.CURRENT_SENSE_RAW: (2, False, 1023),
    MotorVar.CURRENT_SENSE_SPEED: (2, True, p.SPEED_MAX),
    MotorVar.CURRENT_SENSE_PROCESSED: (2, False, 0xFFFF),
    MotorVar.CURRENT_SENSE_OFFSET: (1, False, 255),
    MotorVar.CURRENT_SENSE_MINIMUM_DIVISOR: (1, False, 200),
}
# Variables the host may not write (the board measures them).
_READ_ONLY = {
    MotorVar.CURRENT_SPEED,
    MotorVar.CURRENT_SENSE_RAW,
    MotorVar.CURRENT_SENSE_SPEED,
    MotorVar.CURRENT_SENSE_PROCESSED,
}
_GENERAL_WRITABLE: dict[int, int] = {
    Var.COMMAND_TIMEOUT: p.COMMAND_TIMEOUT_MAX_MS // p.COMMAND_TIMEOUT_UNIT_MS,
    Var.ERROR_RESPONSE: 3,
    Var.ERROR_MASK: p.ERROR_MASK_MAX,
}


@dataclass
class _Motor:
    vars: dict[int, int] = field(default_factory=lambda: dict.fromkeys(_MOTOR_VARS, 0))
    speed: float = 0.0  # current speed, unrounded, as the ramp integrates it
    faulting: bool = False  # the driver reports a fault and its outputs are off
    fault_cause: bool = False  # the injected condition behind it
    current_a: float = 0.0  # set by the plant: the motor's current, for current sense

    def __post_init__(self) -> None:
        self.vars[MotorVar.CURRENT_SENSE_OFFSET] = 15


class MotoronEmulator:
    """One emulated board. Feed it writes with :meth:`write`, answer reads with :meth:`read`."""

    def __init__(self, address: int, clock: Clock, *, vin_volts: float = 12.0) -> None:
        """Create a board at 7-bit ``address``, powered up (its reset flag set)."""
        self.address = address
        self._clock = clock
        self.vin_volts = vin_volts
        self.corrupt_replies = False
        """When True, every response goes out with its CRC byte flipped."""
        self.motors = [_Motor(), _Motor()]
        self._power_up()

    # --- state ---

    def _power_up(self) -> None:
        now = self._clock()
        self.protocol_options = p.DEFAULT_PROTOCOL_OPTIONS
        self.latched = _RESET
        self.command_timeout_units = 1500 // p.COMMAND_TIMEOUT_UNIT_MS
        self.error_response = p.ErrorResponse.COAST
        self.error_mask = p.DEFAULT_ERROR_MASK
        # a hardware fault outlives a reset: the driver faults again while its cause lasts
        self.motors = [
            _Motor(fault_cause=m.fault_cause, faulting=m.fault_cause) for m in self.motors
        ]
        self._last_valid = now
        self._last_update = now
        self._timed_out = False
        self._command: int | None = None
        self._data: list[int] = []
        self._pending = b""

    @property
    def crc_commands(self) -> bool:
        """Whether commands must carry a CRC byte."""
        return bool(self.protocol_options & p.PROTOCOL_CRC_FOR_COMMANDS)

    @property
    def crc_responses(self) -> bool:
        """Whether responses carry a CRC byte."""
        return bool(self.protocol_options & p.PROTOCOL_CRC_FOR_RESPONSES)

    @property
    def general_call(self) -> bool:
        """Whether the board listens to the I2C general-call address 0."""
        return bool(self.protocol_options & p.PROTOCOL_I2C_GENERAL_CALL)

    @property
    def status(self) -> int:
        """The status-flag word as the board reports it now."""
        live = 0
        if self._timed_out:
            live |= _COMMAND_TIMEOUT
        if any(m.faulting for m in self.motors):
            live |= _MOTOR_FAULTING
        if self.vin_volts < NO_POWER_BELOW_V:
            live |= _NO_POWER
        flags = self.latched | live
        if flags & self.error_mask:
            flags |= _ERROR_ACTIVE
        if any(round(m.speed) != 0 for m in self.motors):
            flags |= _MOTOR_DRIVING | _MOTOR_OUTPUT_ENABLED
        elif any(m.vars[MotorVar.TARGET_BRAKE_AMOUNT] for m in self.motors) and not (
            flags & _ERROR_ACTIVE
        ):
            flags |= _MOTOR_OUTPUT_ENABLED
        return flags

    @property
    def error_active(self) -> bool:
        """Whether a masked error is stopping the motors."""
        return bool(self.status & _ERROR_ACTIVE)

    def current_speed(self, motor: int) -> int:
        """Motor 1 or 2's current speed, -800..800: the duty the plant sees."""
        return round(self.motors[motor - 1].speed)

    def target_speed(self, motor: int) -> int:
        """Motor 1 or 2's target speed."""
        return self.motors[motor - 1].vars[MotorVar.TARGET_SPEED]

    def set_motor_current(self, motor: int, amps: float) -> None:
        """The plant's motor current, which the board's current sense then reports."""
        self.motors[motor - 1].current_a = amps

    # --- fault injection ---

    def inject_motor_fault(self, motor: int, active: bool = True) -> None:
        """Start (or end) a fault condition on motor 1 or 2's driver.

        While the condition lasts the driver reports a fault; once it ends, the fault is
        still reported until the host sends Clear motor fault.
        """
        m = self.motors[motor - 1]
        m.fault_cause = active
        if active:
            m.faulting = True
            self.latched |= _MOTOR_FAULT_LATCHED

    def inject_brown_out(self, volts: float) -> None:
        """Drop VIN to ``volts``; under 4.5 V the board reports no power."""
        self.vin_volts = volts
        self.advance()

    def inject_reset(self) -> None:
        """A spontaneous reset: every setting back to default and the reset flag set."""
        self._power_up()

    # --- the bus side ---

    def write(self, data: bytes) -> None:
        """Receive the bytes of one I2C write."""
        self.advance()
        if data:
            self._pending = b""  # any written byte discards a pending response
        for byte in data:
            self._receive(byte)

    def read(self, length: int) -> bytes:
        """Answer an I2C read of ``length`` bytes (0xAA where nothing is pending)."""
        self.advance()
        out = self._pending[:length]
        self._pending = self._pending[length:]
        return out + bytes([p.NO_RESPONSE_BYTE]) * (length - len(out))

    def _receive(self, byte: int) -> None:
        if byte & 0x80:
            if self._command is not None:
                self.latched |= _PROTOCOL_ERROR  # a command cut short by another
            self._data = []
            known = byte in p.DATA_LENGTH
            self._command = byte if known else None
            if not known:
                self.latched |= _PROTOCOL_ERROR  # its data bytes are then ignored
                return
        else:
            if self._command is None:
                return  # a surplus data byte, ignored
            self._data.append(byte)
        assert self._command is not None
        need = p.DATA_LENGTH[self._command] + (1 if self.crc_commands else 0)
        if len(self._data) < need:
            return
        command, data = self._command, self._data
        self._command, self._data = None, []
        if self.crc_commands:
            if data[-1] != p.crc7([command, *data[:-1]]):
                self.latched |= _CRC_ERROR
                return
            data = data[:-1]
        if self._execute(command, data):
            self._last_valid = self._clock()
            self._timed_out = False
        else:
            self.latched |= _PROTOCOL_ERROR

    def _respond(self, data: bytes) -> None:
        wire = p.response(data, crc=self.crc_responses)
        if self.corrupt_replies and wire:
            wire = wire[:-1] + bytes([wire[-1] ^ 0x01])
        self._pending = wire

    # --- commands ---

    def _execute(self, command: int, d: list[int]) -> bool:  # noqa: PLR0912 - a dispatch table
        """Carry out one well-framed command; False when its arguments are invalid."""
        if command == Cmd.GET_FIRMWARE_VERSION:
            major, minor = FIRMWARE
            self._respond(PRODUCT_ID.to_bytes(2, "little") + bytes([_bcd(minor), _bcd(major)]))
        elif command == Cmd.SET_PROTOCOL_OPTIONS:
            if d[1] != ~d[0] & 0x7F:
                return False
            self.protocol_options = d[0] & 0x07
        elif command in (Cmd.REINITIALIZE, Cmd.RESET):
            self._power_up()
        elif command == Cmd.GET_VARIABLES:
            motor, offset, length = d
            if motor > p.MOTORS_PER_BOARD or not 1 <= length <= 32:
                return False
            self._respond(
                self._variable_bytes(motor)[offset : offset + length].ljust(length, b"\0")
            )
        elif command == Cmd.SET_VARIABLE:
            return self._set_variable(d[0], d[1], p.unpack14(d[2], d[3]))
        elif command == Cmd.COAST_NOW:
            for m in self.motors:
                m.vars[MotorVar.TARGET_SPEED] = 0
                m.vars[MotorVar.TARGET_BRAKE_AMOUNT] = 0
                m.speed = 0.0
        elif command == Cmd.CLEAR_MOTOR_FAULT:
            for m in self.motors:
                m.faulting = m.fault_cause  # a retry succeeds once the cause is gone
        elif command == Cmd.CLEAR_LATCHED_STATUS_FLAGS:
            self.latched &= ~(d[0] | d[1] << 7) & p.LATCHED_MASK
        elif command == Cmd.SET_LATCHED_STATUS_FLAGS:
            self.latched |= (d[0] | d[1] << 7) & p.LATCHED_MASK
        elif command in (Cmd.SET_BRAKING, Cmd.SET_BRAKING_NOW):
            if not 1 <= d[0] <= p.MOTORS_PER_BOARD:
                return False
            m = self.motors[d[0] - 1]
            m.vars[MotorVar.TARGET_SPEED] = 0
            m.vars[MotorVar.TARGET_BRAKE_AMOUNT] = min(p.unpack14(d[1], d[2]), p.BRAKE_MAX)
            if command == Cmd.SET_BRAKING_NOW:
                m.speed = 0.0
        elif command in (Cmd.SET_SPEED, Cmd.SET_SPEED_NOW, Cmd.SET_BUFFERED_SPEED):
            if not 1 <= d[0] <= p.MOTORS_PER_BOARD:
                return False
            self._set_speed(d[0], _clamp_speed(p.unpack14(d[1], d[2], signed=True)), command)
        elif command in (Cmd.SET_ALL_SPEEDS, Cmd.SET_ALL_SPEEDS_NOW, Cmd.SET_ALL_BUFFERED_SPEEDS):
            single = {
                Cmd.SET_ALL_SPEEDS: Cmd.SET_SPEED,
                Cmd.SET_ALL_SPEEDS_NOW: Cmd.SET_SPEED_NOW,
                Cmd.SET_ALL_BUFFERED_SPEEDS: Cmd.SET_BUFFERED_SPEED,
            }[Cmd(command)]
            for i in range(p.MOTORS_PER_BOARD):
                speed = _clamp_speed(p.unpack14(d[2 * i], d[2 * i + 1], signed=True))
                self._set_speed(i + 1, speed, single)
        elif command in (Cmd.SET_ALL_SPEEDS_USING_BUFFERS, Cmd.SET_ALL_SPEEDS_NOW_USING_BUFFERS):
            now = command == Cmd.SET_ALL_SPEEDS_NOW_USING_BUFFERS
            for i, m in enumerate(self.motors):
                self._set_speed(
                    i + 1,
                    m.vars[MotorVar.BUFFERED_SPEED],
                    Cmd.SET_SPEED_NOW if now else Cmd.SET_SPEED,
                )
        # RESET_COMMAND_TIMEOUT: a valid command, nothing else to do
        return True

    def _set_speed(self, motor: int, speed: int, how: int) -> None:
        m = self.motors[motor - 1]
        if how == Cmd.SET_BUFFERED_SPEED:
            m.vars[MotorVar.BUFFERED_SPEED] = speed
            return
        m.vars[MotorVar.TARGET_SPEED] = speed
        m.vars[MotorVar.TARGET_BRAKE_AMOUNT] = p.BRAKE_MAX
        if how == Cmd.SET_SPEED_NOW and not self.error_active:
            m.speed = float(speed)

    def _set_variable(self, motor: int, offset: int, value: int) -> bool:
        if motor == 0:
            if offset not in _GENERAL_WRITABLE:
                return False
            value = min(value, _GENERAL_WRITABLE[offset])
            if offset == Var.COMMAND_TIMEOUT:
                self.command_timeout_units = value
            elif offset == Var.ERROR_RESPONSE:
                self.error_response = p.ErrorResponse(value)
            else:
                self.error_mask = value
            return True
        if motor > p.MOTORS_PER_BOARD or offset not in _MOTOR_VARS or offset in _READ_ONLY:
            return False
        _, signed, top = _MOTOR_VARS[offset]
        if signed:
            value = p.unpack14(value & 0x7F, value >> 7, signed=True)
            value = max(-top, min(top, value))
        else:
            value = min(value, top)
        self.motors[motor - 1].vars[offset] = value
        return True

    def _variable_bytes(self, motor: int) -> bytes:
        if motor == 0:
            out = bytearray(p.GENERAL_VAR_BYTES)
            out[Var.PROTOCOL_OPTIONS] = self.protocol_options
            out[Var.STATUS_FLAGS : Var.STATUS_FLAGS + 2] = self.status.to_bytes(2, "little")
            out[Var.VIN_VOLTAGE : Var.VIN_VOLTAGE + 2] = p.vin_raw(self.vin_volts).to_bytes(
                2, "little"
            )
            timeout = self.command_timeout_units.to_bytes(2, "little")
            out[Var.COMMAND_TIMEOUT : Var.COMMAND_TIMEOUT + 2] = timeout
            out[Var.ERROR_RESPONSE] = int(self.error_response)
            out[Var.ERROR_MASK : Var.ERROR_MASK + 2] = self.error_mask.to_bytes(2, "little")
            out[Var.JUMPER_STATE] = 2  # jumper off
            return bytes(out)
        m = self.motors[motor - 1]
        self._sense(m)
        out = bytearray(p.MOTOR_VAR_BYTES)
        for offset, (size, signed, _) in _MOTOR_VARS.items():
            value = round(m.speed) if offset == MotorVar.CURRENT_SPEED else m.vars[offset]
            out[offset : offset + size] = value.to_bytes(size, "little", signed=signed)
        return bytes(out)

    def _sense(self, m: _Motor) -> None:
        counts = round(abs(m.current_a) * 1000 / p.CURRENT_MA_PER_COUNT)
        m.vars[MotorVar.CURRENT_SENSE_PROCESSED] = min(counts, 0xFFFF)
        m.vars[MotorVar.CURRENT_SENSE_RAW] = min(
            1023, m.vars[MotorVar.CURRENT_SENSE_OFFSET] + counts
        )
        m.vars[MotorVar.CURRENT_SENSE_SPEED] = round(m.speed)

    # --- time ---

    def advance(self, now: float | None = None) -> None:
        """Catch up: the command timeout, the no-power latch, the ramps.

        Up to the clock, or to ``now`` (the end of a step of the plant's).
        """
        now = self._clock() if now is None else now
        dt = now - self._last_update
        if dt < 0:
            return
        self._last_update = now
        timeout_s = self.command_timeout_units * p.COMMAND_TIMEOUT_UNIT_MS / 1000
        if timeout_s > 0 and now - self._last_valid >= timeout_s:
            self._timed_out = True
            self.latched |= _COMMAND_TIMEOUT_LATCHED
        if self.vin_volts < NO_POWER_BELOW_V:
            self.latched |= _NO_POWER_LATCHED
        stopping = self.error_active
        for m in self.motors:
            if m.faulting:
                m.speed = 0.0
                continue
            target = 0.0 if stopping else float(m.vars[MotorVar.TARGET_SPEED])
            immediate = stopping and self.error_response in (
                p.ErrorResponse.COAST_NOW,
                p.ErrorResponse.BRAKE_NOW,
            )
            m.speed = target if immediate else self._ramp(m, target, dt)

    @staticmethod
    def _ramp(m: _Motor, target: float, dt: float) -> float:
        """One ramp step toward ``target``, with this motor's four limits."""
        v = m.vars
        return p.ramp(
            m.speed,
            target,
            dt,
            accel=(v[MotorVar.MAX_ACCEL_FORWARD], v[MotorVar.MAX_ACCEL_REVERSE]),
            decel=(v[MotorVar.MAX_DECEL_FORWARD], v[MotorVar.MAX_DECEL_REVERSE]),
        )


def _bcd(value: int) -> int:
    return (value // 10) << 4 | value % 10


def _clamp_speed(speed: int) -> int:
    return max(-p.SPEED_MAX, min(p.SPEED_MAX, speed))
