"""A policy process for the tests: drives the instrument at 30 Hz until it is killed.

Usage: policy_proc.py ENDPOINT VELOCITY_Q1
"""

from __future__ import annotations

import sys
import time

from flexbridge.learning.policy import DriveLink, DriveSettings, Where


def main() -> None:
    endpoint, q1 = sys.argv[1], float(sys.argv[2])
    link = DriveLink(Where((endpoint,)), DriveSettings())
    link.start()
    print("driving", flush=True)
    while True:
        link.send((q1, 0.0, 0.0, 0.0))
        time.sleep(1 / 30)


if __name__ == "__main__":
    main()
