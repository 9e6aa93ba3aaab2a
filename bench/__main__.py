"""Run every benchmark and print the tables (``make bench``)."""

from __future__ import annotations

import logging
import os
import platform
import sys
import time

from bench import (
    bench_bridges,
    bench_kinematics,
    bench_loop,
    bench_master,
    bench_messages,
    bench_model3d,
    bench_policy,
    bench_recorder,
    bench_ros2,
    bench_velocity,
    e2e,
    link,
)
from bench._timing import verdict_table


def main() -> int:
    """Print the machine, then each benchmark's tables."""
    print(
        f"## flexbridge benchmarks\n\npython {sys.version.split()[0]} on {platform.machine()}, "
        f"{platform.processor() or platform.platform()}\n"
    )
    # the in-process slaves' log lines (a late tick under load, say) go to a file, not
    # among the tables; the processes the benchmarks start keep their output to themselves
    os.makedirs("out", exist_ok=True)
    handler = logging.FileHandler("out/bench.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    logging.getLogger("flexbridge").addHandler(handler)
    logging.getLogger("flexbridge").propagate = False
    started = time.monotonic()
    took = []
    for module in (
        bench_messages,
        bench_kinematics,
        bench_loop,
        bench_velocity,
        bench_master,
        bench_bridges,
        bench_model3d,
        bench_recorder,
        bench_policy,
        bench_ros2,
        e2e,
        link,
    ):
        t0 = time.monotonic()
        print(module.run())
        took.append(f"{module.__name__.removeprefix('bench.')} {time.monotonic() - t0:.0f} s")
        print(f"({took[-1]})\n", flush=True)
    print("### Targets\n")
    print(verdict_table())
    print(f"\nmake bench took {(time.monotonic() - started) / 60:.1f} min: {', '.join(took)}")
    print("(the in-process slaves' log: out/bench.log)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
