"""The master's checks for ``flexbridge doctor``: the SpaceMouse and the way to the slave."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from flexbridge.common.security import Profile
from flexbridge.master.config import MasterConfig
from flexbridge.master.device import DeviceError, can_open, list_devices
from flexbridge.tools.doctor import (
    FAIL,
    PASS,
    WARN,
    Check,
    check_realtime,
    check_round_trip,
)

UDEV_RULE = Path("/etc/udev/rules.d/70-spacemouse.rules")


def check_spacemouse(cfg: MasterConfig) -> list[Check]:
    """hidapi, a SpaceMouse, hidraw access, the udev rule."""
    backend = cfg.spacemouse.backend
    try:
        devices = list_devices(backend)
    except DeviceError as e:
        return [Check("hidapi", FAIL, str(e), "pip install 'flexbridge[master]'")]
    out = [Check("hidapi", PASS, f"backend {backend}")]
    rule = Check("udev rule", PASS, str(UDEV_RULE))
    if not UDEV_RULE.is_file():
        rule = Check(
            "udev rule",
            WARN,
            f"{UDEV_RULE}: not installed (only root can open the device)",
            f"flexbridge deploy udev | sudo tee {UDEV_RULE}; sudo udevadm control "
            "--reload-rules && sudo udevadm trigger; replug",
        )
    if not devices:
        out.append(
            Check(
                "spacemouse",
                FAIL,
                "no 3Dconnexion device found",
                "plug it in; flexbridge spacemouse list shows what is seen",
            )
        )
        return [*out, rule]
    info = devices[0]
    why = can_open(info, backend)
    if why:
        out.append(
            Check("spacemouse", FAIL, f"{info.name}: {why}", rule.fix or "check the udev rule")
        )
    else:
        out.append(Check("spacemouse", PASS, f"{info.name} opens"))
    return [*out, rule]


def checks(
    cfg: MasterConfig, args: argparse.Namespace, settings: Any, profile: Profile
) -> list[Check]:
    """Every master check."""
    del args
    out = check_spacemouse(cfg)
    out.append(check_realtime(cfg.master.realtime_priority))
    out.append(check_round_trip(settings, "master", profile, cfg.instrument.keys))
    return out
