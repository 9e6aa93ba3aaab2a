"""The recorder's memory over a long recording, in simulated time.

Each run is a fresh process that feeds ``Recorder.message`` the slave's and the master's
default traffic (measured_js, jaw/measured_js, jaw/scissor, setpoint_js and servo_jv at
100 Hz, link/quality at 20 Hz, operating_state at 10 Hz, diagnostics at 2 Hz) as fast as
it can, flushing once per simulated second as the recorder's own flusher does, so an
hour takes a minute or so. Its resident memory is read after a warm-up and at the end;
the growth is given per simulated hour, beside the same traffic encoded but not written
(the baseline, in the same run), three interleaved rounds each (median, min-max).

What it keeps: nothing per message (a message goes into the chunk in progress, which
each flush writes and empties); per chunk (one a second), MCAP's chunk index, which the
summary at the end of the file needs (where each chunk lies, its time span, and where its
message indexes are, per channel).

Usage: ``python -m bench.bench_recorder [SIMULATED_MINUTES]``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from bench._timing import spread, table, verdict

MINUTES = 15.0
WARMUP_MIN = 5.0
ROUNDS = 3
RATES = {
    "measured_js": 100,
    "jaw/measured_js": 100,
    "jaw/scissor": 100,
    "setpoint_js": 100,
    "servo_jv": 100,
    "link/quality": 20,
    "operating_state": 10,
    "diagnostics": 2,
}

CHILD = r"""
import json, os, sys, tempfile
from flexbridge.bridges.recording import recorder
from flexbridge.console.topics import TOPICS, as_json
from tests.messages import EXAMPLES

minutes, warmup, write = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3] == "1"
rates, split_s = json.loads(sys.argv[4]), int(sys.argv[5])

def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

msgs = {t: EXAMPLES[TOPICS[t]] for t in rates}
folder = tempfile.mkdtemp()
path = os.path.join(folder, "soak.mcap")
rec = recorder(path) if write else None
if rec is not None:
    rec._stop.set()  # the flushes are this loop's, one per simulated second
sink = 0
size = 0
at_warmup = None
for second in range(int(minutes * 60)):
    for topic, rate in rates.items():
        m = msgs[topic]
        for _ in range(rate):
            if rec is not None:
                rec.message("flexbridge", "lap1", topic, m)
            else:
                sink += len(json.dumps(as_json(m)))
    if rec is not None:
        rec.flush()
        if split_s and (second + 1) % split_s == 0:
            done = rec.path
            rec.rotate(os.path.join(folder, f"soak-{second}.mcap"))
            size += os.path.getsize(done)
            os.unlink(done)  # the disk is not what is measured
    if second + 1 == int(warmup * 60):
        at_warmup = rss()
end = rss()
if rec is not None:
    rec.finish()
    size += os.path.getsize(rec.path)
    os.unlink(rec.path)
print(json.dumps({"warm": at_warmup, "end": end, "bytes": size, "seconds": int(minutes * 60)}))
"""


def one(minutes: float, write: bool, split_s: int = 0) -> dict[str, float]:
    """One fresh process: (RSS after the warm-up, at the end, file bytes, seconds)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            CHILD,
            str(minutes),
            str(WARMUP_MIN),
            "1" if write else "0",
            json.dumps(RATES),
            str(split_s),
        ],
        capture_output=True,
        text=True,
        check=True,
        cwd=root,
        env={**os.environ, "PYTHONPATH": root},
        timeout=1800,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


SPLIT_S = 300
"""The split run closes its file every 5 simulated minutes (``record --split-minutes 5``)."""


def run(minutes: float = MINUTES) -> str:
    """The table for ``make bench``."""
    kinds = {"recorder, one file": (True, 0), "recorder, split every 5 min": (True, SPLIT_S)}
    kinds["baseline: encoded, not written"] = (False, 0)
    grown: dict[str, list[float]] = {k: [] for k in kinds}
    size: dict[str, list[float]] = {k: [] for k in kinds}
    hours = (minutes - WARMUP_MIN) / 60.0
    for _ in range(ROUNDS):
        for kind, (write, split_s) in kinds.items():
            r = one(minutes, write, split_s)
            grown[kind].append((r["end"] - r["warm"]) / 1e6 / hours)
            size[kind].append(r["bytes"] / 1e6 / (minutes / 60.0))
    split = sorted(grown["recorder, split every 5 min"])[ROUNDS // 2]
    verdict(
        "recorder memory bounded over any length (split every 5 min: <= 1 MB/h)",
        split <= 1.0,
        f"{split:.2f} MB/h split, {sorted(grown['recorder, one file'])[ROUNDS // 2]:.2f} MB/h "
        "one file (MCAP's chunk index, until it closes)",
    )
    per_s = sum(RATES.values())
    rows = [
        [kind, spread(grown[kind], ".2f"), spread(size[kind], ".0f") if kinds[kind][0] else "-"]
        for kind in kinds
    ]
    return (
        "### Recorder memory over a long recording (simulated time)\n\n"
        f"{per_s} messages per simulated second, one flush (one chunk) a second; "
        f"{minutes:g} simulated minutes per run, resident memory from minute "
        f"{WARMUP_MIN:g} to the end, per hour; {ROUNDS} interleaved rounds, median "
        "(min-max).\n\n" + table(["process", "RSS growth [MB/hour]", "file [MB/hour]"], rows)
    )


if __name__ == "__main__":
    print(run(float(sys.argv[1]) if len(sys.argv) > 1 else MINUTES))
