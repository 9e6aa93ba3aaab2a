"""The master: HID report to published command, and CPU per report.

A device stands in for the hidraw node: a pipe written by a feeder thread with real
SpaceMouse reports (split format, one every 8 ms, as a SpaceNavigator sends them) and
read with ``select`` and ``read`` exactly as hidapi's hidraw backend does. Each report's
write time is kept. The master runs its loop on it with a real Zenoh publisher on
loopback; the latency is from the report's write to the return of the ``put`` that
carried it. The baseline is a bare loop on the same device that reads each report and
sends it through a UDP socket on loopback (the least any master must do), measured in the
same run. CPU per report is the loop thread's ``time.thread_time`` over the reports.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time
from collections import deque
from typing import Any

from bench._timing import pct, table
from flexbridge.common.config import ZenohSettings
from flexbridge.master.config import MasterConfig
from flexbridge.master.input import SpaceMouseInput
from flexbridge.master.node import Master
from flexbridge.master.spacemouse import Format, encode_motion

REPORTS = 400
PERIOD_S = 0.008


class PipeDevice:
    """A HID node stand-in: reports written to a pipe, read with select + read."""

    def __init__(self) -> None:
        self.r, self.w = os.pipe()
        self.written: deque[float] = deque()

    def feed(self, n: int, stop: threading.Event) -> None:
        """Write ``n`` reports, alternating translation and rotation, every 8 ms."""
        frames = encode_motion((0.2, 0.0, -0.5, 0.0, 0.3, 0.0), Format.SPLIT)
        t = time.monotonic()
        for i in range(n):
            if stop.is_set():
                return
            t += PERIOD_S
            delay = t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.written.append(time.monotonic())
            os.write(self.w, frames[i % 2])

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        """One 7-byte report, waiting up to ``timeout_ms``."""
        ready, _, _ = select.select([self.r], [], [], timeout_ms / 1000.0)
        if not ready:
            return []
        return list(os.read(self.r, 7))

    def close(self) -> None:
        """Keep the pipe: the bench closes it."""


class TimedPublisher:
    """A Zenoh publisher that records when each put returned."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.times: list[float] = []

    def put(self, payload: bytes) -> None:
        self.inner.put(payload)
        self.times.append(time.monotonic())

    def undeclare(self) -> None:
        self.inner.undeclare()


def baseline(n: int) -> tuple[list[float], float]:
    """Bare read -> UDP send: latencies and CPU per report."""
    dev = PipeDevice()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stop = threading.Event()
    feeder = threading.Thread(target=dev.feed, args=(n, stop))
    sent: list[float] = []
    cpu0 = time.thread_time()
    feeder.start()
    while len(sent) < n:
        data = dev.read(64, 200)
        if not data:
            break
        out.sendto(bytes(data), sink.getsockname())
        sent.append(time.monotonic())
    cpu = time.thread_time() - cpu0
    stop.set()
    feeder.join()
    for s in (sink, out):
        s.close()
    os.close(dev.r)
    os.close(dev.w)
    return [s - w for s, w in zip(sent, dev.written, strict=False)], cpu / max(1, len(sent))


def master(n: int) -> tuple[list[float], float, int]:
    """The master's loop on the same device: latencies, CPU per report, commands sent."""
    from flexbridge.common.session import open_session
    from flexbridge.demos.children import free_port

    dev = PipeDevice()
    source = SpaceMouseInput(lambda: dev, logical_max_override=350)
    m = Master(MasterConfig(), source)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stop, done = threading.Event(), threading.Event()
    cpu: list[float] = []
    with (
        open_session(ZenohSettings(listen=(endpoint,), lease_ms=1000)) as session,
        m.attached(session),
    ):
        timed = TimedPublisher(m._publisher)
        m._publisher = timed

        def loop() -> None:
            t0 = time.thread_time()
            m.run(done)
            cpu.append(time.thread_time() - t0)

        runner = threading.Thread(target=loop)
        runner.start()
        feeder = threading.Thread(target=dev.feed, args=(n, stop))
        time.sleep(0.1)
        before = len(timed.times)
        t_start = time.monotonic()
        feeder.start()
        feeder.join()
        time.sleep(0.05)
        done.set()
        runner.join()
    puts = [t for t in timed.times[before:] if t >= t_start]
    # each report is carried by the first put after its write
    latencies = []
    j = 0
    for w in dev.written:
        while j < len(puts) and puts[j] < w:
            j += 1
        if j < len(puts):
            latencies.append(puts[j] - w)
    os.close(dev.r)
    os.close(dev.w)
    return latencies, (cpu[0] if cpu else 0.0) / max(1, n), len(puts)


def run() -> str:
    """The table, as markdown."""
    base, base_cpu = baseline(REPORTS)
    lat, cpu, commands = master(REPORTS)
    rows = [
        [
            "bare read -> UDP send (baseline)",
            str(len(base)),
            f"{pct(base, 0.5) * 1e3:.3f}",
            f"{pct(base, 0.99) * 1e3:.3f}",
            f"{base_cpu * 1e6:.0f}",
            "1.0x",
        ],
        [
            "master: read -> filter -> map -> servo_jv put",
            str(len(lat)),
            f"{pct(lat, 0.5) * 1e3:.3f}",
            f"{pct(lat, 0.99) * 1e3:.3f}",
            f"{cpu * 1e6:.0f}",
            f"{cpu / base_cpu:.1f}x" if base_cpu else "-",
        ],
    ]
    out = [
        "### Master: HID report to published command (8 ms reports, Zenoh on loopback)",
        "",
        table(
            ["loop", "reports", "p50 [ms]", "p99 [ms]", "CPU/report [us]", "CPU vs baseline"], rows
        ),
        "",
        f"The master sent {commands} commands for {REPORTS} reports (one per report batch, "
        "plus the 100 Hz floor when reports pause).",
    ]
    return "\n".join(out)


if __name__ == "__main__":
    print(run())
