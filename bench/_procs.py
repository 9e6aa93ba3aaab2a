"""Benchmarks that run flexbridge as processes: a slave on the sim bench, once it is IDLE.

The rest (the command line, a free port, waiting for a line or a condition) is the one
home of child-process helpers, :mod:`flexbridge.demos.children`, re-exported here.
"""

from __future__ import annotations

import subprocess

from flexbridge.demos.children import flexbridge_command as flex
from flexbridge.demos.children import free_port, wait_line, wait_until

__all__ = ["flex", "free_port", "start_slave", "wait_line", "wait_until"]


def start_slave(endpoint: str) -> subprocess.Popen[str]:
    """A slave on the sim bench listening on ``endpoint``, returned once it is IDLE."""
    slave = subprocess.Popen(
        flex("slave", "--listen", endpoint),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert slave.stderr is not None
    for line in slave.stderr:
        if "INIT -> IDLE" in line:
            break
    slave.stderr.close()
    return slave
