"""``flexbridge replay``: a recording's state topics, republished with their timing.

Only what the slave publishes (``operating_state``, ``measured_js``, ``jaw/measured_js``,
``setpoint_js``, ``diagnostics``) goes out again, on the recorded key expressions, for
monitors and Foxglove; commands (``servo_jv``) never do, and neither do liveliness
tokens, so a replay can never move an instrument. ``--speed 2`` plays twice as fast;
``--instrument`` renames the instrument so a replay does not mix with a live one.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

from flexbridge.common.args import (
    add_security_arguments,
    add_zenoh_arguments,
    console_profile,
    error,
    positive_float,
    settings_from_args,
)
from flexbridge.common.config import ZenohSettings
from flexbridge.common.errors import ProtocolError
from flexbridge.common.keys import DEFAULT_PREFIX, Keys
from flexbridge.common.session import open_session, payload_encoding, state_qos
from flexbridge.common.signals import stop_on_signals
from flexbridge.console.record import RecordError, check_recording, read_messages
from flexbridge.console.topics import STATE_TOPICS, from_json, parse_channel


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge replay``."""
    parser = argparse.ArgumentParser(
        prog=prog, description="Republish a recording's state topics (never commands)."
    )
    parser.add_argument("recording", help="a .mcap file from flexbridge record")
    parser.add_argument(
        "--speed", type=positive_float(100.0), default=1.0, help="playback speed (default 1)"
    )
    parser.add_argument("--instrument", help="publish under this instrument id instead")
    add_zenoh_arguments(parser)
    add_security_arguments(parser)
    return parser


def _live_slaves(session: Any, recording: str, rename: str | None) -> list[str]:
    """The instruments this replay would publish under that a live slave holds."""
    prefixes: dict[str, str] = {}  # recorded instrument -> its key prefix, in one pass
    for rec in read_messages(recording):
        where = parse_channel(rec.topic)
        if where is not None:
            prefixes.setdefault(where[0], rec.topic[: -len(where[1]) - len(where[0]) - 2])
    targets = {(rename, p) for p in prefixes.values()} if rename else set(prefixes.items())
    live = []
    for instrument, prefix in sorted(targets):
        keys = Keys(instrument=instrument, prefix=prefix or DEFAULT_PREFIX)
        if any(r.ok is not None for r in session.liveliness().get(keys.alive_slaves, timeout=0.5)):
            live.append(instrument)
    return sorted(set(live))


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge replay") -> int:  # noqa: PLR0912, PLR0915 - one check per argument
    """Entry point of ``flexbridge replay``."""
    args = build_parser(prog).parse_args(argv)
    if not 0.01 <= args.speed <= 100:
        return error(prog, f"--speed {args.speed}: must be between 0.01 and 100", 2)
    try:
        check_recording(args.recording)
    except RecordError as e:
        return error(prog, e, 2)
    if args.instrument is not None:
        try:
            Keys(instrument=args.instrument)
        except ValueError as e:
            return error(prog, f"--instrument: {e}", 2)
    settings = settings_from_args(args, ZenohSettings())
    profile = console_profile(args)
    sent = skipped = 0
    with stop_on_signals() as stop, open_session(settings, "replay", profile) as session:
        live = _live_slaves(session, args.recording, args.instrument)
        if live:
            print(
                f"{prog}: error: a live slave holds instrument {live[0]}: a replay under "
                "its id would show monitors a false state; pass --instrument NEW_ID",
                file=sys.stderr,
            )
            return 2
        publishers: dict[str, object] = {}
        next_progress = time.monotonic() + 10.0
        start = time.monotonic()
        t0: int | None = None
        for rec in read_messages(args.recording):
            if stop.is_set():
                break
            where = parse_channel(rec.topic)
            if where is None or where[1] not in STATE_TOPICS:  # never a command
                skipped += 1
                continue
            instrument, topic = where
            key = rec.topic
            if args.instrument:
                key = key[: -len(topic) - len(instrument) - 1] + f"{args.instrument}/{topic}"
            try:
                payload = from_json(STATE_TOPICS[topic], rec.data).encode()
            except ProtocolError:
                skipped += 1
                continue
            t0 = rec.log_time_ns if t0 is None else t0
            due = start + (rec.log_time_ns - t0) / 1e9 / args.speed
            delay = due - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
            pub = publishers.get(key)
            if pub is None:
                pub = publishers[key] = session.declare_publisher(
                    key, encoding=payload_encoding(STATE_TOPICS[topic]), **state_qos()
                )
            pub.put(payload)  # type: ignore[attr-defined]
            sent += 1
            if time.monotonic() >= next_progress:
                next_progress += 10.0
                print(f"replay: {sent} state messages so far", file=sys.stderr, flush=True)
    print(f"replayed {sent} state messages ({skipped} commands and others left out)")
    if not sent:
        print(
            f"{prog}: error: {args.recording}: no state message to replay (empty or torn "
            "recording, or one without the slave's topics)",
            file=sys.stderr,
        )
        return 1
    return 0
