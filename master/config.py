"""The master's configuration schema (``master.toml``); every key has a default.

``flexbridge config show master`` prints it; ``docs/config.md`` and ``docs/master.md``
explain it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from flexbridge.common.config import (
    InstrumentSettings,
    ZenohSettings,
    id_problem,
    section,
    setting,
)
from flexbridge.common.keys import DEFAULT_MASTER
from flexbridge.common.security import SecuritySettings

AXIS_CHOICES = ("tx", "ty", "tz", "rx", "ry", "rz", "")
BACKENDS = ("auto", "hidraw", "libusb")
PRIORITIES = ("dominant", "all")
_BUTTON = re.compile(r"left|right|bit([0-9]|[12][0-9]|3[01])")


def button_problem(value: Any) -> str | None:
    """Why ``value`` cannot name a button, or None."""
    if value == "" or _BUTTON.fullmatch(value):
        return None
    return "must be left, right, bit0..bit31 (a Pro key by its bit), or empty for none"


def button_bit(name: str) -> int | None:
    """The ID 3 bit of a configured button name (None for "")."""
    if not name:
        return None
    if name in ("left", "right"):
        return 0 if name == "left" else 1
    return int(name.removeprefix("bit"))


@dataclass(frozen=True, slots=True)
class MasterSettings:
    """Who this master is, and how often it sends commands."""

    id: str = setting(
        DEFAULT_MASTER, "master id, in every command and in its liveliness token", check=id_problem
    )
    publish_rate_hz: float = setting(
        100.0, "command rate when no new HID report arrives", unit="Hz", range=(20, 1000)
    )
    realtime_priority: int = setting(
        0,
        "SCHED_FIFO priority for every thread of the master process, when the process may "
        "(root, CAP_SYS_NICE or an rtprio limit); 0 leaves the scheduler alone",
        range=(0, 99),
    )


@dataclass(frozen=True, slots=True)
class SpaceMouseSettings:
    """Which device, and how long its values are believed."""

    device: str = setting(
        "", "hidraw path (e.g. /dev/hidraw3) or index in 'spacemouse list'; empty: the first"
    )
    backend: str = setting(
        "auto", "hidapi backend: auto is hidraw on Linux, libusb elsewhere", choices=BACKENDS
    )
    staleness_ms: float = setting(
        100.0,
        "an axis group not refreshed for this long is zeroed",
        unit="ms",
        range=(10, 1000),
    )
    logical_max: int = setting(
        0,
        "full-scale raw value; 0 reads it from the report descriptor (fallback 350)",
        range=(0, 32767),
    )
    reconnect_s: float = setting(
        1.0, "after an unplug or read error, try to reopen this often", unit="s", range=(0.1, 60)
    )


@dataclass(frozen=True, slots=True)
class AxisFilter:
    """One axis: dead zone and low-pass."""

    dead_zone: float = setting(
        0.08,
        "fraction of full scale treated as rest (the rest position is rarely exactly 0)",
        range=(0, 0.5),
    )
    cutoff_hz: float = setting(
        4.0,
        "low-pass cutoff: passes deliberate motion (< 2 Hz), damps tremor (8-12 Hz); 0 = off",
        unit="Hz",
        range=(0, 100),
    )


@dataclass(frozen=True, slots=True)
class FilterSettings:
    """Per-axis filters."""

    tx: AxisFilter = section(AxisFilter)
    ty: AxisFilter = section(AxisFilter)
    tz: AxisFilter = section(AxisFilter)
    rx: AxisFilter = section(AxisFilter)
    ry: AxisFilter = section(AxisFilter)
    rz: AxisFilter = section(AxisFilter)


@dataclass(frozen=True, slots=True)
class JointInput:
    """One joint: its axis, sign and velocity at full deflection."""

    axis: str = setting(
        "", "SpaceMouse axis that drives this joint (empty: none)", choices=AXIS_CHOICES
    )
    sign: int = setting(1, "direction", choices=(1, -1))
    max_velocity: float = setting(
        0.5, "velocity at full deflection (rad/s; m/s for q3_slider)", range=(0, 12)
    )


@dataclass(frozen=True, slots=True)
class MappingSettings:
    """Axes -> joints (the paper's Fig. 10 by default)."""

    priority: str = setting(
        "dominant", "dominant: only the strongest axis drives; all: every axis", choices=PRIORITIES
    )
    q1_bend: JointInput = section(
        lambda: JointInput(axis="ry", sign=1, max_velocity=0.5), "bending, from Ry"
    )
    q2_head: JointInput = section(
        lambda: JointInput(axis="rz", sign=1, max_velocity=1.0), "head rotation, from Rz"
    )
    q3_slider: JointInput = section(
        lambda: JointInput(axis="tz", sign=-1, max_velocity=0.001),
        "gripper slider, from Tz (pushing the puck down closes the jaws)",
    )
    q4_rod: JointInput = section(
        lambda: JointInput(axis="rx", sign=1, max_velocity=1.0), "rod rotation, from Rx"
    )

    def __post_init__(self) -> None:
        """Reject one axis driving two joints."""
        used: dict[str, str] = {}
        for name in ("q1_bend", "q2_head", "q3_slider", "q4_rod"):
            axis = getattr(self, name).axis
            if axis and axis in used:
                raise ValueError(f"{name} and {used[axis]} both use axis {axis}")
            used[axis] = name
        if self.q3_slider.max_velocity > 0.05:
            raise ValueError(
                f"q3_slider.max_velocity = {self.q3_slider.max_velocity}: m/s, at most 0.05"
            )


@dataclass(frozen=True, slots=True)
class ButtonSettings:
    """What the buttons do."""

    enable: str = setting("left", "press at neutral: request enable", check=button_problem)
    disable: str = setting("right", "press: request disable", check=button_problem)
    deadman: str = setting(
        "",
        "hold to move (the deadman flag); empty: always set while the input is live",
        check=button_problem,
    )


@dataclass(frozen=True, slots=True)
class MasterConfig:
    """Everything the master reads from ``master.toml``."""

    instrument: InstrumentSettings = section(InstrumentSettings, "which instrument to drive")
    zenoh: ZenohSettings = section(
        ZenohSettings, "Zenoh network; by default the master reaches a slave on this machine"
    )
    security: SecuritySettings = section(SecuritySettings, "mutual TLS (docs/network.md)")
    master: MasterSettings = section(MasterSettings)
    spacemouse: SpaceMouseSettings = section(SpaceMouseSettings)
    filter: FilterSettings = section(FilterSettings, "per-axis dead zone and low-pass")
    mapping: MappingSettings = section(MappingSettings)
    buttons: ButtonSettings = section(ButtonSettings)
