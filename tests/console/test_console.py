"""Monitors, ctl, the recorder, replay and plot against a real slave process."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import io
import json
import math
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import NonSeekingReader, make_reader

from flexbridge.bridges.recording import recorder
from flexbridge.common.messages import JawScissor, MeasuredJs, OperatingState
from flexbridge.common.states import JOINT_NAMES, CrtkState, FaultCause, FsmState
from flexbridge.console.record import read_messages
from flexbridge.console.topics import TOPICS, from_json, parse_channel
from flexbridge.demos.children import free_port
from flexbridge.demos.procs import DemoError, Report
from tests.bridges.foxglove_schema import problems
from tests.messages import operating_state
from tests.processes import AS_DEPLOYED, Proc, flexbridge, master_command, wait_for


def run(*args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        flexbridge(*args), capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.fixture
def slave(procs: Callable[[list[str]], Proc], loopback_endpoint: str) -> Proc:
    proc = procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED))
    proc.expect(f"slave lap1 up: sim, listening on {loopback_endpoint}, loop 200 Hz")
    proc.expect("INIT -> IDLE")
    return proc


def test_three_monitors_see_the_same_state(
    procs: Callable[[list[str]], Proc], slave: Proc, loopback_endpoint: str
) -> None:
    monitors = [
        procs(flexbridge("monitor", "--json", "--seconds", "2", "--connect", loopback_endpoint))
        for _ in range(3)
    ]
    seen: list[dict[int, dict[str, Any]]] = []
    for m in monitors:
        assert m.p.wait(timeout=20) == 0
        states = {}
        while not m.lines.empty():
            line = m.lines.get()
            if line.startswith("{"):
                item = json.loads(line)
                if item["topic"] == "operating_state":
                    states[item["msg"]["seq"]] = item["msg"]
        seen.append(states)
    common = set(seen[0]) & set(seen[1]) & set(seen[2])
    assert len(common) >= 8  # 10 Hz for about a second of overlap
    for seq in common:
        assert seen[0][seq] == seen[1][seq] == seen[2][seq]
        assert from_json(OperatingState, seen[0][seq]).fsm_state == "IDLE"


def test_a_monitor_waits_for_the_slave_and_says_when_it_is_lost(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str
) -> None:
    monitor = procs(flexbridge("monitor", "--json", "--listen", loopback_endpoint))
    monitor.expect("waiting for the slave of lap1")
    slave = procs(
        flexbridge("slave", "--connect", loopback_endpoint, "--listen", "tcp/127.0.0.1:0")
    )
    monitor.expect("watching lap1")
    slave.kill(signal.SIGTERM)
    monitor.expect("lost the slave of lap1", timeout=10)


def test_ctl_status_estop_reset_and_refusals(slave: Proc, loopback_endpoint: str) -> None:
    ep = ["--connect", loopback_endpoint]
    status = run("ctl", "status", *ep)
    assert status.returncode == 0
    assert status.stdout.startswith("lap1: IDLE (CRTK DISABLED)")
    for crtk in ("pause", "resume"):
        r = run("ctl", crtk, "--as", "nobody", *ep)
        assert r.returncode == 1 and "enable first" in r.stdout
    refused = run("ctl", "enable", "--as", "nobody", *ep)
    assert refused.returncode == 1
    assert "refused: no servo_jv from nobody" in refused.stdout
    estop = run("ctl", "estop", "--json", *ep)
    assert estop.returncode == 0
    assert json.loads(estop.stdout) == {
        "command": "estop",
        "accepted": True,
        "state": "FAULT",
        "fsm_state": "FAULT",
        "reason": "",
    }
    assert "FAULT" in run("ctl", "status", *ep).stdout
    assert run("ctl", "reset", *ep).returncode == 0
    absent = run("ctl", "reset", "--instrument", "ghost", "--timeout", "0.5", *ep)
    assert absent.returncode == 3
    assert "no reply from the slave" in absent.stderr
    unanswered = run("ctl", "estop", "--instrument", "ghost", "--timeout", "0.5", *ep)
    assert unanswered.returncode == 3  # named by the key it went to, not as a state_command
    assert "estop on flexbridge/ghost/safety/estop/" in unanswered.stderr


def test_the_recorder_writes_every_topic_without_gaps(
    procs: Callable[[list[str]], Proc], slave: Proc, loopback_endpoint: str, tmp_path: Path
) -> None:
    out = tmp_path / "run.mcap"
    # the slave relays no one's commands: the recorder listens and the master reaches it
    recorder_ep = f"tcp/127.0.0.1:{free_port()}"
    recorder = procs(
        flexbridge("record", str(out), "--connect", loopback_endpoint, "--listen", recorder_ep)
    )
    recorder.expect("recording")
    master = procs(master_command(loopback_endpoint, 0, 0, 0, 0, extra=("--connect", recorder_ep)))
    master.expect("ENABLED")
    refused = run("ctl", "reset", "--as", "or1", "--connect", loopback_endpoint)
    assert refused.returncode == 1  # audited
    wanted = {("enable", "m1", True), ("reset", "or1", False)}

    def audited() -> set[tuple[str, str, bool]]:
        return {
            (r.data["command"], r.data["sender"], r.data["accepted"])
            for r in read_messages(out)  # the flushed part of the file in progress
            if r.topic.endswith("diagnostics/audit")
        }

    # stopped once the file holds both (a fixed --duration ended before a busy machine's
    # ctl process had started, and the refused reset was never recorded)
    wait_for(lambda: audited() >= wanted, 30, "both audit entries in the recording")
    recorder.kill(signal.SIGINT)
    recorder.expect("sequence gaps: none", timeout=30)
    assert recorder.p.wait(timeout=30) == 0
    assert out.stat().st_mode & 0o777 == 0o600
    channels = {r.topic for r in read_messages(out)}
    topics = {where[1] for c in channels if (where := parse_channel(c))}
    assert set(TOPICS) <= topics
    # beside them, the instrument in 3D (derived channels, not the slave's topics)
    assert channels - {c for c in channels if parse_channel(c)} == {
        "flexbridge/lap1/3d/transforms",
        "flexbridge/lap1/3d/scene",
        "flexbridge/lap1/3d/robot_description",
    }
    audit = [r.data for r in read_messages(out) if r.topic.endswith("diagnostics/audit")]
    assert {(a["command"], a["sender"], a["accepted"]) for a in audit} >= {
        ("enable", "m1", True),
        ("reset", "or1", False),
    }
    # the file is complete: the seeking reader (what Foxglove does) reads its summary
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None and summary.statistics.message_count > 300
        schemas = {s.name: json.loads(s.data) for s in summary.schemas.values()}
        state = schemas["OperatingState"]["properties"]["state"]
        assert state["type"] == "string"
        assert state["enum"] == ["DISABLED", "ENABLED", "PAUSED", "FAULT"]
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
    again = run("record", str(out), "--duration", "1", "--connect", loopback_endpoint)
    assert again.returncode == 2
    assert "exists already" in again.stderr


def test_a_killed_recorder_leaves_a_file_that_reads_to_its_last_second(
    procs: Callable[[list[str]], Proc], slave: Proc, loopback_endpoint: str, tmp_path: Path
) -> None:
    out = tmp_path / "crash.mcap"
    recorder = procs(flexbridge("record", str(out), "--connect", loopback_endpoint))
    recorder.expect("recording")
    time.sleep(2.5)
    killed = time.time()
    recorder.kill(signal.SIGKILL)
    recorder.p.wait(timeout=10)
    messages = list(read_messages(out))
    assert messages
    last = max(m.log_time_ns for m in messages) / 1e9
    assert killed - last <= 1.1
    states = [m.data["seq"] for m in messages if m.topic.endswith("/operating_state")]
    assert states == list(range(states[0], states[0] + len(states)))  # nothing torn in between
    # mcap's own high-level readers find nothing in it until it is recovered
    assert _mcap_reads(out) == 0
    recovered = run("record", "--recover", str(out))
    assert recovered.returncode == 0, recovered.stderr
    fixed = tmp_path / "crash.recovered.mcap"
    assert f"recovered {len(messages)} messages" in recovered.stdout
    assert fixed.stat().st_mode & 0o777 == 0o600
    with fixed.open("rb") as f:  # the seeking reader: summary, statistics, every message
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(messages)
        got = [(c.topic.lstrip("/"), m.log_time) for _, c, m in reader.iter_messages()]
    assert sorted(got) == sorted((m.topic, m.log_time_ns) for m in messages)
    assert _mcap_reads(fixed) == len(messages)
    assert [m.data for m in read_messages(fixed)] == [m.data for m in messages]
    again = run("record", "--recover", str(out))
    assert again.returncode == 2
    assert "exists already; a recording is never overwritten" in again.stderr


def test_a_split_recording_is_whole_files_in_order(
    procs: Callable[[list[str]], Proc], slave: Proc, loopback_endpoint: str, tmp_path: Path
) -> None:
    out = tmp_path / "long.mcap"
    recorder = procs(
        flexbridge("record", str(out), "--split-minutes", "0.02", "--connect", loopback_endpoint)
    )
    recorder.expect("recording")
    recorder.expect("now in")
    time.sleep(2.0)
    recorder.kill(signal.SIGINT)
    assert recorder.p.wait(timeout=20) == 0
    parts = [out, *sorted(tmp_path.glob("long-*.mcap"))]
    assert parts[1] == tmp_path / "long-001.mcap" and len(parts) >= 3
    seqs = []
    for part in parts:  # each one whole: its summary read by the seeking reader
        with part.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None
            assert summary.statistics.message_count > 0
            assert "flexbridge.clocks" in {m.name for m in reader.iter_metadata()}
        seqs += [m.data["seq"] for m in read_messages(part) if m.topic.endswith("operating_state")]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost between files
    assert recorder.expect("wrote ").endswith(", ".join(str(p) for p in parts) + " (profile json)")


def _mcap_reads(path: Path) -> int:
    """Messages mcap's NonSeekingReader yields before it stops (or fails on a torn file)."""
    n = 0
    with path.open("rb") as f, contextlib.suppress(Exception):
        for _ in NonSeekingReader(f).iter_messages():
            n += 1
    return n


