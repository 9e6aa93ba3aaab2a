from __future__ import annotations

import pytest

from flexbridge.common.keys import Keys
from flexbridge.common.messages import PAYLOADS


def test_default_layout() -> None:
    k = Keys()
    assert k.servo_jv == "flexbridge/lap1/servo_jv"
    assert k.jaw_measured_js == "flexbridge/lap1/jaw/measured_js"
    assert k.alive_master("master1") == "flexbridge/lap1/alive/master/master1"
    assert k.alive_masters == "flexbridge/lap1/alive/master/*"
    assert k.everything == "flexbridge/lap1/**"
    assert k.name_of("flexbridge/lap1/jaw/measured_js") == "jaw/measured_js"
    assert k.name_of("flexbridge/lap2/servo_jv") is None


def test_every_payload_key_is_built_here() -> None:
    k = Keys("lap2", prefix="lab/or3")
    built = {
        k.servo_jv,
        k.state_command,
        k.operating_state,
        k.measured_js,
        k.jaw_measured_js,
        k.setpoint_js,
        k.diagnostics,
        k.info,
    }
    assert {f"lab/or3/lap2/{cls.KEY}" for cls in PAYLOADS} == built


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a$b", "x?", "a#b", "x" * 65])
def test_ids_that_would_break_key_expressions_are_rejected(bad: str) -> None:
    with pytest.raises(ValueError, match="instrument"):
        Keys(instrument=bad)
    with pytest.raises(ValueError, match="master id"):
        Keys().alive_master(bad)


@pytest.mark.parametrize("bad", ["", "/a", "a/", "a//b", "a/*", "a/**/b"])
def test_prefixes_without_wildcards(bad: str) -> None:
    with pytest.raises(ValueError, match="prefix"):
        Keys(prefix=bad)
