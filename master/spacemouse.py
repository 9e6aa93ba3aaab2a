"""The SpaceMouse's USB HID reports, as pure functions (``docs/master.md``).

* :data:`DEVICES`: the 6-DoF devices by vendor and product id (both the Logitech-era
  046d and the 3Dconnexion 256f families); CadMice and keyboards are excluded.
* :func:`decode`: one report, decided by its id and **length**, never by product id:
  ID 1 with 13 bytes carries six axes, ID 1 with 7 bytes translation and ID 2 rotation,
  ID 3 the button state; anything else (battery 0x17, Enterprise keys 0x1C, a short
  report) is ignored (None).
* :func:`logical_max`: the Logical Maximum of usage X from the report descriptor (350 on
  almost every unit, 500 on some old SpaceNavigators); :func:`normalize` divides by it
  and clips to [-1, 1].

The axis frame (the raw HID frame, HID Usage Tables: right-handed, Z down), seen by the
surgeon facing the device with its cable away:

* ``tx`` + = puck pushed right, ``ty`` + = pulled toward the surgeon, ``tz`` + = pushed
  down;
* ``rx``, ``ry``, ``rz``: right-hand rotations about those axes, so ``rz`` + is a
  clockwise twist seen from above, ``ry`` + tilts the puck's right side down and ``rx``
  + tilts its front (the side toward the surgeon) down.

flexbridge keeps that frame unchanged; the mapping to joints (``master/mapping.py``)
applies signs from configuration.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import StrEnum

AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
"""The six axes, in report order."""
Axes = tuple[float, float, float, float, float, float]
"""One value per axis, in :data:`AXES` order (normalized: [-1, 1])."""
AT_REST: Axes = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
"""Every axis at rest."""

READ_SIZE = 64
"""Always read with a 64-byte buffer: hidraw truncates a report that does not fit."""

DEFAULT_LOGICAL_MAX = 350


class Format(StrEnum):
    """How a device sends its axes."""

    SPLIT = "split"  # ID 1 translation, ID 2 rotation, 7 bytes each
    SIX = "13-byte"  # ID 1, all six axes


@dataclass(frozen=True, slots=True)
class DeviceType:
    """One known 6-DoF device."""

    vendor_id: int
    product_id: int
    name: str
    format: Format
    buttons: int


DEVICES: dict[tuple[int, int], DeviceType] = {
    (d.vendor_id, d.product_id): d
    for d in (
        DeviceType(0x046D, 0xC626, "SpaceNavigator", Format.SPLIT, 2),
        DeviceType(0x046D, 0xC628, "SpaceNavigator for Notebooks", Format.SPLIT, 2),
        DeviceType(0x046D, 0xC627, "SpaceExplorer", Format.SPLIT, 15),
        DeviceType(0x046D, 0xC625, "SpacePilot", Format.SPLIT, 21),
        DeviceType(0x046D, 0xC629, "SpacePilot Pro", Format.SPLIT, 31),
        DeviceType(0x046D, 0xC62B, "SpaceMouse Pro", Format.SPLIT, 15),
        DeviceType(0x046D, 0xC623, "SpaceTraveler", Format.SPLIT, 8),
        DeviceType(0x046D, 0xC621, "Spaceball 5000 USB", Format.SPLIT, 12),
        DeviceType(0x046D, 0xC606, "SpaceMouse Classic USB", Format.SPLIT, 8),
        DeviceType(0x046D, 0xC605, "CADman", Format.SPLIT, 4),
        DeviceType(0x046D, 0xC603, "SpaceMouse Plus XT", Format.SPLIT, 11),
        DeviceType(0x046D, 0xC640, "NuLOOQ", Format.SPLIT, 5),
        DeviceType(0x256F, 0xC635, "SpaceMouse Compact", Format.SPLIT, 2),
        DeviceType(0x256F, 0xC62E, "SpaceMouse Wireless (cable)", Format.SIX, 2),
        DeviceType(0x256F, 0xC62F, "SpaceMouse Wireless (receiver)", Format.SIX, 2),
        DeviceType(0x256F, 0xC63A, "SpaceMouse Wireless BT", Format.SIX, 2),
        DeviceType(0x256F, 0xC631, "SpaceMouse Pro Wireless (cable)", Format.SIX, 15),
        DeviceType(0x256F, 0xC632, "SpaceMouse Pro Wireless (receiver)", Format.SIX, 15),
        DeviceType(0x256F, 0xC638, "SpaceMouse Pro Wireless BT", Format.SIX, 15),
        DeviceType(0x256F, 0xC633, "SpaceMouse Enterprise", Format.SIX, 31),
        DeviceType(0x256F, 0xC636, "SpaceMouse Module", Format.SPLIT, 0),
        DeviceType(0x256F, 0xC652, "Universal Receiver", Format.SIX, 15),
    )
}
"""Every 6-DoF device flexbridge knows (the format is only a hint: decoding
goes by report length)."""

EXCLUDED: frozenset[tuple[int, int]] = frozenset(
    (0x256F, pid)
    for pid in (
        0xC650,
        0xC651,
        0xC654,
        0xC655,
        0xC656,
        0xC657,
        0xC658,
        0xC659,
        0xC664,
        0xC665,
        0xC668,
    )
)
"""CadMice, keyboards, the numpad and "Cassini": 3Dconnexion ids that are not 6-DoF."""

BUTTONS = {"left": 0, "right": 1, "menu": 0, "fit": 1}
"""Button names for configuration -> bit index in the ID 3 state (Pro keys by bit)."""


def is_spacemouse(vendor_id: int, product_id: int) -> bool:
    """Whether the ids are a known 6-DoF device."""
    return (vendor_id, product_id) in DEVICES


@dataclass(frozen=True, slots=True)
class Motion:
    """Raw axis values from one motion report; ``None`` for a group it does not carry."""

    translation: tuple[int, int, int] | None
    rotation: tuple[int, int, int] | None


@dataclass(frozen=True, slots=True)
class Buttons:
    """The button state bitmap from one ID 3 report (bit n = button n)."""

    state: int

    def pressed(self, bit: int) -> bool:
        """Whether button ``bit`` is down."""
        return bool(self.state >> bit & 1)


Report = Motion | Buttons


def decode(data: bytes | bytearray | list[int]) -> Report | None:
    """One HID report (report id first), or None for a report flexbridge ignores."""
    raw = bytes(data)
    if not raw:
        return None
    rid, n = raw[0], len(raw)
    if rid == 1 and n >= 13:
        x, y, z, rx, ry, rz = struct.unpack_from("<6h", raw, 1)
        return Motion((x, y, z), (rx, ry, rz))
    if rid == 1 and n >= 7:
        return Motion(struct.unpack_from("<3h", raw, 1), None)
    if rid == 2 and n >= 7:
        return Motion(None, struct.unpack_from("<3h", raw, 1))
    if rid == 3 and n >= 2:
        return Buttons(int.from_bytes(raw[1:], "little"))
    return None


def normalize(value: int, logical_max: int = DEFAULT_LOGICAL_MAX) -> float:
    """A raw axis value divided by the logical maximum, clipped to [-1, 1]."""
    return max(-1.0, min(1.0, value / logical_max))


def encode_motion(
    axes: tuple[float, float, float, float, float, float],
    fmt: Format,
    logical_max: int = DEFAULT_LOGICAL_MAX,
) -> list[bytes]:
    """The report bytes a device of format ``fmt`` sends for normalized ``axes``."""
    raw = [max(-32768, min(32767, round(a * logical_max))) for a in axes]
    if fmt is Format.SIX:
        return [b"\x01" + struct.pack("<6h", *raw)]
    return [b"\x01" + struct.pack("<3h", *raw[:3]), b"\x02" + struct.pack("<3h", *raw[3:])]


def encode_buttons(state: int, size: int = 3) -> bytes:
    """An ID 3 report for a button bitmap (3 bytes on two-button devices)."""
    return b"\x03" + state.to_bytes(size - 1, "little")


# --- the report descriptor ---

_USAGE_PAGE, _LOGICAL_MAX, _REPORT_ID, _USAGE, _INPUT = 0x04, 0x24, 0x84, 0x08, 0x80
_GENERIC_DESKTOP, _USAGE_X = 0x01, 0x30


def _items(desc: bytes) -> list[tuple[int, int, bytes]]:
    """(type and tag byte without size, size, data) for every short item."""
    out = []
    i = 0
    while i < len(desc):
        prefix = desc[i]
        if prefix == 0xFE:  # a long item: skip it
            if i + 1 >= len(desc):
                break
            i += 3 + desc[i + 1]
            continue
        size = (0, 1, 2, 4)[prefix & 0x03]
        out.append((prefix & 0xFC, size, desc[i + 1 : i + 1 + size]))
        i += 1 + size
    return out


def logical_max(desc: bytes | bytearray | list[int]) -> int | None:
    """The Logical Maximum that applies to usage X (Generic Desktop), or None if absent."""
    page = 0
    maximum: int | None = None
    usages: list[int] = []
    for tag, size, data in _items(bytes(desc)):
        value = int.from_bytes(data, "little", signed=tag == _LOGICAL_MAX) if size else 0
        if tag == _USAGE_PAGE:
            page = value
        elif tag == _LOGICAL_MAX:
            maximum = value
        elif tag == _USAGE:
            usages.append(value if size < 4 else value & 0xFFFF)
        elif tag == _INPUT:
            if page == _GENERIC_DESKTOP and _USAGE_X in usages and maximum and maximum > 0:
                return maximum
            usages = []
        elif tag & 0x0C == 0x00 and tag != _INPUT:  # any other main item ends the locals
            usages = []
    return None
