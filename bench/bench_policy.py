"""How fast a stalled or killed policy stops the instrument (``flexbridge drive``).

Real processes on loopback: a slave on the sim bench, and a policy process that drives
it through :class:`flexbridge.learning.policy.DriveLink` at 30 Hz (its drive child is the
master). Each round, interleaved:

* stall: the policy stops sending; the time from its last action to the slave's first
  zero setpoint (the bound is ``max_age_ms``, 60 ms by default, plus one command period);
* policy killed (SIGKILL): from the kill to the slave's last moving setpoint and to its
  FAULT, and from the last command the slave got to its FAULT; the drive sees its input
  close and stops at once, or the last action ages past the bound, whichever is first
  (the kernel closes a killed process's pipes only after it has torn down its memory:
  tens of ms for a process that imported torch);
* the same policy holding 2 GB, with and without the drive watching its process
  (``--policy-pid``): without, the drive learns of the death only at the pipe's EOF;
* baseline, the drive itself killed: the same, with nothing left to send zeros, so only
  the slave's own watchdog and liveliness stop it.

Run: ``python -m bench.bench_policy`` (part of ``make bench``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bench._procs import free_port, start_slave, wait_until
from bench._timing import spread, table, verdict
from flexbridge.common.config import ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.messages import OperatingState, SetpointJs
from flexbridge.common.session import open_session

ROUNDS = 3
HEAVY_MB = 2048
"""A policy process as big as one that imported torch and loaded a model."""
FAULTS: list[str] = []
"""The cause each kill's FAULT was named by."""
POLICY = textwrap.dedent(
    """
    import sys, time
    from flexbridge.learning.policy import DriveLink, DriveSettings, Where
    heavy = bytearray(int(sys.argv[2]) << 20)  # a policy's memory: torch and its model
    heavy[::4096] = b"\x01" * len(range(0, len(heavy), 4096))
    link = DriveLink(Where((sys.argv[1],)), DriveSettings(watch_policy=sys.argv[3] == "1"))
    link.start()
    print("driving", link.proc.pid, flush=True)
    for line in sys.stdin:  # "go SECONDS": stream for that long, then stall
        end = time.monotonic() + float(line.split()[1])
        while time.monotonic() < end:
            link.send((0.4, 0.0, 0.0, 0.3))
            last = time.monotonic()
            time.sleep(1 / 30)
        print("stalled", last, flush=True)  # when the last action went
    """
)


@dataclass
class Seen:
    states: list[tuple[float, OperatingState]] = field(default_factory=list)
    setpoints: list[tuple[float, bool]] = field(default_factory=list)
    """(the slave's stamp, moving): its clock is CLOCK_MONOTONIC, this process's too."""
    last_seq: int | None = None
    last_new: float = 0.0
    """When the slave first applied the latest command it got."""

    def on_state(self, sample: Any) -> None:
        st = OperatingState.decode(sample.payload.to_bytes())
        self.states.append((st.stamp_mono, st))

    def on_setpoint(self, sample: Any) -> None:
        sp = SetpointJs.decode(sample.payload.to_bytes())
        self.setpoints.append((sp.stamp_mono, any(sp.velocity)))
        if sp.seq is not None and sp.seq != self.last_seq:
            self.last_seq, self.last_new = sp.seq, sp.stamp_mono


