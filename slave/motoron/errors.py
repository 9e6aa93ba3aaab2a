"""The Motoron boards' errors: a failed I2C transfer, and a board that fails a check."""

from __future__ import annotations

from flexbridge.common.errors import FlexbridgeError
from flexbridge.common.states import FaultCause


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
