"""ROS 2 commands the instrument through ``flexbridge ros2 --inbound``, without ROS.

A real slave process on the sim bench; ``flexbridge ros2 --inbound`` connects to it and
to a Zenoh session that stands where zenoh-bridge-ros2dds would (it listens, the inbound
connects). A CRTK-style client (tests/bridges/crtk_client.py) puts on that session the
CDR a ROS node would publish, on the keys the bridge maps ROS topics to, and reads the
CDR that comes back. A native session beside the slave watches what the slave applies.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from flexbridge.common.config import ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.messages import MeasuredJs, OperatingState, SetpointJs, Teleop
from flexbridge.common.session import open_session
from flexbridge.demos.children import free_port
from tests.bridges.crtk_client import CrtkClient, float64_cdr
from tests.conftest import connector
from tests.processes import AS_DEPLOYED, Proc, flexbridge, wait_for

KEYS = Keys()
ROD = [0.0, 0.0, 0.0, 0.5]


class Native:
    """What the slave publishes, decoded, with the arrival time of each."""

    def __init__(self, session: Any) -> None:
        self.setpoints: list[tuple[float, SetpointJs]] = []
        self.states: list[tuple[float, OperatingState]] = []
        self.measured: list[MeasuredJs] = []
        self.teleop: list[Teleop] = []

        def keep(into: list[Any], cls: Any, stamped: bool) -> Callable[[Any], None]:
            def cb(sample: Any) -> None:
                msg = cls.decode(bytes(sample.payload.to_bytes()))
                into.append((time.monotonic(), msg) if stamped else msg)

            return cb

        self.subs = [
            session.declare_subscriber(KEYS.setpoint_js, keep(self.setpoints, SetpointJs, True)),
            session.declare_subscriber(
                KEYS.operating_state, keep(self.states, OperatingState, True)
            ),
            session.declare_subscriber(KEYS.measured_js, keep(self.measured, MeasuredJs, False)),
            session.declare_subscriber(KEYS.teleop, keep(self.teleop, Teleop, False)),
        ]

    def state(self) -> OperatingState:
        return self.states[-1][1]

    def rod(self) -> float:
        return self.measured[-1].position[3]


class Streamer:
    """servo_jv at 100 Hz from a thread, as a ROS controller publishes it."""

    def __init__(self, client: CrtkClient) -> None:
        self.client = client
        self.velocity: list[float] | None = None
        self.names: list[str] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            v = self.velocity
            if v is not None:
                self.client.servo_jv(v, names=self.names)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


REPLAY_WINDOW_S = 3.0
"""The bridge's replay window here: the first test's unstamped enable, sent at once, must
arrive inside it. At 0.6 s it did not, once, beside two hogs and the judge: it reached
the bridge later than that (and the bridge then took it, correctly)."""


@pytest.fixture
def rig(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str
) -> Iterator[tuple[Proc, CrtkClient, Native, Streamer]]:
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED))
    slave.expect("INIT -> IDLE")
    here = f"tcp/127.0.0.1:{free_port()}"
    with (
        open_session(ZenohSettings(listen=(here,), lease_ms=1000)) as ros_side,
        open_session(connector(loopback_endpoint)) as native_side,
    ):
        native = Native(native_side)
        client = CrtkClient(ros_side)
        inbound = procs(
            flexbridge(
                "ros2",
                "--inbound",
                "--replay-window-ms",
                str(int(REPLAY_WINDOW_S * 1000)),
                "--connect",
                loopback_endpoint,
                "--connect",
                here,
            )
        )
        inbound.expect("ros2: inbound and republishing")
        streamer = Streamer(client)
        try:
            yield inbound, client, native, streamer
        finally:
            streamer.close()


def summary(inbound: Proc) -> str:
    inbound.kill(2)  # SIGINT: a clean stop prints the counts
    return inbound.expect("flexbridge/lap1: accepted")


def test_a_crtk_client_enables_moves_scales_and_disables(
    rig: tuple[Proc, CrtkClient, Native, Streamer],
) -> None:
    inbound, client, native, streamer = rig
    # unstamped, at once: inside the replay window (a latched history arrives then)
    client.state_command("enable")
    inbound.expect("state_command_replay_window")
    wait_for(lambda: native.states, 5, "the slave's state")
    assert native.state().fsm_state == "IDLE"
    time.sleep(REPLAY_WINDOW_S + 0.1)  # past the window: unstamped commands are taken
    assert client.enable(5.0), "crtk's enable(): ENABLED within 5 s"
    wait_for(lambda: native.state().owner == "ros1", 5, "the slave's owner, natively")
    start = wait_for(lambda: native.measured, 5, "measured_js") and native.rod()
    streamer.velocity = ROD
    wait_for(
        lambda: any(s.velocity[3] == pytest.approx(0.5) for _, s in native.setpoints[-5:]),
        5,
        "the rod's command applied",
    )
    _, applied = native.setpoints[-1]
    assert applied.master == "ros1" and applied.seq is not None
    wait_for(lambda: native.rod() - start > 0.2, 5, "the rod turning")
    wait_for(lambda: True in client.teleop.get("following", []), 5, "ROS sees following")
    client.put("teleop/set_scale", float64_cdr(0.5))
    wait_for(lambda: native.teleop and native.teleop[-1].scale == 0.5, 5, "the scale in force")
    wait_for(
        lambda: native.setpoints[-1][1].velocity[3] == pytest.approx(0.25), 5, "the scaled rod"
    )
    wait_for(lambda: 0.5 in client.teleop.get("scale", []), 5, "ROS sees the scale")
    streamer.velocity = [0.0, 0.0, 0.0, 0.0]
    time.sleep(0.1)
    assert client.disable(5.0), "crtk's disable(): DISABLED within 5 s"
    streamer.velocity = None
    wait_for(lambda: native.state().fsm_state == "IDLE", 5, "IDLE, natively")
    # a latched enable replayed 30 s later: refused by its stamp, the slave stays IDLE
    replayed = time.monotonic()
    client.state_command("enable", stamp=time.time() - 30)
    inbound.expect("state_command_stamp")
    wait_for(lambda: native.state().stamp_mono > replayed + 0.5, 5, "a state after the replay")
    assert all(s.fsm_state == "IDLE" for _, s in native.states if s.stamp_mono > replayed)
    line = summary(inbound)
    assert "state_command_stamp 1" in line and "state_command_replay_window 1" in line
    assert "enable 1" in line and "disable 1" in line and "set_scale 1" in line


def test_wrong_joints_move_nothing_and_silence_holds_then_faults(
    rig: tuple[Proc, CrtkClient, Native, Streamer],
) -> None:
    inbound, client, native, streamer = rig
    time.sleep(REPLAY_WINDOW_S + 0.1)  # past the window: unstamped commands are taken
    assert client.enable(5.0)
    wait_for(lambda: native.state().owner == "ros1", 5, "the slave's owner, natively")
    start = wait_for(lambda: native.measured, 5, "measured_js") and native.rod()
    # another robot's names, then three velocities: refused, counted, nothing moves
    streamer.names = ["a", "b", "c", "d"]
    streamer.velocity = ROD
    inbound.expect("servo_jv_names")
    time.sleep(0.15)
    streamer.names, streamer.velocity = None, [0.0, 0.5, 0.0]
    time.sleep(0.15)
    streamer.velocity = [0.0, 0.0, 0.0, float("nan")]
    inbound.expect("servo_jv_values")
    time.sleep(0.1)
    assert native.state().fsm_state == "TELEOP"
    assert all(not any(s.velocity) for _, s in native.setpoints[-20:])
    assert abs(native.rod() - start) < 0.01
    # a valid stream moves; when it stops, the instrument is held, then faulted
    streamer.velocity = ROD
    wait_for(lambda: native.setpoints[-1][1].velocity[3] > 0.4, 5, "the rod moving")
    streamer.velocity = None
    stopped = time.monotonic()
    wait_for(lambda: native.state().fsm_state == "FAULT", 5, "the slave's FAULT")
    # judged on the slave's own stamps (CLOCK_MONOTONIC, this process's clock too): a busy
    # test process hears its subscriptions late, and not always in the slave's order
    fault = next(s for _, s in native.states if s.fsm_state == "FAULT")
    zero = [
        s.stamp_mono for _, s in native.setpoints if s.stamp_mono > stopped and not any(s.velocity)
    ]
    assert zero and zero[0] < fault.stamp_mono, "held still before the fault"
    assert any(
        zero[0] < s.stamp_mono < fault.stamp_mono and s.fsm_state == "TELEOP"
        for _, s in native.states
    ), "still TELEOP while held"
    assert fault.fault == "command_timeout" and "ros1" in fault.fault_detail
    inbound.expect("ROS silent on servo_jv")
    line = summary(inbound)
    assert "servo_jv_names" in line and "servo_jv_values" in line
