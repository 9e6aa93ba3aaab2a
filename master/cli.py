"""The master side's command lines: ``flexbridge master``, ``drive`` and ``spacemouse``.

Only the command lines: the runtime they share with the bridges' and the policies'
masters is :mod:`.runtime`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from flexbridge.common.args import (
    add_security_arguments,
    add_zenoh_arguments,
    error,
    positive_int,
    seconds,
)
from flexbridge.common.config import load
from flexbridge.common.errors import ConfigError
from flexbridge.common.logs import add_log_argument, setup_logging
from flexbridge.common.realtime import add_realtime_argument
from flexbridge.common.signals import stop_on_signals
from flexbridge.master.actions import DEFAULT_DRIVE_ID, DEFAULT_MAX_AGE_MS
from flexbridge.master.config import MasterConfig
from flexbridge.master.device import (
    UDEV_HINT,
    DeviceError,
    HidDevice,
    can_open,
    list_devices,
    opener,
)
from flexbridge.master.input import SpaceMouseInput
from flexbridge.master.runtime import (
    Events,
    configured,
    enable_when_idle,
    running,
    slave_command_timeout_ms,
)
from flexbridge.master.spacemouse import AXES, Buttons, Motion, decode, normalize


def input_opener(spec: str, cfg: MasterConfig) -> Callable[[], HidDevice]:
    """An opener for ``--input``: ``spacemouse``, ``sim:FILE`` or ``replay:FILE``.

    Raises:
        ConfigError: a bad spec, or a script or recording that does not load.
    """
    if spec == "spacemouse":
        return opener(cfg.spacemouse.device, cfg.spacemouse.backend)
    kind, _, path = spec.partition(":")
    if kind == "sim" and path:
        from flexbridge.master.sim import ScriptedSpaceMouse, load_script  # noqa: PLC0415

        script = load_script(path)  # errors now, before anything starts
        plugged: list[ScriptedSpaceMouse] = []

        def open_sim() -> HidDevice:
            # the session starts at the first open (once the master is up), like plugging in
            if not plugged:
                plugged.append(ScriptedSpaceMouse(script))
                return plugged[0]
            return plugged[0].reopen()

        return open_sim
    if kind == "replay" and path:
        from flexbridge.master.sim import ReplaySpaceMouse, load_recording  # noqa: PLC0415

        records = load_recording(path)
        return lambda: ReplaySpaceMouse(records)
    raise ConfigError(f"--input {spec}: must be spacemouse, sim:FILE or replay:FILE")


def _source(spec: str, cfg: MasterConfig) -> SpaceMouseInput:
    s = cfg.spacemouse
    return SpaceMouseInput(
        input_opener(spec, cfg),
        staleness_s=s.staleness_ms / 1000.0,
        reconnect_s=s.reconnect_s,
        logical_max_override=s.logical_max,
    )


# --- flexbridge master ---


def build_master_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge master``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Read the SpaceMouse and publish joint-velocity commands to the slave. "
        "SIGINT or SIGTERM publishes zero and disable, then closes the session.",
    )
    parser.add_argument("--config", metavar="FILE", help="master.toml (default: built-in defaults)")
    parser.add_argument(
        "--input",
        default="spacemouse",
        metavar="SOURCE",
        help="spacemouse (default), sim:SCRIPT.toml or replay:RECORDING.jsonl",
    )
    parser.add_argument(
        "--device", metavar="PATH|INDEX", help="which SpaceMouse (see spacemouse list)"
    )
    parser.add_argument("--id", help="master id (default: from config)")
    parser.add_argument("--quiet", action="store_true", help="no status line")
    add_realtime_argument(parser)
    add_log_argument(parser)
    add_zenoh_arguments(parser)
    add_security_arguments(parser)
    return parser


def master_main(argv: Sequence[str] | None = None, prog: str = "flexbridge master") -> int:
    """Entry point of ``flexbridge master``."""
    args = build_master_parser(prog).parse_args(argv)
    setup_logging(args.log_level)
    cfg = configured(args)
    if args.device is not None:
        cfg = dataclasses.replace(
            cfg, spacemouse=dataclasses.replace(cfg.spacemouse, device=args.device)
        )
    source = _source(args.input, cfg)
    from flexbridge.master.node import Master  # noqa: PLC0415

    master = Master(cfg, source)
    tty = sys.stderr.isatty() and not args.quiet
    shown: dict[str, Any] = {"t": 0.0, "line": ""}

    def show(m: Master) -> None:
        now = time.monotonic()
        if args.quiet or now - shown["t"] < 0.2:
            return
        line = m.status_line()
        if tty:
            sys.stderr.write("\r\x1b[2K" + line[:200])
            sys.stderr.flush()
        elif line.split("|")[0] != shown["line"].split("|")[0]:
            print(line, file=sys.stderr, flush=True)
        shown["t"], shown["line"] = now, line

    try:
        with running(cfg, master) as (stop, _):
            logging.getLogger("flexbridge.master").info(
                "master %s up: input %s, %g Hz, to %s",
                master.id,
                args.input,
                cfg.master.publish_rate_hz,
                ", ".join(cfg.zenoh.connect or cfg.zenoh.listen) or "(peers)",
            )
            master.run(stop, show)
    finally:
        source.close()
        if tty:
            sys.stderr.write("\n")
    return 0


# --- flexbridge drive ---


def build_drive_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge drive``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Command the slave from a program (a policy), as a master of its own. "
        'Each line on stdin is one action, {"velocity": [q1, q2, q3, q4]} in rad/s, rad/s, '
        'm/s, rad/s; {"end": true} ends cleanly (zeros, disable). The last action is '
        "streamed at the command rate, and zeros with the deadman released once it is "
        "older than --max-age-ms. If stdin closes without end, the drive sends zeros and "
        "goes silent, so the slave faults. Events go to stdout as JSON lines.",
    )
    parser.add_argument("--config", metavar="FILE", help="master.toml (network, security)")
    parser.add_argument(
        "--id", default=DEFAULT_DRIVE_ID, help=f"this master's id (default {DEFAULT_DRIVE_ID})"
    )
    parser.add_argument(
        "--max-age-ms",
        type=float,
        default=DEFAULT_MAX_AGE_MS,
        help="an action older than this is replaced by zeros, deadman released (default "
        f"{DEFAULT_MAX_AGE_MS:g}; must be below the slave's command timeout)",
    )
    parser.add_argument(
        "--enable", action="store_true", help="ask the slave to enable once it is IDLE"
    )
    parser.add_argument(
        "--policy-pid",
        type=int,
        metavar="PID",
        help="the policy's process: once it begins to exit without end, act as if stdin "
        "closed (noticed within 10 ms, before the kernel closes a big process's pipes)",
    )
    parser.add_argument(
        "--enable-timeout",
        type=seconds,
        default=10.0,
        help="how long to wait for an IDLE slave to enable (default 10 s)",
    )
    add_realtime_argument(parser)
    add_log_argument(parser)
    add_zenoh_arguments(parser)
    add_security_arguments(parser)
    return parser


def drive_main(argv: Sequence[str] | None = None, prog: str = "flexbridge drive") -> int:
    """Entry point of ``flexbridge drive``."""
    args = build_drive_parser(prog).parse_args(argv)
    setup_logging(args.log_level)
    if not (math.isfinite(args.max_age_ms) and args.max_age_ms > 0):
        return error(prog, f"--max-age-ms {args.max_age_ms:g}: must be > 0", 2)
    cfg = configured(args)
    from flexbridge.master.actions import ActionFeed, ActionMaster  # noqa: PLC0415

    feed = ActionFeed(sys.stdin)
    master = ActionMaster(cfg, feed, args.max_age_ms / 1000.0)
    events = Events()
    with running(cfg, master) as (stop, session):
        timeout_ms = slave_command_timeout_ms(session, cfg)
        if timeout_ms is not None and args.max_age_ms >= timeout_ms:
            message = (
                f"--max-age-ms {args.max_age_ms:g} must be below the slave's command timeout "
                f"({timeout_ms:g} ms): a stalled policy must be held still before the slave "
                "would fault"
            )
            events.emit("error", message=message)
            return error(prog, message, 2)
        feed.start()
        if args.policy_pid is not None:
            feed.watch(args.policy_pid)
        events.emit(
            "ready", id=master.id, max_age_ms=args.max_age_ms, command_timeout_ms=timeout_ms
        )

        def end_with_feed() -> None:
            feed.done.wait()
            stop.set()

        threading.Thread(target=end_with_feed, name="drive-end", daemon=True).start()
        if args.enable:
            threading.Thread(
                target=enable_when_idle,
                args=(master, session, events, args.enable_timeout, stop),
                name="drive-enable",
                daemon=True,
            ).start()
        master.run(stop)
    how = feed.ended or "signal"
    events.emit(
        "end",
        how=how,
        actions=feed.actions,
        malformed=feed.malformed,
        moved=master.moved,
        held=master.held,
    )
    return 0


# --- flexbridge spacemouse ---


def build_spacemouse_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge spacemouse``."""
    parser = argparse.ArgumentParser(
        prog=prog, description="Find, decode, watch and record SpaceMice."
    )
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    ls = sub.add_parser("list", help="the SpaceMice hidapi sees, and whether they open")
    ls.add_argument("--backend", choices=("auto", "hidraw", "libusb"), default="auto")
    dec = sub.add_parser("decode", help="decode raw reports given as hex")
    dec.add_argument(
        "reports", nargs="+", metavar="HEX", help="one report, report id first, e.g. 0176000000faff"
    )
    dec.add_argument("--json", action="store_true", help="one JSON object per report")
    dec.add_argument(
        "--logical-max",
        type=positive_int(32767),
        default=350,
        help="full-scale raw value (default 350)",
    )
    for name, text in (
        ("echo", "a live view of the six axes and the buttons"),
        ("record", "record raw reports with timestamps"),
    ):
        p = sub.add_parser(name, help=text)
        if name == "record":
            p.add_argument("file", help="JSON lines {t, data}")
        p.add_argument(
            "--input",
            default="spacemouse",
            metavar="SOURCE",
            help="spacemouse, sim:FILE or replay:FILE",
        )
        p.add_argument("--device", metavar="PATH|INDEX")
        p.add_argument("--config", metavar="FILE", help="master.toml")
        p.add_argument("--seconds", type=seconds, help="stop after this long (default: at SIGINT)")
    return parser


