"""flexbridge demo --bimanual: both hands, both instruments, one router; and its checks fail."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from flexbridge.console.bimanual import _check_hand
from flexbridge.console.procs import DemoError, Observed


def test_the_bimanual_demo_passes_end_to_end(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", "demo", "--bimanual", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    text = out.stdout
    assert "left hand -> lap1" in text and "right hand -> lap2" in text
    assert "lap2 FAULT" in text and "lap1 stayed in TELEOP" in text
    assert "commands from ['left']" in text and "commands from ['right']" in text
    assert (tmp_path / "bimanual.mcap").stat().st_size > 0


def _observed(*positions: tuple[float, float, float, float]) -> Observed:
    o = Observed()
    o.measured = [(float(i), list(p)) for i, p in enumerate(positions)]
    return o


def test_a_hand_that_moved_the_wrong_joint_fails_the_demo() -> None:
    report: list[str] = []
    bent = _observed((0, 0, 0, 0), (math.radians(30), 0, 0, 0))
    _check_hand("lap1", "left", bent, report)  # lap1's hand bends it: fine
    with pytest.raises(DemoError, match="head moved"):
        _check_hand("lap2", "right", bent, report)  # lap2's hand turns the head, not bends
    both = _observed((0, 0, 0, 0), (math.radians(30), math.radians(5), 0, 0))
    with pytest.raises(DemoError, match="head moved though no hand asked"):
        _check_hand("lap1", "left", both, report)
