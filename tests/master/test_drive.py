"""``flexbridge drive``: a program commands the instrument as a master of its own.

Real processes over real Zenoh: a slave on the sim bench, the drive as a child (through
:class:`DriveLink`, as the LeRobot robot runs it), and this test watching the slave. A
fresh action moves the instrument; a stalled policy is held still with the deadman
released; a killed one leaves the instrument stopped and the slave in FAULT, named; a bad
action is dropped and counted, and never moves anything.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from flexbridge.common.keys import Keys
from flexbridge.common.messages import MeasuredJs, OperatingState, SetpointJs
from flexbridge.common.session import open_session
from flexbridge.learning.policy import DriveLink, DriveSettings, PolicyLinkError, Where
from flexbridge.master.actions import END, exiting, parent_exiting, parse_action
from tests.conftest import connector
from tests.processes import AS_DEPLOYED, Proc, flexbridge, wait_for

KEYS = Keys()
POLICY = Path(__file__).parent / "policy_proc.py"


class Seen:
    """The slave's state, setpoints and joints, with their arrival times."""

    def __init__(self) -> None:
        self.states: list[tuple[float, OperatingState]] = []
        self.setpoints: list[tuple[float, SetpointJs]] = []
        self.joints: list[tuple[float, MeasuredJs]] = []

    def state(self) -> OperatingState:
        """The latest state (the fixture waited for the first)."""
        assert self.states, "no operating_state heard"
        return self.states[-1][1]

    def q1(self) -> float:
        return self.joints[-1][1].position[0]

    def moving_after(self, t: float) -> list[float]:
        """The slave's stamps of its setpoints after ``t`` that still moved a joint.

        The slave stamps on CLOCK_MONOTONIC, the clock of ``time.monotonic()`` here, so
        these are when it applied them, not when this process got them.
        """
        return [
            sp.stamp_mono
            for _, sp in list(self.setpoints)
            if sp.stamp_mono > t and any(sp.velocity)
        ]


@pytest.fixture
def slave(procs: Callable[[list[str]], Proc], loopback_endpoint: str) -> Iterator[tuple[str, Seen]]:
    proc = procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED))
    proc.expect("INIT -> IDLE")
    seen = Seen()
    with open_session(connector(loopback_endpoint)) as session:
        session.declare_subscriber(
            KEYS.operating_state,
            lambda s: seen.states.append(
                (time.monotonic(), OperatingState.decode(s.payload.to_bytes()))
            ),
        )
        session.declare_subscriber(
            KEYS.setpoint_js,
            lambda s: seen.setpoints.append(
                (time.monotonic(), SetpointJs.decode(s.payload.to_bytes()))
            ),
        )
        session.declare_subscriber(
            KEYS.measured_js,
            lambda s: seen.joints.append(
                (time.monotonic(), MeasuredJs.decode(s.payload.to_bytes()))
            ),
        )
        wait_for(lambda: seen.joints and seen.states, 10, "the slave's state")
        yield loopback_endpoint, seen
    proc.kill(signal.SIGTERM)
    assert proc.p.wait(timeout=10) == 0


def _idle_at_the_end(seen: Seen) -> None:
    """The clean end's disable takes the slave to IDLE; else say what state it was left in."""
    try:
        wait_for(lambda: seen.state().fsm_state == "IDLE", 5, "disable at the clean end")
    except AssertionError:
        s = seen.state()
        raise AssertionError(
            f"no IDLE after the clean end: {s.fsm_state} {s.fault or ''} {s.fault_detail}"
        ) from None


