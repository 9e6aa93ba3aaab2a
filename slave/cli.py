"""The slave side's command lines: ``flexbridge slave``, ``motoron`` and ``sim``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flexbridge.common.args import (
    add_security_arguments,
    add_zenoh_arguments,
    error,
    security_from_args,
    settings_from_args,
    whole_number,
)
from flexbridge.common.config import load
from flexbridge.common.errors import ConfigError, FlexbridgeError, SessionError
from flexbridge.common.logs import add_log_argument, setup_logging
from flexbridge.common.realtime import add_realtime_argument
from flexbridge.common.security import Profile, SlaveSecuritySettings, key_holders, profile_for
from flexbridge.common.session import effective_endpoints, open_session
from flexbridge.common.signals import stop_on_signals
from flexbridge.common.states import Command
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.hardware import BACKENDS, HardwareError, open_hardware
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.errors import MotorBusError
from flexbridge.slave.publisher import PUBLISHERS, InProcess

if TYPE_CHECKING:  # loaded after the argument checks
    from flexbridge.slave.node import Slave

SCAN_RANGE = range(0x08, 0x78)
"""The 7-bit addresses a scan probes (0x00-0x07 and 0x78-0x7F are reserved)."""


def _load(prog: str, path: str | None) -> SlaveConfig | None:
    try:
        return load(SlaveConfig, path)
    except ConfigError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return None


# --- flexbridge slave ---


def build_slave_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge slave``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Run the instrument: the state machine, the watchdog and the control "
        "loop, on the Motoron boards or on the simulated bench. SIGINT or SIGTERM stops "
        "the motors, then closes the session.",
        epilog="Under the security profile (--certs DIR) who may do what comes only from the "
        "[security.roster] table of the --config TOML (masters, operators, monitors, "
        "stop_buttons, routers; docs/network.md): a slave whose roster names no master and "
        "no operator refuses to start, since nobody could command it.",
    )
    parser.add_argument("--config", metavar="FILE", help="slave.toml (default: built-in defaults)")
    parser.add_argument(
        "--hardware",
        choices=BACKENDS,
        default="sim",
        help="motor and encoder backend (default: sim)",
    )
    parser.add_argument(
        "--sim-socket",
        metavar="PATH",
        help="sim: also serve the bench here (for 'flexbridge sim inject'); "
        "sim-remote: the bench to use",
    )
    parser.add_argument(
        "--i2c-log", metavar="FILE", help="append every I2C transfer as a JSON line"
    )
    parser.add_argument(
        "--trace",
        metavar="FILE",
        help="on exit, write every loop period, each command's stamp/arrival/frame times "
        "and the publication counts as JSON (benchmarks; costs a little memory)",
    )
    parser.add_argument(
        "--publisher",
        choices=PUBLISHERS,
        default="loop",
        help="who builds and puts the periodic messages: the loop (default), or a process of "
        "its own, which reaches the subscribers only through a router (--mode client): "
        "a lower command latency tail for more CPU in all (docs/performance.md)",
    )
    add_realtime_argument(parser)
    add_log_argument(parser)
    add_zenoh_arguments(parser)
    add_security_arguments(parser)
    return parser


def nobody_may_command(sec: SlaveSecuritySettings) -> str | None:
    """Why a secure slave would be useless (a roster with no master and no operator)."""
    r = sec.roster
    if not sec.enabled or r.masters or r.operators:
        return None
    return (
        "the security profile is on, but its roster names no master and no operator: every "
        "command would be refused unanswered. Name them in the slave's TOML (--config): "
        '[security.roster] masters = ["m1"], operators = ["or1"], monitors = [...] '
        "(docs/network.md, The security profile)"
    )


def slave_main(argv: Sequence[str] | None = None, prog: str = "flexbridge slave") -> int:
    """Entry point of ``flexbridge slave``."""
    args = build_slave_parser(prog).parse_args(argv)
    setup_logging(args.log_level)
    cfg = _load(prog, args.config)
    if cfg is None:
        return 2
    cfg = dataclasses.replace(
        cfg,
        zenoh=settings_from_args(args, cfg.zenoh),
        security=security_from_args(args, cfg.security),
    )
    if args.realtime_priority is not None:
        cfg = dataclasses.replace(
            cfg, loop=dataclasses.replace(cfg.loop, realtime_priority=args.realtime_priority)
        )
    unreachable = nobody_may_command(cfg.security)
    if unreachable:
        return error(prog, unreachable, 2)
    from flexbridge.slave.node import Slave  # noqa: PLC0415 - after argument checks

    try:
        with (
            stop_on_signals() as stop,
            open_hardware(
                cfg, args.hardware, sim_socket=args.sim_socket, i2c_log=args.i2c_log
            ) as hw,
        ):
            sec = cfg.security
            profile = profile_for(sec, "slave", cfg.instrument.id, cfg.instrument.keys, sec.roster)

            def identity_of(command: Command, sender: str) -> str | None:
                return " or ".join(key_holders(sec.roster, command, sender)) or None

            slave = Slave(
                cfg,
                hw.bus,
                hw.encoders,
                hardware=args.hardware,
                identity_of=identity_of if sec.enabled else None,
                trace=bool(args.trace),
            )
            if slave.trace is not None and hasattr(hw.bench, "cpu_seconds"):
                slave.trace.simulation_cpu = hw.bench.cpu_seconds
            _choose_publisher(slave, args.publisher, cfg, profile, args.hardware)
            try:
                with (
                    open_session(cfg.zenoh, "slave", profile) as session,
                    slave.attached(session),
                ):
                    if sec.enabled:
                        r = sec.roster
                        logging.getLogger("flexbridge.slave").info(
                            "security: mutual TLS as %s; access rules for masters %s, "
                            "operators %s, monitors %s, routers %s (default deny)",
                            profile.identity,
                            list(r.masters),
                            list(r.operators),
                            list(r.monitors),
                            list(r.routers),
                        )
                    listen, connect = effective_endpoints(cfg.zenoh, "slave", profile)
                    where = ", ".join(
                        [f"listening on {e}" for e in listen]
                        + [f"connecting to {e}" for e in connect]
                    )
                    logging.getLogger("flexbridge.slave").info(
                        "slave %s up: %s, %s, loop %g Hz",
                        cfg.instrument.id,
                        args.hardware,
                        where or "no endpoint (multicast scouting only)",
                        cfg.loop.rate_hz,
                    )
                    slave.run(stop)
            finally:
                slave.shutdown()  # motors first, whatever happened
                if slave.trace is not None:
                    doc = slave.trace.document()
                    Path(args.trace).write_text(json.dumps(doc), encoding="utf-8")
    except (SessionError, HardwareError) as e:
        return error(prog, e, 1)
    return 0


def _choose_publisher(
    slave: Slave, name: str, cfg: SlaveConfig, profile: Profile | None, hardware: str
) -> None:
    """``--publisher``: the loop's own (already in place), or a process of its own."""
    if name == "process":
        child = InProcess(
            cfg,
            cfg.zenoh,
            profile,
            hardware=hardware,
            slider_limits_m=slave.reports.slider_limits_m,
            fallback=slave.publisher,
            counters=slave.counters,
        )
        slave.use_publisher(child)
        if slave.trace is not None:
            slave.trace.publisher_cpu = child.cpu_seconds


