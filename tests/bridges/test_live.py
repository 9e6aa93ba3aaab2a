"""The live bridges, across real processes: Foxglove over its WebSocket protocol, ROS 2 CDR.

A real WebSocket client speaks the Foxglove protocol (``foxglove.sdk.v1``) to
``flexbridge foxglove``; a real Zenoh session reads ``flexbridge ros2``'s CDR and rosbags
decodes it. Neither bridge publishes on the instrument's keys.
"""

from __future__ import annotations

import json
import struct
import subprocess
import time
from collections.abc import Callable
from typing import Any

import jsonschema
import pytest
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from flexbridge.bridges.ros2types import typestore
from flexbridge.common.config import ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.session import open_session
from flexbridge.demos.children import free_port
from tests.bridges.foxglove_ws import FoxgloveClient
from tests.conftest import connector
from tests.processes import AS_DEPLOYED, Proc, flexbridge, wait_for

KEYS = Keys()


@pytest.fixture
def slave(procs: Callable[[list[str]], Proc], loopback_endpoint: str) -> str:
    proc = procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED))
    proc.expect("INIT -> IDLE")
    return loopback_endpoint


def test_every_put_says_what_it_carries(slave: str) -> None:
    seen: dict[str, str] = {}
    with open_session(connector(slave)) as s:
        s.declare_subscriber(
            f"{KEYS.base}/**", lambda x: seen.setdefault(str(x.key_expr), str(x.encoding))
        )
        wait_for(
            lambda: {KEYS.operating_state, KEYS.measured_js} <= set(seen) and len(seen) >= 5,
            10,
            "the slave's topics",
        )
    assert seen[KEYS.operating_state] == "application/msgpack;flexbridge.OperatingState.v2"
    assert seen[KEYS.measured_js] == "application/msgpack;flexbridge.MeasuredJs.v2"
    assert all(e.startswith("application/msgpack;flexbridge.") for e in seen.values())


def test_ros2_republishes_cdr_joint_states_and_never_the_instruments_keys(
    procs: Callable[[list[str]], Proc], slave: str
) -> None:
    here = f"tcp/127.0.0.1:{free_port()}"
    got: dict[str, tuple[str, bytes]] = {}
    native: list[str] = []
    # this session hears only the republisher (it listens, the republisher connects here)
    with open_session(ZenohSettings(listen=(here,), lease_ms=1000)) as s:
        s.declare_subscriber(
            "ros2/**",
            lambda x: got.setdefault(
                str(x.key_expr), (str(x.encoding), bytes(x.payload.to_bytes()))
            ),
        )
        s.declare_subscriber(f"{KEYS.prefix}/**", lambda x: native.append(str(x.key_expr)))
        ros = procs(flexbridge("ros2", "--connect", slave, "--connect", here))
        ros.expect("ros2: republishing flexbridge/lap1")
        wait_for(lambda: len(got) >= 3, 15, "the CDR copies")
        time.sleep(0.3)
    assert native == []  # nothing on the instrument's keys
    store = typestore()
    encoding, cdr = got["ros2/flexbridge/lap1/operating_state"]
    assert encoding == "application/cdr;crtk_msgs/msg/OperatingState"
    state = store.deserialize_cdr(cdr, "crtk_msgs/msg/OperatingState")
    assert (state.state, state.is_busy) == ("DISABLED", False)
    assert abs(state.header.stamp.sec - time.time()) < 60
    encoding, cdr = got["ros2/flexbridge/lap1/measured_js"]
    assert encoding == "application/cdr;sensor_msgs/msg/JointState"
    js = store.deserialize_cdr(cdr, "sensor_msgs/msg/JointState")
    assert list(js.name) == ["q1_bend", "q2_head", "q3_slider", "q4_rod"]
    assert len(js.position) == 4
    jaw = store.deserialize_cdr(
        got["ros2/flexbridge/lap1/jaw/measured_js"][1], "sensor_msgs/msg/JointState"
    )
    assert list(jaw.name) == ["jaw"]