def decode_one(text: str, logical_max: int = 350) -> dict[str, Any]:
    """One report from hex, as the JSON ``spacemouse decode --json`` prints.

    Raises:
        ValueError: not hex.
    """
    digits = text.replace(" ", "").replace(":", "")
    if len(digits) % 2 or not all(c in "0123456789abcdefABCDEF" for c in digits):
        raise ValueError(f"{text!r}: must be an even number of hex digits, report id first")
    data = bytes.fromhex(digits)
    report = decode(data)
    out: dict[str, Any] = {"report": data.hex(" ")}
    if isinstance(report, Motion):
        out["kind"] = "motion"
        raw: dict[str, int] = {}
        if report.translation is not None:
            raw.update(zip(AXES[:3], report.translation, strict=True))
        if report.rotation is not None:
            raw.update(zip(AXES[3:], report.rotation, strict=True))
        for axis, value in raw.items():
            out[axis] = round(normalize(value, logical_max), 4)
        out["raw"] = raw
    elif isinstance(report, Buttons):
        out["kind"] = "buttons"
        out["buttons"] = [bit for bit in range(8 * (len(data) - 1)) if report.pressed(bit)]
    else:
        out["kind"] = "ignored"
    return out


def _describe(d: dict[str, Any]) -> str:
    if d["kind"] == "motion":
        axes = " ".join(f"{a}={d[a]:+.4f}" for a in AXES if a in d)
        return f"{d['report']}: motion {axes}"
    if d["kind"] == "buttons":
        return f"{d['report']}: buttons {d['buttons'] or 'none'}"
    return f"{d['report']}: ignored (not a motion or button report)"


