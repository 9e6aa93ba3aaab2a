"""ROS 2's commands, from a CDR put to the slave's frame, against the native master's.

Real processes on loopback: a slave on the sim bench and ``flexbridge ros2 --inbound``;
this process stands where zenoh-bridge-ros2dds would (the inbound connects to it) and is
also a native master (flexbridge's own :class:`~flexbridge.master.actions.ActionMaster`,
the code of ``flexbridge drive``), so both paths are measured against one slave in one
run. Each path, in turn, owns the instrument and streams the rod's velocity at 100 Hz,
flipping it between +0.2 and -0.2 rad/s every 100 ms. A flip's latency is from the put
that carried it (the CDR ``servo_jv`` on the ROS key, or the native master's new action)
to the slave's stamp on the first ``setpoint_js`` that applies it: the slave stamps the
frame on CLOCK_MONOTONIC, this process's clock, so no return path is counted.

Three interleaved rounds of each path (native, ROS, native, ...), 40 flips each.

Run: ``python -m bench.bench_ros2`` (part of ``make bench``).
"""

from __future__ import annotations

import subprocess
import threading
import time
from typing import Any

import numpy as np

from bench._procs import flex, free_port, start_slave, wait_line, wait_until
from bench._timing import pct, spread, table, verdict
from flexbridge.bridges.ros2types import INBOUND_TOPICS, JOINT_STATE, STRING_STAMPED, ros_topics
from flexbridge.bridges.ros2types import typestore as ros_store
from flexbridge.common.client import request_state
from flexbridge.common.config import InstrumentSettings, ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.messages import OperatingState, SetpointJs
from flexbridge.common.session import open_session
from flexbridge.common.states import Command
from flexbridge.master.actions import ActionFeed, ActionMaster
from flexbridge.master.config import MasterConfig

ROUNDS = 3
FLIPS = 40
SPEED = 0.2
NAMES = ["q1_bend", "q2_head", "q3_slider", "q4_rod"]


class Frames:
    """The slave's setpoint_js (its stamp, the rod's velocity, the master) and its state."""

    def __init__(self) -> None:
        self.setpoints: list[tuple[float, float, str | None]] = []
        self.state: OperatingState | None = None
        self.lock = threading.Lock()

    def on_setpoint(self, sample: Any) -> None:
        sp = SetpointJs.decode(sample.payload.to_bytes())
        with self.lock:
            self.setpoints.append((sp.stamp_mono, sp.velocity[3], sp.master))

    def on_state(self, sample: Any) -> None:
        self.state = OperatingState.decode(sample.payload.to_bytes())

    def first_applying(self, after: float, value: float, master: str) -> float | None:
        with self.lock:
            for at, v, m in self.setpoints:
                if at >= after and m == master and abs(v - value) < 1e-9:
                    return at
        return None


def _header() -> Any:
    t = ros_store().types
    now = time.time()
    stamp = t["builtin_interfaces/msg/Time"](sec=int(now), nanosec=int((now % 1) * 1e9))
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id="")


def _cdr(velocity: float) -> bytes:
    store = ros_store()
    js = store.types[JOINT_STATE](
        header=_header(),
        name=NAMES,
        position=np.zeros(0),
        velocity=np.array([0.0, 0.0, 0.0, velocity]),
        effort=np.zeros(0),
    )
    return bytes(store.serialize_cdr(js, JOINT_STATE))


def _command_cdr(text: str) -> bytes:
    store = ros_store()
    msg = store.types[STRING_STAMPED](header=_header(), string=text)
    return bytes(store.serialize_cdr(msg, STRING_STAMPED))


def _flips(put: Any, frames: Frames, master: str) -> list[float]:
    """Stream at 100 Hz, flipping every 100 ms; each flip's put-to-frame latency."""
    out: list[float] = []
    value = SPEED
    flip_at = time.monotonic()
    pending: list[tuple[float, float]] = []
    next_put = time.monotonic()
    while len(out) + len(pending) < FLIPS or pending:
        now = time.monotonic()
        if now >= flip_at and len(out) + len(pending) < FLIPS:
            value = -value
            sent = time.monotonic()
            put(value)
            pending.append((sent, value))
            flip_at = now + 0.1
            next_put = sent + 0.01
        elif now >= next_put:
            put(value)
            next_put = now + 0.01
        for sent, v in list(pending):
            at = frames.first_applying(sent, v, master)
            if at is not None:
                out.append(at - sent)
                pending.remove((sent, v))
            elif time.monotonic() - sent > 2.0:
                raise RuntimeError(f"a flip from {master} never reached a frame")
        time.sleep(0.001)
    put(0.0)
    return out


