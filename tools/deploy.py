"""``flexbridge deploy``: the files a deployment needs, filled in for this install.

* ``unit slave``: the slave's systemd unit. ``ExecStart`` points at this venv's
  ``flexbridge``. ``DeviceAllow`` comes from the configured I2C bus and GPIO chip, so the
  unit and the TOML cannot disagree. The unit has ``Type=notify`` with ``WatchdogSec``:
  the loop pings from every cycle and a hung loop is restarted through INIT. It also
  carries the hardening directives, and an ``IPAddressAllow`` for the configured network.
* ``unit master``: a user unit for the master on the surgeon's workstation.
* ``udev``: the SpaceMouse rule (hidraw access without root).
* ``config slave|master``: the role's effective configuration as TOML.
* ``zenohd``: a zenohd JSON5 for the routed topology, with the lowered lease.

Every file is printed to stdout; nothing is installed. The wheel carries these templates,
so an offline install has them.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from flexbridge.common.args import error
from flexbridge.common.config import load, to_toml
from flexbridge.common.errors import ConfigError
from flexbridge.common.realtime import DEPLOYED_PRIORITY
from flexbridge.common.security import endpoint_is_loopback
from flexbridge.slave.config import SlaveConfig
from flexbridge.tools.config import schema_of

WATCHDOG_S = 2
"""systemd's watchdog: the loop pings at a quarter of it, every 0.5 s."""

UDEV_RULES = """\
# udev rules for 3Dconnexion SpaceMice, so flexbridge's master can open /dev/hidraw*
# without root. Install: flexbridge deploy udev | sudo tee /etc/udev/rules.d/70-spacemouse.rules
# then: sudo udevadm control --reload-rules && sudo udevadm trigger, and replug.
# The number must stay below 73, or TAG+="uaccess" has no effect. uaccess covers the
# user at the local seat; a service or SSH user needs to be in the plugdev group.

# hidraw backend (what flexbridge uses on Linux)
SUBSYSTEM=="hidraw", ATTRS{idVendor}=="256f", MODE="0660", GROUP="plugdev", TAG+="uaccess"
# Logitech-era ids: scoped by product, since 046d is all of Logitech. This covers
# c625-c629 and c62b; the oldest units (c603, c605, c606, c621, c623, c640) need their
# own line with their product id if you have one.
SUBSYSTEM=="hidraw", ATTRS{idVendor}=="046d", ATTRS{idProduct}=="c62[5-9b]", MODE="0660", GROUP="plugdev", TAG+="uaccess"
# only for the libusb backend ([spacemouse] backend = "libusb")
SUBSYSTEM=="usb", ENV{DEVTYPE}=="usb_device", ATTR{idVendor}=="256f", MODE="0660", GROUP="plugdev", TAG+="uaccess"
"""


def _hosts(endpoints: Sequence[str]) -> list[str]:
    out = []
    for e in endpoints:
        rest = e.split("/", 1)[-1].split("#", 1)[0]
        host = rest.rsplit(":", 1)[0].strip("[]")
        out.append(host)
    return out


def ip_allow(cfg: SlaveConfig, allow: Sequence[str] = ()) -> list[str]:
    """The ``IPAddressAllow`` entries: localhost, ``allow``, the configured addresses.

    A wildcard listen (``0.0.0.0``, ``[::]``) without ``allow`` admits ``any``: say which
    network the consoles are on (``--allow 192.168.1.0/24``) to close it.
    """
    entries = ["localhost", *allow]
    z = cfg.zenoh
    for host in _hosts([*z.listen, *z.connect]):
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            continue  # a host name: cannot be an address rule
        if ip.is_unspecified:
            if not allow:
                entries.append("any")
        elif not ip.is_loopback:
            entries.append(str(ip))
    return list(dict.fromkeys(entries))


def _listen_note(beyond: bool) -> str:
    if beyond:
        return "# it listens beyond loopback: [security] must be on (the slave refuses otherwise)"
    return "# it listens on loopback only"


