"""Motoron frames against the protocol's published test vectors, byte for byte."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.protocol import Cmd


def h(text: str) -> bytes:
    return bytes.fromhex(text)


def test_crc_table_matches_pololus() -> None:
    assert p.CRC_TABLE[:8] == (0x00, 0x41, 0x13, 0x52, 0x26, 0x67, 0x35, 0x74)
    assert p.CRC_TABLE[-8:] == (0x3B, 0x7A, 0x28, 0x69, 0x1D, 0x5C, 0x0E, 0x4F)
    assert all(c <= 0x7F for c in p.CRC_TABLE)


VECTORS = [
    (p.set_speed(1, 800), "D1 01 20 06 4E"),
    (p.set_speed(2, -800), "D1 02 60 79 1F"),
    (p.set_speed(1, 0), "D1 01 00 00 61"),
    (p.set_speed(1, 100), "D1 01 64 00 68"),
    (p.set_speed(2, -1), "D1 02 7F 7F 70"),
    (p.set_speed(1, -400, now=True), "D2 01 70 7C 32"),
    (p.set_buffered_speed(2, 300), "D4 02 2C 02 0C"),
    (p.set_all_speeds([800, -800]), "E1 20 06 60 79 65"),
    (p.set_all_speeds([0, 0]), "E1 00 00 00 00 34"),
    (p.set_all_speeds([200, -200], now=True), "E2 48 01 38 7E 39"),
    (p.set_all_buffered_speeds([400, 400]), "E4 10 03 10 03 0B"),
    (p.simple(Cmd.SET_ALL_SPEEDS_USING_BUFFERS), "F0 77"),
    (p.simple(Cmd.SET_ALL_SPEEDS_NOW_USING_BUFFERS), "F3 25"),
    (p.set_braking(1, 800), "B1 01 20 06 66"),
    (p.set_braking(2, 0, now=True), "B2 02 00 00 0E"),
    (p.simple(Cmd.COAST_NOW), "A5 3D"),
    (p.simple(Cmd.RESET_COMMAND_TIMEOUT), "F5 10"),
    (p.simple(Cmd.GET_FIRMWARE_VERSION), "87 3C"),
    (p.simple(Cmd.REINITIALIZE), "96 74"),
    (p.simple(Cmd.RESET), "99 4C"),
    (p.set_protocol_options(0x07), "8B 07 78 2F"),
    (p.set_protocol_options(0x04), "8B 04 7B 43"),
    (p.set_protocol_options(0x00), "8B 00 7F 42"),
    (p.clear_latched_status_flags(0x200), "A9 00 04 06"),
    (p.clear_latched_status_flags(0x200, crc=False), "A9 00 04"),
    (p.clear_latched_status_flags(0x004), "A9 04 00 07"),
    (p.clear_latched_status_flags(0x3FF), "A9 7F 07 20"),
    (p.set_latched_status_flags(0x004), "AC 04 00 30"),
    (p.clear_motor_fault(), "A6 00 0E"),
    (p.clear_motor_fault(unconditional=True), "A6 01 4F"),
    (p.get_variables(0, 1, 2), "9A 00 01 02 55"),
    (p.get_variables(0, 3, 2), "9A 00 03 02 0E"),
    (p.get_variables(0, 0, 12), "9A 00 00 0C 49"),
    (p.get_variables(1, 6, 2), "9A 01 06 02 1D"),
    (p.get_variables(1, 28, 6), "9A 01 1C 06 23"),
    (p.get_variables(2, 28, 6), "9A 02 1C 06 41"),
    (p.get_variables(1, 28, 2), "9A 01 1C 02 05"),
    (p.get_variables(1, 32, 2), "9A 01 20 02 7B"),
    (p.set_variable(0, p.Var.COMMAND_TIMEOUT, p.command_timeout_value(100)), "9C 00 05 19 00 2A"),
    (p.set_variable(0, p.Var.COMMAND_TIMEOUT, p.command_timeout_value(200)), "9C 00 05 32 00 40"),
    (p.set_variable(0, p.Var.COMMAND_TIMEOUT, p.command_timeout_value(1500)), "9C 00 05 77 02 25"),
    (p.set_variable(0, p.Var.ERROR_MASK, 0x0200), "9C 00 08 00 04 40"),
    (p.set_variable(0, p.Var.ERROR_MASK, p.SAFE_ERROR_MASK), "9C 00 08 1F 0C 56"),
    (p.set_variable(0, p.Var.ERROR_RESPONSE, p.ErrorResponse.COAST), "9C 00 07 00 00 3F"),
    (p.set_variable(0, p.Var.ERROR_RESPONSE, p.ErrorResponse.BRAKE), "9C 00 07 01 00 5A"),
    (p.set_variable(1, p.MotorVar.MAX_ACCEL_FORWARD, 140), "9C 01 0A 0C 01 11"),
    (p.set_variable(1, p.MotorVar.MAX_ACCEL_REVERSE, 140), "9C 01 0C 0C 01 44"),
    (p.set_variable(1, p.MotorVar.MAX_DECEL_FORWARD, 300), "9C 01 0E 2C 02 3F"),
    (p.set_variable(1, p.MotorVar.MAX_DECEL_REVERSE, 300), "9C 01 10 2C 02 1C"),
    (p.set_variable(2, p.MotorVar.PWM_MODE, 0), "9C 02 01 00 00 23"),
    (p.set_variable(1, p.MotorVar.CURRENT_SENSE_OFFSET, 15), "9C 01 22 0F 00 65"),
    (p.set_variable(1, p.MotorVar.CURRENT_SENSE_MINIMUM_DIVISOR, 100 >> 2), "9C 01 23 19 00 45"),
    (p.set_variable(1, p.MotorVar.CURRENT_LIMIT, 75), "9C 01 1A 4B 00 56"),
    (p.frame(0x93, (1, 2)), "93 01 02 45"),
    (p.set_speed(1, 800, crc=False), "D1 01 20 06"),
]


@pytest.mark.parametrize(("frame", "expected"), VECTORS, ids=[v[1] for v in VECTORS])
def test_frames_match_the_reference_vectors(frame: bytes, expected: str) -> None:
    assert frame == h(expected)


@pytest.mark.parametrize(
    ("data", "wire"),
    [
        ("00 02", "00 02 13"),
        ("00 40", "00 40 24"),
        ("00 00", "00 00 00"),
        ("A7 00", "A7 00 6B"),
        ("E0 FC", "E0 FC 5B"),
    ],
)
def test_responses_match_the_reference_vectors(data: str, wire: str) -> None:
    assert p.response(h(data)) == h(wire)
    assert p.check_response(h(wire)) == h(data)


def test_bad_response_crc_and_no_pending_response() -> None:
    with pytest.raises(p.ResponseError, match="CRC 0x14, expected 0x13"):
        p.check_response(h("00 02 14"))
    with pytest.raises(p.ResponseError, match="no response was pending"):
        p.check_response(h("AA AA AA"))
    assert p.check_response(h("00 02"), crc=False) == h("00 02")


@given(st.integers(-0x2000, 0x1FFF))
def test_pack14_round_trip_signed(value: int) -> None:
    lo, hi = p.pack14(value)
    assert lo <= 0x7F and hi <= 0x7F
    assert p.unpack14(lo, hi, signed=True) == value


def test_vin_conversion() -> None:
    assert p.vin_volts(167) == pytest.approx(12.0, abs=0.05)
    assert p.vin_raw(12.0) == 167


@pytest.mark.parametrize(
    "build",
    [
        lambda: p.set_speed(3, 0),
        lambda: p.set_speed(1, 801),
        lambda: p.set_all_speeds([0, 0, 0]),
        lambda: p.set_braking(1, 900),
        lambda: p.get_variables(0, 0, 33),
        lambda: p.set_variable(0, 5, 0x4000),
        lambda: p.clear_latched_status_flags(0x400),
        lambda: p.frame(0x10),
        lambda: p.command_timeout_value(0),
    ],
)
def test_out_of_range_arguments_are_refused(build: object) -> None:
    with pytest.raises(ValueError):
        build()  # type: ignore[operator]