def run() -> str:  # noqa: PLR0915 - one scenario, start to end
    """The table: the two paths' put-to-frame latency, three interleaved rounds each."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    here = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys()
    slave = start_slave(endpoint)
    inbound: subprocess.Popen[str] | None = None
    results: dict[str, list[list[float]]] = {"native": [], "ros": []}
    try:
        with (
            open_session(ZenohSettings(connect=(endpoint,), lease_ms=1000)) as native_zs,
            open_session(ZenohSettings(listen=(here,), lease_ms=1000)) as ros_zs,
        ):
            frames = Frames()
            native_zs.declare_subscriber(keys.setpoint_js, frames.on_setpoint)
            native_zs.declare_subscriber(keys.operating_state, frames.on_state)
            inbound = subprocess.Popen(
                flex("ros2", "--inbound", "--connect", endpoint, "--ros-connect", here),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            wait_line(inbound, "ros2: inbound and republishing")
            topics = ros_topics(keys, table=INBOUND_TOPICS)
            servo = ros_zs.declare_publisher(topics["servo_jv"].key)
            command = ros_zs.declare_publisher(topics["state_command"].key)
            cfg = MasterConfig(instrument=InstrumentSettings())
            feed = ActionFeed(None)
            native = ActionMaster(cfg, feed, 0.06)
            stop = threading.Event()
            with native.attached(native_zs):
                thread = threading.Thread(target=native.run, args=(stop,), daemon=True)
                thread.start()
                time.sleep(2.0)  # past the inbound's replay window, the link measured
                try:
                    for _ in range(ROUNDS):
                        # the native master
                        feed.offer((0.0, 0.0, 0.0, 0.0))
                        time.sleep(0.05)
                        reply = request_state(native_zs, keys, Command.ENABLE, native.id)
                        if not reply.accepted:
                            raise RuntimeError(f"native enable: {reply.reason}")
                        results["native"].append(
                            _flips(lambda v: feed.offer((0.0, 0.0, 0.0, v)), frames, native.id)
                        )
                        request_state(native_zs, keys, Command.DISABLE, native.id)
                        # ROS, through the inbound
                        servo.put(_cdr(0.0))
                        time.sleep(0.05)
                        command.put(_command_cdr("enable"))
                        wait_until(
                            lambda: frames.state is not None and frames.state.owner == "ros1",
                            5,
                            "ROS's enable",
                        )
                        results["ros"].append(_flips(lambda v: servo.put(_cdr(v)), frames, "ros1"))
                        command.put(_command_cdr("disable"))
                        wait_until(
                            lambda: frames.state is not None and frames.state.owner is None,
                            5,
                            "ROS's disable",
                        )
                finally:
                    stop.set()
                    thread.join(5)
    finally:
        for p in (inbound, slave):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
    rows = []
    for name, label in (
        ("native", "native master: its action to the frame (baseline)"),
        ("ros", "ROS 2 via --inbound: the CDR put to the frame"),
    ):
        rounds = results[name]
        rows.append(
            [
                label,
                spread([pct(r, 0.5) for r in rounds], ".2f", 1e3),
                spread([pct(r, 0.9) for r in rounds], ".2f", 1e3),
                spread([max(r) for r in rounds], ".2f", 1e3),
            ]
        )
    added = [
        pct(ros, 0.5) - pct(nat, 0.5)
        for ros, nat in zip(results["ros"], results["native"], strict=True)
    ]
    rows.append(
        [
            "ROS's added p50 (each round against its own native one)",
            spread(added, ".2f", 1e3),
            "",
            "",
        ]
    )
    worst_added = max(added)
    verdict(
        "ROS 2 via --inbound adds under 5 ms to the native master's p50, put to frame",
        worst_added < 0.005,
        f"{worst_added * 1000:.2f} ms in the worst round",
    )
    return (
        f"### ROS 2 inbound: put to frame (ms, median (min-max) of {ROUNDS} rounds, "
        f"{FLIPS} flips each)\n\n" + table(["path", "p50", "p90", "max"], rows)
    )


if __name__ == "__main__":
    print(run())
