"""A minimal test master, run as its own process by the cross-process tests.

It holds a liveliness token, streams servo_jv at 100 Hz (zeros first), enables the
slave, prints ``ENABLED`` (or ``REFUSED <reason>``) and then streams ``--velocity``
until it is killed. It is not the product's master (that reads a SpaceMouse); it is the
smallest honest one: real session, real token, real payloads.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable

from flexbridge.common.client import NoReplyError, PingAnswerer, request_state
from flexbridge.common.config import ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.messages import ServoJv
from flexbridge.common.realtime import make_realtime
from flexbridge.common.security import SecuritySettings, profile_for
from flexbridge.common.session import command_qos, open_session
from flexbridge.common.states import Command


def stream_forever(
    send: Callable[[tuple[float, ...]], None], velocity: tuple[float, ...], reverse_s: float = 0.0
) -> None:
    """Send ``velocity`` at 100 Hz until the process ends (its sign flipped every ``reverse_s``)."""
    start = time.monotonic()
    while True:
        flip = reverse_s > 0 and int((time.monotonic() - start) / reverse_s) % 2 == 1
        send(tuple(-v for v in velocity) if flip else velocity)
        time.sleep(0.01)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True, action="append")
    parser.add_argument("--id", default="m1")
    parser.add_argument("--instrument", default="lap1")
    parser.add_argument("--velocity", type=float, nargs=4, default=[0.0, 0.0, 0.001, 0.0])
    parser.add_argument("--realtime-priority", type=int, default=0)
    parser.add_argument("--reverse-every", type=float, default=0.0, help="flip the sign (s)")
    parser.add_argument(
        "--commands", action="store_true", help="then read 'enable' lines from stdin"
    )
    parser.add_argument("--certs", help="mutual TLS with the certificates in this folder")
    parser.add_argument("--identity", help="the certificate to present (default master.<id>)")
    args = parser.parse_args()
    make_realtime(args.realtime_priority)
    keys = Keys(args.instrument)
    settings = ZenohSettings(connect=tuple(args.connect), lease_ms=1000)
    security = SecuritySettings(
        enabled=bool(args.certs), certs_dir=args.certs or "", identity=args.identity or ""
    )
    profile = profile_for(security, "master", args.id)
    with open_session(settings, "master", profile) as session:
        token = session.liveliness().declare_token(keys.alive_master(args.id))
        PingAnswerer(session, keys, args.id)  # for the process's life, as a master must
        pub = session.declare_publisher(keys.servo_jv(args.id), **command_qos())
        seq = 0

        def send(velocity: tuple[float, ...]) -> None:
            nonlocal seq
            seq += 1
            msg = ServoJv(
                seq=seq, stamp_mono=time.time(), master=args.id, velocity=velocity, deadman=True
            )
            pub.put(msg.encode())

        zero = (0.0, 0.0, 0.0, 0.0)
        # stream zeros, then enable; until the slave has seen the token and the stream
        # (a cold start can take a while to connect) it refuses, so ask again for 10 s
        deadline = time.monotonic() + 10.0
        while True:
            for _ in range(30):
                send(zero)
                time.sleep(0.01)
            reply = request_state(session, keys, Command.ENABLE, args.id)
            if reply.accepted or time.monotonic() > deadline:
                break
        print("ENABLED" if reply.accepted else f"REFUSED {reply.reason}", flush=True)
        velocity = tuple(args.velocity)
        if args.commands:
            threading.Thread(
                target=stream_forever, args=(send, velocity, args.reverse_every), daemon=True
            ).start()
            for line in sys.stdin:  # each 'enable' asks until accepted (up to 10 s)
                if line.strip() != "enable":
                    continue
                deadline = time.monotonic() + 10.0
                while True:
                    try:
                        reply = request_state(session, keys, Command.ENABLE, args.id, timeout_s=0.5)
                        if reply.accepted or time.monotonic() > deadline:
                            break
                    except NoReplyError:
                        if time.monotonic() > deadline:
                            break
                    time.sleep(0.05)
                print(f"ENABLED {seq}" if reply.accepted else f"REFUSED {reply.reason}", flush=True)
            token.undeclare()  # type: ignore[no-untyped-call]
            return
        try:
            stream_forever(send, velocity, args.reverse_every)
        finally:
            token.undeclare()  # type: ignore[no-untyped-call]


if __name__ == "__main__":
    main()