def slave_unit(
    cfg: SlaveConfig, venv: Path, config_path: str, allow: Sequence[str] = (), source: str = ""
) -> str:
    """The slave's systemd unit for this config and this venv.

    ``source``: the file ``cfg`` was read from, for the header (the built-in defaults when
    empty: the header then says to regenerate once ``config_path`` exists).
    """
    exe = venv / "bin" / "flexbridge"
    docs = venv / "share" / "flexbridge" / "docs" / "slave.md"
    i2c = f"/dev/i2c-{cfg.boards.bus}"
    chip = cfg.encoders.chip
    listens_beyond = any(not endpoint_is_loopback(e) for e in cfg.zenoh.listen)
    allowed = " ".join(ip_allow(cfg, allow))
    made_from = source or (
        f"the built-in defaults ({config_path} was not there; regenerate once it is)"
    )
    return f"""\
# systemd unit for the flexbridge slave, made by `flexbridge deploy unit slave`
# from {made_from}:
# I2C bus {cfg.boards.bus}, GPIO chip {chip}, addresses allowed: {allowed}.
# It runs the slave with {config_path}; regenerate it when that file changes.
[Unit]
Description=flexbridge slave (4-DOF flexible laparoscopic instrument)
Documentation=file://{docs}
After=network-online.target
Wants=network-online.target

[Service]
# notify: READY=1 once INIT is done; WATCHDOG=1 from every control-loop cycle, so a hung
# loop (not merely a live process) is killed and restarted through INIT
Type=notify
NotifyAccess=main
WatchdogSec={WATCHDOG_S}
User=flexbridge
Group=flexbridge
SupplementaryGroups=i2c gpio
ExecStart={exe} slave --hardware motoron --config {config_path} --realtime-priority {DEPLOYED_PRIORITY}
# SIGTERM: the slave sends Coast now to every board, closes its Zenoh session and exits 0.
KillSignal=SIGTERM
TimeoutStopSec=5
# A crash, a hang or a watchdog kill ends in a restart through INIT, which reinitializes
# every board; the boards stopped the motors by their own command timeout long before.
Restart=on-failure
RestartSec=2
# Every thread of the slave under SCHED_FIFO {DEPLOYED_PRIORITY} (--realtime-priority; the log says
# whether it was granted): the capability allows it for the unprivileged user.
LimitRTPRIO=50
AmbientCapabilities=CAP_SYS_NICE
CapabilityBoundingSet=CAP_SYS_NICE
NoNewPrivileges=true
# devices: exactly the configured bus and chip
DevicePolicy=closed
DeviceAllow={i2c} rw
DeviceAllow={chip} rw
# hardening (systemd-analyze security flexbridge-slave)
ProtectSystem=strict
ProtectHome=true
PrivateTmp=true
ProtectKernelTunables=true
ProtectKernelModules=true
ProtectKernelLogs=true
ProtectControlGroups=true
ProtectClock=true
ProtectHostname=true
ProtectProc=invisible
ProcSubset=pid
RestrictNamespaces=true
RestrictRealtime=false
RestrictSUIDSGID=true
LockPersonality=true
MemoryDenyWriteExecute=false
RemoveIPC=true
UMask=0077
RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6 AF_NETLINK
SystemCallArchitectures=native
SystemCallFilter=@system-service
SystemCallFilter=~@mount @swap @reboot @obsolete @cpu-emulation @debug @raw-io
IPAddressDeny=any
IPAddressAllow={allowed}
StandardOutput=journal
StandardError=journal
{_listen_note(listens_beyond)}

[Install]
WantedBy=multi-user.target
"""


