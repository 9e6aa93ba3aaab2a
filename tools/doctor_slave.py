"""The slave's checks for ``flexbridge doctor``: the bus, the boards, the chip, the port.

The boards are only read: firmware, status and VIN, never reinitialized. A running slave
service owns the bus, so the board checks are skipped (a warning) while it is active.
"""

from __future__ import annotations

import argparse
import os
import socket
from pathlib import Path
from typing import Any

from flexbridge.common.security import Profile
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.hardware import HardwareError, open_hardware
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.driver import Motoron
from flexbridge.slave.motoron.errors import MotorBusError
from flexbridge.tools.doctor import FAIL, PASS, WARN, Check, check_realtime, check_service

SERVICE = "flexbridge-slave"


def _device(name: str, dev: Path, missing_fix: str, group: str) -> Check | None:
    """A failure when ``dev`` is missing or this user may not open it; None when it may."""
    if not dev.exists():
        return Check(name, FAIL, f"{dev}: no such device", missing_fix)
    if not os.access(dev, os.R_OK | os.W_OK):
        return Check(
            name,
            FAIL,
            f"{dev}: no read/write access for this user",
            f"sudo usermod -aG {group} $USER (then log in again)",
        )
    return None


def check_bus(cfg: SlaveConfig) -> Check:
    """``/dev/i2c-N`` exists and this user may open it."""
    dev = Path(f"/dev/i2c-{cfg.boards.bus}")
    fix = "sudo raspi-config nonint do_i2c 0 (then reboot), or set [boards] bus"
    return _device("i2c bus", dev, fix, "i2c") or Check("i2c bus", PASS, f"{dev}")


def check_boards(cfg: SlaveConfig, hardware: str, sim_socket: str | None) -> list[Check]:
    """Every configured board answers, with VIN in range and no fault flag."""
    out: list[Check] = []
    try:
        with open_hardware(cfg, hardware, sim_socket=sim_socket) as hw:
            for address in cfg.motors.boards:
                name = f"board 0x{address:02X}"
                board = Motoron(hw.bus, address)
                try:
                    firmware = board.firmware_version()
                    flags, vin = board.status_and_vin()
                except MotorBusError as e:
                    out.append(
                        Check(
                            name,
                            FAIL,
                            e.detail,
                            "check its power, its I2C wires and its address; "
                            f"flexbridge motoron scan --bus {cfg.boards.bus} lists what answers",
                        )
                    )
                    continue
                problems = []
                if vin < cfg.boards.min_vin_v:
                    problems.append(
                        f"VIN {vin:.2f} V under boards.min_vin_v {cfg.boards.min_vin_v} V"
                    )
                for flag in (p.Status.MOTOR_FAULTING, p.Status.NO_POWER):
                    if flags & flag:
                        problems.append((flag.name or "").lower())
                detail = f"firmware {firmware}, VIN {vin:.2f} V, flags 0x{flags:04X}"
                if problems:
                    out.append(
                        Check(
                            name,
                            FAIL,
                            f"{detail}: {'; '.join(problems)}",
                            "check the motor supply (VIN) and the motor wiring",
                        )
                    )
                else:
                    out.append(Check(name, PASS, detail))
    except HardwareError as e:
        out.append(Check("hardware", FAIL, str(e), "see docs/slave.md, Hardware backends"))
    return out


def check_chip(cfg: SlaveConfig) -> Check:
    """The encoders' GPIO chip exists, may be opened, and has the configured lines."""
    chip = Path(cfg.encoders.chip)
    fix = "set [encoders] chip (gpiochip0 on current Raspberry Pi OS, gpiochip4 on older)"
    failed = _device("gpio chip", chip, fix, "gpio")
    if failed:
        return failed
    lines = [n for _, m in cfg.motors.enabled() for n in (m.encoder_a, m.encoder_b)]
    try:
        import gpiod  # noqa: PLC0415 - the pi extra
    except ImportError:
        return Check(
            "gpio chip",
            WARN,
            f"{chip} present; gpiod not installed",
            "pip install 'flexbridge[pi]'",
        )
    try:
        with gpiod.Chip(str(chip)) as c:
            count = c.get_info().num_lines
    except OSError as e:
        return Check("gpio chip", FAIL, f"{chip}: {e}", "check [encoders] chip")
    missing = [n for n in lines if n >= count]
    if missing:
        return Check(
            "gpio chip",
            FAIL,
            f"{chip} has {count} lines; {missing} do not exist",
            "check the motors' encoder_a/encoder_b",
        )
    return Check("gpio chip", PASS, f"{chip}: {count} lines, encoder lines {sorted(lines)} present")


def check_listen(listen: tuple[str, ...]) -> list[Check]:
    """Each TCP listen endpoint is free (or held by the running service)."""
    out = []
    for endpoint in listen or ("tcp/127.0.0.1:7447",):
        proto, _, rest = endpoint.partition("/")
        if proto not in ("tcp", "tls"):
            continue
        host, _, port = rest.split("#", 1)[0].rpartition(":")
        family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as s:
            # as Zenoh binds its listener: a port left in TIME_WAIT by a slave that just
            # stopped is free to it, and only a listening socket takes the port
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host.strip("[]"), int(port)))
            except OSError as e:
                out.append(
                    Check(
                        f"listen {endpoint}",
                        WARN,
                        f"in use ({e.strerror}): the slave service, or another program",
                        f"systemctl status {SERVICE}; ss -ltnp | grep {port}",
                    )
                )
                continue
        out.append(Check(f"listen {endpoint}", PASS, "free"))
    return out


def checks(
    cfg: SlaveConfig, args: argparse.Namespace, settings: Any, profile: Profile
) -> list[Check]:
    """Every slave check for ``args.hardware``."""
    del profile
    out: list[Check] = []
    service = check_service(SERVICE) if args.hardware == "motoron" else None
    if args.hardware == "motoron":
        out.append(check_bus(cfg))
        out.append(check_chip(cfg))
    if any(c.name == "i2c bus" and c.status == FAIL for c in out):
        # the boards cannot be reached: said once above, not the same failure again
        out.append(Check("boards", WARN, "not read: the i2c bus failed above", ""))
    elif service is not None and service.status == PASS and "active" in service.detail:
        out.append(
            Check(
                "boards",
                WARN,
                f"{SERVICE} is running and owns the bus: not read",
                f"sudo systemctl stop {SERVICE}, then flexbridge doctor again",
            )
        )
    else:
        out += check_boards(cfg, args.hardware, args.sim_socket)
    out += check_listen(settings.listen)
    out.append(check_realtime(cfg.loop.realtime_priority))
    if service is not None:
        out.append(service)
    return out
