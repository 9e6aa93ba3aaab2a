"""deploy/zenoh-bridge-ros2dds.json5: it admits exactly the instrument's routes.

zenoh-bridge-ros2dds matches each ``allow`` entry against the whole ROS name (it wraps
each in ``^...$``); publishers are ROS's topics routed to Zenoh, subscribers the topics
routed from it. Zenoh reads the file itself; the plugin's section is checked here against
the names flexbridge uses, the keys zenoh-plugin-ros2dds 1.10 knows, and the exposure.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import zenoh

from flexbridge.bridges.ros2types import DEFAULT_NAMESPACE, INBOUND_TOPICS, ros_topics
from flexbridge.common.keys import Keys
from flexbridge.common.security import endpoint_is_loopback

FILE = Path(__file__).parents[2] / "deploy" / "zenoh-bridge-ros2dds.json5"
PLUGIN_KEYS = {  # zenoh-plugin-ros2dds's Config (deny_unknown_fields), those set here
    "nodename",
    "namespace",
    "domain",
    "ros_localhost_only",
    "allow",
    "pub_priorities",
}


def conf() -> zenoh.Config:
    return zenoh.Config.from_file(str(FILE))


def admitted(patterns: list[str], name: str) -> bool:
    return any(re.fullmatch(p, name) for p in patterns)


def test_the_bridge_routes_exactly_the_instruments_topics_both_ways() -> None:
    plugin = json.loads(conf().get_json("plugins/ros2dds"))
    assert set(plugin) <= PLUGIN_KEYS
    allow = plugin["allow"]
    keys = Keys()
    inbound = {t.topic for t in ros_topics(keys, table=INBOUND_TOPICS).values()}
    outbound = {t.topic for t in ros_topics(keys).values()}
    for name in inbound:
        assert admitted(allow["publishers"], name), name
        assert not admitted(allow["subscribers"], name), name
    for name in outbound:
        assert admitted(allow["subscribers"], name), name
        assert not admitted(allow["publishers"], name), name
    # nothing else: no other topic, no other instrument, no service or action at all
    for name in (
        "/flexbridge/lap1/safety/estop",
        "/flexbridge/lap1/servo_jv_extra",
        "/flexbridge/lap2/servo_jv",
        "/cmd_vel",
        "/rosout",
        "/parameter_events",
    ):
        assert not admitted(allow["publishers"] + allow["subscribers"], name), name
    assert all(allow[k] == [] for k in ("service_servers", "service_clients"))
    assert all(allow[k] == [] for k in ("action_servers", "action_clients"))


def test_the_bridge_maps_ros_names_to_the_keys_flexbridge_uses() -> None:
    plugin = json.loads(conf().get_json("plugins/ros2dds"))
    assert plugin["namespace"].strip("/") == DEFAULT_NAMESPACE
    servo = ros_topics(Keys(), table=INBOUND_TOPICS)["servo_jv"]
    assert servo.key == plugin["namespace"].strip("/") + servo.topic


def test_the_bridge_is_reachable_from_this_machine_only() -> None:
    c = conf()
    plugin = json.loads(c.get_json("plugins/ros2dds"))
    assert plugin["ros_localhost_only"] is True
    listen = json.loads(c.get_json("listen/endpoints"))
    assert listen and all(endpoint_is_loopback(e) for e in listen)
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
