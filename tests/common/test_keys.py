from __future__ import annotations

import pytest

from flexbridge.common.keys import Keys
from flexbridge.common.messages import PAYLOADS
from flexbridge.common.states import Command


def test_default_layout() -> None:
    k = Keys()
    assert k.servo_jv("m1") == "flexbridge/lap1/servo_jv/m1"
    assert k.servo_jv_all == "flexbridge/lap1/servo_jv/*"
    assert k.jaw_measured_js == "flexbridge/lap1/jaw/measured_js"
    assert k.alive_master("master1") == "flexbridge/lap1/alive/master/master1"
    assert k.alive_masters == "flexbridge/lap1/alive/master/*"
    assert k.alive_slave("abc") == "flexbridge/lap1/alive/slave/abc"
    assert k.alive("monitor", "nurse") == "flexbridge/lap1/alive/monitor/nurse"
    assert k.everything == "flexbridge/lap1/**"
    assert k.name_of("flexbridge/lap1/jaw/measured_js") == "jaw/measured_js"
    assert k.name_of("flexbridge/lap2/servo_jv/m1") is None
    assert k.last_chunk("flexbridge/lap1/servo_jv/m1", "servo_jv") == "m1"
    assert k.last_chunk("flexbridge/lap1/servo_jv/m1/x", "servo_jv") is None


def test_each_command_has_a_key_of_its_own_kind_with_the_sender_last() -> None:
    k = Keys()
    for command in (Command.ENABLE, Command.DISABLE, Command.PAUSE, Command.RESUME):
        key = k.command_key(command, "m1")
        assert key == "flexbridge/lap1/state_command/m1"
        allowed, sender = k.commands_allowed_on(key) or (frozenset(), "")
        assert command in allowed and sender == "m1"
        assert Command.ESTOP not in allowed and Command.RESET not in allowed
    assert k.command_key(Command.ESTOP, "or1") == "flexbridge/lap1/safety/estop/or1"
    assert k.command_key(Command.RESET, "or1") == "flexbridge/lap1/safety/reset/or1"
    assert k.commands_allowed_on("flexbridge/lap1/safety/estop/or1") == (
        frozenset({Command.ESTOP}),
        "or1",
    )
    assert k.commands_allowed_on("flexbridge/lap1/safety/enable/or1") is None
    assert k.commands_allowed_on("flexbridge/lap1/state_command") is None


def test_every_payload_key_is_built_here() -> None:
    k = Keys("lap2", prefix="lab/or3")
    built = {
        k.servo_jv("m").rsplit("/", 1)[0],
        k.command_key(Command.ENABLE, "m").rsplit("/", 1)[0],
        k.operating_state,
        k.measured_js,
        k.jaw_measured_js,
        k.jaw_scissor,
        k.setpoint_js,
        k.diagnostics,
        k.audit,
        k.info,
        k.link_ping,
        k.link_pong("m").rsplit("/", 1)[0],
        k.link_quality("slave").rsplit("/", 1)[0],
        k.set_scale("m").rsplit("/", 1)[0],
        k.teleop,
    }
    assert {f"lab/or3/lap2/{cls.KEY}" for cls in PAYLOADS} == built


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a$b", "x?", "a#b", "x" * 65])
def test_ids_that_would_break_key_expressions_are_rejected(bad: str) -> None:
    with pytest.raises(ValueError, match="instrument"):
        Keys(instrument=bad)
    with pytest.raises(ValueError, match="master id"):
        Keys().alive_master(bad)
    with pytest.raises(ValueError, match="master id"):
        Keys().servo_jv(bad)
    with pytest.raises(ValueError, match="sender id"):
        Keys().command_key(Command.ESTOP, bad)


@pytest.mark.parametrize("bad", ["", "/a", "a/", "a//b", "a/*", "a/**/b"])
def test_prefixes_without_wildcards(bad: str) -> None:
    with pytest.raises(ValueError, match="prefix"):
        Keys(prefix=bad)
