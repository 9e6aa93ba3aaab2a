"""Run every benchmark and print the tables (``make bench``)."""

from __future__ import annotations

import platform
import sys

from bench import (
    bench_bridges,
    bench_kinematics,
    bench_loop,
    bench_master,
    bench_messages,
    bench_recorder,
    bench_velocity,
    e2e,
    link,
)


def main() -> int:
    """Print the machine, then each benchmark's tables."""
    print(
        f"## flexbridge benchmarks\n\npython {sys.version.split()[0]} on {platform.machine()}, "
        f"{platform.processor() or platform.platform()}\n"
    )
    for module in (
        bench_messages,
        bench_kinematics,
        bench_loop,
        bench_velocity,
        bench_master,
        bench_bridges,
        bench_recorder,
        e2e,
        link,
    ):
        print(module.run())
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