def test_a_recording_of_a_wrong_instrument_says_only_that_it_heard_nothing(
    slave: Proc, loopback_endpoint: str, tmp_path: Path
) -> None:
    out = tmp_path / "y.mcap"
    r = run(
        "record",
        str(out),
        "--duration",
        "2",
        "--instrument",
        "nosuch",
        "--connect",
        loopback_endpoint,
    )
    assert r.returncode == 1
    assert "wrote" not in r.stdout  # no summary of a file that is not there
    assert "nothing recorded: no message from flexbridge/nosuch" in r.stderr
    assert "instrument id right?" in r.stderr
    assert not out.exists()


@pytest.mark.process
def test_recover_refuses_what_is_not_a_recording(tmp_path: Path) -> None:
    junk = tmp_path / "notes.mcap"
    junk.write_text("not a recording")
    done = run("record", "--recover", str(junk))
    assert done.returncode == 2
    assert "not an MCAP file" in done.stderr
    assert not (tmp_path / "notes.recovered.mcap").exists()
    missing = run("record")
    assert missing.returncode == 2
    assert "the .mcap file to create is missing" in missing.stderr


class FullDisk:
    """A file that takes ``budget`` bytes, then fails as a full disk does."""

    def __init__(self, path: Path, budget: int) -> None:
        self.f = path.open("wb")
        self.budget = budget

    def tell(self) -> int:
        return self.f.tell()

    def close(self) -> None:
        self.f.close()

    def write(self, data: Any) -> int:
        if len(data) > self.budget:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.budget -= len(data)
        return self.f.write(data)

    def flush(self) -> None:
        self.f.flush()

    def fileno(self) -> int:
        return self.f.fileno()


