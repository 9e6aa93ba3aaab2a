"""The GPIO encoder backend against a stand-in for libgpiod v2's Python API.

Nobody here has a Pi, so the hardware seam is simulated: a small object with the same
surface as ``gpiod`` (``request_lines``, ``LineSettings``, edge events with
``line_offset`` and ``event_type``) whose lines are driven by the test through the
quadrature sequence of a turning Romi encoder. flexbridge's own decoder and thread run
unchanged.
"""

from __future__ import annotations

import enum
import sys
import threading
import time
import types
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from flexbridge.slave.encoders import EncoderError, GpiodEncoders


class Value(enum.Enum):
    INACTIVE = 0
    ACTIVE = 1


class Bias(enum.Enum):
    PULL_UP = 1
    PULL_DOWN = 2
    DISABLED = 3


class Direction(enum.Enum):
    INPUT = 1
    OUTPUT = 2


class Edge(enum.Enum):
    BOTH = 1
    RISING = 2
    FALLING = 3
    NONE = 4


class EdgeType(enum.Enum):
    RISING_EDGE = 1
    FALLING_EDGE = 2


@dataclass
class Event:
    line_offset: int
    event_type: EdgeType
    timestamp_ns: int = 0


class FakeRequest:
    """One line request: levels the test sets, edge events the backend reads."""

    def __init__(self, lines: tuple[int, ...], settings: Any) -> None:
        self.lines = lines
        self.settings = settings
        self.levels = dict.fromkeys(lines, 0)
        self.events: list[Event] = []
        self.cond = threading.Condition()
        self.released = False

    def drive(self, line: int, level: int, stamp_ns: int | None = None) -> None:
        with self.cond:
            if self.levels[line] == level:
                return
            self.levels[line] = level
            kind = EdgeType.RISING_EDGE if level else EdgeType.FALLING_EDGE
            ns = time.monotonic_ns() if stamp_ns is None else stamp_ns
            self.events.append(Event(line, kind, ns))
            self.cond.notify_all()

    def get_value(self, line: int) -> Value:
        return Value.ACTIVE if self.levels[line] else Value.INACTIVE

    def wait_edge_events(self, timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: bool(self.events), timeout)

    def read_edge_events(self) -> list[Event]:
        with self.cond:
            events, self.events = self.events, []
            return events

    def release(self) -> None:
        self.released = True


@pytest.fixture
def fake_gpiod(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, Any]]:
    made: dict[str, Any] = {}
    line = types.ModuleType("gpiod.line")
    line.Value = Value  # type: ignore[attr-defined]
    line.Bias = Bias  # type: ignore[attr-defined]
    line.Direction = Direction  # type: ignore[attr-defined]
    line.Edge = Edge  # type: ignore[attr-defined]
    gpiod = types.ModuleType("gpiod")
    gpiod.line = line  # type: ignore[attr-defined]
    gpiod.EdgeEvent = types.SimpleNamespace(Type=EdgeType)  # type: ignore[attr-defined]
    gpiod.LineSettings = lambda **kw: kw  # type: ignore[attr-defined]

    def request_lines(chip: str, consumer: str, config: dict[tuple[int, ...], Any]) -> FakeRequest:
        if chip != "/dev/gpiochip0":
            raise OSError(2, "No such file or directory")
        ((lines, settings),) = config.items()
        made["chip"], made["consumer"] = chip, consumer
        made["request"] = FakeRequest(lines, settings)
        return made["request"]  # type: ignore[no-any-return]

    gpiod.request_lines = request_lines  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "gpiod", gpiod)
    monkeypatch.setitem(sys.modules, "gpiod.line", line)
    yield made


CYCLE = [(0, 1), (1, 1), (1, 0), (0, 0)]  # A, B levels for one forward cycle from (0, 0)


def turn(req: FakeRequest, a: int, b: int, cycles: int) -> None:
    seq = CYCLE if cycles > 0 else [(x, y) for x, y in reversed(CYCLE[:-1])] + [(0, 0)]
    for _ in range(abs(cycles)):
        for level_a, level_b in seq:
            req.drive(a, level_a)
            req.drive(b, level_b)


def settle(enc: GpiodEncoders, role: str, expected: int) -> None:
    deadline = time.monotonic() + 2.0
    while enc.read()[role] != expected and time.monotonic() < deadline:
        time.sleep(0.005)
    assert enc.read()[role] == expected


def test_edges_become_4x_counts_per_motor(fake_gpiod: dict[str, Any]) -> None:
    enc = GpiodEncoders("/dev/gpiochip0", {"gripper": (20, 21), "rod": (23, 24)})
    req: FakeRequest = fake_gpiod["request"]
    assert set(req.lines) == {20, 21, 23, 24}
    assert req.settings["edge_detection"].name == "BOTH"
    assert req.settings["bias"].name == "PULL_UP"
    turn(req, 20, 21, 10)
    settle(enc, "gripper", 40)
    turn(req, 23, 24, -3)
    settle(enc, "rod", -12)
    assert enc.read() == {"gripper": 40, "rod": -12}
    assert enc.errors() == 0
    # the kernel's buffer overflowed: a rising edge, its falling edge lost, a rising edge
    req.drive(20, 1)
    with req.cond:
        req.events.append(Event(20, EdgeType.RISING_EDGE, time.monotonic_ns()))
        req.cond.notify_all()
    deadline = time.monotonic() + 2.0
    while enc.errors() == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert enc.errors() == 1
    enc.close()
    assert req.released


def test_each_count_is_timed_by_the_kernels_stamp_of_its_latest_edge(
    fake_gpiod: dict[str, Any],
) -> None:
    enc = GpiodEncoders("/dev/gpiochip0", {"gripper": (20, 21), "rod": (23, 24)})
    req: FakeRequest = fake_gpiod["request"]
    assert enc.edge_times() == {}  # no edge yet: nothing to time
    for i, (a, b) in enumerate(CYCLE):  # four edges, 1 ms apart by the kernel's clock
        req.drive(20, a, 5_000_000_000 + i * 1_000_000)
        req.drive(21, b, 5_000_000_000 + i * 1_000_000)
    settle(enc, "gripper", 4)
    assert enc.edge_times() == {"gripper": pytest.approx(5.003)}
    # an edge the same way twice counts nothing, so it does not move the time
    with req.cond:
        req.events.append(Event(20, EdgeType.FALLING_EDGE, 9_000_000_000))
        req.cond.notify_all()
    deadline = time.monotonic() + 2.0
    while enc.errors() == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    enc.read()
    assert enc.edge_times() == {"gripper": pytest.approx(5.003)}
    enc.close()


def test_unavailable_lines_fail_clearly(fake_gpiod: dict[str, Any]) -> None:
    with pytest.raises(EncoderError, match="/dev/gpiochip9: cannot request encoder lines"):
        GpiodEncoders("/dev/gpiochip9", {"gripper": (20, 21)})


def test_without_gpiod_the_backend_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gpiod", None)
    with pytest.raises(EncoderError, match=r"pip install 'flexbridge\[pi\]'"):
        GpiodEncoders("/dev/gpiochip0", {"gripper": (20, 21)})
