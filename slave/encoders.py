"""Encoder sources behind one small interface: ``read()`` -> counts per motor role.

* :class:`GpiodEncoders`: 4x quadrature decoding of the Romi encoders on the Pi's GPIO
  with libgpiod v2 (the ``pi`` extra). A thread waits for edge events on every A and B
  line and feeds each motor's :class:`QuadratureDecoder`; ``read`` returns the counts,
  ``edge_times`` when each count last changed, from the kernel's stamp of the edge event
  (CLOCK_MONOTONIC, the loop's clock): what the velocity estimate times edges by.
* The simulated source is the sim bench's plant (:mod:`flexbridge.slave.sim.bench`).

The decoder is a pure state table: every valid transition of (A, B) moves the count by
one; a transition in which both lines changed at once (a missed edge) cannot be
decoded, is counted in ``errors`` and leaves the count alone. The GPIO backend also
counts an edge reported the same way twice on one line (the kernel's event buffer
overflowed and lost the edge between) as a missed edge.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from flexbridge.common.errors import FlexbridgeError


class EncoderError(FlexbridgeError):
    """The encoder lines cannot be opened or read."""


class EncoderSource(Protocol):
    """Where the loop reads encoder counts from."""

    def read(self) -> dict[str, int]:
        """The current count of every motor role."""
        ...

    def edge_times(self) -> dict[str, float]:
        """When each motor's count last changed, as of the last :meth:`read`.

        Seconds of the loop's clock (CLOCK_MONOTONIC). A motor missing from it has had no
        edge yet, or its source cannot time edges: the estimate then times the count's
        changes by the reads.
        """
        ...

    def errors(self) -> int:
        """Edges missed or undecodable since start (0 where that cannot happen)."""
        ...

    def close(self) -> None:
        """Release the lines."""
        ...


# Gray-code order of (A, B): 00 -> 01 -> 11 -> 10 -> 00 is one direction (+1 each step).
_ORDER = {0b00: 0, 0b01: 1, 0b11: 2, 0b10: 3}


def quadrature_step(previous: int, current: int) -> int | None:
    """Count change for a transition of the 2-bit state ``(A << 1) | B``.

    0 when nothing changed, +1 or -1 for one valid step, None when both lines changed.
    """
    diff = (_ORDER[current] - _ORDER[previous]) % 4
    return {0: 0, 1: 1, 3: -1}.get(diff)


@dataclass
class QuadratureDecoder:
    """One encoder's count, decoded 4x from its line levels."""

    state: int = 0
    count: int = 0
    errors: int = 0

    def update(self, a: int, b: int) -> None:
        """Take the new levels of A and B."""
        current = (a & 1) << 1 | (b & 1)
        step = quadrature_step(self.state, current)
        if step is None:
            self.errors += 1
        else:
            self.count += step
        self.state = current


class GpiodEncoders:
    """Quadrature decoding on GPIO lines with libgpiod v2."""

    def __init__(self, chip: str, lines: Mapping[str, tuple[int, int]]) -> None:
        """Request both lines of every role in ``lines`` (role -> (A, B)) on ``chip``.

        Raises:
            EncoderError: gpiod is not installed, or the lines cannot be requested.
        """
        try:
            import gpiod  # noqa: PLC0415 - the pi extra, only on the real instrument
            from gpiod.line import Bias, Direction, Edge  # noqa: PLC0415
        except ImportError:
            raise EncoderError(
                "the gpiod encoder backend needs libgpiod v2's Python binding: "
                "pip install 'flexbridge[pi]'"
            ) from None
        self._gpiod: Any = gpiod
        self._lines = dict(lines)
        self._owner: dict[int, tuple[str, int]] = {}
        for role, (a, b) in self._lines.items():
            self._owner[a] = (role, 0)
            self._owner[b] = (role, 1)
        settings = gpiod.LineSettings(
            direction=Direction.INPUT, bias=Bias.PULL_UP, edge_detection=Edge.BOTH
        )
        try:
            self._request: Any = gpiod.request_lines(
                chip, consumer="flexbridge-encoders", config={tuple(self._owner): settings}
            )
        except (OSError, ValueError) as e:
            raise EncoderError(
                f"{chip}: cannot request encoder lines {sorted(self._owner)}: {e}"
            ) from None
        self._lock = threading.Lock()
        self._levels = {line: self._level(line) for line in self._owner}
        self._decoders = {role: QuadratureDecoder() for role in self._lines}
        self._edge_ns: dict[str, int] = {}
        self._edges: dict[str, float] = {}
        self._missed = 0
        for role, (a, b) in self._lines.items():
            dec = self._decoders[role]
            dec.state = self._levels[a] << 1 | self._levels[b]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="encoders", daemon=True)
        self._thread.start()

    def _level(self, line: int) -> int:
        value = self._request.get_value(line)
        return 1 if value == self._gpiod.line.Value.ACTIVE else 0

    def _run(self) -> None:
        rising = self._gpiod.EdgeEvent.Type.RISING_EDGE
        while not self._stop.is_set():
            if not self._request.wait_edge_events(0.1):
                continue
            events = self._request.read_edge_events()
            with self._lock:
                for event in events:
                    line = event.line_offset
                    level = 1 if event.event_type == rising else 0
                    if level == self._levels[line]:
                        self._missed += 1  # two edges the same way: the one between was lost
                        continue
                    self._levels[line] = level
                    role, _ = self._owner[line]
                    a, b = self._lines[role]
                    decoder = self._decoders[role]
                    before = decoder.count
                    decoder.update(self._levels[a], self._levels[b])
                    if decoder.count != before:
                        self._edge_ns[role] = event.timestamp_ns

    def read(self) -> dict[str, int]:
        """The current count of every role (and, for :meth:`edge_times`, their edges' times)."""
        with self._lock:
            self._edges = {role: ns / 1e9 for role, ns in self._edge_ns.items()}
            return {role: d.count for role, d in self._decoders.items()}

    def edge_times(self) -> dict[str, float]:
        """When each role's count last changed (kernel stamps, CLOCK_MONOTONIC seconds)."""
        with self._lock:
            return dict(self._edges)

    def errors(self) -> int:
        """Missed edges (an edge the same way twice) and undecodable steps, since start."""
        with self._lock:
            return self._missed + sum(d.errors for d in self._decoders.values())

    def close(self) -> None:
        """Stop the thread and release the lines."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._request.release()