# --- flexbridge motoron scan ---


def build_motoron_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge motoron``."""
    parser = argparse.ArgumentParser(prog=prog, description="Find and inspect Motoron boards.")
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    scan = sub.add_parser(
        "scan",
        help="list the boards on the bus: firmware, VIN, status flags",
        description="Probe every address 0x08-0x77 with a one-byte read (harmless to other "
        "devices), then ask each one that answers for its firmware version, VIN and status.",
    )
    scan.add_argument(
        "--bus", type=whole_number(0, 99), help="I2C bus number (default: boards.bus from config)"
    )
    scan.add_argument(
        "--hardware", choices=("sim", "motoron"), default="motoron", help="default: motoron"
    )
    scan.add_argument("--config", metavar="FILE", help="slave.toml (the sim bench's boards)")
    scan.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    return parser


def decode_flags(flags: int) -> list[str]:
    """Names of the status bits set in ``flags``."""
    return [(f.name or "").lower() for f in p.Status if flags & f]


def scan(bus: Any) -> list[dict[str, Any]]:
    """Every Motoron that answers on ``bus``, with its firmware, VIN and status."""
    from smbus2 import i2c_msg  # noqa: PLC0415

    from flexbridge.slave.motoron.driver import Motoron  # noqa: PLC0415

    found = []
    for addr in SCAN_RANGE:
        try:
            bus.i2c_rdwr(i2c_msg.read(addr, 1))
        except OSError:
            continue
        board = Motoron(bus, addr)
        entry: dict[str, Any] = {"address": f"0x{addr:02X}"}
        try:
            fw = board.firmware_version()
            flags, vin = board.status_and_vin()
            entry.update(
                product=f"0x{fw.product_id:04X}",
                firmware=str(fw),
                vin=round(vin, 2),
                status=f"0x{flags:04X}",
                flags=decode_flags(flags),
            )
        except MotorBusError as e:
            entry["error"] = f"answers, but not as a Motoron: {e.detail}"
        found.append(entry)
    return found


def motoron_main(argv: Sequence[str] | None = None, prog: str = "flexbridge motoron") -> int:
    """Entry point of ``flexbridge motoron``."""
    args = build_motoron_parser(prog).parse_args(argv)
    cfg = _load(prog, args.config)
    if cfg is None:
        return 2
    if args.bus is not None:
        cfg = dataclasses.replace(cfg, boards=dataclasses.replace(cfg.boards, bus=args.bus))
    if args.hardware == "sim":
        from flexbridge.slave.sim.bench import SimBench  # noqa: PLC0415

        boards = scan(SimBench(cfg))
    else:
        try:
            from smbus2 import SMBus  # noqa: PLC0415

            with SMBus(cfg.boards.bus) as bus:
                boards = scan(bus)
        except OSError as e:
            return error(prog, f"/dev/i2c-{cfg.boards.bus}: {e.strerror or e}", 1)
    if args.json:
        for b in boards:
            print(json.dumps(b))
        return 0
    if not boards:
        print(f"no boards answered on bus {cfg.boards.bus}")
        return 1
    print(f"{'address':<8} {'firmware':<9} {'VIN [V]':>7}  status")
    for b in boards:
        if "error" in b:
            print(f"{b['address']:<8} {'?':<9} {'?':>7}  {b['error']}")
        else:
            flags = " ".join(b["flags"])
            print(f"{b['address']:<8} {b['firmware']:<9} {b['vin']:>7.2f}  {b['status']} {flags}")
    return 0


# --- flexbridge sim ---


def build_sim_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge sim``."""
    from flexbridge.slave.sim.bench import FAULTS  # noqa: PLC0415

    parser = argparse.ArgumentParser(
        prog=prog, description="The simulated bench: serve it, look at it, inject faults into it."
    )
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    serve = sub.add_parser("serve", help="run a bench in this process until SIGINT/SIGTERM")
    serve.add_argument("--socket", required=True, metavar="PATH", help="Unix socket to serve on")
    serve.add_argument(
        "--config", metavar="FILE", help="slave.toml: the boards and motors to simulate"
    )
    status = sub.add_parser("status", help="print the bench's boards and motors as JSON")
    status.add_argument("--socket", required=True, metavar="PATH")
    inject = sub.add_parser(
        "inject",
        help="inject a fault",
        description="Faults: nack ADDR | corrupt ADDR | brownout VOLTS | reset ADDR | "
        "motor_fault ADDR MOTOR | stuck ROLE | clear. ADDR as 0x10 or 16.",
    )
    inject.add_argument("--socket", required=True, metavar="PATH")
    inject.add_argument("fault", choices=FAULTS)
    inject.add_argument("args", nargs="*")
    return parser