@pytest.mark.process
def test_ros2_refuses_a_namespace_that_would_share_the_native_keys() -> None:
    done = subprocess.run(
        flexbridge("ros2", "--namespace", ""), capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    assert "must not share the native msgpack keys" in done.stderr


@pytest.mark.process
def test_foxglove_names_the_flag_a_zenoh_endpoint_belongs_to() -> None:
    done = subprocess.run(
        flexbridge("foxglove", "--listen", "tcp/127.0.0.1:7451", "--seconds", "1"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "HOST:PORT (for example 127.0.0.1:8765), not a Zenoh endpoint" in done.stderr
    assert "--zenoh-listen ENDPOINT" in done.stderr
    assert "beyond loopback" not in done.stderr  # it is loopback: the form was wrong
    helped = subprocess.run(
        flexbridge("foxglove", "--help"), capture_output=True, text=True, timeout=60
    )
    assert "Without --connect, --zenoh-listen or" in " ".join(helped.stdout.split())


def _frames(
    ws: Any,
    until: Callable[[dict[int, list[dict[str, Any]]]], bool],
    subs: dict[int, dict[str, Any]],
    timeout: float,
) -> dict[int, list[dict[str, Any]]]:
    """Binary message-data frames (opcode 1) per subscription, until ``until`` holds."""
    out: dict[int, list[dict[str, Any]]] = {}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not until(out):
        try:
            frame = ws.recv(timeout=max(0.05, deadline - time.monotonic()))
        except TimeoutError:
            break
        if isinstance(frame, str) or frame[0] != 0x01:
            continue
        sub_id, _stamp_ns = struct.unpack_from("<IQ", frame, 1)
        data = json.loads(frame[13:])
        jsonschema.validate(data, subs[sub_id])  # decodes against the advertised schema
        out.setdefault(sub_id, []).append(data)
    return out


def test_foxglove_serves_the_state_live_to_a_websocket_client(
    procs: Callable[[list[str]], Proc], slave: str
) -> None:
    port = free_port()
    server = procs(flexbridge("foxglove", "--listen", f"127.0.0.1:{port}", "--connect", slave))
    server.expect("foxglove: serving")
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")]) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        info: dict[str, Any] = {}
        channels: dict[str, dict[str, Any]] = {}
        deadline = time.monotonic() + 15
        wanted = {
            "/flexbridge/lap1/operating_state",
            "/flexbridge/lap1/state",
            "/flexbridge/lap1/measured_js",
            "/flexbridge/lap1/link/quality/slave",  # the link beside the state
        }
        while time.monotonic() < deadline and not wanted <= set(channels):
            frame = ws.recv(timeout=5)
            if not isinstance(frame, str):
                continue
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                info = msg
            elif msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        assert wanted <= set(channels)
        assert "clientPublish" not in info.get("capabilities", [])  # it takes nothing in
        subs: dict[int, dict[str, Any]] = {}
        request = []
        for i, topic in enumerate(sorted(wanted), start=1):
            ch = channels[topic]
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
            subs[i] = json.loads(ch["schema"])
            request.append({"id": i, "channelId": ch["id"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": request}))
        by_topic = {t: i for i, t in enumerate(sorted(wanted), start=1)}
        state_id = by_topic["/flexbridge/lap1/state"]
        first = _frames(ws, lambda got: len(got) == len(wanted), subs, 15)
        assert first[state_id][-1]["fsm_state"] == "IDLE"
        assert first[by_topic["/flexbridge/lap1/measured_js"]][-1]["name"][0] == "q1_bend"
        link = first[by_topic["/flexbridge/lap1/link/quality/slave"]][-1]
        assert link["observer"] == "slave" and "speed_scale" in link
        estop = subprocess.run(
            flexbridge("ctl", "estop", "--connect", slave),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert estop.returncode == 0, estop.stderr
        later = _frames(
            ws,
            lambda got: any(s["fsm_state"] == "FAULT" for s in got.get(state_id, [])),
            subs,
            15,
        )
        fault = next(s for s in later[state_id] if s["fsm_state"] == "FAULT")
        assert fault["fault"] == "estop" and fault["state"] == "FAULT"


def test_foxglove_serves_the_model_its_transforms_and_read_only_parameters(
    procs: Callable[[list[str]], Proc], slave: str
) -> None:
    port = free_port()
    server = procs(flexbridge("foxglove", "--listen", f"127.0.0.1:{port}", "--connect", slave))
    server.expect("foxglove: serving")
    base = "/flexbridge/lap1"
    three_d = [f"{base}/3d/transforms", f"{base}/3d/scene", f"{base}/3d/robot_description"]
    with FoxgloveClient(f"ws://127.0.0.1:{port}") as fox:
        assert fox.pump(lambda: set(three_d) <= set(fox.channels), 15), sorted(fox.channels)
        caps = set(fox.info["capabilities"])
        assert "parameters" in caps and "assets" in caps
        assert not caps & {"clientPublish", "services"}  # nothing that acts
        assert fox.services == {}
        schemas = {t: fox.channels[t]["schemaName"] for t in three_d}
        assert schemas[f"{base}/3d/transforms"] == "foxglove.FrameTransforms"
        assert schemas[f"{base}/3d/scene"] == "foxglove.SceneUpdate"
        fox.subscribe(three_d)  # every message is checked against its advertised schema
        assert fox.pump(lambda: set(three_d) <= set(fox.data), 15)
        frames = {t["child_frame_id"] for t in fox.data[f"{base}/3d/transforms"][-1]["transforms"]}
        assert {"lap1/rod", "lap1/flexure_6", "lap1/head", "lap1/jaw_1_tip"} <= frames
        urdf_text = fox.data[f"{base}/3d/robot_description"][-1]["data"]
        status, asset = fox.fetch_asset("package://flexbridge/lap1.urdf")
        assert status == 0 and asset.decode() == urdf_text
        assert fox.fetch_asset("package://flexbridge/../../etc/passwd.urdf")[0] != 0
        assert fox.pump(lambda: f"{base}/limits/bend_max_deg" in fox.get_parameters([]), 15)
        params = fox.get_parameters([])
        assert params[f"{base}/limits/bend_max_deg"] == 90.0
        assert params[f"{base}/state/fsm_state"] == "IDLE"
        assert f"{base}/link/speed_scale" in params
        assert params[f"{base}/estop_service"] == "not asked for"
        after = fox.set_parameters({f"{base}/limits/bend_max_deg": 10.0})
        assert after == {f"{base}/limits/bend_max_deg": 90.0}  # read-only
        assert fox.get_parameters([f"{base}/limits/bend_max_deg"]) == after
    server.expect("parameters are read-only")


@pytest.mark.process
def test_foxglove_keeps_its_websocket_on_loopback_unless_told() -> None:
    done = subprocess.run(
        flexbridge("foxglove", "--listen", "0.0.0.0:8765"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "beyond loopback" in done.stderr and "--insecure" in done.stderr


def _refused(*args: str) -> str:
    """``flexbridge ARGS``, which must exit 2 (a bad command line); its stderr."""
    done = subprocess.run(flexbridge(*args), capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stdout + done.stderr
    return done.stderr


@pytest.mark.process
def test_foxglove_offers_estop_only_on_loopback_and_as_an_identity() -> None:
    plain = _refused("foxglove", "--estop-service", "--seconds", "1")
    assert "--estop-service needs the security profile" in plain
    wide = _refused("foxglove", "--estop-service", "--listen", "0.0.0.0:8765", "--insecure")
    assert "listens on loopback only (even with --insecure)" in wide
    assert "must be above 0" in _refused("foxglove", "--3d-rate", "0")


def test_the_shipped_layout_is_generated_and_plots_only_channels_the_server_makes() -> None:
    from pathlib import Path

    from flexbridge.bridges.foxglove import layout
    from flexbridge.console.topics import TOPICS

    root = Path(__file__).resolve().parents[2]
    shipped = (root / "docs" / "foxglove" / "flexbridge-lap1.layout.json").read_text()
    assert shipped == layout(), (
        "regenerate: flexbridge foxglove --layout > docs/foxglove/flexbridge-lap1.layout.json"
    )
    values: list[str] = []
    panels: list[dict[str, Any]] = []

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            if isinstance(node.get("value"), str):
                values.append(node["value"])
            if node.get("panelType") == "ThreeDee":
                panels.append(node)
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(json.loads(shipped))
    served = {f"/flexbridge/lap1/{t}" for t in TOPICS if t not in ("servo_jv", "link/quality")}
    # the master a default configuration runs as: its panels must not stay empty
    m = "master1"
    served |= {f"/flexbridge/lap1/servo_jv/{m}", "/flexbridge/lap1/state", "/flexbridge/lap1/rtt"}
    served |= {"/flexbridge/lap1/link/quality/slave", f"/flexbridge/lap1/link/quality/{m}"}
    topics = {v.split(".", 1)[0] for v in values}
    assert topics <= served, topics - served
    assert {
        "/flexbridge/lap1/rtt",
        "/flexbridge/lap1/state",
        "/flexbridge/lap1/setpoint_js",
        "/flexbridge/lap1/servo_jv/master1",
    } <= topics
    # the 3D panel draws the scene the server makes, on the frames its transforms name
    assert len(panels) == 1
    assert set(panels[0]["config"]["topics"]) == {"/flexbridge/lap1/3d/scene"}
    assert panels[0]["config"]["followTf"] == "lap1/flexure_0"
