"""``flexbridge kinematics`` as a user runs it."""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flexbridge.common.kinematics import forward
from flexbridge.tools.kinematics import main

JSON_KEYS = [
    "delta_l_mm",
    "alpha_deg",
    "theta_jaw_deg",
    "theta_total_deg",
    "width_mm",
    "alpha_a_deg",
    "alpha_b_deg",
    "force_ratio",
]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


def test_at_json(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(capsys, "at", "2", "--json")
    assert status == 0
    record = json.loads(out)
    assert list(record) == JSON_KEYS
    assert record["delta_l_mm"] == 2.0
    assert record["theta_total_deg"] == pytest.approx(37.9121, abs=1e-4)
    assert record["force_ratio"] == pytest.approx(forward(2.0).force_ratio)


def test_at_text(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(capsys, "at", "2")
    assert status == 0
    assert "theta_total [deg]" in out and "37.9121" in out


def test_at_outside_reach(capsys: pytest.CaptureFixture[str]) -> None:
    status, _, err = run(capsys, "at", "13")
    assert status == 2
    assert "between -0.9000 and 12.1000 mm" in err


def test_inverse(capsys: pytest.CaptureFixture[str]) -> None:
    status, out, _ = run(capsys, "inverse", "37.91213309583069")
    assert status == 0
    assert float(out) == pytest.approx(2.0, abs=1e-6)
    status, out, _ = run(capsys, "inverse", "60", "--json")
    record = json.loads(out)
    assert math.degrees(forward(record["delta_l_mm"]).theta_total_rad) == pytest.approx(60.0)
    status, _, err = run(capsys, "inverse", "181")
    assert status == 2 and "usable range 0 to 180 deg" in err


@pytest.mark.parametrize("fmt", ["csv", "json", "md"])
def test_table_formats(capsys: pytest.CaptureFixture[str], fmt: str) -> None:
    status, out, _ = run(
        capsys, "table", "--from", "0", "--to", "2", "--step", "0.5", "--format", fmt
    )
    assert status == 0
    if fmt == "csv":
        rows = list(csv.DictReader(io.StringIO(out)))
    elif fmt == "json":
        rows = json.loads(out)
    else:
        lines = out.strip().splitlines()
        assert lines[0].startswith("| dL [mm] |") and lines[1].startswith("|---:")
        rows = [{"delta_l_mm": line.split("|")[1]} for line in lines[2:]]
    assert [float(r["delta_l_mm"]) for r in rows] == [0.0, 0.5, 1.0, 1.5, 2.0]
    if fmt != "md":
        assert list(rows[0]) == JSON_KEYS
        assert float(rows[4]["theta_total_deg"]) == pytest.approx(37.9121, abs=1e-4)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--step", "0"], "--step 0: must be > 0"),
        (["--from", "3", "--to", "1"], "--to 1 is below --from 3"),
        (["--to", "20"], "outside the linkage's geometric reach"),
        (["--step", "1e-6"], "rows: at most 100000"),
    ],
)
def test_table_rejects_bad_ranges(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    status, _, err = run(capsys, "table", *args)
    assert status == 2 and message in err


def test_geometry_from_a_slave_config(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    cfg = tmp_path / "slave.toml"
    cfg.write_text("[gripper.geometry]\nb_mm = 8.5\n")
    _, default, _ = run(capsys, "at", "2", "--json")
    _, custom, _ = run(capsys, "at", "2", "--json", "--config", str(cfg))
    assert json.loads(default)["theta_total_deg"] != json.loads(custom)["theta_total_deg"]
    cfg.write_text("[gripper.geometry]\nb_mm = 5.0\n")
    status, _, err = run(capsys, "at", "2", "--config", str(cfg))
    assert status == 2 and "b_mm = 5.0 must be longer than a_mm" in err


def test_plot_writes_a_png(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "model.png"
    status, text, _ = run(capsys, "plot", "-o", str(out))
    assert status == 0 and "wrote" in text
    assert out.read_bytes()[:8] == PNG_MAGIC and out.stat().st_size > 10_000


def test_draw_pictures_the_instrument_and_urdf_prints_its_model(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "instrument.png"
    status, text, _ = run(capsys, "draw", "-o", str(out), "--pose", "60,0,0,40")
    assert status == 0 and "wrote" in text
    assert out.read_bytes()[:8] == PNG_MAGIC and out.stat().st_size > 10_000
    status, _, err = run(capsys, "draw", "-o", str(out), "--pose", "100,0,0,40")
    assert status == 2 and "q1 0 to 90" in err
    status, text, _ = run(capsys, "urdf", "--instrument", "lap2")
    assert status == 0 and '<robot name="flexbridge_lap2">' in text
    cfg = tmp_path / "slave.toml"
    cfg.write_text("[gripper.geometry]\njaw_length_mm = 30.0\n")
    _, custom, _ = run(capsys, "urdf", "--config", str(cfg))
    assert '<origin xyz="0.03 0 0"/>' in custom and '<origin xyz="0.0223 0 0"/>' in text
    status, _, err = run(capsys, "urdf", "--instrument", "a/b")
    assert status == 2 and "--instrument a/b" in err


@pytest.mark.process
def test_plot_without_matplotlib_names_the_extra(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "from flexbridge.tools.kinematics import main\n"
        f"sys.exit(main(['plot', '-o', {str(tmp_path / 'x.png')!r}]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "pip install 'flexbridge[plot]'" in proc.stderr
    assert not (tmp_path / "x.png").exists()


@pytest.mark.process
def test_console_script_as_the_readme_shows() -> None:
    exe = shutil.which("flexbridge", path=str(Path(sys.executable).parent))
    assert exe is not None, "the flexbridge console script is not installed"
    proc = subprocess.run(
        [exe, "kinematics", "at", "3.0", "--json"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["delta_l_mm"] == 3.0


TABLE = [sys.executable, "-m", "flexbridge.tools", "kinematics", "table"]


@pytest.mark.process
def test_a_long_table_into_a_reader_that_leaves_early_ends_quietly() -> None:
    """``flexbridge kinematics table ... | head -2``: no ``Broken pipe`` error, exit 0."""
    head = subprocess.Popen(["head", "-2"], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    proc = subprocess.run(
        [*TABLE, "--from", "0", "--to", "10", "--step", "0.001"],
        stdout=head.stdin,
        stderr=subprocess.PIPE,
        text=True,
        timeout=60,
    )
    assert head.stdin is not None and head.stdout is not None
    head.stdin.close()
    first = head.stdout.read().decode().splitlines()
    head.wait(timeout=10)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert first[0].startswith("| dL [mm]")
