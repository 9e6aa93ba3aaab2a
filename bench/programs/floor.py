"""Bare zenoh-python between two processes, put -> callback: the floor under flexbridge.

``floor.py sub ENDPOINT SECONDS``: listens, prints ``ready``, and after SECONDS prints the
JSON list of each sample's latency (s). ``floor.py pub ENDPOINT SECONDS SIZE PERIOD``:
connects and puts SIZE-byte payloads stamped with their send time every PERIOD seconds
(express, real-time priority, as the master sends).
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import zenoh

from bench.programs.loopback import config


def main(argv: list[str]) -> None:
    mode, endpoint, seconds = argv[0], argv[1], float(argv[2])
    conf = config(endpoint, listen=mode == "sub")
    if mode == "sub":
        got: list[float] = []

        def on(sample: Any) -> None:
            got.append(time.monotonic() - float(bytes(sample.payload.to_bytes())[:20]))

        with zenoh.open(conf) as s:
            s.declare_subscriber("floor/x", on)
            print("ready", flush=True)
            time.sleep(seconds)
        print(json.dumps(got), flush=True)
        return
    size, period = int(argv[3]), float(argv[4])
    with zenoh.open(conf) as s:
        pub = s.declare_publisher("floor/x", express=True, priority=zenoh.Priority.REAL_TIME)
        time.sleep(1.0)
        deadline = time.monotonic() + seconds - 2.0
        while time.monotonic() < deadline:
            pub.put(f"{time.monotonic():<20.9f}".encode() + b" " * (size - 20))
            time.sleep(period)


if __name__ == "__main__":
    main(sys.argv[1:])
