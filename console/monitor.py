"""``flexbridge monitor``: a live terminal view of one instrument or of every one.

It refreshes at ``--rate`` (4 Hz) however fast state arrives, never publishes, and any
number can run at once on different machines. ``--json`` prints one JSON object per
state message instead: ``{"instrument", "topic", "t", "msg"}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any, TextIO

from flexbridge.common.args import (
    add_console_arguments,
    add_instrument_arguments,
    console_network,
    error,
    positive_float,
    positive_int,
    seconds,
)
from flexbridge.common.client import NoReplyError, request_info
from flexbridge.common.errors import ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.link import link_words
from flexbridge.common.messages import (
    Diagnostics,
    Info,
    JawScissor,
    MeasuredJs,
    OperatingState,
    SetpointJs,
)
from flexbridge.common.session import effective_endpoints, open_session, unreached
from flexbridge.common.signals import stop_on_signals
from flexbridge.common.states import JOINT_NAMES
from flexbridge.console.topics import STATE_TOPICS, as_json
from flexbridge.console.watch import LIVE_BACKLOG, InstrumentView, Watch, presence_name

LOST_AFTER_S = 2.0
"""No operating_state for this long (it comes at 10 Hz) and the slave counts as lost."""


def _fmt(values: tuple[float, ...], scale: tuple[float, ...]) -> str:
    if not values:
        return "-"
    return "  ".join(f"{v * s:+8.2f}" for v, s in zip(values, scale, strict=True))


DEG = 180 / math.pi
SCALES = (DEG, DEG, 1000.0, DEG)  # q1, q2 deg; q3 mm; q4 deg


def limits_text(info: Info) -> str:
    """The joint limits an ``info`` reply describes, as one line."""
    lim = info.config.get("limits", {})
    slider = info.model.get("slider_limits_m", [0.0, 0.0])
    return (
        f"q1 0..{lim.get('bend_max_deg', 90):g} deg, "
        f"q2 {lim.get('head_min_deg', 0):g}..{lim.get('head_max_deg', 0):g} deg, "
        f"q3 {slider[0] * 1000:.2f}..{slider[1] * 1000:.2f} mm, "
        f"q4 {lim.get('rod_min_deg', 0):g}..{lim.get('rod_max_deg', 0):g} deg"
    )


def _fetch_limits(session: Any, prefix: str, instrument: str, view: InstrumentView) -> None:
    try:
        view.limits = limits_text(request_info(session, Keys(instrument, prefix), timeout_s=2.0))
    except (NoReplyError, ProtocolError, ValueError, AttributeError, TypeError):
        return  # asked again later
    except Exception:  # the session closed under it, the monitor is leaving: nothing to show
        return


def render(instrument: str, v: InstrumentView, now: float) -> str:
    """The text view of one instrument."""
    lines = [f"== {instrument} =="]
    state = v.latest.get("operating_state")
    age = now - v.received_at.get("operating_state", -1e9)
    if not isinstance(state, OperatingState):
        lines.append("waiting for the slave (no operating_state yet)")
        return "\n".join(lines)
    if age > LOST_AFTER_S or v.slave_alive is False:
        lines.append(f"SLAVE LOST: last state {age:.1f} s ago ({state.fsm_state})")
    fault = f"  FAULT {state.fault}: {state.fault_detail}" if state.fault else ""
    lines.append(
        f"state {state.fsm_state} (CRTK {state.state}{', busy' if state.is_busy else ''})"
        f"  owner {state.owner or '-'}  masters {v.masters_seen() or '-'}{fault}"
    )
    measured = v.latest.get("measured_js")
    if isinstance(measured, MeasuredJs):
        lines.append("joints       " + "  ".join(f"{n:>8}" for n in JOINT_NAMES) + "   (deg, mm)")
        lines.append("position     " + _fmt(measured.position, SCALES))
        lines.append("velocity     " + _fmt(measured.velocity, SCALES) + "   (/s)")
        lines.append(f"limits       {v.limits or '(asking the slave)'}")
    setpoint = v.latest.get("setpoint_js")
    if isinstance(setpoint, SetpointJs):
        limits = " ".join(n for n, lim in zip(JOINT_NAMES, setpoint.limited, strict=True) if lim)
        lines.append(
            "applied      " + _fmt(setpoint.velocity, SCALES) + f"   limited: {limits or '-'}"
        )
    jaw = v.latest.get("jaw/scissor")
    if isinstance(jaw, JawScissor):
        force = "-" if jaw.grasp_force is None else f"{jaw.grasp_force:.2f} N"
        lines.append(
            f"jaw          angle {jaw.theta_total * DEG:6.1f} deg"
            f"  opening {jaw.width * 1000:5.2f} mm  dL {jaw.delta_l * 1000:5.2f} mm"
            f"  grasp force {force}"
        )
    echo = v.echo_ms()
    echo_text = f"{echo[0]:.1f} / {echo[1]:.1f} ms (p50/p99)" if echo else "-"
    lines.append(f"commands     {v.command_rate(now):5.0f} /s   command->echo {echo_text}")
    for observer in sorted(v.links, key=lambda o: (o != "slave", o)):
        q = v.links[observer]
        seen = now - v.links_at.get(observer, now)
        stale = f"  (last {seen:.0f} s ago)" if seen > LOST_AFTER_S else ""
        lines.append(f"link {observer:<8}{link_words(q)}{stale}")
    diag = v.latest.get("diagnostics")
    if isinstance(diag, Diagnostics):
        c = diag.counters
        rejected = sum(n for k, n in c.items() if k.startswith("rejected_"))
        lines.append(
            f"loop         {diag.loop_rate_hz:g} Hz, period mean {diag.loop_period_mean_ms:.2f} ms"
            f" max {diag.loop_period_max_ms:.2f} ms, overruns {diag.loop_overruns}"
        )
        lines.append(
            f"counters     rejected {rejected}  watchdog {c.get('watchdog_timeouts', 0)}"
            f"  i2c errors {c.get('i2c_errors', 0)}  faults {c.get('faults', 0)}"
            f"  (monitor dropped {v.rejected})"
        )
        boards = "  ".join(
            f"0x{b.address:02X} {'-' if b.vin is None else f'{b.vin:.1f} V'} 0x{b.status_flags:04X}"
            for b in diag.boards
        )
        lines.append(f"boards       {boards or '-'}")
    return "\n".join(lines)


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge monitor``."""
    parser = argparse.ArgumentParser(
        prog=prog, description="Watch one instrument, or every one, live. Never publishes."
    )
    add_instrument_arguments(parser, every=True)
    parser.add_argument("--json", action="store_true", help="one JSON object per state message")
    parser.add_argument(
        "--rate",
        type=positive_float(30.0),
        default=4.0,
        help="screen refreshes per second (default 4)",
    )
    parser.add_argument("--seconds", type=seconds, help="stop after this long")
    parser.add_argument(
        "--count", type=positive_int(), help="--json: stop after this many messages"
    )
    add_console_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge monitor") -> int:  # noqa: PLR0915 - a CLI, read top to bottom
    """Entry point of ``flexbridge monitor``."""
    args = build_parser(prog).parse_args(argv)
    if not 0.2 <= args.rate <= 30:
        return error(prog, f"--rate {args.rate}: must be between 0.2 and 30", 2)
    settings, profile = console_network(args)
    instrument = None if args.all else args.instrument
    out: TextIO = sys.stdout
    printed = [0]
    done = threading.Event()
    lock = threading.Lock()

    def on_message(inst: str, topic: str, t: float, msg: Any) -> None:
        if not args.json or topic not in STATE_TOPICS:
            return
        line = json.dumps(
            {"instrument": inst, "topic": topic, "t": round(t, 6), "msg": as_json(msg)}
        )
        with lock:
            if done.is_set():
                return
            out.write(line + "\n")
            out.flush()
            printed[0] += 1
            if args.count is not None and printed[0] >= args.count:
                done.set()

    deadline = time.monotonic() + args.seconds if args.seconds else math.inf
    unheard = _Unheard(effective_endpoints(settings, "console", profile)[1])
    with stop_on_signals() as stop, open_session(settings, "console", profile) as session:
        watch = Watch(
            session,
            args.prefix,
            instrument,
            on_message,
            presence=presence_name("monitor", profile.identity),
            backlog=LIVE_BACKLOG,
        )
        said = ""
        fetchers: list[threading.Thread] = []
        tty = out.isatty() and not args.json
        try:
            while not stop.is_set() and not done.is_set() and time.monotonic() < deadline:
                stop.wait(1.0 / args.rate)
                now = time.monotonic()
                with watch.lock:
                    views = dict(watch.views)
                    for name, view in views.items():
                        if view.limits is None and now - view.limits_asked_at > 5.0:
                            view.limits_asked_at = now
                            fetch = threading.Thread(
                                target=_fetch_limits,
                                args=(session, args.prefix, name, view),
                                daemon=True,
                            )
                            fetch.start()
                            fetchers.append(fetch)
                    texts = [render(i, v, now) for i, v in sorted(views.items())]
                why = unheard.check(session, now, views)
                if args.json:
                    status = _status(views, now, instrument) + (f": {why}" if why else "")
                    if status != said:
                        print(status, file=sys.stderr, flush=True)
                        said = status
                    continue
                screen = "\n\n".join(texts) or (
                    "waiting for the slave" + (f" of {instrument}" if instrument else "s")
                )
                if why:
                    screen += f"\n{why}"
                if tty:
                    out.write("\x1b[H\x1b[2J" + screen + "\n")
                else:
                    out.write(screen + "\n\n")
                out.flush()
        finally:
            watch.close()
            for fetch in fetchers:  # before the session closes under them
                fetch.join(timeout=3.0)
        if args.seconds and not unheard.heard and not stop.is_set():
            why = unheard.check(session, math.inf, {}) or "no operating_state arrived"
            return error(prog, f"heard no slave in {args.seconds:g} s: {why}", 1)
    return 0


