"""The slave side's command lines: arguments, exit codes and what they print."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from flexbridge.slave.cli import motoron_main, scan, sim_main, slave_main
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.sim.bench import SimBench
from flexbridge.tools.cli import main as flexbridge
from tests.slave.rig import FakeClock


def test_scan_finds_every_configured_board_and_nothing_else() -> None:
    bench = SimBench(SlaveConfig(), clock=FakeClock())
    bench.inject("brownout", 3.0)
    found = scan(bench)
    assert [b["address"] for b in found] == ["0x10", "0x11", "0x12"]
    assert found[0]["firmware"] == "1.04"
    assert found[0]["vin"] == pytest.approx(3.0, abs=0.05)
    assert "no_power" in found[0]["flags"]


def test_motoron_scan_sim_prints_a_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert motoron_main(["scan", "--hardware", "sim"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["address", "firmware", "VIN", "[V]", "status"]
    assert out[1].split()[:3] == ["0x10", "1.04", "11.99"]
    assert len(out) == 4


def test_motoron_scan_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    cfg = tmp_path / "slave.toml"
    cfg.write_text("[motors.rod]\nboard = 0x20\n")
    assert motoron_main(["scan", "--hardware", "sim", "--config", str(cfg), "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["address"] for x in lines] == ["0x10", "0x11", "0x20"]


def test_motoron_scan_without_an_i2c_device_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert motoron_main(["scan", "--bus", "97"]) == 1
    assert "/dev/i2c-97" in capsys.readouterr().err


def test_slave_refuses_a_bad_config_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "slave.toml"
    cfg.write_text("[loop]\nrate_hz = 5000\n")
    assert slave_main(["--config", str(cfg)]) == 2
    assert "loop.rate_hz = 5000: must be between 10 and 1000" in capsys.readouterr().err
    cfg.write_text("[body]\nhead_length_mm = 12.0\n")  # the linkage is 14.5 mm long
    assert slave_main(["--config", str(cfg)]) == 2
    assert "body.head_length_mm = 12 must exceed A + B = 14.5 mm" in capsys.readouterr().err


def test_slave_sim_remote_needs_a_bench(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert slave_main(["--hardware", "sim-remote"]) == 1
    assert "needs --sim-socket" in capsys.readouterr().err
    assert slave_main(["--hardware", "sim-remote", "--sim-socket", str(tmp_path / "none")]) == 1
    assert "no sim bench answers" in capsys.readouterr().err


def test_slave_motoron_backend_without_hardware_fails_clearly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "slave.toml"
    cfg.write_text("[boards]\nbus = 97\n")
    assert slave_main(["--hardware", "motoron", "--config", str(cfg)]) == 1
    assert "/dev/i2c-97" in capsys.readouterr().err


def test_slave_bad_endpoint_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    # the ConfigError travels to the dispatcher, which prints it on one line: exit 2
    assert flexbridge(["slave", "--listen", "localhost:7447"]) == 2
    err = capsys.readouterr().err
    assert "must be a Zenoh endpoint" in err
    assert err.startswith("flexbridge slave: error:")


def test_sim_client_without_a_bench(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert sim_main(["status", "--socket", str(tmp_path / "none")]) == 1
    assert "no sim bench answers" in capsys.readouterr().err


@pytest.mark.process
def test_sim_inject_rejects_an_unknown_fault() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", "sim", "inject", "--socket", "x", "meteor"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2
    assert "invalid choice: 'meteor'" in done.stderr