def master_unit(venv: Path, config_path: str) -> str:
    """A user unit for the master on the workstation (``systemctl --user``)."""
    exe = venv / "bin" / "flexbridge"
    return f"""\
# systemd user unit for the flexbridge master, made by `flexbridge deploy unit master`.
# Install: flexbridge deploy unit master > ~/.config/systemd/user/flexbridge-master.service
# then: systemctl --user daemon-reload && systemctl --user start flexbridge-master
# The SpaceMouse needs the udev rule (flexbridge deploy udev); realtime needs an rtprio
# limit (USER - rtprio {DEPLOYED_PRIORITY} in /etc/security/limits.conf).
[Unit]
Description=flexbridge master (SpaceMouse teleoperation)

[Service]
Type=exec
ExecStart={exe} master --config {config_path} --quiet --realtime-priority {DEPLOYED_PRIORITY}
# SIGTERM: zeros with the deadman released, disable if this master owns the instrument
KillSignal=SIGTERM
TimeoutStopSec=5
Restart=on-failure
RestartSec=2
NoNewPrivileges=true
PrivateTmp=true
UMask=0077

[Install]
WantedBy=default.target
"""


def zenohd_routed(listen: str = "tls/0.0.0.0:7447", lease_ms: int = 1000) -> str:
    """A zenohd JSON5 for the routed topology: the lowered lease, no multicast, no gossip."""
    conf = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}},
    }
    head = (
        "// zenohd for flexbridge's routed topology, made by `flexbridge deploy zenohd`.\n"
        "// The lease is lowered from 10 s so that a lost link is noticed within a second;\n"
        "// add TLS and the access rules with `flexbridge config zenoh router` (deploy/zenoh).\n"
    )
    return head + json.dumps(conf, indent=2) + "\n"


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge deploy``."""
    parser = argparse.ArgumentParser(
        prog=prog, description="Print a deployment file filled in for this install."
    )
    sub = parser.add_subparsers(dest="what", required=True, metavar="FILE")
    unit = sub.add_parser("unit", help="a systemd unit: slave (system) or master (user)")
    unit.add_argument("role", choices=("slave", "master"))
    unit.add_argument(
        "--config",
        metavar="FILE",
        help="the role's TOML the unit is made from (default: the --config-path file where it "
        "exists, else the built-in defaults)",
    )
    unit.add_argument(
        "--config-path",
        help="where the unit reads the TOML (default /etc/flexbridge/slave.toml, "
        "~/.config/flexbridge/master.toml)",
    )
    unit.add_argument("--venv", default=sys.prefix, help="the venv flexbridge runs from")
    unit.add_argument(
        "--allow",
        action="append",
        default=[],
        metavar="CIDR",
        help="a network the consoles are on, for IPAddressAllow (repeatable)",
    )
    sub.add_parser("udev", help="the SpaceMouse udev rule")
    config = sub.add_parser("config", help="a role's effective configuration (TOML)")
    config.add_argument("role", choices=("slave", "master"))
    config.add_argument("--config", metavar="FILE")
    zenohd = sub.add_parser("zenohd", help="a zenohd JSON5 for the routed topology")
    zenohd.add_argument("--listen", default="tls/0.0.0.0:7447")
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge deploy") -> int:
    """Entry point of ``flexbridge deploy``."""
    args = build_parser(prog).parse_args(argv)
    try:
        if args.what == "udev":
            sys.stdout.write(UDEV_RULES)
        elif args.what == "zenohd":
            sys.stdout.write(zenohd_routed(args.listen))
        elif args.what == "config":
            cfg = load(schema_of(args.role), args.config)
            sys.stdout.write(to_toml(cfg, f"flexbridge {args.role} configuration"))
        elif args.role == "slave":
            for net in args.allow:
                ipaddress.ip_network(net, strict=False)
            path = args.config_path or "/etc/flexbridge/slave.toml"
            # the unit follows the file it will run with, where that file is already there
            source = args.config or (path if Path(path).is_file() else "")
            cfg = load(SlaveConfig, source or None)
            sys.stdout.write(slave_unit(cfg, Path(args.venv), path, args.allow, source))
        else:
            path = args.config_path or "%h/.config/flexbridge/master.toml"
            sys.stdout.write(master_unit(Path(args.venv), path))
    except ConfigError as e:
        return error(prog, e, 2)
    except ValueError as e:
        return error(prog, f"--allow: {e}", 2)
    return 0