class _Unheard:
    """Why no slave is heard, once it has been quiet a while (rated: it probes the network)."""

    AFTER_S = 3.0
    EVERY_S = 2.0

    def __init__(self, connect: Sequence[str]) -> None:
        self.connect = connect
        self.heard = False
        self.start = time.monotonic()
        self._next = self.start + self.AFTER_S
        self._why = ""

    def check(self, session: Any, now: float, views: dict[str, InstrumentView]) -> str:
        """The reason while nothing has been heard (empty once a slave is)."""
        if any("operating_state" in v.latest for v in views.values()):
            self.heard = True
        if self.heard:
            return ""
        if now >= self._next:
            self._next = time.monotonic() + self.EVERY_S
            self._why = unreached(session, self.connect) or ""
        return self._why


def _status(views: dict[str, InstrumentView], now: float, instrument: str | None) -> str:
    if not views or all("operating_state" not in v.latest for v in views.values()):
        return "monitor: waiting for the slave" + (f" of {instrument}" if instrument else "s")
    lost = [
        i
        for i, v in views.items()
        if "operating_state" in v.received_at
        and (now - v.received_at["operating_state"] > LOST_AFTER_S or v.slave_alive is False)
    ]
    if lost:
        return f"monitor: lost the slave of {', '.join(sorted(lost))}"
    return "monitor: watching " + ", ".join(sorted(views))
