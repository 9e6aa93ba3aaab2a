"""An observer of one instrument: counts every key, and the gaps in operating_state's seq.

``observer.py MODE ENDPOINT``: a Zenoh session in MODE connected to ENDPOINT subscribes to
``flexbridge/lap1/**``, prints ``ready``, and on SIGTERM prints one JSON line: the count
per key, the operating_state seq gaps, the window of measured_js stamps and how many
distinct ones it heard.
"""

from __future__ import annotations

import itertools
import json
import signal
import sys
import threading
from typing import Any

import msgpack
import zenoh

from bench.programs.loopback import config


def main(mode: str, endpoint: str) -> None:
    conf = config(endpoint, listen=False, mode=mode)
    counts: dict[str, int] = {}
    seqs: list[int] = []
    stamps: list[float] = []
    lock, done = threading.Lock(), threading.Event()

    def on(sample: Any) -> None:
        key = str(sample.key_expr)
        with lock:
            counts[key] = counts.get(key, 0) + 1
        if key.endswith("/operating_state"):
            seqs.append(msgpack.unpackb(sample.payload.to_bytes())["seq"])
        elif key.endswith("/measured_js"):
            stamps.append(msgpack.unpackb(sample.payload.to_bytes())["stamp_mono"])

    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with zenoh.open(conf) as s:
        s.declare_subscriber("flexbridge/lap1/**", on)
        print("ready", flush=True)
        done.wait()
    gaps = sum(b - a - 1 for a, b in itertools.pairwise(seqs) if b > a + 1)
    window = [min(stamps), max(stamps)] if stamps else [0, 0]
    result = {"counts": counts, "gaps": gaps, "window": window, "measured": len(set(stamps))}
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
