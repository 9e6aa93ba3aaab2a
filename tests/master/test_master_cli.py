"""The master side's command lines, and the master's loop in-process on a scripted device."""

from __future__ import annotations

import itertools
import json
import threading
from pathlib import Path

import pytest

from flexbridge.common.messages import ServoJv
from flexbridge.common.session import open_session
from flexbridge.master.cli import spacemouse_main
from flexbridge.master.config import ButtonSettings, MasterConfig
from flexbridge.master.input import SpaceMouseInput
from flexbridge.master.node import Master
from flexbridge.master.sim import ScriptedSpaceMouse, parse_script
from flexbridge.tools.cli import main as flexbridge
from tests.conftest import connector, listener
from tests.processes import wait_for
from tests.slave.rig import FakeClock


def test_decode_json_has_normalized_and_raw_axes(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        spacemouse_main(
            ["decode", "01 64 00 9C FF 2C 01 D4 FE 0A 00 F6 FF", "030300", "1764", "--json"]
        )
        == 0
    )
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert lines[0]["kind"] == "motion"
    assert {k: lines[0][k] for k in ("tx", "ty", "tz", "rx", "ry", "rz")} == {
        "tx": 0.2857,
        "ty": -0.2857,
        "tz": 0.8571,
        "rx": -0.8571,
        "ry": 0.0286,
        "rz": -0.0286,
    }
    assert lines[0]["raw"] == {"tx": 100, "ty": -100, "tz": 300, "rx": -300, "ry": 10, "rz": -10}
    assert lines[1] == {"report": "03 03 00", "kind": "buttons", "buttons": [0, 1]}
    assert lines[2]["kind"] == "ignored"


def test_decode_rejects_what_is_not_hex(capsys: pytest.CaptureFixture[str]) -> None:
    assert spacemouse_main(["decode", "01zz"]) == 2
    assert "must be an even number of hex digits" in capsys.readouterr().err


def test_record_then_replay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    script = tmp_path / "s.toml"
    script.write_text("[[segment]]\nseconds = 0.2\ntx = 0.5\n[[segment]]\nseconds = 0.2\n")
    out = tmp_path / "rec.jsonl"
    assert (
        spacemouse_main(["record", str(out), "--input", f"sim:{script}", "--seconds", "0.35"]) == 0
    )
    records = [json.loads(x) for x in out.read_text().splitlines()]
    assert 20 < len(records) < 40  # 8 ms apart, while moving, then three zero rounds
    assert records[0]["data"] == "01af0000000000"
    assert all(b["t"] >= a["t"] for a, b in itertools.pairwise(records))
    assert "recorded" in capsys.readouterr().out
    assert spacemouse_main(["echo", "--input", f"replay:{out}", "--seconds", "0.1"]) == 0
    assert "tx +0.500" in capsys.readouterr().out


def test_master_refuses_a_bad_input_spec(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # a ConfigError travels to the dispatcher, which prints it on one line: exit 2
    assert flexbridge(["master", "--input", "joystick"]) == 2
    assert "must be spacemouse, sim:FILE or replay:FILE" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[[segment]]\nseconds = -1\n")
    assert flexbridge(["master", "--input", f"sim:{bad}"]) == 2
    assert "segment 1: seconds = -1" in capsys.readouterr().err
    assert flexbridge(["master", "--id", "a/b", "--input", f"sim:{bad}"]) == 2
    assert "flexbridge master: error: --id a/b" in capsys.readouterr().err


def master_on(text: str, cfg: MasterConfig | None = None) -> tuple[Master, FakeClock]:
    clock = FakeClock()
    dev = ScriptedSpaceMouse(
        parse_script(text), clock, sleep=lambda s: setattr(clock, "t", clock.t + s)
    )
    source = SpaceMouseInput(lambda: dev, clock=clock)
    return Master(cfg or MasterConfig(), source, clock=clock), clock


def step(master: Master, clock: FakeClock, seconds: float) -> None:
    end = clock.t + seconds
    while clock.t < end:
        clock.t += 0.005
        master.source.read(0)
        master.update(clock.t)
        if master.source.buttons != master._buttons:
            master._buttons_changed()


def test_a_held_deadman_button_gates_the_deadman_flag() -> None:
    cfg = MasterConfig(buttons=ButtonSettings(enable="", disable="", deadman="left"))
    text = (
        "[[segment]]\nseconds = 0.3\ntz = -0.5\n"
        '[[segment]]\nseconds = 0.3\ntz = -0.5\nbuttons = ["left"]\n'
    )
    master, clock = master_on(text, cfg)
    step(master, clock, 0.25)
    assert master.velocity[2] > 0
    assert not master.deadman
    step(master, clock, 0.2)
    assert master.deadman


def test_enable_is_asked_only_at_neutral() -> None:
    text = """
[[segment]]
seconds = 0.1
rz = 0.5
[[segment]]
seconds = 0.2
rz = 0.5
buttons = ["left"]
[[segment]]
seconds = 0.2
[[segment]]
seconds = 0.2
buttons = ["left"]
"""
    master, clock = master_on(text)
    step(master, clock, 0.25)
    assert list(master._requests) == []
    assert "not at neutral" in master.slave.last_reply
    step(master, clock, 0.4)
    assert [str(c) for c in master._requests] == ["enable"]


def test_without_a_device_the_master_publishes_zero_released(loopback_endpoint: str) -> None:
    def nothing() -> ScriptedSpaceMouse:
        raise OSError(2, "no such device")

    master = Master(MasterConfig(), SpaceMouseInput(nothing, reconnect_s=0.05))
    received: list[ServoJv] = []
    stop = threading.Event()
    with (
        open_session(listener(loopback_endpoint)) as a,
        open_session(connector(loopback_endpoint)) as b,
    ):
        b.declare_subscriber(
            master.keys.servo_jv(master.id),
            lambda s: received.append(ServoJv.decode(s.payload.to_bytes())),
        )
        with master.attached(a):
            loop = threading.Thread(target=master.run, args=(stop,))
            loop.start()
            # 100 Hz, device or not: the slave's watchdog stays fed (counted, not timed: on a
            # busy machine the subscription takes a while to reach the master)
            wait_for(lambda: len(received) > 20, 10.0, "the master's zeros without a device")
            stop.set()
            loop.join(timeout=5)
    assert len(received) > 20
    assert all(c.velocity == (0.0,) * 4 and not c.deadman for c in received)
    assert "no such device" in master.source.problem
