"""The I2C seam: anything with smbus2's ``i2c_rdwr``, and a transaction logger around it.

Real: ``smbus2.SMBus(bus)``. Simulated: :class:`flexbridge.slave.sim.bus.SimI2CBus`.
:class:`LoggingBus` wraps either and writes every transaction as one JSON line, so an
I2C trace from the real Pi and one from the bench read the same.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Protocol, TextIO

from smbus2 import i2c_msg

I2C_M_RD = 0x0001
"""The read flag of a Linux ``struct i2c_msg``."""


class I2CBus(Protocol):
    """What flexbridge needs of an I2C bus: smbus2's combined transfer."""

    def i2c_rdwr(self, *msgs: i2c_msg) -> None:
        """Run the messages as one combined transaction."""


def is_read(msg: i2c_msg) -> bool:
    """Whether ``msg`` is a read."""
    return bool(msg.flags & I2C_M_RD)


class LoggingBus:
    """An :class:`I2CBus` that logs every message it passes on, as JSON lines.

    Each line: ``{"t": seconds, "addr": 16, "op": "write"|"read", "data": "d1 01 20 06 4e"}``;
    a failed transfer adds ``"error"`` and re-raises. Reads are logged with the bytes that
    came back.
    """

    def __init__(self, bus: I2CBus, out: TextIO, clock: Callable[[], float] = time.time) -> None:
        """Wrap ``bus``; lines go to ``out`` (flushed per transaction)."""
        self._bus = bus
        self._out = out
        self._clock = clock

    def i2c_rdwr(self, *msgs: i2c_msg) -> None:
        """Pass the transaction on and log it."""
        t = self._clock()
        try:
            self._bus.i2c_rdwr(*msgs)
        except OSError as e:
            for m in msgs:
                self._line(t, m, error=str(e), data=b"" if is_read(m) else bytes(m))
            self._out.flush()
            raise
        for m in msgs:
            self._line(t, m, data=bytes(m))
        self._out.flush()

    def _line(self, t: float, msg: i2c_msg, *, data: bytes, error: str | None = None) -> None:
        record: dict[str, object] = {
            "t": round(t, 6),
            "addr": msg.addr,
            "op": "read" if is_read(msg) else "write",
            "data": data.hex(" "),
        }
        if error is not None:
            record["error"] = error
        self._out.write(json.dumps(record) + "\n")
