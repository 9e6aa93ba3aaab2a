"""Finding and opening devices, against a stand-in for hidapi's module.

The stand-in has hidapi's surface (``enumerate()`` dicts, ``device()`` with
``open_path``, ``set_nonblocking``, ``read``, ``get_report_descriptor``, ``close``) and
serves real report bytes: a Universal Receiver with two interfaces, only one of which
carries motion, a CadMouse that must be skipped, and a device that refuses to open.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Iterator
from typing import Any, ClassVar

import pytest

from flexbridge.master.device import DeviceError, FirstMotion, choose, list_devices, opener
from flexbridge.master.input import SpaceMouseInput
from flexbridge.master.sim import descriptor

ENUM = [
    {
        "path": b"/dev/hidraw1",
        "vendor_id": 0x256F,
        "product_id": 0xC652,
        "product_string": "Universal Receiver",
        "interface_number": 0,
        "usage_page": 1,
        "usage": 8,
    },
    {
        "path": b"/dev/hidraw2",
        "vendor_id": 0x256F,
        "product_id": 0xC652,
        "product_string": "Universal Receiver",
        "interface_number": 1,
        "usage_page": 1,
        "usage": 8,
    },
    {
        "path": b"/dev/hidraw3",
        "vendor_id": 0x256F,
        "product_id": 0xC652,
        "product_string": "Universal Receiver Mouse",
        "interface_number": 2,
        "usage_page": 1,
        "usage": 2,
    },
    {
        "path": b"/dev/hidraw4",
        "vendor_id": 0x256F,
        "product_id": 0xC650,
        "product_string": "CadMouse",
        "interface_number": 0,
        "usage_page": 1,
        "usage": 2,
    },
    {
        "path": b"/dev/hidraw5",
        "vendor_id": 0x046D,
        "product_id": 0xC52B,
        "product_string": "Unifying Receiver",
        "interface_number": 0,
        "usage_page": 1,
        "usage": 6,
    },
    {
        "path": b"/dev/hidraw6",
        "vendor_id": 0x256F,
        "product_id": 0xC635,
        "product_string": "SpaceMouse Compact",
        "interface_number": 0,
        "usage_page": 1,
        "usage": 8,
    },
]
REPORTS = {
    b"/dev/hidraw1": [bytes.fromhex("17 64 01")] * 3,  # battery only
    b"/dev/hidraw2": [bytes.fromhex("01 16 00" + " 00" * 10)] * 3,  # motion
    b"/dev/hidraw6": [bytes.fromhex("01 5e 01 00 00 00 00")],
}


class FakeDevice:
    closed: ClassVar[list[bytes]] = []

    def __init__(self) -> None:
        self.path = b""
        self.queue: list[bytes] = []

    def open_path(self, path: bytes) -> None:
        if path == b"/dev/hidraw6" and FAKE["locked"]:
            raise OSError("open failed")
        self.path = path
        self.queue = list(REPORTS.get(path, []))

    def set_nonblocking(self, on: bool) -> None:
        assert on

    def read(self, size: int, timeout_ms: int = 0) -> list[int]:
        assert size == 64
        return list(self.queue.pop(0)) if self.queue else []

    def get_report_descriptor(self) -> list[int]:
        return list(descriptor(350))

    def close(self) -> None:
        FakeDevice.closed.append(self.path)


FAKE: dict[str, Any] = {"locked": False}


@pytest.fixture(autouse=True)
def fake_hidraw(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    module = types.ModuleType("hidraw")
    module.enumerate = lambda vid=0, pid=0: [dict(e) for e in ENUM]  # type: ignore[attr-defined]
    module.device = FakeDevice  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "hidraw", module)
    monkeypatch.setitem(sys.modules, "hid", module)
    FakeDevice.closed = []
    FAKE["locked"] = False
    yield


def test_only_6dof_devices_are_listed() -> None:
    found = list_devices("hidraw")
    assert [d.path for d in found] == [
        b"/dev/hidraw1",
        b"/dev/hidraw2",
        b"/dev/hidraw3",
        b"/dev/hidraw6",
    ]
    assert found[2].is_motion_interface is False  # the receiver's mouse interface


def test_choose_by_index_groups_a_receivers_interfaces() -> None:
    devices = list_devices("hidraw")
    assert [d.path for d in choose(devices, "")] == [b"/dev/hidraw1", b"/dev/hidraw2"]
    assert [d.path for d in choose(devices, "1")] == [b"/dev/hidraw6"]
    assert [d.path for d in choose(devices, "/dev/hidraw6")] == [b"/dev/hidraw6"]
    with pytest.raises(DeviceError, match="only 2 SpaceMouse device"):
        choose(devices, "2")
    with pytest.raises(DeviceError, match="not a SpaceMouse interface"):
        choose(devices, "/dev/hidraw4")
    with pytest.raises(DeviceError, match="no SpaceMouse found"):
        choose([], "")


def test_the_interface_that_delivers_motion_is_kept() -> None:
    dev = opener("", "hidraw")()
    assert isinstance(dev, FirstMotion)
    source = SpaceMouseInput(lambda: dev, staleness_s=10)
    source.read(0)
    assert source.axes()[0] == pytest.approx(22 / 350)
    assert FakeDevice.closed == [b"/dev/hidraw1"]  # the battery-only interface let go
    assert source.counters.ignored >= 1


def test_a_device_that_cannot_be_opened_says_how_to_fix_it() -> None:
    FAKE["locked"] = True
    with pytest.raises(DeviceError) as e:
        opener("/dev/hidraw6", "hidraw")()
    assert "cannot open" in str(e.value)
    assert "70-spacemouse.rules" in str(e.value)
