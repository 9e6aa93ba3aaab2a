"""A silent cut of the link between a master and a real slave process, and its recovery.

The master (a process) reaches the slave (a process) through a proxy (a process) that can
blackhole the link: bytes dropped, nothing closed. All three run under SCHED_FIFO where
the machine allows it, as deployed, so that a busy test machine cannot fake a cut. The
slave must fault within the command timeout plus two periods; once the link is back the
master's session must find the slave again within about a second (flexbridge's reconnect
period and open timeout), the slave must tell the commands lost in the cut from a master
that sent nothing, and after reset and enable commands must flow within 2 s, none of them
sent before the cut.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

from flexbridge.common.client import request_state
from flexbridge.common.session import open_session
from flexbridge.common.states import Command
from tests.conftest import connector
from tests.processes import AS_DEPLOYED, Proc, flexbridge, master_command, wait_for
from tests.slave.test_processes import KEYS, PERIOD, TIMEOUT, StateWatch

PROXY = Path(__file__).parent.parent / "netproxy.py"
RT = AS_DEPLOYED[1]
"""The proxy's real-time priority: the slave's and the master's."""


def test_a_silent_cut_faults_in_time_and_commands_flow_again_soon_after_it_ends(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str
) -> None:
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED))
    port = loopback_endpoint.rsplit(":", 1)[1]
    proxy = procs([sys.executable, str(PROXY), port, RT])
    via = f"tcp/127.0.0.1:{proxy.expect('PORT').split()[1]}"
    with open_session(connector(loopback_endpoint)) as observer:
        watch = StateWatch(observer)
        watch.first("IDLE")
        master = procs(master_command(via, 0, 0, 0, 0, extra=(*AS_DEPLOYED, "--commands")))
        master.expect("ENABLED")
        watch.first("TELEOP")
        time.sleep(0.3)
        proxy.send("cut")
        proxy.expect("OK cut")
        cut = time.monotonic()  # the cut is in force once the proxy says so
        fault = watch.first("FAULT", timeout=5)
        assert fault.fault == "command_timeout", fault.fault_detail
        assert fault.stamp_mono - cut <= TIMEOUT + 2 * PERIOD
        before = [s.seq for s in watch.telemetry["setpoint"] if s.seq is not None]
        last_before_cut = max(before)
        time.sleep(max(0.0, cut + 3.0 - time.monotonic()))
        proxy.send("restore")
        proxy.expect("OK restore")
        restored = time.monotonic()
        # the master kept sending through the cut: its seq says the commands were lost, where
        # its stamps alone would say it had sent nothing
        explained = slave.expect("command_timeout explained", timeout=10)
        assert "never arrived" in explained and "the link lost them" in explained, explained
        reply = request_state(observer, KEYS, Command.RESET, "ctl")
        assert reply.accepted, reply.reason
        wait_for(lambda: watch.states[-1].fsm_state == "IDLE", 5, "IDLE after reset")
        master.send("enable")
        master.expect("ENABLED", timeout=10)
        setpoint = wait_for(
            lambda: next(
                (
                    s
                    for s in watch.telemetry["setpoint"]
                    if s.master == "m1" and s.stamp_mono > restored
                ),
                None,
            ),
            5,
            "an applied command after the cut",
        )
        flowing = setpoint.stamp_mono - restored
        assert flowing <= 2.0, f"commands flowed again {flowing:.2f} s after the link returned"
        applied = [
            s.seq
            for s in watch.telemetry["setpoint"]
            if s.seq is not None and s.stamp_mono > fault.stamp_mono
        ]
        assert applied
        # nothing from before or during the 3 s cut (100 commands a second) is applied
        assert min(applied) > last_before_cut + 200
