"""What the 3D model costs a recording, against the same recording without it, in the same run.

The slave's telemetry (setpoint_js, measured_js, jaw/measured_js, jaw/scissor at 100 Hz,
operating_state at 10 Hz) with measured_js's stamps advancing 10 ms a cycle, so the model
emits its transforms at its default rate (30 Hz) (and the scene and URDF once a second):

* the recorder, JSON profile, ``--no-3d``: the baseline;
* the recorder, JSON profile, with the model (the default);
* the model alone: building one FrameTransforms (every link's pose, as JSON).

Three interleaved rounds; each figure is the median with the rounds' range. Times are
the process's CPU time (the recorder's flushing thread included), which a busy machine's
preemption does not inflate. The file's growth is per second of telemetry, after zstd,
as written.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

from bench._timing import spread, table, verdict
from flexbridge.bridges.model3d import DEFAULT_RATE_HZ, TRANSFORMS, Model3d
from flexbridge.bridges.recording import recorder
from flexbridge.common.messages import JawMeasuredJs, MeasuredJs, Message

SECONDS = 30.0
"""Telemetry recorded per configuration and round (3,000 cycles)."""
ROUNDS = 3
BUDGET_US = 25.0
"""The model's median share per telemetry message may be at most this (1% of a core at
the telemetry's 410 messages a second)."""


def _cycles(seconds: float) -> list[list[tuple[str, Message]]]:
    from flexbridge.console.topics import STATE_TOPICS
    from tests.messages import EXAMPLES

    out = []
    for i in range(round(seconds * 100)):
        t = 100.0 + i * 0.01
        cycle: list[tuple[str, Message]] = []
        for topic in ("setpoint_js", "measured_js", "jaw/measured_js", "jaw/scissor"):
            msg: Any = EXAMPLES[STATE_TOPICS[topic]]
            if isinstance(msg, MeasuredJs | JawMeasuredJs):
                msg = dataclasses.replace(msg, stamp_mono=t, stamp_epoch=1.7e9 + t)
            cycle.append((topic, msg))
        if i % 10 == 0:
            cycle.append(("operating_state", EXAMPLES[STATE_TOPICS["operating_state"]]))
        out.append(cycle)
    return out


def _record(
    path: Path, cycles: list[list[tuple[str, Message]]], rate: float | None
) -> tuple[float, float]:
    """(seconds per telemetry message, bytes of file per second of telemetry)."""
    rec = recorder(path, model_rate_hz=rate)
    n = 0
    t0 = time.process_time()
    for cycle in cycles:
        for topic, msg in cycle:
            rec.message("flexbridge", "lap1", topic, msg)
            n += 1
    took = time.process_time() - t0
    rec.finish()
    return took / n, path.stat().st_size / SECONDS


def _model_alone(cycles: list[list[tuple[str, Message]]]) -> float:
    """Seconds per FrameTransforms built."""
    model = Model3d("lap1", rate_hz=1e3)  # every measured_js makes one
    built = 0
    t0 = time.process_time()
    for cycle in cycles:
        for _, msg in cycle:
            built += sum(1 for t, _, _ in model.see(msg) if t == TRANSFORMS)
    return (time.process_time() - t0) / max(1, built)


def run() -> str:
    """The table, with its heading."""
    cycles = _cycles(SECONDS)
    per_msg: dict[str, list[float]] = {"off": [], "on": []}
    size: dict[str, list[float]] = {"off": [], "on": []}
    alone: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(ROUNDS):
            for kind, rate in (("off", None), ("on", DEFAULT_RATE_HZ)):
                t, b = _record(Path(tmp) / f"{kind}-{r}.mcap", cycles, rate)
                per_msg[kind].append(t)
                size[kind].append(b)
            alone.append(_model_alone(cycles))
    extra = [on - off for on, off in zip(per_msg["on"], per_msg["off"], strict=True)]
    growth = [on - off for on, off in zip(size["on"], size["off"], strict=True)]
    ratio = [on / off for on, off in zip(per_msg["on"], per_msg["off"], strict=True)]
    median = sorted(extra)[len(extra) // 2] * 1e6
    verdict(
        f"the 3D model adds at most {BUDGET_US:g} us per telemetry message to a recording",
        median <= BUDGET_US,
        f"{spread(extra, '.1f', 1e6)} us",
    )
    rows = [
        ["recorder, JSON, --no-3d (baseline)", spread(per_msg["off"], ".1f", 1e6), "1.00x",
         spread(size["off"], ".1f", 1e-3), spread(size["off"], ".0f", 3600e-6)],
        ["recorder, JSON, with the 3D model", spread(per_msg["on"], ".1f", 1e6),
         spread(ratio, ".2f") + "x",
         spread(size["on"], ".1f", 1e-3), spread(size["on"], ".0f", 3600e-6)],
        ["the model's share", spread(extra, ".1f", 1e6), "-", spread(growth, ".1f", 1e-3),
         spread(growth, ".0f", 3600e-6)],
    ]  # fmt: skip
    return "\n".join(
        [
            "### The 3D model in a recording, against the same recording without it",
            "",
            table(
                ["configuration", "per message [us]", "vs baseline", "file [kB/s]", "file [MB/h]"],
                rows,
            ),
            "",
            f"Building one FrameTransforms (every link, as JSON): {spread(alone, '.1f', 1e6)} us; "
            f"at {DEFAULT_RATE_HZ:g} Hz, "
            f"{spread([a * DEFAULT_RATE_HZ * 100 for a in alone], '.2f')}% of a core.",
        ]
    )


if __name__ == "__main__":
    print(run())