def spacemouse_main(argv: Sequence[str] | None = None, prog: str = "flexbridge spacemouse") -> int:  # noqa: PLR0911 - one exit per outcome
    """Entry point of ``flexbridge spacemouse``."""
    args = build_spacemouse_parser(prog).parse_args(argv)
    if args.action == "decode":
        try:
            decoded = [decode_one(r, args.logical_max) for r in args.reports]
        except ValueError as e:
            return error(prog, e, 2)
        for d in decoded:
            print(json.dumps(d) if args.json else _describe(d))
        return 0
    if args.action == "list":
        try:
            devices = list_devices(args.backend)
        except DeviceError as e:
            return error(prog, e, 1)
        if not devices:
            print("no SpaceMouse found")
            return 1
        blocked = False
        for i, info in enumerate(devices):
            why = can_open(info, args.backend)
            blocked |= why is not None
            state = "ok" if why is None else "cannot open"
            path = info.path.decode(errors="replace")
            print(f"{i}  {path:<20} {info.ids}  {info.name:<36} if {info.interface}  {state}")
        if blocked:
            print(UDEV_HINT)
        return 0
    cfg = load(MasterConfig, args.config)
    if args.device is not None:
        cfg = dataclasses.replace(
            cfg, spacemouse=dataclasses.replace(cfg.spacemouse, device=args.device)
        )
    device_open = input_opener(args.input, cfg)
    with stop_on_signals() as stop:
        deadline = time.monotonic() + args.seconds if args.seconds else float("inf")
        if args.action == "record":
            return _record(device_open, args.file, stop, deadline, prog)
        return _echo(device_open, cfg, stop, deadline)


