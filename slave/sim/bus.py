"""A simulated I2C bus holding Motoron emulators, with smbus2's ``i2c_rdwr``.

Writes reach the emulator at the message's address (or every emulator listening to the
general-call address 0); reads are filled from it. An address with no board, or one
told to :meth:`SimI2CBus.nack`, fails the transfer with the ``OSError`` (errno 121,
EREMOTEIO) Linux raises for a NACK.
"""

from __future__ import annotations

import ctypes
import errno
import os

from smbus2 import i2c_msg

from flexbridge.slave.i2c import is_read
from flexbridge.slave.sim.motoron import MotoronEmulator

GENERAL_CALL = 0


class SimI2CBus:
    """An I2C bus of emulated boards."""

    def __init__(self, boards: list[MotoronEmulator] | None = None) -> None:
        """A bus with ``boards`` on it (each at its own address)."""
        self.boards: dict[int, MotoronEmulator] = {}
        self._nacked: set[int] = set()
        for board in boards or []:
            self.attach(board)

    def attach(self, board: MotoronEmulator) -> None:
        """Put a board on the bus."""
        if board.address in self.boards:
            raise ValueError(f"two boards at address 0x{board.address:02X}")
        self.boards[board.address] = board

    def nack(self, address: int, on: bool = True) -> None:
        """Make ``address`` stop (or resume) acknowledging, as a board that lost power."""
        (self._nacked.add if on else self._nacked.discard)(address)

    def i2c_rdwr(self, *msgs: i2c_msg) -> None:
        """Run the messages in order, as the kernel would."""
        for msg in msgs:
            if msg.addr == GENERAL_CALL and not is_read(msg):
                for board in self.boards.values():
                    if board.general_call and board.address not in self._nacked:
                        board.write(bytes(msg))
                continue
            target = self.boards.get(msg.addr)
            if target is None or msg.addr in self._nacked:
                raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))
            if is_read(msg):
                data = target.read(msg.len)
                ctypes.memmove(msg.buf, data, len(data))
            else:
                target.write(bytes(msg))
