"""Child processes for the cross-process tests, in the tests' words.

The helpers are the demos' and the benchmarks' (:mod:`flexbridge.demos.children`); here
are the test master's command line and how the tests run the slave and the master.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from flexbridge.common.realtime import DEPLOYED_PRIORITY
from flexbridge.demos.children import Child, flexbridge_command, wait_until

# The slave and the master run real-time in the tests as they are deployed (docs/slave.md):
# without it, on a busy machine, their loops overrun and their periods are not theirs.
AS_DEPLOYED = ("--realtime-priority", str(DEPLOYED_PRIORITY))


Proc = Child
"""A child process whose output lines can be awaited; the ``procs`` fixture kills it."""
flexbridge = flexbridge_command


def wait_for(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``predicate`` until it is truthy (returned); a timeout fails the test."""
    return wait_until(predicate, timeout, what, error=AssertionError)


TEST_MASTER = Path(__file__).parent / "slave" / "master_proc.py"


def master_command(
    endpoint: str, *velocity: float, master_id: str = "m1", extra: tuple[str, ...] = ()
) -> list[str]:
    """The command line of the test master process (tests/slave/master_proc.py)."""
    v = [str(x) for x in velocity] if velocity else []
    return [
        sys.executable,
        str(TEST_MASTER),
        "--connect",
        endpoint,
        "--id",
        master_id,
        *(["--velocity", *v] if v else []),
        *extra,
    ]