def _stream(link: DriveLink, velocity: tuple[float, float, float, float], seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.send(velocity)
        time.sleep(1 / 30)


def test_a_policy_moves_the_instrument_and_a_stalled_one_is_held_still(
    slave: tuple[str, Seen],
) -> None:
    endpoint, seen = slave
    link = DriveLink(Where((endpoint,)), DriveSettings())
    link.start()  # streaming, and the slave accepted enable
    try:
        wait_for(lambda: seen.state().fsm_state == "TELEOP", 5, "TELEOP")
        assert seen.state().owner == "policy1"
        before = seen.q1()
        _stream(link, (0.4, 0.0, 0.0, 0.0), 1.0)
        moved = seen.q1() - before
        assert 0.2 < moved < 0.6  # about 0.4 rad in a second
        stalled_at = time.monotonic()
        time.sleep(1.0)  # the policy stalls: no action
        last_moving = max(seen.moving_after(stalled_at - 1.0))
        assert last_moving - stalled_at < 0.5  # zeros once the last action is 60 ms old
        held = seen.q1()
        time.sleep(0.3)
        assert abs(seen.q1() - held) < 0.01  # held still
        assert seen.state().fsm_state == "TELEOP"  # and no fault: the stream goes on
        _stream(link, (0.4, 0.0, 0.0, 0.0), 0.5)
        assert seen.q1() - held > 0.08  # a fresh action moves it again
    finally:
        ended = link.stop()
    assert ended is not None and ended["how"] == END
    assert ended["held"] > 20 and ended["moved"] > 20 and ended["malformed"] == 0
    _idle_at_the_end(seen)


def test_a_killed_policy_stops_the_instrument_and_faults_the_slave(
    slave: tuple[str, Seen], procs: Callable[[list[str]], Proc]
) -> None:
    endpoint, seen = slave
    started = time.monotonic()
    policy = procs([sys.executable, str(POLICY), endpoint, "0.5"])
    policy.expect("driving", timeout=30)
    # the slave's own stamps: this process may hear them late on a busy machine
    wait_for(lambda: seen.moving_after(started), 5, "the policy's motion")
    time.sleep(0.3)
    killed = time.monotonic()
    policy.kill(signal.SIGKILL)
    fault = wait_for(
        lambda: next(
            (st for _, st in seen.states if st.stamp_mono > killed and st.fsm_state == "FAULT"),
            None,
        ),
        5,
        "the slave's FAULT",
    )
    assert fault.fault in ("master_lost", "command_timeout")
    assert "policy1" in fault.fault_detail
    assert fault.stamp_mono - killed < 1.0  # measured: tens of ms (bench/bench_policy.py)
    assert max(seen.moving_after(killed - 1.0)) - killed < 1.0
    time.sleep(0.3)  # the motors coast to rest
    q1 = seen.q1()
    time.sleep(0.3)
    assert abs(seen.q1() - q1) < 0.001  # and it stays still


def test_bad_actions_are_dropped_counted_and_never_move(
    slave: tuple[str, Seen], procs: Callable[[list[str]], Proc]
) -> None:
    endpoint, seen = slave
    drive = procs(flexbridge("drive", "--connect", endpoint, "--enable", "--id", "bot7"))
    drive.expect('"event": "ready"')
    assert '"accepted": true' in drive.expect('"event": "enable"')
    start = time.monotonic()
    for bad in (
        "not json",
        "[1, 2, 3, 4]",
        '{"velocity": [1, 2, 3]}',
        '{"velocity": [1, 0, 0, "x"]}',
        '{"velocity": [NaN, 0, 0, 0]}',
        '{"velocity": [1e9, 0, 0, 0]}',
        '{"velocity": [true, 0, 0, 0]}',
        '{"velocity": [0.1, 0, 0, 0], "also": 1}',
        '{"end": 1}',
    ):
        drive.send(bad)
    time.sleep(0.5)
    drive.send(json.dumps({"end": True}))
    ended = json.loads(drive.expect('"event": "end"'))
    assert ended["malformed"] == 9 and ended["actions"] == 0 and ended["moved"] == 0
    assert drive.p.wait(timeout=10) == 0
    assert not seen.moving_after(start)
    _idle_at_the_end(seen)


def test_a_bound_not_below_the_slaves_timeout_is_refused(
    slave: tuple[str, Seen], procs: Callable[[list[str]], Proc]
) -> None:
    endpoint, _ = slave
    drive = procs(flexbridge("drive", "--connect", endpoint, "--max-age-ms", "100"))
    line = drive.expect('"event": "error"')
    assert "below the slave's command timeout (100 ms)" in line
    assert drive.p.wait(timeout=10) == 2
    link = DriveLink(Where((endpoint,)), DriveSettings(max_age_ms=250))
    with pytest.raises(PolicyLinkError, match="below the slave's command timeout"):
        link.start()


@pytest.mark.parametrize(
    ("line", "parsed"),
    [
        ('{"velocity": [0.1, -0.2, 0.001, 0]}', (0.1, -0.2, 0.001, 0.0)),
        ('{"end": true}', END),
        ('{"velocity": [0.1, -0.2, 0.001]}', None),
        ('{"velocity": [0, 0, 0.06, 0]}', None),  # beyond the slider's wire bound (0.05)
        ('{"velocity": [Infinity, 0, 0, 0]}', None),
        ('{"end": false}', None),
        ('"end"', None),
        ("[" * 100000, None),
    ],
)
def test_parse_action(line: str, parsed: Any) -> None:
    assert parse_action(line) == parsed


def test_a_dying_policy_is_told_by_its_process_flags() -> None:
    alive = "1234 (python3 (a) x) S 1 1234 1234 0 -1 4194560 100 0 0"
    assert not exiting(alive)
    assert exiting(alive.replace(" S ", " Z "))  # a zombie
    assert exiting("1234 (python3) R 1 1234 1234 0 -1 4194564 100")  # PF_EXITING
    assert exiting("garbage")
    assert not parent_exiting(os.getpid())
    assert parent_exiting(2**22 + 12345)  # no such process
