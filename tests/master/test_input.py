"""The reader: draining, staleness, unplug and reconnect, on the simulated devices."""

from __future__ import annotations

import logging

import pytest

from flexbridge.common.errors import ConfigError
from flexbridge.master.input import SpaceMouseInput
from flexbridge.master.sim import (
    RING,
    ReplaySpaceMouse,
    ScriptedSpaceMouse,
    UnpluggedError,
    parse_script,
)
from tests.slave.rig import FakeClock

SCRIPT = """
format = "split"
[[segment]]
seconds = 0.1
[[segment]]
seconds = 0.5
tz = 0.5
rz = -0.25
buttons = ["left"]
[[segment]]
seconds = 0.3
unplugged = true
[[segment]]
seconds = 0.5
ry = 0.8
"""


def connected(source: SpaceMouseInput) -> bool:
    return source.connected


class Rig:
    def __init__(self, text: str = SCRIPT) -> None:
        self.clock = FakeClock()
        self.device = ScriptedSpaceMouse(parse_script(text), self.clock, sleep=self._sleep)
        first = [True]

        def open_it() -> ScriptedSpaceMouse:
            if first[0]:
                first[0] = False
                return self.device
            return self.device.reopen()

        self.input = SpaceMouseInput(open_it, staleness_s=0.1, reconnect_s=0.05, clock=self.clock)

    def _sleep(self, s: float) -> None:
        self.clock.t += s

    def at(self, t: float) -> None:
        """Read every 10 ms until script time ``t``."""
        while self.clock.t - self.device.t0 < t:
            self.clock.t += 0.01
            self.input.read(0)


def test_script_values_come_through_in_the_split_format() -> None:
    rig = Rig()
    rig.at(0.3)
    axes = rig.input.axes()
    assert axes == pytest.approx((0.0, 0.0, 0.5, 0.0, 0.0, -0.25), abs=0.003)
    assert rig.input.buttons == 1
    assert rig.input.logical_max == 350  # read from the descriptor


def test_unplug_mid_motion_zeroes_within_the_staleness_and_reconnects() -> None:
    rig = Rig()
    rig.at(0.59)
    assert rig.input.axes()[2] == pytest.approx(0.5, abs=0.003)
    rig.at(0.6 + 0.1)
    assert rig.input.axes() == (0.0,) * 6
    assert not connected(rig.input)
    assert "unplugged" in rig.input.problem
    assert rig.input.buttons == 0
    rig.at(1.0)
    assert connected(rig.input)
    assert rig.input.counters.reconnects == 1
    assert rig.input.axes()[4] == pytest.approx(0.8, abs=0.003)


def test_a_group_not_refreshed_is_zeroed_after_the_staleness() -> None:
    rig = Rig()
    rig.at(0.3)
    # the rotation report of the next cycle is lost: only translation keeps coming
    rig.input._take(bytes.fromhex("01 00 00 00 00 af 00"), rig.clock.t)
    stamp = rig.clock.t
    assert rig.input.axes(stamp + 0.05)[5] == pytest.approx(-0.25, abs=0.003)
    rig.input._take(bytes.fromhex("01 00 00 00 00 af 00"), stamp + 0.15)
    assert rig.input.axes(stamp + 0.15)[2] == pytest.approx(0.5, abs=0.003)
    assert rig.input.axes(stamp + 0.15)[5] == 0.0


def test_release_zeros_arrive_and_then_the_device_is_silent() -> None:
    text = "[[segment]]\nseconds = 0.2\ntx = 0.5\n[[segment]]\nseconds = 0.5\n"
    rig = Rig(text)
    rig.at(0.25)
    assert rig.input.axes()[0] == 0.0  # an explicit zero report, not staleness
    reports = rig.input.counters.reports
    rig.at(0.6)
    assert rig.input.counters.reports == reports  # silent at rest


def test_the_end_of_a_script_is_said_once_and_the_device_stays_at_rest(
    caplog: pytest.LogCaptureFixture,
) -> None:
    text = "[[segment]]\nseconds = 0.2\ntx = 0.5\n[[segment]]\nseconds = 0.3\n"
    rig = Rig(text)
    with caplog.at_level(logging.INFO, logger="flexbridge.master"):
        rig.at(0.4)
        assert "script ended" not in caplog.text
        rig.at(0.6)
        rig.at(2.0)
    ended = [r for r in caplog.records if "script ended after 0.5 s" in r.getMessage()]
    assert len(ended) == 1
    assert "keeps running until it is stopped" in ended[0].getMessage()
    assert rig.input.axes()[0] == 0.0


def test_the_kernel_ring_drops_the_newest_when_not_drained() -> None:
    text = "[[segment]]\nseconds = 1.0\ntx = 0.5\n[[segment]]\nseconds = 1.0\n"
    clock = FakeClock()
    dev = ScriptedSpaceMouse(parse_script(text), clock)
    clock.t += 1.2  # nobody read: 150 reports were due, the release zeros among the last
    got = []
    while data := dev.read(64, 0):
        got.append(bytes(data))
    assert len(got) == RING
    assert dev.dropped > 0
    assert all(r[1:3] != b"\x00\x00" for r in got if r[0] == 1)  # the zeros were lost


def test_unplugged_device_cannot_be_opened_or_read() -> None:
    rig = Rig()
    rig.clock.t += 0.7
    with pytest.raises(UnpluggedError):
        rig.device.read(64, 0)
    with pytest.raises(UnpluggedError):
        rig.device.reopen()


def test_ignored_reports_are_counted() -> None:
    rig = Rig()
    rig.input._take(bytes.fromhex("17 64 01"), 0.0)
    assert rig.input.counters.ignored == 1


def test_replay_delivers_at_the_recorded_times() -> None:
    clock = FakeClock()
    records = [
        (0.0, bytes.fromhex("01 5e 01 00 00 00 00")),
        (0.5, bytes.fromhex("01 00 00 00 00 00 00")),
    ]
    dev = ReplaySpaceMouse(records, clock)
    src = SpaceMouseInput(lambda: dev, clock=clock, staleness_s=10)
    src.read(0)
    assert src.axes()[0] == 1.0
    clock.t += 0.4
    src.read(0)
    assert src.axes()[0] == 1.0
    clock.t += 0.2
    src.read(0)
    assert src.axes()[0] == 0.0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "needs at least one"),
        ('format = "ps2"\n[[segment]]\nseconds = 1\n', "format = 'ps2'"),
        ("[[segment]]\nseconds = 0\n", "segment 1: seconds = 0"),
        ("[[segment]]\nseconds = 1\ntz = 1.5\n", "segment 1: tz = 1.5: must be a number in"),
        ('[[segment]]\nseconds = 1\nbuttons = ["middle"]\n', "button 'middle'"),
        ("[[segment]]\nseconds = 1\nyaw = 0.1\n", "unknown keys"),
        ("nonsense = 1\n", "unknown keys"),
    ],
)
def test_bad_scripts_are_refused_clearly(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_script(text, "demo.toml")
