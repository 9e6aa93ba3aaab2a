"""The least a Python slave must do, in the slave's own structure, put -> frame.

Zenoh's callback decodes the msgpack command and hands it to a loop thread, which wakes
and writes one frame through the simulated bench (its stepping thread running, as in the
slave). With ``inline`` the callback writes the frame itself (no hand-off). No
validation, no state machine, no controller, no telemetry: what remains of flexbridge's
figure above this is flexbridge's own work.

``pipeline.py handoff|inline ENDPOINT SECONDS``: listens, prints ``ready``, and after
SECONDS prints the JSON list of each command's stamp -> frame written (s).
``pipeline.py pub ENDPOINT SECONDS PERIOD``: connects and puts a servo_jv-like command
every PERIOD seconds.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from typing import Any

import msgpack
import zenoh
from smbus2 import i2c_msg

from bench.programs.loopback import config
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.sim.bench import SimBench


def publish(conf: zenoh.Config, seconds: float, period: float) -> None:
    with zenoh.open(conf) as s:
        pub = s.declare_publisher("pipe/x", express=True, priority=zenoh.Priority.REAL_TIME)
        time.sleep(1.0)
        deadline, seq = time.monotonic() + seconds - 2.0, 0
        while time.monotonic() < deadline:
            seq += 1
            command = {
                "v": 2,
                "seq": seq,
                "stamp_mono": time.monotonic(),
                "master": "m1",
                "velocity": [0.1, -0.2, 0.3, -0.4],
                "deadman": True,
            }
            pub.put(msgpack.packb(command))
            time.sleep(period)


def serve(conf: zenoh.Config, mode: str, seconds: float) -> list[float]:
    bench = SimBench(SlaveConfig())
    bench.start()
    frame = p.set_all_speeds([100, -100], crc=True)
    got: list[float] = []
    slot: list[float] = []
    lock, wake = threading.Lock(), threading.Event()

    def write(stamp: float) -> None:
        bench.i2c_rdwr(i2c_msg.write(0x12, frame))
        got.append(time.monotonic() - stamp)

    def on(sample: Any) -> None:
        cmd = msgpack.unpackb(sample.payload.to_bytes())
        if mode == "inline":
            write(cmd["stamp_mono"])
            return
        with lock:
            slot.append(cmd["stamp_mono"])
        wake.set()

    def loop(stop: threading.Event) -> None:
        next_tick = time.monotonic()
        while not stop.is_set():
            if wake.wait(max(0.0, next_tick - time.monotonic())):
                wake.clear()
                with lock:
                    pending = slot[-1] if slot else None
                    slot.clear()
                if pending is not None:
                    write(pending)
            else:
                next_tick += 1 / 200

    stop = threading.Event()
    with zenoh.open(conf) as s:
        s.declare_subscriber("pipe/x", on)
        threading.Thread(target=loop, args=(stop,), daemon=True).start()
        print("ready", flush=True)
        time.sleep(seconds)
        stop.set()
    return got


def main(argv: list[str]) -> None:
    mode, endpoint, seconds = argv[0], argv[1], float(argv[2])
    conf = config(endpoint, listen=mode != "pub")
    if mode == "pub":
        publish(conf, seconds, float(argv[3]))
        return
    print(json.dumps(serve(conf, mode, seconds)), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
