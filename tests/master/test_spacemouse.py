"""Every documented report test vector, the descriptor and the device table."""

from __future__ import annotations

import pytest

from flexbridge.master.cli import decode_one
from flexbridge.master.sim import descriptor
from flexbridge.master.spacemouse import (
    DEVICES,
    EXCLUDED,
    Buttons,
    Format,
    Motion,
    decode,
    encode_buttons,
    encode_motion,
    is_spacemouse,
    logical_max,
    normalize,
)


def hexb(text: str) -> bytes:
    return bytes.fromhex(text)


@pytest.mark.parametrize(
    ("report", "raw", "norm"),
    [
        ("01 76 00 00 00 FA FF", {"tx": 118, "ty": 0, "tz": -6}, {"tx": 0.3371, "tz": -0.0171}),
        ("02 00 00 E2 FF 00 00", {"rx": 0, "ry": -30, "rz": 0}, {"ry": -0.0857}),
        ("02 00 00 00 00 2D 00", {"rz": 45}, {"rz": 0.1286}),
        ("01 12 00 00 00 F8 00", {"tx": 18, "tz": 248}, {"tx": 0.0514, "tz": 0.7086}),
        ("01 0D 00 00 00 25 01", {"tx": 13, "tz": 293}, {"tx": 0.0371, "tz": 0.8371}),
        ("01 5E 01 A2 FE 00 00", {"tx": 350, "ty": -350}, {"tx": 1.0, "ty": -1.0}),
        ("01 00 00 00 00 00 00", {"tx": 0, "ty": 0, "tz": 0}, {"tx": 0.0}),
        ("01 16 00" + " 00" * 10, {"tx": 22}, {"tx": 0.0629}),
        ("01 00 00 00 00 09 00" + " 00" * 6, {"tz": 9}, {"tz": 0.0257}),
        ("01" + " 00" * 10 + " 30 00", {"rz": 48}, {"rz": 0.1371}),
        (
            "01 64 00 9C FF 2C 01 D4 FE 0A 00 F6 FF",
            {"tx": 100, "ty": -100, "tz": 300, "rx": -300, "ry": 10, "rz": -10},
            {"tx": 0.2857, "ty": -0.2857, "tz": 0.8571, "rx": -0.8571, "ry": 0.0286, "rz": -0.0286},
        ),
        ("01" + " 00" * 12, {"tx": 0, "rz": 0}, {"rz": 0.0}),
    ],
)
def test_motion_vectors(report: str, raw: dict[str, int], norm: dict[str, float]) -> None:
    out = decode_one(report)
    assert out["kind"] == "motion"
    for axis, value in raw.items():
        assert out["raw"][axis] == value
    for axis, fraction in norm.items():
        assert out[axis] == pytest.approx(fraction, abs=5e-5)


def test_the_format_follows_the_length_not_the_product() -> None:
    six = decode(hexb("01 64 00 9C FF 2C 01 D4 FE 0A 00 F6 FF"))
    assert six == Motion((100, -100, 300), (-300, 10, -10))
    split = decode(hexb("01 76 00 00 00 FA FF"))
    assert split == Motion((118, 0, -6), None)
    assert decode(hexb("02 00 00 E2 FF 00 00")) == Motion(None, (0, -30, 0))


@pytest.mark.parametrize(
    ("report", "bits"),
    [
        ("03 01 00", [0]),
        ("03 02 00", [1]),
        ("03 03 00", [0, 1]),
        ("03 00 00", []),
        ("03 00 10 00 00 00 00", [12]),
        ("03 01 00 C0 00 00 00", [0, 22, 23]),
        ("03 00 00 00 07 00 00", [24, 25, 26]),
    ],
)
def test_button_vectors(report: str, bits: list[int]) -> None:
    out = decode_one(report)
    assert (out["kind"], out["buttons"]) == ("buttons", bits)
    state = decode(hexb(report))
    assert isinstance(state, Buttons)
    assert [b for b in range(32) if state.pressed(b)] == bits


@pytest.mark.parametrize(
    "report",
    ["17 64 01", "1C 24 00" + " 00" * 10, "01 76 00 00", "02 00", "03", "", "04 01", "1D 00 00"],
)
def test_other_and_short_reports_are_ignored(report: str) -> None:
    assert decode(hexb(report)) is None


def test_normalize_clips_a_500_unit() -> None:
    assert normalize(498) == 1.0
    assert normalize(-471) == -1.0
    assert normalize(498, 500) == pytest.approx(0.996)


def test_logical_max_from_the_descriptor() -> None:
    assert logical_max(descriptor(350)) == 350
    assert logical_max(descriptor(500)) == 500
    assert logical_max(b"") is None
    assert logical_max(b"\x05\x09\x19\x01\x29\x02\x25\x01\x81\x02") is None  # buttons only
    assert logical_max(b"\x26\xff") is None  # truncated


def test_encoders_round_trip() -> None:
    axes = (0.5, -0.25, 1.0, 0.0, -1.0, 0.1)
    (six,) = encode_motion(axes, Format.SIX)
    assert len(six) == 13
    m = decode(six)
    assert isinstance(m, Motion)
    assert m.translation == (175, -88, 350)
    t, r = encode_motion(axes, Format.SPLIT)
    assert (len(t), len(r), t[0], r[0]) == (7, 7, 1, 2)
    assert decode(encode_buttons(0b10)) == Buttons(2)


def test_device_table() -> None:
    assert is_spacemouse(0x256F, 0xC635)  # Compact
    assert is_spacemouse(0x046D, 0xC626)  # SpaceNavigator
    assert is_spacemouse(0x256F, 0xC652)  # Universal Receiver
    assert not is_spacemouse(0x256F, 0xC650)  # CadMouse
    assert not is_spacemouse(0x046D, 0xC52B)  # a Logitech receiver, not ours
    assert not EXCLUDED & DEVICES.keys()
