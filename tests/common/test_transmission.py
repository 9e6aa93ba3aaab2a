from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexbridge.common.kinematics import Transmission


def test_romi_defaults() -> None:
    t = Transmission()
    assert t.units_per_count == pytest.approx(1.0 / 1440)


def test_direction_and_zero() -> None:
    t = Transmission(units_per_output_rev=2.0, direction=-1, zero_counts=100)
    assert t.travel(100) == 0.0
    assert t.travel(100 + 1440) == pytest.approx(-2.0)
    assert t.rate(1440.0) == pytest.approx(-2.0)


@given(st.floats(-1000, 1000))
def test_counts_inverts_travel(travel: float) -> None:
    t = Transmission(gear_ratio=75.0, units_per_output_rev=360.0, direction=-1, zero_counts=-7)
    assert t.travel(t.counts(travel)) == pytest.approx(travel, abs=1e-9)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"gear_ratio": 0.0},
        {"counts_per_motor_rev": -12},
        {"direction": 0},
        {"units_per_output_rev": float("nan")},
    ],
)
def test_rejects_unusable_drive_trains(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        Transmission(**kwargs)  # type: ignore[arg-type]
