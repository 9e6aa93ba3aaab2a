"""Who publishes the telemetry: the loop, or a process of its own (an A/B).

``python -m bench.bench_publisher [--rounds 3] [--seconds 5]`` runs the end-to-end
configuration (:func:`bench.e2e.run_one`: the master and the slave as processes over
Zenoh on loopback, both SCHED_FIFO as deployed) once per publisher in each round, the
order rotating from round to round, beside a bare Zenoh floor measured in the same round
(:func:`bench.e2e.zenoh_floor`). Peer to peer with no observer (the latency case, the
loop only) and through a router with 32 observers (the busy case); the process publisher
only through the router, the one topology in which its own session reaches the
subscribers. (A thread of the slave's process, tried beside them, was not kept: see
docs/performance.md.)

For each: report -> frame p99 (the slave's own trace: a command's stamp to its frame),
that p99 over the round's floor p99, the slave process's CPU per loop cycle, and with the
telemetry process's CPU added. The median of the rounds, with their range.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench import e2e
from bench._timing import pct, spread, table

CONFIGS = (
    ("peer", 0, False, ("loop",)),
    ("router", 32, True, ("loop", "process")),
)
"""(name, observers, routed, publishers)."""


def figures(doc: dict[str, Any], floor_p99: float) -> dict[str, float]:
    """One run's figures from the slave's trace."""
    lat = [c[2] - c[0] for c in doc["commands"] if c[3]]
    cycles = max(1, len(doc["periods_s"]))
    p99 = pct(lat, 0.99)
    return {
        "commands": len(lat),
        "p99_ms": p99 * 1e3,
        "ratio": p99 / floor_p99,
        "cpu_us": doc["cpu_s"] / cycles * 1e6,
        "total_us": (doc["cpu_s"] + doc.get("publisher_cpu_s", 0.0)) / cycles * 1e6,
    }


def main(argv: list[str] | None = None) -> int:
    """Every publisher in every configuration, interleaved, and the table."""
    parser = argparse.ArgumentParser(prog="python -m bench.bench_publisher", description=__doc__)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args(argv)
    runs: dict[tuple[str, str], list[dict[str, float]]] = {}
    floors: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            floor_p99 = pct(e2e.zenoh_floor(), 0.99)
            floors.append(floor_p99)
            for name, observers, routed, publishers in CONFIGS:
                shift = r % len(publishers)
                for publisher in publishers[shift:] + publishers[:shift]:
                    doc = e2e.run_one(
                        Path(tmp),
                        observers,
                        routed,
                        200.0,
                        args.seconds,
                        slave_args=("--publisher", publisher),
                    )
                    got = figures(doc, floor_p99)
                    runs.setdefault((name, publisher), []).append(got)
                    print(f"round {r + 1} {name} {publisher}: {got}", file=sys.stderr, flush=True)
    rows = []
    for name, observers, _, publishers in CONFIGS:
        for publisher in publishers:
            docs = runs[(name, publisher)]
            rows.append(
                [
                    name,
                    str(observers),
                    publisher,
                    str(sum(int(d["commands"]) for d in docs)),
                    spread([d["p99_ms"] for d in docs], ".2f"),
                    spread([d["ratio"] for d in docs], ".2f"),
                    spread([d["cpu_us"] for d in docs], ".0f"),
                    spread([d["total_us"] for d in docs], ".0f"),
                ]
            )
    print(
        f"### Who publishes the telemetry: {args.rounds} interleaved rounds, "
        f"{args.seconds:g} s each, 200 Hz\n"
    )
    heads = ["topology", "observers", "publisher", "commands", "p99 [ms]", "p99 / floor"]
    print(table([*heads, "slave CPU/cycle [us]", "with its process [us]"], rows))
    print(f"\nfloor p99 (bare zenoh, same rounds): {spread(floors, '.3f', 1e3)} ms")
    print("median of the rounds (their range); the publishers rotate first within each round.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
