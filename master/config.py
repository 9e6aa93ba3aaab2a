"""The master's configuration schema (``master.toml``); every key has a default.

``flexbridge config show master`` prints it; ``docs/config.md`` explains it.
"""

from __future__ import annotations

from dataclasses import dataclass

from flexbridge.common.config import (
    InstrumentSettings,
    ZenohSettings,
    id_problem,
    section,
    setting,
)


@dataclass(frozen=True, slots=True)
class MasterSettings:
    """Who this master is, and how often it sends commands."""

    id: str = setting(
        "master1", "master id, in every command and in its liveliness token", check=id_problem
    )
    publish_rate_hz: float = setting(
        100.0, "command rate when no new HID report arrives", unit="Hz", range=(20, 1000)
    )


@dataclass(frozen=True, slots=True)
class MasterConfig:
    """Everything the master reads from ``master.toml``."""

    instrument: InstrumentSettings = section(InstrumentSettings, "which instrument to drive")
    zenoh: ZenohSettings = section(
        lambda: ZenohSettings(connect=("tcp/127.0.0.1:7447",)),
        "Zenoh network; the default reaches a slave on this machine",
    )
    master: MasterSettings = section(MasterSettings)