def test_a_full_disk_stops_the_recording_clearly_and_keeps_what_was_flushed(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    rec = recorder(path, stream=FullDisk(path, 6000))  # type: ignore[arg-type]
    state = operating_state()
    for i in range(400):
        rec.message("flexbridge", "lap1", "operating_state", dataclasses.replace(state, seq=i + 1))
        if i % 20 == 19:
            rec.flush()
    rec.finish()
    assert "the disk is full" in rec.error
    kept = [m.data["seq"] for m in read_messages(path)]
    assert kept and kept == list(range(1, len(kept) + 1))


def test_replay_republishes_state_but_never_commands(
    procs: Callable[[list[str]], Proc], slave: Proc, loopback_endpoint: str, tmp_path: Path
) -> None:
    out = tmp_path / "run.mcap"
    recorder_ep = f"tcp/127.0.0.1:{free_port()}"
    recorder = procs(
        flexbridge(
            "record",
            str(out),
            "--duration",
            "2",
            "--connect",
            loopback_endpoint,
            "--listen",
            recorder_ep,
        )
    )
    recorder.expect("recording")
    master = procs(master_command(loopback_endpoint, 0, 0, 0, 0, extra=("--connect", recorder_ep)))
    master.expect("ENABLED")
    assert recorder.p.wait(timeout=30) == 0
    master.kill()
    assert any((parse_channel(m.topic) or ("", ""))[1] == "servo_jv" for m in read_messages(out))
    # under the live slave's own id a replay would show monitors a false state: refused
    twin = run("replay", str(out), "--connect", loopback_endpoint)
    assert twin.returncode == 2
    assert "a live slave holds instrument lap1" in twin.stderr
    replay_ep = f"tcp/127.0.0.1:{free_port()}"
    watcher = procs(
        flexbridge("record", str(tmp_path / "replayed.mcap"), "--all", "--listen", replay_ep)
    )
    watcher.expect("recording")
    replay = procs(
        flexbridge(
            "replay", str(out), "--speed", "2", "--instrument", "replay1", "--connect", replay_ep
        )
    )
    assert replay.p.wait(timeout=30) == 0
    time.sleep(0.3)
    watcher.kill(signal.SIGINT)
    assert watcher.p.wait(timeout=10) == 0
    replayed = list(read_messages(tmp_path / "replayed.mcap"))
    topics = {parse_channel(m.topic) for m in replayed}
    assert ("replay1", "operating_state") in topics
    assert ("replay1", "measured_js") in topics
    assert not any(t for t in topics if t and t[1] == "servo_jv")


def test_plot_draws_a_recording(slave: Proc, loopback_endpoint: str, tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    assert (
        run("record", str(out), "--duration", "1", "--connect", loopback_endpoint).returncode == 0
    )
    done = run("plot", str(out), "-o", str(tmp_path / "run.png"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "run.png").stat().st_size > 10_000
    # no master here: the empty panels say why, on the plot and on stdout
    assert "echo panel empty: no servo_jv in this recording: peer to peer" in done.stdout
    assert "velocities panel empty" in done.stdout
    assert run("plot", str(tmp_path / "none.mcap"), "-o", "x.png").returncode == 2


@pytest.mark.process
def test_the_demo_runs_end_to_end(tmp_path: Path) -> None:
    done = run("demo", "--out", str(tmp_path / "demo"), timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "every step behaved" in done.stdout
    assert "FAULT master_lost" in done.stdout or "FAULT command_timeout" in done.stdout
    assert (tmp_path / "demo" / "demo.png").is_file()
    assert "slave's SCHED_FIFO priority 20" in done.stdout  # asked for, granted or not
    lines = done.stdout.splitlines()
    assert lines[0].startswith("flexbridge demo: slave, master, recorder and monitor")
    assert lines[1].startswith("  slave on the simulated bench")  # each step as it came
    assert "next:" in lines and "flexbridge slave --realtime-priority 20" in done.stdout
    # the recording opens in Foxglove (its parser's constraints) and in the official reader
    with (tmp_path / "demo" / "demo.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert len(channels) >= 9  # the 7 of v1, jaw/scissor, diagnostics/audit, and alive
        for topic, schema in channels.items():
            assert problems(json.loads(schema.data)) == [], topic
        read = 0
        for _schema, _channel, message in reader.iter_messages():
            json.loads(message.data)
            read += 1
        assert read == summary.statistics.message_count  # type: ignore[union-attr]


def _children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.process
def test_a_terminated_demo_leaves_no_process_behind(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    demo = subprocess.Popen(
        flexbridge("demo", "--out", str(out)), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 60
    log = out / "master.log"
    while not (log.exists() and "up:" in log.read_text()):  # every child started
        assert time.monotonic() < deadline, "the demo's master never started"
        assert demo.poll() is None
        time.sleep(0.1)
    children = _children_of(demo.pid)
    assert len(children) == 4  # slave, recorder, monitor, master
    demo.send_signal(signal.SIGTERM)
    assert demo.wait(timeout=30) == 128 + signal.SIGTERM
    deadline = time.monotonic() + 10
    while any(_alive(c) for c in children):
        left = [c for c in children if _alive(c)]
        assert time.monotonic() < deadline, f"left running: {left}"
        time.sleep(0.1)


def test_the_monitor_view_shows_state_limits_and_boards(
    slave: Proc, loopback_endpoint: str
) -> None:
    done = run("monitor", "--seconds", "1.5", "--rate", "2", "--connect", loopback_endpoint)
    assert done.returncode == 0, done.stderr
    last = done.stdout.strip().split("\n\n")[-1]
    assert "== lap1 ==" in last
    assert "state IDLE (CRTK DISABLED)" in last
    assert "limits       q1 0..90 deg, q2 -180..180 deg, q3 0.00..8.03 mm, q4 -180..180 deg" in last
    assert "boards       0x10 12.0 V" in last


def test_a_demo_that_waits_says_what_for_at_least_every_few_seconds() -> None:
    from flexbridge.demos.procs import HEARTBEAT_S

    printed = io.StringIO()
    report = Report(printed)
    report.say("header")
    report.doing = "the scripted enable"
    time.sleep(HEARTBEAT_S + 1.5)
    report.append("done")
    report.close()
    lines = printed.getvalue().splitlines()
    assert lines[0] == "header"  # first, before anything is waited for
    assert lines[1] == "  ... the scripted enable"
    assert lines[-1] == "  done"


def test_a_failure_the_machine_caused_says_so_and_to_run_again() -> None:
    from flexbridge.demos.demo import failure_hint

    paused = failure_hint(
        "unexpected FAULT loop_overrun (the slave stalled: a cycle ran 98.7 ms late (bound "
        "50 ms): the hypervisor took the CPUs (steal 200 ms); not a fault of flexbridge or "
        "the instrument: the machine stopped running it; run again)"
    )
    assert "not flexbridge's" in paused and "Run it again (make demo)" in paused
    assert "realtime" in failure_hint("other programs kept the CPUs busy (92% of them)")
    assert failure_hint("the jaws went to 10.0 deg") == ""  # the instrument's: no excuse


def test_the_demo_judges_the_motion_from_the_recording(tmp_path: Path) -> None:
    from flexbridge.demos.demo import _judge_recording

    def recording(bend_deg: float, fault_at: float | None = None) -> Path:
        path = tmp_path / f"bend{bend_deg:g}-{fault_at}.mcap"
        rec = recorder(path)
        states = [(1.0, FsmState.IDLE), (2.0, FsmState.TELEOP), (5.0, FsmState.IDLE)]
        if fault_at is not None:
            states.append((fault_at, FsmState.FAULT))
        for t, state in states:
            crtk = {FsmState.TELEOP: CrtkState.ENABLED, FsmState.FAULT: CrtkState.FAULT}
            msg = operating_state(
                stamp_mono=t,
                fsm_state=state,
                state=crtk.get(state, CrtkState.DISABLED),
                fault=FaultCause.ENCODER_STUCK if state is FsmState.FAULT else None,
                owner="m1" if state is FsmState.TELEOP else None,
            )
            rec.message("flexbridge", "lap1", "operating_state", msg)
        for t, bend, jaw in ((2.5, 0.0, 0.0), (3.0, bend_deg, 60.0), (4.5, bend_deg, 0.0)):
            joints = MeasuredJs(
                stamp_mono=t,
                stamp_epoch=1.0,
                name=JOINT_NAMES,
                position=(math.radians(bend), 0.0, 0.0, 0.0),
                velocity=(),
                effort=(),
            )
            rec.message("flexbridge", "lap1", "measured_js", joints)
            scissor = JawScissor(
                stamp_mono=t,
                stamp_epoch=1.0,
                delta_l=0.0,
                theta_total=math.radians(jaw),
                theta_jaw=math.radians(jaw) / 2,
                width=0.0,
                grasp_force=None,
            )
            rec.message("flexbridge", "lap1", "jaw/scissor", scissor)
        rec.finish()
        return path

    printed = io.StringIO()
    report = Report(printed)
    _judge_recording(recording(45.0), killed=10.0, report=report)
    lines = list(report)
    assert lines[0].startswith("first session, from the recording: bend reached 45.0 deg")
    assert lines[1].startswith("jaws opened")
    assert "states passed through: IDLE -> TELEOP -> IDLE" in lines
    assert printed.getvalue().splitlines() == [f"  {line}" for line in lines]  # as they came
    with pytest.raises(DemoError, match=r"bending reached 10\.0 deg"):
        _judge_recording(recording(10.0), killed=10.0, report=Report(io.StringIO()))
    with pytest.raises(DemoError, match="unexpected FAULT before the kill: encoder_stuck"):
        _judge_recording(recording(45.0, fault_at=6.0), killed=10.0, report=Report(io.StringIO()))
    report.close()


def test_a_monitor_that_hears_no_slave_says_why(
    procs: Callable[[list[str]], Proc], tmp_path: Path
) -> None:
    certs = tmp_path / "certs"
    for argv in (("init",), ("issue", "slave", "lap1")):
        assert run("certs", argv[0], "--dir", str(certs), *argv[1:]).returncode == 0
    port = free_port()
    config = tmp_path / "slave.toml"
    config.write_text('[security.roster]\nmasters = ["m1"]\n')
    secure = procs(
        flexbridge(
            "slave",
            "--config",
            str(config),
            "--certs",
            str(certs),
            "--listen",
            f"tls/127.0.0.1:{port}",
        )
    )
    secure.expect("INIT -> IDLE")
    nobody = run("slave", "--certs", str(certs), "--listen", f"tls/127.0.0.1:{free_port()}")
    assert nobody.returncode == 2  # a roster that names no master and no operator
    assert "its roster names no master and no operator" in nobody.stderr
    plain = run("monitor", "--json", "--seconds", "5", "--connect", f"tcp/127.0.0.1:{port}")
    assert plain.returncode == 1
    assert f"heard no slave in 5 s: something listens at tcp/127.0.0.1:{port}" in plain.stderr
    assert "speaks TLS only (--certs DIR and tls/HOST:PORT)" in plain.stderr
    gone = free_port()
    absent = run("monitor", "--json", "--seconds", "4", "--connect", f"tcp/127.0.0.1:{gone}")
    assert absent.returncode == 1
    assert f"nothing listens at tcp/127.0.0.1:{gone}" in absent.stderr
