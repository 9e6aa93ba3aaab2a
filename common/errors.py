"""The one error hierarchy of flexbridge.

Every class also subclasses the builtin it refines, so callers may catch either.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # messages imports this module; the cause is only annotated here
    from flexbridge.common.messages import FaultCause


class FlexbridgeError(Exception):
    """Base class of every error flexbridge raises on purpose."""


class ProtocolError(FlexbridgeError, ValueError):
    """A payload that is not a valid message of the wire contract.

    Receivers drop such a payload and count it; it never causes motion.
    """


class ConfigError(FlexbridgeError, ValueError):
    """A configuration file, key or value that cannot be used."""


class ModelRangeError(FlexbridgeError, ValueError):
    """An input outside the range where a kinematic model is defined."""


class SessionError(FlexbridgeError, OSError):
    """A Zenoh session that could not be opened (an endpoint in use, unreachable, ...)."""


class MissingExtraError(ConfigError):
    """A command needs an optional dependency that is not installed (the message says which)."""


class IdentityInUseError(FlexbridgeError, RuntimeError):
    """An id that a live process already holds (a master, a slave for one instrument)."""


class MotorBusError(FlexbridgeError, OSError):
    """An I2C transfer with a motor controller failed, or its reply failed its CRC.

    The message names the board's address and the command.
    """

    def __init__(self, address: int, command: str, detail: str) -> None:
        """Describe a failure of ``command`` on the board at ``address``."""
        super().__init__(f"Motoron 0x{address:02X}: {command}: {detail}")
        self.address = address
        self.command = command
        self.detail = detail


class BoardCheckError(FlexbridgeError, RuntimeError):
    """A motor controller that answers but fails a check (low VIN, a fault it reports).

    ``cause`` is the fault the slave reports for it.
    """

    def __init__(self, address: int, cause: FaultCause, detail: str) -> None:
        """Describe board ``address`` failing with fault cause ``cause``."""
        super().__init__(f"Motoron 0x{address:02X}: {detail}")
        self.address = address
        self.cause = cause
