"""Driver for one Pololu Motoron M2H18v18 on an I2C bus (real ``smbus2.SMBus`` or simulated).

Every command is framed by :mod:`flexbridge.slave.motoron.protocol`. A command that
expects a response is one ``i2c_rdwr`` write followed by one raw ``i2c_rdwr`` read of the
response and its CRC; smbus2's register reads are never used, because the register byte
they write first wipes the pending response. Any I/O error, NACK or bad response CRC
raises :class:`MotorBusError` naming the address and the command.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from smbus2 import i2c_msg

from flexbridge.common.states import FaultCause
from flexbridge.slave.i2c import I2CBus
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.errors import BoardCheckError, MotorBusError
from flexbridge.slave.motoron.protocol import Cmd, MotorVar, Var

_NACK_ERRNOS = (errno.EIO, errno.EREMOTEIO)


@dataclass(frozen=True, slots=True)
class BoardSetup:
    """How INIT configures a board (the careful sequence of docs/motoron.md).

    Attributes:
        command_timeout_ms: the board's own command timeout; well under the 1.5 s default,
            so that a hung or dead slave stops the motors by itself.
        accel: max acceleration, both directions (speed change per 10 ms; 0 = none).
        decel: max deceleration, both directions.
        min_vin_v: the lowest motor supply voltage accepted.
        error_response: how the board stops on a masked error.
    """

    command_timeout_ms: int = 100
    accel: int = 140
    decel: int = 300
    min_vin_v: float = 9.0
    error_response: p.ErrorResponse = p.ErrorResponse.COAST


@dataclass(frozen=True, slots=True)
class FirmwareVersion:
    """What Get firmware version reports."""

    product_id: int
    major: int
    minor: int

    def __str__(self) -> str:
        """``major.minor`` as Pololu writes it, e.g. ``1.04``."""
        return f"{self.major}.{self.minor:02d}"


def _from_bcd(byte: int) -> int:
    return (byte >> 4) * 10 + (byte & 0x0F)


class Motoron:
    """One board at one address. Not thread-safe: one control loop owns the bus."""

    def __init__(
        self,
        bus: I2CBus,
        address: int,
        *,
        read_delay_s: float = 0.0,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """A driver for the board at 7-bit ``address`` on ``bus``.

        Args:
            bus: an object with smbus2's ``i2c_rdwr``.
            address: the board's 7-bit I2C address.
            read_delay_s: pause between a command and the read of its response. The Pi 5's
                I2C controller handles clock stretching, so 0 is right there; older Pis
                need Pololu's 0.0005 s.
            sleep: how to pause (injected for tests).
        """
        if not 0 < address < 0x78:
            raise ValueError(f"I2C address 0x{address:02X}: must be 0x01..0x77")
        self.bus = bus
        self.address = address
        self.read_delay_s = read_delay_s
        self._sleep = sleep
        self.protocol_options = p.DEFAULT_PROTOCOL_OPTIONS

    @property
    def _crc_commands(self) -> bool:
        return bool(self.protocol_options & p.PROTOCOL_CRC_FOR_COMMANDS)

    @property
    def _crc_responses(self) -> bool:
        return bool(self.protocol_options & p.PROTOCOL_CRC_FOR_RESPONSES)

    # --- transport ---

    def _write(self, name: str, frame: bytes) -> None:
        try:
            self.bus.i2c_rdwr(i2c_msg.write(self.address, frame))
        except OSError as e:
            raise MotorBusError(self.address, name, _describe(e)) from e

    def _query(self, name: str, frame: bytes, length: int) -> bytes:
        self._write(name, frame)
        if self.read_delay_s:
            self._sleep(self.read_delay_s)
        msg = i2c_msg.read(self.address, length + (1 if self._crc_responses else 0))
        try:
            self.bus.i2c_rdwr(msg)
        except OSError as e:
            raise MotorBusError(self.address, name, f"read failed: {_describe(e)}") from e
        try:
            return p.check_response(bytes(msg), crc=self._crc_responses)
        except p.ResponseError as e:
            raise MotorBusError(self.address, name, str(e)) from None

    # --- commands ---

    def firmware_version(self) -> FirmwareVersion:
        """Product id and firmware version."""
        data = self._query("get firmware version", p.simple(Cmd.GET_FIRMWARE_VERSION), 4)
        return FirmwareVersion(
            int.from_bytes(data[0:2], "little"), _from_bcd(data[3]), _from_bcd(data[2])
        )

    def reinitialize(self) -> None:
        """Soft reset: every variable to its default, the reset flag set, CRC back on."""
        self._write("reinitialize", p.simple(Cmd.REINITIALIZE))
        self.protocol_options = p.DEFAULT_PROTOCOL_OPTIONS

    def reset(self) -> None:
        """Full reset, as if its reset pin were pulsed.

        The board may reset before acknowledging the CRC byte; that NACK is expected and
        ignored. Wait at least 5 ms before talking to it again.
        """
        try:
            self.bus.i2c_rdwr(i2c_msg.write(self.address, p.simple(Cmd.RESET)))
        except OSError as e:
            if e.errno not in _NACK_ERRNOS:
                raise MotorBusError(self.address, "reset", _describe(e)) from e
        self.protocol_options = p.DEFAULT_PROTOCOL_OPTIONS

    def set_protocol_options(self, options: int) -> None:
        """Choose CRC on commands and responses and general-call listening."""
        self._write("set protocol options", p.set_protocol_options(options))
        self.protocol_options = options & 0x07

    def get_variables(self, motor: int, offset: int, length: int) -> bytes:
        """Raw variable bytes (little-endian) of motor ``motor`` (0: general)."""
        frame = p.get_variables(motor, offset, length, crc=self._crc_commands)
        return self._query(f"get variables {motor}/{offset}/{length}", frame, length)

    def set_variable(self, motor: int, offset: int, value: int) -> None:
        """Write a 14-bit variable (the board clamps it to the variable's range)."""
        frame = p.set_variable(motor, offset, value, crc=self._crc_commands)
        self._write(f"set variable {motor}/{offset} = {value}", frame)

    def status_flags(self) -> int:
        """The status-flag word."""
        return int.from_bytes(self.get_variables(0, Var.STATUS_FLAGS, 2), "little")

    def status_and_vin(self) -> tuple[int, float]:
        """The status flags and VIN in volts, in one transfer (they are adjacent)."""
        raw = self.get_variables(0, Var.STATUS_FLAGS, 4)
        return int.from_bytes(raw[0:2], "little"), p.vin_volts(int.from_bytes(raw[2:4], "little"))

    def vin_volts(self) -> float:
        """The motor supply voltage."""
        return p.vin_volts(int.from_bytes(self.get_variables(0, Var.VIN_VOLTAGE, 2), "little"))

    def current_speed(self, motor: int) -> int:
        """Motor 1 or 2's current speed, -800..800."""
        raw = self.get_variables(motor, MotorVar.CURRENT_SPEED, 2)
        return int.from_bytes(raw, "little", signed=True)

    def current_sense_amps(self, motor: int) -> float:
        """Motor 1 or 2's processed current-sense reading in amps (18v18, 3.3 V logic)."""
        raw = self.get_variables(motor, MotorVar.CURRENT_SENSE_PROCESSED, 2)
        return int.from_bytes(raw, "little") * p.CURRENT_MA_PER_COUNT / 1000

    def clear_latched_status_flags(self, flags: int) -> None:
        """Clear latched status bits, e.g. the reset flag or the latched timeout."""
        frame = p.clear_latched_status_flags(flags, crc=self._crc_commands)
        self._write(f"clear latched status flags 0x{flags:03X}", frame)

    def clear_motor_fault(self, *, unconditional: bool = False) -> None:
        """Retry the motor drivers after a fault."""
        frame = p.clear_motor_fault(unconditional=unconditional, crc=self._crc_commands)
        self._write("clear motor fault", frame)

    def set_command_timeout_ms(self, timeout_ms: int) -> None:
        """The board's own command timeout (4 ms resolution, rounded up)."""
        self.set_variable(0, Var.COMMAND_TIMEOUT, p.command_timeout_value(timeout_ms))

    def set_error_response(self, response: p.ErrorResponse) -> None:
        """How the board stops its motors while a masked error is active."""
        self.set_variable(0, Var.ERROR_RESPONSE, int(response))

    def set_error_mask(self, mask: int) -> None:
        """Which status bits stop the motors."""
        self.set_variable(0, Var.ERROR_MASK, mask)

    def set_limits(self, motor: int, *, accel: int, decel: int) -> None:
        """Max acceleration and deceleration, both directions (speed per 10 ms; 0 = none)."""
        for offset, value in (
            (MotorVar.MAX_ACCEL_FORWARD, accel),
            (MotorVar.MAX_ACCEL_REVERSE, accel),
            (MotorVar.MAX_DECEL_FORWARD, decel),
            (MotorVar.MAX_DECEL_REVERSE, decel),
        ):
            self.set_variable(motor, offset, value)

    def set_speed(self, motor: int, speed: int) -> None:
        """One motor's target speed, -800..800, within the acceleration limits."""
        self._write(
            f"set speed {motor} = {speed}", p.set_speed(motor, speed, crc=self._crc_commands)
        )

    def set_all_speeds(self, speeds: Sequence[int]) -> None:
        """Both motors' target speeds in one frame (motor 1 first)."""
        frame = p.set_all_speeds(speeds, crc=self._crc_commands)
        self._write(f"set all speeds {list(speeds)}", frame)

    def set_braking(self, motor: int, amount: int) -> None:
        """Decelerate one motor to zero, then brake with ``amount`` (0 coast .. 800)."""
        self._write(
            f"set braking {motor} = {amount}", p.set_braking(motor, amount, crc=self._crc_commands)
        )

    def coast_now(self) -> None:
        """Both motors coast at once."""
        self._write("coast now", p.simple(Cmd.COAST_NOW, crc=self._crc_commands))

    def configure(self, setup: BoardSetup) -> float:
        """Bring the board to a known, safe state; return its VIN in volts.

        Reinitialize, clear the reset flag, then at once the error response, the careful
        error mask (with the latched command-timeout bit, so a timed-out board stays
        stopped until :meth:`rearm`), the command timeout, the limits of both motors and
        zero speeds; finally read VIN and the status.

        Raises:
            MotorBusError: a transfer failed.
            BoardCheckError: VIN is under ``setup.min_vin_v`` (cause ``low_vin``), or the
                board reports no power or a motor fault.
        """
        self.reinitialize()
        self.clear_latched_status_flags(int(p.Status.RESET))
        self.set_error_response(setup.error_response)
        self.set_error_mask(p.SAFE_ERROR_MASK)
        self.set_command_timeout_ms(setup.command_timeout_ms)
        for motor in range(1, p.MOTORS_PER_BOARD + 1):
            self.set_limits(motor, accel=setup.accel, decel=setup.decel)
        self.set_all_speeds([0] * p.MOTORS_PER_BOARD)
        vin = self.vin_volts()
        flags = self.status_flags()
        if flags & p.Status.NO_POWER:
            raise BoardCheckError(
                self.address, FaultCause.NO_POWER, f"no motor power (VIN {vin:.1f} V)"
            )
        if vin < setup.min_vin_v:
            raise BoardCheckError(
                self.address,
                FaultCause.LOW_VIN,
                f"VIN {vin:.1f} V is under the minimum {setup.min_vin_v:g} V",
            )
        if flags & p.Status.MOTOR_FAULTING:
            raise BoardCheckError(
                self.address, FaultCause.MOTOR_FAULT, "a motor driver reports a fault"
            )
        return vin

    def rearm(self) -> None:
        """After a latched stop: zero speeds, then clear the latched errors deliberately."""
        self.set_all_speeds([0] * p.MOTORS_PER_BOARD)
        self.clear_motor_fault()
        self.clear_latched_status_flags(p.LATCHED_MASK & ~int(p.Status.RESET))


def _describe(e: OSError) -> str:
    if e.errno in _NACK_ERRNOS:
        return (
            f"no acknowledge (errno {e.errno}: {e.strerror}); "
            "is the board powered and at this address?"
        )
    return f"{e.strerror or e} (errno {e.errno})"
