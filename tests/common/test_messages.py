"""The wire contract: round trips, strict rejection, and the never-anything-else property."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexbridge.common.errors import ProtocolError
from flexbridge.common.messages import (
    PAYLOADS,
    SCHEMA_VERSION,
    Diagnostics,
    Info,
    JawMeasuredJs,
    MeasuredJs,
    Message,
    OperatingState,
    ServoJv,
    SetpointJs,
    StateCommand,
    StateCommandReply,
)
from flexbridge.common.states import (
    CrtkState,
    FaultCause,
    FsmState,
    crtk_view,
)
from tests.messages import EXAMPLES, operating_state


def test_every_payload_has_an_example() -> None:
    assert set(EXAMPLES) == set(PAYLOADS)


@pytest.mark.parametrize("cls", PAYLOADS, ids=lambda c: c.__name__)
def test_round_trip(cls: type[Message]) -> None:
    msg = EXAMPLES[cls]
    data = msg.encode()
    assert cls.decode(data) == msg
    wire = msgpack.unpackb(data)
    assert wire["v"] == SCHEMA_VERSION
    assert isinstance(wire, dict)


def _mutate(cls: type[Message], **changes: Any) -> bytes:
    wire = EXAMPLES[cls].to_wire()
    wire.update(changes)
    data: bytes = msgpack.packb(wire)
    return data


@pytest.mark.parametrize(
    ("cls", "payload", "message"),
    [
        (ServoJv, b"", "not a msgpack payload"),
        (ServoJv, b"\xc1", "not a msgpack payload"),
        (ServoJv, b"\x92\x01", "not a msgpack payload"),  # truncated array
        (ServoJv, msgpack.packb([1, 2, 3]), "must be a msgpack map"),
        (ServoJv, _mutate(ServoJv, v=1), "wire version v = 1: this build speaks wire v2"),
        (ServoJv, _mutate(ServoJv, v=3), "v3 is an older or newer flexbridge"),
        (ServoJv, _mutate(ServoJv, v=True), "wire version v = True"),
        (ServoJv, _mutate(ServoJv, v=2.0), "wire version v = 2.0: .*must be that integer"),
        (ServoJv, _mutate(ServoJv, v="2"), "wire version v = '2'"),
        (ServoJv, _mutate(ServoJv, velocity=[0.0, 0.0, 0.0]), r"velocity = .*must have 4 items"),
        (
            ServoJv,
            _mutate(ServoJv, velocity=[math.nan, 0.0, 0.0, 0.0]),
            r"velocity\[0\] = nan: must be finite",
        ),
        (ServoJv, _mutate(ServoJv, velocity=[0.0, math.inf, 0.0, 0.0]), r"velocity\[1\] = inf"),
        (
            ServoJv,
            _mutate(ServoJv, velocity=[0.0, 0.0, 0.5, 0.0]),
            r"velocity\[2\] = 0.5: must be between",
        ),
        (
            ServoJv,
            _mutate(ServoJv, velocity=[True, 0.0, 0.0, 0.0]),
            r"velocity\[0\] = True: must be a number",
        ),
        (ServoJv, _mutate(ServoJv, seq=-1), "seq = -1: must be between 0"),
        (ServoJv, _mutate(ServoJv, seq=1.0), "seq = 1.0: must be an integer"),
        (ServoJv, _mutate(ServoJv, master="a/b"), "master = 'a/b': must be an id"),
        (ServoJv, _mutate(ServoJv, master="**"), "master = '\\*\\*': must be an id"),
        (ServoJv, _mutate(ServoJv, deadman=1), "deadman = 1: must be true or false"),
        (ServoJv, _mutate(ServoJv, stamp_mono=-1.0), "stamp_mono = -1.0: must be between 0"),
        (ServoJv, _mutate(ServoJv, extra=1), "unknown 'extra'"),
        (
            ServoJv,
            msgpack.packb({"v": 2, "seq": 1}),
            "missing deadman, master, stamp_mono, velocity",
        ),
        (
            StateCommand,
            _mutate(StateCommand, command="launch"),
            "command = 'launch': must be one of enable",
        ),
        (
            StateCommandReply,
            _mutate(StateCommandReply, accepted=False, reason=""),
            "a refused command must say why",
        ),
        (
            OperatingState,
            _mutate(OperatingState, state="FAULT"),
            "state = FAULT contradicts fsm_state = TELEOP",
        ),
        (
            StateCommandReply,
            _mutate(StateCommandReply, state="ENABLED"),
            "contradicts fsm_state = IDLE",
        ),
        (JawMeasuredJs, _mutate(JawMeasuredJs, name=["gripper"]), r"must be \['jaw'\]"),
        (JawMeasuredJs, _mutate(JawMeasuredJs, position=[0.1, 0.2]), "at most 1 items"),
        (OperatingState, _mutate(OperatingState, fault="estop"), "set in FAULT and only there"),
        (OperatingState, _mutate(OperatingState, owner=None), "TELEOP always has an owning master"),
        (OperatingState, _mutate(OperatingState, is_busy=True), "true in INIT and only there"),
        (MeasuredJs, _mutate(MeasuredJs, name=["a", "b", "c", "d"]), "name = .*must be"),
        (MeasuredJs, _mutate(MeasuredJs, position=[0.0, 0.0]), "must have 4 items or none"),
        (MeasuredJs, _mutate(MeasuredJs, position=[4.0, 0.0, 0.0, 0.0]), r"position\[0\] = 4.0"),
        (SetpointJs, _mutate(SetpointJs, seq=None), "echoed together"),
        (SetpointJs, _mutate(SetpointJs, limited=[0, 0, 0, 0]), r"limited\[0\] = 0"),
        (Diagnostics, _mutate(Diagnostics, counters={"x": -1}), r"counters\['x'\] = -1"),
        (
            Diagnostics,
            _mutate(
                Diagnostics, boards=[{"address": 200, "status_flags": 0, "vin": 1.0, "errors": 0}]
            ),
            r"boards\[0\]\..*address = 200",
        ),
        (Diagnostics, _mutate(Diagnostics, boards=[{"address": 16}]), r"boards\[0\]\..*missing"),
        (Info, _mutate(Info, config={"a": math.nan}), r"config.a = nan"),
        (Info, _mutate(Info, config=["not", "a", "map"]), "config = .*must be a map"),
    ],
)
def test_bad_payloads_raise_protocol_error_with_a_reason(
    cls: type[Message], payload: bytes, message: str
) -> None:
    with pytest.raises(ProtocolError, match=message):
        cls.decode(payload)


def test_oversized_payload_is_rejected_before_unpacking() -> None:
    with pytest.raises(ProtocolError, match="exceeds 4096"):
        ServoJv.decode(b"\x00" * 5000)


def test_deeply_nested_tree_is_rejected() -> None:
    node: Any = 1
    for _ in range(20):
        node = {"k": node}
    with pytest.raises(ProtocolError, match="deeper than 8"):
        Info.decode(_mutate(Info, model=node))


@pytest.mark.parametrize("depth", [100, 1000, 5000])
def test_a_hostile_nesting_is_a_protocol_error_not_a_recursion_error(depth: int) -> None:
    """A payload nested a thousand deep once raised RecursionError out of decode."""
    node: Any = 0
    for _ in range(depth):
        node = [node]
    for cls in (ServoJv, StateCommand, Info, Diagnostics):
        wire = EXAMPLES[cls].to_wire()
        for key in wire:
            if key == "v":
                continue
            try:
                payload = msgpack.packb({**wire, key: node})
            except (ValueError, RecursionError):
                continue  # msgpack itself will not nest that deep: nothing to send
            if len(payload) > cls.MAX_BYTES:
                continue
            with pytest.raises(ProtocolError):
                cls.decode(payload)


def test_construction_validates_too() -> None:
    with pytest.raises(ProtocolError, match="velocity"):
        ServoJv(seq=1, stamp_mono=0.0, master="m", velocity=(math.nan, 0, 0, 0), deadman=False)


def test_integers_are_accepted_for_floats() -> None:
    msg = ServoJv.decode(_mutate(ServoJv, velocity=[0, 0, 0, 1], stamp_mono=3))
    assert msg.velocity == (0.0, 0.0, 0.0, 1.0)
    assert isinstance(msg.stamp_mono, float)
    assert not msg.is_neutral


def test_crtk_view() -> None:
    assert crtk_view(FsmState.INIT) == (CrtkState.DISABLED, True)
    assert crtk_view(FsmState.IDLE) == (CrtkState.DISABLED, False)
    assert crtk_view(FsmState.TELEOP) == (CrtkState.ENABLED, False)
    assert crtk_view(FsmState.TELEOP, paused=True) == (CrtkState.PAUSED, False)
    assert crtk_view(FsmState.FAULT) == (CrtkState.FAULT, False)


def test_fault_state_carries_its_cause() -> None:
    msg = operating_state(
        state=CrtkState.FAULT,
        is_homed=False,
        fsm_state=FsmState.FAULT,
        fault=FaultCause.COMMAND_TIMEOUT,
        fault_detail="no servo_jv for 100 ms",
    )
    decoded = OperatingState.decode(msg.encode())
    assert decoded.fault is FaultCause.COMMAND_TIMEOUT
    assert msgpack.unpackb(msg.encode())["fault"] == "command_timeout"


# --- properties: anything in, a valid message or ProtocolError out ---

msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda children: (
        st.lists(children, max_size=5)
        | st.dictionaries(st.text(max_size=10) | st.binary(max_size=4), children, max_size=5)
    ),
    max_leaves=20,
)


def _decode_or_protocol_error(cls: type[Message], payload: bytes) -> None:
    try:
        msg = cls.decode(payload)
    except ProtocolError:
        return
    assert isinstance(msg, cls)
    assert cls.decode(msg.encode()) == msg  # whatever decodes is valid and re-encodes


@pytest.mark.parametrize("cls", PAYLOADS, ids=lambda c: c.__name__)
@given(payload=st.binary(max_size=200))
def test_arbitrary_bytes(cls: type[Message], payload: bytes) -> None:
    _decode_or_protocol_error(cls, payload)


@pytest.mark.parametrize("cls", PAYLOADS, ids=lambda c: c.__name__)
@given(value=msgpack_values)
def test_arbitrary_msgpack_values(cls: type[Message], value: Any) -> None:
    _decode_or_protocol_error(cls, msgpack.packb(value, use_bin_type=True))


@pytest.mark.parametrize("cls", PAYLOADS, ids=lambda c: c.__name__)
@settings(suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_one_field_replaced_by_anything(cls: type[Message], data: st.DataObject) -> None:
    """Near-valid payloads: a real message with one field swapped for an arbitrary value."""
    wire = EXAMPLES[cls].to_wire()
    key = data.draw(st.sampled_from(sorted(wire)))
    wire[key] = data.draw(msgpack_values)
    _decode_or_protocol_error(cls, msgpack.packb(wire, use_bin_type=True))
