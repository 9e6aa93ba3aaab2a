"""The helper programs' Zenoh configuration: one endpoint, no scouting."""

from __future__ import annotations

import json

import zenoh


def config(endpoint: str, *, listen: bool, mode: str = "peer") -> zenoh.Config:
    """A session in ``mode`` that listens on ``endpoint`` (``listen``) or connects to it."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps([endpoint] if listen else []))
    if not listen:
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf
