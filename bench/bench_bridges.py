"""What each bridge costs per message, against the recorder's, in the same run.

The slave's telemetry mix (setpoint_js, measured_js, jaw/measured_js and jaw/scissor at
100 Hz; operating_state at 10 Hz), each message handed to a sink the way a Zenoh callback
hands it:

* the recorder (JSON profile, into a temporary file): the baseline;
* the recorder, ros2 profile (CDR through rosbags);
* ``flexbridge ros2``'s republisher: CDR and a Zenoh put;
* ``flexbridge foxglove``'s live view, with one WebSocket client subscribed to every
  channel (so each message is really serialized and sent).

The last column is the share of one core at the slave's telemetry rate.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench._timing import per_call_s, table
from flexbridge.bridges.recording import recorder
from flexbridge.common.config import ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.messages import Message
from flexbridge.common.session import open_session

MIX_PER_S = 4 * 100 + 10
"""Messages per second of the slave's telemetry at its default rates."""


def _mix() -> list[tuple[str, Message]]:
    from flexbridge.console.topics import STATE_TOPICS
    from tests.messages import EXAMPLES

    picks = ["setpoint_js", "measured_js", "jaw/measured_js", "jaw/scissor"] * 10
    picks.append("operating_state")
    return [(t, EXAMPLES[STATE_TOPICS[t]]) for t in picks]


def _per_message(sink: Any, mix: list[tuple[str, Message]]) -> float:
    def once() -> None:
        for topic, msg in mix:
            sink(topic, msg)

    return per_call_s(once) / len(mix)


def _drain(ws: Any, stop: threading.Event) -> None:
    while not stop.is_set():
        try:
            ws.recv(timeout=0.1)
        except TimeoutError:
            continue
        except Exception:
            return


def _foxglove_sink(mix: list[tuple[str, Message]]) -> tuple[Any, Any]:
    """A live view with a server and a subscribed client; returns (sink, cleanup)."""
    import foxglove
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    from flexbridge.bridges.foxglove import LiveView
    from flexbridge.demos.children import free_port

    port = free_port()
    context = foxglove.Context()
    server = foxglove.start_server(host="127.0.0.1", port=port, capabilities=[], context=context)
    view = LiveView("flexbridge", context=context)
    for topic, msg in mix:  # advertise every channel before the client subscribes
        view.message("lap1", topic, time.monotonic(), msg)
    stack = contextlib.ExitStack()
    ws = stack.enter_context(
        connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")])
    )
    channels: dict[str, int] = {}
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and len(channels) < 6:
        frame = ws.recv(timeout=2)
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in msg["channels"]})
    subs = [{"id": i, "channelId": c} for i, c in enumerate(channels.values(), start=1)]
    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    time.sleep(0.2)
    stop = threading.Event()
    reader = threading.Thread(target=_drain, args=(ws, stop), daemon=True)
    reader.start()

    def cleanup() -> None:
        stop.set()
        reader.join(timeout=2)
        stack.close()
        server.stop()

    return (lambda topic, msg: view.message("lap1", topic, time.monotonic(), msg)), cleanup


def rows() -> list[list[str]]:
    """One row per sink: us per message, vs the recorder, share of a core at the mix rate."""
    from flexbridge.bridges.ros2bridge import Republisher

    mix = _mix()
    out: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        rec = recorder(Path(tmp) / "json.mcap")
        out.append(
            (
                "recorder, JSON (baseline)",
                _per_message(lambda t, m: rec.message("flexbridge", "lap1", t, m), mix),
            )
        )
        rec.finish()
        ros_rec = recorder(Path(tmp) / "ros2.mcap", profile="ros2")
        out.append(
            (
                "recorder, ros2 profile (CDR)",
                _per_message(lambda t, m: ros_rec.message("flexbridge", "lap1", t, m), mix),
            )
        )
        ros_rec.finish()
    with open_session(ZenohSettings(listen=("tcp/127.0.0.1:0",)), "replay") as session:
        got = [0]
        sub = session.declare_subscriber("ros2/**", lambda _s: got.__setitem__(0, got[0] + 1))
        rep = Republisher(session, Keys())
        out.append(("flexbridge ros2: CDR + Zenoh put", _per_message(rep.message, mix)))
        rep.close()
        sub.undeclare()  # type: ignore[no-untyped-call]
    sink, cleanup = _foxglove_sink(mix)
    try:
        out.append(("flexbridge foxglove: one client subscribed", _per_message(sink, mix)))
    finally:
        cleanup()
    base = out[0][1]
    return [
        [name, f"{t * 1e6:.1f}", f"{t / base:.2f}x", f"{t * MIX_PER_S * 100:.2f}"]
        for name, t in out
    ]


def run() -> str:
    """The table, with its heading."""
    return "\n".join(
        [
            "### Bridges: cost per telemetry message, against the recorder in the same run",
            "",
            table(
                ["sink", "per message [us]", "vs recorder", f"% of a core at {MIX_PER_S}/s"], rows()
            ),
        ]
    )


if __name__ == "__main__":
    print(run())
