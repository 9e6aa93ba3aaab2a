"""A Foxglove WebSocket client for the tests: the protocol (``foxglove.sdk.v1``) by hand.

Text frames are JSON (``serverInfo``, ``advertise``, ``advertiseServices``,
``parameterValues``, ``serviceCallFailure``, ...); binary frames start with an opcode:
1 message data, 3 a service call's response, 4 a fetched asset. Written from the
protocol's specification, not from any client's code.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable
from typing import Any

import jsonschema
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

PROTOCOL = Subprotocol("foxglove.sdk.v1")


class FoxgloveClient:
    """One connection: what the server advertised, and the calls a Foxglove app makes."""

    def __init__(self, url: str) -> None:
        """Connect with the protocol's subprotocol."""
        self._connection = connect(url, subprotocols=[PROTOCOL])
        self.ws: ClientConnection = self._connection.__enter__()
        self.info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        self.texts: list[dict[str, Any]] = []
        self.binary: list[bytes] = []
        self._subs: dict[int, Any] = {}
        """Each subscription's validator, built once from the advertised schema (building
        one per message would make a busy client fall behind the frames)."""
        self._sub_topic: dict[int, str] = {}
        self.data: dict[str, list[dict[str, Any]]] = {}

    def close(self) -> None:
        """Close the connection."""
        self._connection.__exit__(None, None, None)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _take(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            op = msg.get("op")
            if op == "serverInfo":
                self.info = msg
            elif op == "advertise":
                self.channels.update({c["topic"]: c for c in msg["channels"]})
            elif op == "advertiseServices":
                self.services.update({s["name"]: s for s in msg["services"]})
            elif op == "unadvertiseServices":
                gone = set(msg["serviceIds"])
                self.services = {n: s for n, s in self.services.items() if s["id"] not in gone}
            self.texts.append(msg)
            return
        if frame[0] == 0x01:
            sub_id, _stamp_ns = struct.unpack_from("<IQ", frame, 1)
            data = json.loads(frame[13:])
            self._subs[sub_id].validate(data)  # against the advertised schema
            self.data.setdefault(self._sub_topic[sub_id], []).append(data)
        else:
            self.binary.append(frame)

    def pump(self, until: Callable[[], bool], timeout: float) -> bool:
        """Read frames until ``until()`` holds or ``timeout`` passes; whether it held."""
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                self._take(self.ws.recv(timeout=max(0.05, min(left, 0.5))))
            except TimeoutError:
                continue
        return True

    def subscribe(self, topics: list[str]) -> None:
        """Subscribe to advertised topics (their messages land in :attr:`data`)."""
        request = []
        for topic in topics:
            ch = self.channels[topic]
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
            sub_id = len(self._subs) + 1
            schema = json.loads(ch["schema"])
            validator = jsonschema.validators.validator_for(schema)
            validator.check_schema(schema)
            self._subs[sub_id] = validator(schema)
            self._sub_topic[sub_id] = topic
            request.append({"id": sub_id, "channelId": ch["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": request}))

    def get_parameters(self, names: list[str], timeout: float = 10) -> dict[str, Any]:
        """``getParameters``: name -> value."""
        rid = f"get-{time.monotonic_ns()}"
        self.ws.send(json.dumps({"op": "getParameters", "parameterNames": names, "id": rid}))
        return self._parameter_values(rid, timeout)

    def set_parameters(self, values: dict[str, Any], timeout: float = 10) -> dict[str, Any]:
        """``setParameters``; the values the server answers with."""
        rid = f"set-{time.monotonic_ns()}"
        params = [{"name": n, "value": v} for n, v in values.items()]
        self.ws.send(json.dumps({"op": "setParameters", "parameters": params, "id": rid}))
        return self._parameter_values(rid, timeout)

    def _parameter_values(self, rid: str, timeout: float) -> dict[str, Any]:
        """The ``parameterValues`` answering request ``rid``: name -> value."""
        found: list[dict[str, Any]] = []

        def answered() -> bool:
            found.extend(
                m for m in self.texts if m.get("op") == "parameterValues" and m.get("id") == rid
            )
            return bool(found)

        assert self.pump(answered, timeout), "no parameterValues"
        return {p["name"]: p.get("value") for p in found[0]["parameters"]}

    def fetch_asset(self, uri: str, timeout: float = 10) -> tuple[int, bytes]:
        """``fetchAsset``: (status, data or the error's text); status 0 is success."""
        rid = len(self.binary) + 1000
        self.ws.send(json.dumps({"op": "fetchAsset", "uri": uri, "requestId": rid}))
        got: list[tuple[int, bytes]] = []

        def answered() -> bool:
            for frame in self.binary:
                if frame[0] == 0x04 and struct.unpack_from("<I", frame, 1)[0] == rid:
                    status = frame[5]
                    (n,) = struct.unpack_from("<I", frame, 6)
                    text = frame[10 : 10 + n]
                    got.append((status, frame[10 + n :] if status == 0 else text))
            return bool(got)

        assert self.pump(answered, timeout), "no fetchAsset response"
        return got[0]

    def call_service(self, name: str, request: Any, timeout: float = 15) -> dict[str, Any]:
        """Call a service with a JSON request; its JSON response (or the failure's message)."""
        service = self.services[name]
        call_id = int(time.monotonic_ns() % 2**31)
        encoding = b"json"
        frame = (
            bytes([0x02])
            + struct.pack("<III", service["id"], call_id, len(encoding))
            + encoding
            + json.dumps(request).encode()
        )
        self.ws.send(frame)
        got: list[dict[str, Any]] = []

        def answered() -> bool:
            for frame in self.binary:
                if frame[0] == 0x03:
                    _sid, cid, n = struct.unpack_from("<III", frame, 1)
                    if cid == call_id:
                        got.append(json.loads(frame[13 + n :]))
            for m in self.texts:
                if m.get("op") == "serviceCallFailure" and m.get("callId") == call_id:
                    got.append({"failure": m.get("message")})
            return bool(got)

        assert self.pump(answered, timeout), f"no answer from {name}"
        return got[0]
