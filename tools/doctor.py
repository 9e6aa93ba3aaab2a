"""``flexbridge doctor``: every check a bench needs, in one go, each with its fix.

Each check ends in pass, warn or fail. Every failure names the command that fixes it.

* all roles: the configuration loads; under the security profile the TLS files exist and
  the keys are readable by their owner only; SCHED_FIFO is permitted at the priority asked
  for;
* the slave (checks in ``flexbridge.tools.doctor_slave``): the I2C bus exists and can be
  opened; every configured board answers with VIN in range; the GPIO chip and the encoder
  lines exist; the listen endpoint is free or held by the running service; the systemd
  service's state;
* the master (``flexbridge.tools.doctor_master``): hidapi, a SpaceMouse, hidraw access and the
  udev rule; the slave reached with a command round trip;
* a monitor: the slave reached with a command round trip.

The role checks are named here as ``"module:function"`` and imported only when asked
for, so this module imports neither master nor slave code. Exit status: 0 when nothing
failed, 1 when a check failed, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import pwd
import shutil
import stat
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from flexbridge.common.args import (
    add_security_arguments,
    add_zenoh_arguments,
    error,
    security_from_args,
    settings_from_args,
)
from flexbridge.common.client import NoReplyError, request_info
from flexbridge.common.config import ZenohSettings
from flexbridge.common.errors import ConfigError, FlexbridgeError, ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.security import CA_FILE, Profile, SecuritySettings
from flexbridge.common.session import open_session
from flexbridge.master.config import MasterConfig
from flexbridge.slave.config import SlaveConfig

PASS, WARN, FAIL = "pass", "warn", "fail"


@dataclass(frozen=True, slots=True)
class Check:
    """One check's outcome."""

    name: str
    status: str
    detail: str
    fix: str = ""
    """The command (or step) that fixes a failure or a warning."""


SCHEMAS: dict[str, type[Any]] = {"slave": SlaveConfig, "master": MasterConfig}
"""The roles with a configuration file of their own."""


def role_checks(role: str) -> Callable[..., list[Check]] | None:
    """The checks of the role's own machine (imported here: each needs its role's extra)."""
    if role == "slave":
        from flexbridge.tools.doctor_slave import checks as slave_checks  # noqa: PLC0415 - smbus2

        return slave_checks
    if role == "master":
        from flexbridge.tools.doctor_master import checks as master_checks  # noqa: PLC0415

        return master_checks
    return None


# --- checks every role shares ---


def check_tls(security: SecuritySettings, identity: str) -> list[Check]:
    """The profile's three files: present, and the key its owner's only."""
    if not security.enabled:
        return [Check("security", PASS, "profile off (plain links on loopback only)")]
    folder = Path(security.certs_dir)
    fix_issue = f"flexbridge certs issue --dir {folder} <role> <id>"
    out = []
    for path, secret in (
        (folder / CA_FILE, False),
        (folder / f"{identity}.pem", False),
        (folder / f"{identity}.key", True),
    ):
        if not path.is_file():
            out.append(Check(f"tls {path.name}", FAIL, f"{path}: missing", fix_issue))
            continue
        mode = stat.S_IMODE(path.stat().st_mode)
        if secret and mode & 0o077:
            out.append(
                Check(
                    f"tls {path.name}",
                    FAIL,
                    f"{path}: mode {mode:04o}, readable by others",
                    f"chmod 600 {path}",
                )
            )
        else:
            out.append(Check(f"tls {path.name}", PASS, f"{path} ({mode:04o})"))
    return out


def _user() -> str:
    try:
        return pwd.getpwuid(os.getuid()).pw_name
    except KeyError:
        return os.environ.get("USER", "USER")


def check_realtime(priority: int) -> Check:
    """Whether a thread of this process may run under SCHED_FIFO ``priority``."""
    if priority <= 0:
        return Check("realtime", PASS, "not asked for (priority 0)")
    result: list[str] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            result.append("")
        except (OSError, AttributeError) as e:
            result.append(str(e))

    t = threading.Thread(target=probe, name="doctor-rt-probe")
    t.start()
    t.join()
    if result and not result[0]:
        return Check("realtime", PASS, f"SCHED_FIFO {priority} permitted")
    return Check(
        "realtime",
        FAIL,
        f"SCHED_FIFO {priority} refused ({result[0] if result else 'no answer'})",
        f"echo '{_user()} - rtprio {priority}' | sudo tee "
        "/etc/security/limits.d/flexbridge.conf (then log in again), or run the unit with "
        "AmbientCapabilities=CAP_SYS_NICE",
    )


def check_round_trip(settings: ZenohSettings, role: str, profile: Profile, keys: Keys) -> Check:
    """The slave reached: its ``info`` answered, and how long that took."""
    where = ", ".join(settings.connect or settings.listen) or "the default endpoint"
    try:
        with open_session(settings, role, profile) as session:
            t0 = time.monotonic()
            info = request_info(session, keys, timeout_s=2.0)
            rtt = (time.monotonic() - t0) * 1000
    except NoReplyError:
        return Check(
            "slave reached",
            FAIL,
            f"no answer from {keys.base} at {where}",
            f"is the slave running? flexbridge ctl status --instrument {keys.instrument} "
            f"--connect <the slave's endpoint>",
        )
    except (FlexbridgeError, ProtocolError) as e:
        return Check("slave reached", FAIL, str(e), "check [zenoh] and [security] in the TOML")
    return Check(
        "slave reached",
        PASS,
        f"{info.instrument} at {where}: info round trip {rtt:.1f} ms "
        f"(flexbridge {info.software.get('flexbridge', '?')})",
    )


def check_service(unit: str) -> Check:
    """The systemd service's state, where systemd runs."""
    if shutil.which("systemctl") is None:
        return Check("service", PASS, "no systemd here")
    done = subprocess.run(
        ["systemctl", "is-active", unit], capture_output=True, text=True, timeout=10, check=False
    )
    state = done.stdout.strip() or "unknown"
    if state == "active":
        return Check("service", PASS, f"{unit}: active")
    return Check(
        "service",
        WARN,
        f"{unit}: {state}",
        f"sudo systemctl enable --now {unit} (flexbridge deploy unit slave makes the unit)",
    )


# --- the report ---


def report(checks: list[Check], role: str = "") -> str:
    """One line per check, and its fix under a failure or a warning; ``role`` heads it."""
    lines = [f"flexbridge doctor: this machine as the {role} (--role)"] if role else []
    for c in checks:
        lines.append(f"{c.status:<4}  {c.name}: {c.detail}")
        if c.fix and c.status != PASS:
            lines.append(f"      fix: {c.fix}")
    fails = sum(c.status == FAIL for c in checks)
    warns = sum(c.status == WARN for c in checks)
    lines.append(f"{len(checks)} checks: {fails} failed, {warns} warnings")
    return "\n".join(lines)


def run_checks(args: argparse.Namespace) -> list[Check]:
    """Every check of ``args.role``."""
    checks: list[Check] = []
    role = args.role
    cfg: Any = None
    if role in SCHEMAS:
        schema = SCHEMAS[role]
        try:
            from flexbridge.common.config import load  # noqa: PLC0415 - beside its use

            cfg = load(schema, args.config)
            checks.append(Check("config", PASS, args.config or "built-in defaults"))
        except ConfigError as e:
            checks.append(
                Check("config", FAIL, str(e), f"flexbridge config show {role} --config FILE")
            )
            return checks
    if cfg is not None:
        settings = settings_from_args(args, cfg.zenoh)
        security = security_from_args(args, cfg.security)
        ident = cfg.instrument.id if role == "slave" else cfg.master.id
        identity = security.identity or f"{role}.{ident}"
        keys = cfg.instrument.keys
    else:
        settings = settings_from_args(args, ZenohSettings())
        security = security_from_args(args, SecuritySettings())
        identity = security.identity or "monitor.monitor"
        keys = Keys(args.instrument)
    checks += check_tls(security, identity)
    own_checks = role_checks(role)
    if own_checks is not None:
        checks += own_checks(cfg, args, settings, Profile(security, identity))
    else:
        checks.append(check_round_trip(settings, "console", Profile(security, identity), keys))
    return checks


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge doctor``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Check this machine for a role: devices, permissions, network, config.",
    )
    parser.add_argument(
        "--role",
        choices=("slave", "master", "monitor"),
        default="slave",
        help="which machine this is: the slave's Pi (the default), the master's workstation "
        "or a monitor's; the report's first line names it",
    )
    parser.add_argument("--config", metavar="FILE", help="the role's TOML")
    parser.add_argument(
        "--hardware",
        choices=("motoron", "sim", "sim-remote"),
        default="motoron",
        help="slave: the boards to check (default motoron; sim: the simulated bench)",
    )
    parser.add_argument("--sim-socket", metavar="PATH", help="sim-remote: the bench's socket")
    parser.add_argument("--instrument", default="lap1", help="monitor: the instrument")
    parser.add_argument("--json", action="store_true", help="one JSON document")
    add_zenoh_arguments(parser)
    add_security_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge doctor") -> int:
    """Entry point of ``flexbridge doctor``."""
    args = build_parser(prog).parse_args(argv)
    try:
        checks = run_checks(args)
    except ConfigError as e:
        return error(prog, e, 2)
    if args.json:
        print(json.dumps({"role": args.role, "checks": [asdict(c) for c in checks]}, indent=2))
    else:
        print(report(checks, args.role))
    return 1 if any(c.status == FAIL for c in checks) else 0
