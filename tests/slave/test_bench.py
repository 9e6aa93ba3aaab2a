"""The motor bank over the sim bench, the bench's own behaviour and its socket link."""

from __future__ import annotations

import errno
import io
import json
from pathlib import Path

import pytest
from smbus2 import i2c_msg

from flexbridge.common.states import FaultCause
from flexbridge.slave.board_status import fault_from_status
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.i2c import LoggingBus
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.errors import MotorBusError
from flexbridge.slave.motors import MotorBank, is_nack
from flexbridge.slave.sim.bench import InjectError, SimBench
from flexbridge.slave.sim.remote import BenchLinkError, BenchServer, RemoteBench
from tests.slave.rig import FakeClock

CFG = SlaveConfig()
S = p.Status


@pytest.mark.parametrize(
    ("flags", "vin", "cause"),
    [
        (0, 12.0, None),
        (int(S.MOTOR_DRIVING | S.MOTOR_OUTPUT_ENABLED), 12.0, None),
        (int(S.RESET), 12.0, FaultCause.BOARD_RESET),
        (int(S.MOTOR_FAULTING), 12.0, FaultCause.MOTOR_FAULT),
        (int(S.NO_POWER_LATCHED), 3.0, FaultCause.NO_POWER),
        (0, 8.0, FaultCause.LOW_VIN),
        (int(S.COMMAND_TIMEOUT_LATCHED), 12.0, FaultCause.LATCHED_ERROR),
        (int(S.CRC_ERROR), 12.0, FaultCause.LATCHED_ERROR),
        (int(S.RESET | S.CRC_ERROR), 12.0, FaultCause.BOARD_RESET),
    ],
)
def test_status_flags_name_their_fault(flags: int, vin: float, cause: FaultCause | None) -> None:
    found = fault_from_status(flags, vin, 9.0)
    assert (found[0] if found else None) is cause


def bank_on_bench() -> tuple[MotorBank, SimBench, FakeClock, io.StringIO]:
    clock = FakeClock()
    bench = SimBench(CFG, clock=clock)
    log = io.StringIO()
    bank = MotorBank(LoggingBus(bench, log, clock=clock), CFG)
    bank.configure()
    return bank, bench, clock, log


def writes(log: io.StringIO) -> list[dict[str, object]]:
    lines = [json.loads(line) for line in log.getvalue().splitlines()]
    log.seek(0)
    log.truncate()
    return [x for x in lines if x["op"] == "write"]


def test_speeds_are_sent_on_change_and_on_keepalive_only() -> None:
    bank, bench, clock, log = bank_on_bench()
    writes(log)
    assert bank.command({"gripper": 300}, clock.t) == 3  # first frame to every board
    frames = writes(log)
    assert [f["addr"] for f in frames] == [0x10, 0x11, 0x12]
    assert bytes.fromhex(str(frames[1]["data"])) == p.set_all_speeds([0, 300])
    clock.t += 0.005
    assert bank.command({"gripper": 300}, clock.t) == 0  # unchanged, keep-alive not due
    assert bank.command({"gripper": 200}, clock.t) == 1  # changed: that board only
    clock.t += 0.021
    assert bank.command({"gripper": 200}, clock.t) == 3  # keep-alive
    assert bench.boards[0x11].target_speed(2) == 200


def test_poll_reads_round_robin_and_names_a_reset_board() -> None:
    bank, bench, _, _ = bank_on_bench()
    seen = []
    read = []
    for _ in range(len(bank._schedule)):
        address = bank.poll()
        seen.append(bank._schedule[bank._next - 1])
        if address is not None:
            read.append(address)
            assert bank.status_fault(address) is None
    assert {s[0] for s in seen} == {"status", "current"}
    assert sorted(read) == [0x10, 0x11, 0x12]  # every board's status once per round
    assert "gripper" in bank.current_a
    bench.inject("reset", 0x12)
    found = {a: bank.status_fault(a) for a in (bank.poll() for _ in bank._schedule) if a}
    fault = found[0x12]
    assert fault is not None
    assert fault[0] is FaultCause.BOARD_RESET


def test_a_missing_board_is_a_nack() -> None:
    bank, bench, _, _ = bank_on_bench()
    bench.inject("nack", 0x10)
    with pytest.raises(MotorBusError) as e:
        bank.configure()
    assert is_nack(e.value)
    assert "0x10" in str(e.value)
    assert bank.boards[0x10].errors == 0  # configure raises; the loop counts it


def test_boards_stop_by_their_own_timeout_when_the_host_goes_silent() -> None:
    bank, bench, clock, _ = bank_on_bench()
    bank.command({"rod": 600}, clock.t)
    clock.t += 0.5
    bench.advance()
    assert bench.boards[0x12].current_speed(1) == 0  # stopped after 100 ms of silence
    # and stays stopped though the host talks again: the latched bit is in the mask
    bank.command({"rod": 600}, clock.t, force=True)
    clock.t += 0.05
    bench.advance()
    assert bench.boards[0x12].current_speed(1) == 0
    assert bench.boards[0x12].status & S.COMMAND_TIMEOUT_LATCHED


def test_inject_refuses_what_it_cannot_do() -> None:
    bench = SimBench(CFG, clock=FakeClock())
    with pytest.raises(InjectError, match="no simulated board at 153"):
        bench.inject("nack", 0x99)
    with pytest.raises(InjectError, match="no such motor"):
        bench.inject("stuck", "elbow")
    with pytest.raises(InjectError, match="missing argument"):
        bench.inject("reset")
    with pytest.raises(InjectError, match="unknown fault"):
        bench.inject("meteor")
    with pytest.raises(InjectError, match="volts must be"):
        bench.inject("brownout", 99)


def test_remote_bench_speaks_the_same_bus(tmp_path: Path) -> None:
    clock = FakeClock()
    bench = SimBench(CFG, clock=clock)
    server = BenchServer(bench, tmp_path / "bench.sock")
    try:
        remote = RemoteBench(tmp_path / "bench.sock")
        bank = MotorBank(remote, CFG)
        bank.configure()
        bank.command({"head": -250}, clock.t)
        assert bench.boards[0x11].target_speed(1) == -250
        assert remote.read() == bench.read()
        assert remote.snapshot()["boards"]["0x11"]["target"] == [-250, 0]
        assert "no longer acknowledges" in remote.inject("nack", 0x11)
        with pytest.raises(OSError) as e:
            remote.i2c_rdwr(i2c_msg.write(0x11, b"\x80"))
        assert e.value.errno == errno.EREMOTEIO
        with pytest.raises(InjectError, match="unknown fault"):
            remote.inject("meteor")
        assert server.handle({"op": "rdwr", "msgs": [[16, "r", 9999]]})["ok"] is False
        assert server.handle("junk")["ok"] is False
        remote.close()
    finally:
        server.close()
    with pytest.raises(BenchLinkError, match="no sim bench answers"):
        RemoteBench(tmp_path / "bench.sock")