def _round(victim: str, mb: int = 0, watch: bool = True) -> dict[str, float]:
    """One slave, one policy (holding ``mb`` MB): a stall, then ``victim`` (policy or drive)
    killed."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    slave = start_slave(endpoint)
    policy: subprocess.Popen[str] | None = None
    seen = Seen()
    out: dict[str, float] = {}
    try:
        with open_session(ZenohSettings(connect=(endpoint,), lease_ms=1000)) as zs:
            zs.declare_subscriber(Keys().operating_state, seen.on_state)
            zs.declare_subscriber(Keys().setpoint_js, seen.on_setpoint)
            policy = subprocess.Popen(
                [sys.executable, "-c", POLICY, endpoint, str(mb), "1" if watch else "0"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,  # a killed drive makes it say so: expected here
                text=True,
            )
            assert policy.stdin is not None and policy.stdout is not None
            line = ""
            while not line.startswith("driving"):
                line = policy.stdout.readline()
                if not line:
                    raise RuntimeError("the policy process exited before it drove")
            drive_pid = int(line.split()[1])
            policy.stdin.write("go 1.0\n")
            policy.stdin.flush()
            stalled = float(policy.stdout.readline().split()[1])
            time.sleep(0.5)
            zero = [at for at, moving in seen.setpoints if at > stalled and not moving]
            out["stall"] = min(zero) - stalled
            policy.stdin.write("go 30\n")
            policy.stdin.flush()
            wait_until(lambda: seen.setpoints and seen.setpoints[-1][1], 5, "motion")
            time.sleep(0.4)
            killed = time.monotonic()
            if victim == "policy":
                policy.kill()
            else:
                os.kill(drive_pid, signal.SIGKILL)
            wait_until(
                lambda: any(at > killed and s.fsm_state == "FAULT" for at, s in seen.states),
                5,
                "FAULT",
            )
            time.sleep(0.2)
            out["stopped"] = max(at for at, moving in seen.setpoints if moving) - killed
            fault_at, fault = next(
                (at, s) for at, s in seen.states if at > killed and s.fsm_state == "FAULT"
            )
            out["fault"] = fault_at - killed
            out["fault_after_last"] = fault_at - seen.last_new
            FAULTS.append(f"{victim} killed: {fault.fault} ({fault.fault_detail})")
            out["stopped_after_last_action"] = out["stopped"]
    finally:
        for p in (policy, slave):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
    return out


def run() -> str:
    """The table: stall and kill figures, three interleaved rounds each."""
    configurations: dict[str, Callable[[], dict[str, float]]] = {
        "policy": lambda: _round("policy"),
        "heavy": lambda: _round("policy", HEAVY_MB),
        "unwatched": lambda: _round("policy", HEAVY_MB, watch=False),
        "drive": lambda: _round("drive"),
    }
    results: dict[str, list[dict[str, float]]] = {k: [] for k in configurations}
    for _ in range(ROUNDS):
        for name, one in configurations.items():
            results[name].append(one())
    stalls = [r["stall"] for rs in results.values() for r in rs]
    rows = [
        ["stall: last action to the first zero setpoint", spread(stalls, ".0f", 1e3), "-", "-"],
    ]
    for victim, label in (
        ("policy", "policy killed"),
        ("heavy", f"policy killed, holding {HEAVY_MB} MB"),
        ("unwatched", "the same, the drive not watching it (stdin's EOF only)"),
        ("drive", "drive killed (baseline)"),
    ):
        rs = results[victim]
        rows.append(
            [
                f"{label}: to the last moving setpoint",
                spread([r["stopped"] for r in rs], ".1f", 1e3),
                spread([r["fault"] for r in rs], ".1f", 1e3),
                spread([r["fault_after_last"] for r in rs], ".1f", 1e3),
            ]
        )
    worst_stall = max(stalls)
    verdict(
        "a stalled policy is held still within its bound (60 ms) and one command period",
        worst_stall < 0.060 + 0.020,
        f"{worst_stall * 1000:.0f} ms at worst",
    )
    worst_fault = max(r["fault_after_last"] for r in results["policy"] + results["heavy"])
    verdict(
        "a killed policy faults the slave within its command timeout (100 ms) of its last command",
        worst_fault < 0.100,
        f"{worst_fault * 1000:.0f} ms at worst",
    )
    causes = "\n".join(f"- {c}" for c in sorted(set(FAULTS)))
    return (
        "### Policy drive: a stalled or killed policy (ms, median (min-max) of 3)\n\n"
        + table(["what", "stopped after", "FAULT after", "FAULT after its last command"], rows)
        + f"\n\nthe FAULTs were named:\n{causes}"
    )


if __name__ == "__main__":
    print(run())
