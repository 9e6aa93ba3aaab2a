"""A/B of two checkouts: end-to-end latency and slave CPU per cycle, interleaved.

``python -m bench.ab OTHER_CHECKOUT [--rounds 3] [--seconds 5]`` runs the same
end-to-end configurations (:func:`bench.e2e.run_one`: the master and the slave as
processes over Zenoh on loopback) from each checkout's own virtual environment, one
after the other within each round, so that both see the same machine at the same time.
For a refactoring the question is only whether "this" moved beyond the spread of the
rounds; the figures themselves depend on the machine (``docs/performance.md``).

Each checkout needs its ``.venv`` (``make venv`` there) and the same ``bench.e2e.run_one``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from bench._timing import spread, table

HERE = Path(__file__).resolve().parents[1]

CONFIGS = (
    ("peer", 0, False, 200.0),
    ("router", 32, True, 200.0),
)
"""(name, observers, routed, loop rate): the latency case and the many-observer CPU case."""

PROBE = """
import json, sys, tempfile
from pathlib import Path
from bench import e2e
from bench._timing import pct
observers, routed = int(sys.argv[1]), sys.argv[2] == "1"
rate, seconds = float(sys.argv[3]), float(sys.argv[4])
with tempfile.TemporaryDirectory() as tmp:
    doc = e2e.run_one(Path(tmp), observers, routed, rate, seconds)
# (stamp, arrival, frame) before the trace held every applied command; now (stamp,
# arrival, applied, frames, seq): the commands that changed a speed, either way
lat = [c[2] - c[0] for c in doc["commands"] if len(c) < 4 or c[3]]
print(json.dumps({
    "commands": len(lat),
    "p50_ms": pct(lat, 0.5) * 1e3,
    "p99_ms": pct(lat, 0.99) * 1e3,
    "cpu_us": doc["cpu_s"] / max(1, len(doc["periods_s"])) * 1e6,
}))
"""


def measure(
    tree: Path, observers: int, routed: bool, rate: float, seconds: float
) -> dict[str, float]:
    """One configuration from ``tree``'s own interpreter and sources."""
    python = tree / ".venv" / "bin" / "python"
    args = [str(python), "-c", PROBE, str(observers), "1" if routed else "0", str(rate)]
    out = subprocess.run(
        [*args, str(seconds)], cwd=tree, capture_output=True, text=True, timeout=300, check=True
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    """Run both checkouts' configurations, interleaved, and print the table."""
    parser = argparse.ArgumentParser(prog="python -m bench.ab", description=__doc__)
    parser.add_argument("other", type=Path, help="the other checkout (with its .venv)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args(argv)
    trees = {"other": args.other.resolve(), "this": HERE}
    runs: dict[tuple[str, str], list[dict[str, float]]] = {}
    for r in range(args.rounds):
        order = list(trees.items()) if r % 2 == 0 else list(reversed(trees.items()))
        for name, observers, routed, rate in CONFIGS:
            for label, tree in order:
                doc = measure(tree, observers, routed, rate, args.seconds)
                runs.setdefault((name, label), []).append(doc)
                print(f"round {r + 1} {name} {label}: {doc}", file=sys.stderr, flush=True)
    rows = []
    for name, observers, _, rate in CONFIGS:
        for label in trees:
            docs = runs[(name, label)]
            rows.append(
                [
                    f"{name} {rate:g} Hz",
                    str(observers),
                    label,
                    str(sum(d["commands"] for d in docs)),
                    spread([d["p50_ms"] for d in docs], ".3f"),
                    spread([d["p99_ms"] for d in docs], ".3f"),
                    spread([d["cpu_us"] for d in docs], ".0f"),
                ]
            )
    print(f"### A/B: {trees['other']} (other) against {HERE} (this), {args.rounds} rounds\n")
    heads = ["topology", "observers", "tree", "commands", "p50 [ms]", "p99 [ms]"]
    print(table([*heads, "slave CPU/cycle [us]"], rows))
    print("\nmedian of the rounds (their range); the trees alternate first within each round.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