def _record(
    device_open: Callable[[], HidDevice],
    path: str,
    stop: threading.Event,
    deadline: float,
    prog: str,
) -> int:
    try:
        out = open(path, "x", encoding="utf-8")  # noqa: SIM115 - closed below
    except FileExistsError:
        return error(prog, f"{path}: exists already (never overwritten)", 2)
    except OSError as e:
        return error(prog, f"{path}: {e.strerror}", 2)
    try:
        dev = device_open()
    except (DeviceError, OSError) as e:
        out.close()
        Path(path).unlink(missing_ok=True)
        return error(prog, e, 1)
    n = 0
    t0 = time.monotonic()
    with out:
        try:
            while not stop.is_set() and time.monotonic() < deadline:
                data = dev.read(64, 50)
                if data:
                    out.write(
                        json.dumps(
                            {"t": round(time.monotonic() - t0, 6), "data": bytes(data).hex()}
                        )
                        + "\n"
                    )
                    n += 1
        except OSError as e:
            print(f"{prog}: the device went away: {e}", file=sys.stderr)
        finally:
            dev.close()
    print(f"recorded {n} reports to {path}")
    return 0


def _echo(
    device_open: Callable[[], HidDevice], cfg: MasterConfig, stop: threading.Event, deadline: float
) -> int:
    s = cfg.spacemouse
    source = SpaceMouseInput(
        device_open,
        staleness_s=s.staleness_ms / 1000.0,
        reconnect_s=s.reconnect_s,
        logical_max_override=s.logical_max,
    )
    tty = sys.stdout.isatty()
    last = 0.0
    try:
        while not stop.is_set() and time.monotonic() < deadline:
            source.read(0.02)
            now = time.monotonic()
            if now - last < 0.05:
                continue
            last = now
            axes = " ".join(f"{a} {v:+.3f}" for a, v in zip(AXES, source.axes(now), strict=True))
            bits = [b for b in range(32) if source.buttons >> b & 1]
            state = source.problem or "ok"
            line = f"{axes}  buttons {bits or '-'}  [{state}]"
            print(("\r\x1b[2K" + line) if tty else line, end="" if tty else "\n", flush=True)
    finally:
        source.close()
        if tty:
            print()
    return 0
