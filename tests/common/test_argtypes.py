"""The shared argparse types: a bad value is refused at parse time, by name."""

from __future__ import annotations

import argparse

import pytest

from flexbridge.common.args import host_port, number, split_host_port, whole_number


def test_number_takes_its_range_and_refuses_the_rest() -> None:
    parse = number(0.3, 5.0)
    assert parse("0.3") == 0.3 and parse("5") == 5.0
    for bad in ("0.29", "5.01", "nan", "inf", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)


def test_host_port_accepts_names_and_ipv6_and_refuses_half_of_one() -> None:
    assert host_port("127.0.0.1:7448") == ("127.0.0.1", 7448)
    assert host_port("[::1]:80") == ("::1", 80)
    assert split_host_port("pi.local:0") == ("pi.local", 0)
    for bad in ("7448", ":7448", "host:", "host:port", "host:70000", "[]:1"):
        assert split_host_port(bad) is None
        with pytest.raises(argparse.ArgumentTypeError, match="HOST:PORT"):
            host_port(bad)


def test_a_priority_is_a_whole_number_from_0_to_99() -> None:
    parse = whole_number(0, 99)
    assert parse("0") == 0 and parse("99") == 99
    for bad in ("-1", "100", "1.5", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)
