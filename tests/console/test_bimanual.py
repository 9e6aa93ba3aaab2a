"""flexbridge demo --bimanual: both hands, both instruments, one router; and its checks fail."""

from __future__ import annotations

import io
import math
import subprocess
import sys
from pathlib import Path

import pytest

from flexbridge.bridges.recording import recorder
from flexbridge.common.messages import MeasuredJs, OperatingState, ServoJv
from flexbridge.common.states import JOINT_NAMES, CrtkState, FaultCause, FsmState
from flexbridge.demos.bimanual import _check_hand, _check_recording
from flexbridge.demos.procs import DemoError, Report, judge_kill


@pytest.mark.process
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


def _observed(*positions: tuple[float, float, float, float]) -> list[list[float]]:
    return [list(p) for p in positions]


def test_a_hand_that_moved_the_wrong_joint_fails_the_demo() -> None:
    report = Report(io.StringIO())
    bent = _observed((0, 0, 0, 0), (math.radians(30), 0, 0, 0))
    _check_hand("lap1", "left", bent, report)  # lap1's hand bends it: fine
    with pytest.raises(DemoError, match="head moved"):
        _check_hand("lap2", "right", bent, report)  # lap2's hand turns the head, not bends
    both = _observed((0, 0, 0, 0), (math.radians(30), math.radians(5), 0, 0))
    with pytest.raises(DemoError, match="head moved though no hand asked"):
        _check_hand("lap1", "left", both, report)


def _recording(path: Path, lap1_bend_deg: float) -> Path:
    """Both instruments at rest, then lap1 bent by ``lap1_bend_deg`` and lap2's head turned."""
    rec = recorder(path)
    moves = {
        "lap1": ("left", (math.radians(lap1_bend_deg), 0.0, 0.0, 0.0)),
        "lap2": ("right", (0.0, math.radians(40.0), 0.0, 0.0)),
    }
    for i in range(2):
        for inst, (hand, moved) in moves.items():
            position = moved if i else (0.0, 0.0, 0.0, 0.0)
            joints = MeasuredJs(
                stamp_mono=10.0 + i,
                stamp_epoch=1.0,
                name=JOINT_NAMES,
                position=position,
                velocity=(),
                effort=(),
            )
            rec.message("flexbridge", inst, "measured_js", joints)
            command = ServoJv(
                seq=i + 1, stamp_mono=10.0 + i, master=hand, velocity=(0.0,) * 4, deadman=True
            )
            rec.message("flexbridge", inst, "servo_jv", command)
    rec.finish()
    return path


def test_the_hands_are_judged_from_the_recording_the_slaves_published(tmp_path: Path) -> None:
    report = Report(io.StringIO())
    _check_recording(_recording(tmp_path / "moved.mcap", 20.0), report)
    assert any("left hand -> lap1: bend +20.0 deg" in line for line in report)
    with pytest.raises(DemoError, match=r"lap1: bend moved \+0\.0 deg"):
        _check_recording(_recording(tmp_path / "still.mcap", 0.0), Report(io.StringIO()))


def _states(path: Path, seqs: list[int], fault_from: int, stamp: float) -> Path:
    """lap2's operating_state reports ``seqs``, in TELEOP then FAULT from seq ``fault_from``
    (stamped ``stamp`` + 0.1 s per seq after it)."""
    rec = recorder(path)
    for seq in seqs:
        faulted = seq >= fault_from
        state = OperatingState(
            stamp_mono=stamp + 0.1 * (seq - fault_from) if faulted else stamp - 0.01,
            stamp_epoch=1.0,
            seq=seq,
            state=CrtkState.FAULT if faulted else CrtkState.ENABLED,
            is_homed=True,
            is_busy=False,
            fsm_state=FsmState.FAULT if faulted else FsmState.TELEOP,
            fault=FaultCause.MASTER_LOST if faulted else None,
            fault_detail="master right's liveliness token is gone" if faulted else "",
            owner=None if faulted else "right",
            masters=() if faulted else ("right",),
        )
        rec.message("flexbridge", "lap2", "operating_state", state)
    rec.finish()
    return path


KILLED = "right master killed with SIGKILL"


def test_the_kill_is_timed_by_the_fault_the_recording_kept_whole(tmp_path: Path) -> None:
    report = Report(io.StringIO())
    kill = (100.0, 100.001)
    whole = _states(tmp_path / "whole.mcap", [1, 2, 3, 4], 3, 100.006)
    judge_kill(whole, "lap2", kill, KILLED, report, slack_s=0.020)
    assert any("lap2 FAULT master_lost 5 ms later" in line for line in report)
    # the FAULT's first report (seq 3) lost, as a starved console loses it: the next one,
    # stamped 105 ms after the kill, must not be taken for the FAULT's time
    gap = _states(tmp_path / "gap.mcap", [1, 2, 4], 3, 100.006)
    with pytest.raises(DemoError, match=r"seq 4\) are missing \(the last kept: seq 2\)"):
        judge_kill(gap, "lap2", kill, KILLED, report, slack_s=0.020)
    late = _states(tmp_path / "late.mcap", [1, 2, 3], 3, 100.2)
    with pytest.raises(DemoError, match="lap2: FAULT master_lost 199 ms after the kill"):
        judge_kill(late, "lap2", kill, KILLED, report, slack_s=0.020)
    none = _states(tmp_path / "none.mcap", [1, 2], 3, 100.0)
    with pytest.raises(DemoError, match="no FAULT reported"):
        judge_kill(none, "lap2", kill, KILLED, report, slack_s=0.020)