def _arg(value: str) -> Any:
    try:
        return int(value, 0)
    except ValueError:
        try:
            return float(value)
        except ValueError:
            return value


def sim_main(argv: Sequence[str] | None = None, prog: str = "flexbridge sim") -> int:  # noqa: PLR0911 - one exit per outcome
    """Entry point of ``flexbridge sim``."""
    from flexbridge.slave.sim.bench import InjectError, SimBench  # noqa: PLC0415
    from flexbridge.slave.sim.remote import BenchLinkError, BenchServer, RemoteBench  # noqa: PLC0415

    args = build_sim_parser(prog).parse_args(argv)
    if args.action == "serve":
        cfg = _load(prog, args.config)
        if cfg is None:
            return 2
        bench = SimBench(cfg)
        try:
            server = BenchServer(bench, args.socket)
        except OSError as e:
            return error(prog, f"{args.socket}: {e.strerror or e}", 1)
        bench.start()
        boards = ", ".join(f"0x{a:02X}" for a in bench.boards)
        print(f"sim bench serving on {args.socket}: boards {boards}", flush=True)
        try:
            with stop_on_signals() as stop:
                while not stop.wait(0.2):
                    pass
        finally:
            server.close()
            bench.stop()
        return 0
    try:
        remote = RemoteBench(args.socket)
    except BenchLinkError as e:
        return error(prog, e, 1)
    try:
        if args.action == "status":
            print(json.dumps(remote.snapshot(), indent=2))
            return 0
        print(remote.inject(args.fault, *(_arg(a) for a in args.args)))
        return 0
    except InjectError as e:
        return error(prog, e, 2)
    except FlexbridgeError as e:
        return error(prog, e, 1)
    finally:
        remote.close()
