"""Configuration loading: defaults, overrides and errors that name file, key, value, range."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flexbridge.common.config import load, load_section, loads, to_dict, to_toml
from flexbridge.common.errors import ConfigError
from flexbridge.common.kinematics import GripperGeometry
from flexbridge.master.config import MasterConfig
from flexbridge.slave.config import SlaveConfig
from flexbridge.tools.config import main as config_main


def write(tmp_path: Path, text: str, name: str = "slave.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_defaults_without_a_file() -> None:
    cfg = load(SlaveConfig)
    assert cfg.watchdog.command_timeout_ms == 100
    assert cfg.loop.rate_hz == 200.0
    assert cfg.instrument.id == "lap1"
    assert cfg.zenoh.multicast_scouting is False
    assert cfg.gripper.geometry == GripperGeometry()


def test_a_file_changes_only_what_it_names(tmp_path: Path) -> None:
    path = write(tmp_path, "[watchdog]\ncommand_timeout_ms = 250\n[gripper.geometry]\nb_mm = 8.5\n")
    cfg = load(SlaveConfig, path)
    assert cfg.watchdog.command_timeout_ms == 250
    assert cfg.gripper.geometry.b_mm == 8.5
    assert cfg.gripper.geometry.a_mm == 6.5
    assert cfg.motors.gripper == SlaveConfig().motors.gripper
    # sections that share a schema keep their own defaults
    assert cfg.motors.flexion.transmission.units_per_output_rev == pytest.approx(18.8495559)
    assert cfg.motors.head.transmission.units_per_output_rev == 360.0
    assert (cfg.motors.rod.board, cfg.motors.rod.channel) == (0x12, 1)


def test_error_names_file_key_value_and_range(tmp_path: Path) -> None:
    path = write(tmp_path, "[watchdog]\ncommand_timeout_ms = -5\n")
    with pytest.raises(ConfigError) as e:
        load(SlaveConfig, path)
    assert str(e.value) == f"{path}: watchdog.command_timeout_ms = -5: must be between 10 and 2000"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[watchdog]\ncomand_timeout_ms = 100\n",
            r"watchdog.comand_timeout_ms: unknown key "
            r"\(did you mean watchdog.command_timeout_ms\?\)",
        ),
        ("[watchdg]\n", r"watchdg: unknown key \(did you mean watchdog\?\)"),
        (
            '[watchdog]\ncommand_timeout_ms = "fast"\n',
            'command_timeout_ms = "fast": must be an integer',
        ),
        ("[watchdog]\ncommand_timeout_ms = 1.5\n", "command_timeout_ms = 1.5: must be an integer"),
        ("[loop]\nrate_hz = true\n", "loop.rate_hz = true: must be a number"),
        ("[loop]\nrate_hz = 5000\n", "loop.rate_hz = 5000: must be between 10 and 1000"),
        ("[loop]\nrate_hz = nan\n", "loop.rate_hz = nan: must be between 10 and 1000"),
        (
            '[zenoh]\nmode = "broker"\n',
            'zenoh.mode = "broker": must be one of "", "peer", "client", "router"',
        ),
        ('[zenoh]\nlisten = "tcp/1.2.3.4:1"\n', "zenoh.listen = .*must be a list of strings"),
        (
            '[zenoh]\nlisten = ["localhost:7447"]\n',
            'item "localhost:7447": must be a Zenoh endpoint',
        ),
        ("watchdog = 3\n", "watchdog = 3: must be a table"),
        ('[instrument]\nid = "lap/1"\n', 'instrument.id = "lap/1": must be 1-64'),
        ('[instrument]\nprefix = "a/*"\n', 'instrument.prefix = "a/\\*": must be'),
        (
            "[gripper.geometry]\nb_mm = 6.0\n",
            "gripper.geometry: b_mm = 6.0 must be longer than a_mm",
        ),
        (
            "[motors.gripper.transmission]\ndirection = 0\n",
            "motors.gripper.transmission.direction = 0: must be one of 1, -1",
        ),
        (
            "[motors.rod]\nboard = 0x10\nchannel = 2\n",
            "motors: rod and extension both on board 0x10 channel 2",
        ),
        (
            "[motors.head]\nenabled = false\n",
            "head.enabled = false: only extension can be left out",
        ),
        ("[motors.rod]\nencoder_a = 5\n", "rod and flexion both use GPIO line 5"),
        (
            "[boards]\ncommand_timeout_ms = 30\n",
            "boards.command_timeout_ms = 30 must be at least twice",
        ),
        ('[boards]\nerror_response = "stop"\n', "must be one of"),
        ("[watchdog\n", "not valid TOML"),
    ],
)
def test_bad_files_are_rejected_clearly(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as e:
        loads(SlaveConfig, text, label="slave.toml")
    assert str(e.value).startswith("slave.toml: ")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read the configuration"):
        load(SlaveConfig, tmp_path / "absent.toml")


@pytest.mark.parametrize("schema", [SlaveConfig, MasterConfig])
def test_show_output_reads_back_unchanged(schema: type) -> None:
    cfg = schema()
    assert loads(schema, to_toml(cfg)) == cfg


def test_show_output_of_a_changed_config_reads_back(tmp_path: Path) -> None:
    path = write(tmp_path, '[zenoh]\nconnect = ["tcp/10.0.0.2:7447"]\nlease_ms = 500\n')
    cfg = load(SlaveConfig, path)
    assert loads(SlaveConfig, to_toml(cfg)) == cfg


def test_load_section_reads_one_table_of_a_role_file(tmp_path: Path) -> None:
    path = write(tmp_path, "[gripper.geometry]\nl0_mm = 14.0\n[unrelated]\nx = 1\n")
    assert load_section(GripperGeometry, path, "gripper.geometry").l0_mm == 14.0
    bad = write(tmp_path, "[gripper.geometry]\nl0_mm = -1\n", "bad.toml")
    with pytest.raises(
        ConfigError, match=r"bad.toml: gripper.geometry.l0_mm = -1: must be between"
    ):
        load_section(GripperGeometry, bad, "gripper.geometry")


def test_master_id_must_be_a_key_chunk() -> None:
    with pytest.raises(ConfigError, match=r'master.toml: master\.id = "a b": must be 1-64'):
        loads(MasterConfig, '[master]\nid = "a b"\n', label="master.toml")


def test_config_show_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, "[master]\npublish_rate_hz = 50\n", "master.toml")
    assert config_main(["show", "master", "--config", str(path), "--format", "json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["master"]["publish_rate_hz"] == 50.0
    assert shown == to_dict(load(MasterConfig, path))
    assert config_main(["show", "slave"]) == 0
    assert "command_timeout_ms = 100" in capsys.readouterr().out


def test_config_show_cli_reports_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, "[watchdog]\ncommand_timeout_ms = -5\n")
    assert config_main(["show", "slave", "--config", str(path)]) == 2
    assert (
        "watchdog.command_timeout_ms = -5: must be between 10 and 2000" in capsys.readouterr().err
    )
