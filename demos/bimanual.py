"""``flexbridge demo --bimanual``: two instruments, two SpaceMice, one router, checked.

Separate processes over real Zenoh on loopback, every one a client of one
``flexbridge router``: slaves ``lap1`` and ``lap2`` on their own simulated benches, the
masters ``left`` (bound to lap1 by its configuration) and ``right`` (bound to lap2), one
monitor and one recorder that see both instruments. The left hand bends lap1; the right
hand turns lap2's head. The demo checks that each instrument moved only as its own hand
asked, that no master ever published on the other instrument's keys, then kills the
right master with SIGKILL: lap2 must fault on silence within its watchdog time with its
motors stopped, and lap1 must stay in TELEOP. It exits 0 only if both hands behaved.

A master is bound to one instrument by its configuration (``[instrument] id``): every
key it declares is under that instrument, so it has no key for the other. Under the
security profile the router's access rules bind each master's certificate to its own
instrument's keys as well (``flexbridge router --config lap1.toml --config lap2.toml``).
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from pathlib import Path

from flexbridge.console.record import read_messages
from flexbridge.console.topics import parse_channel
from flexbridge.demos import procs
from flexbridge.demos.children import Child, flexbridge_command, free_port

HANDS = {"lap1": "left", "lap2": "right"}
"""Each instrument and the master bound to it."""
KILLED = "lap2"
"""The instrument whose master the demo kills mid-session."""
MOVES = {"lap1": ("ry", 0.6, 0), "lap2": ("rz", 0.5, 1)}
"""Each hand's motion: the SpaceMouse axis, its deflection, and the joint it drives (q1
bending from Ry, q2 head from Rz)."""
MOVED_DEG = 15.0
"""A joint a hand drove must have moved at least this much."""
STILL_DEG = 1.0
"""A joint no hand drove must stay within this of where it started."""


def hand_script(axis: str, deflection: float) -> str:
    """One hand's scripted SpaceMouse session: rest, enable, move one axis, rest."""
    return "\n".join(
        [
            'format = "split"',
            "logical_max = 350",
            "[[segment]]  # rest: the master streams zeros",
            "seconds = 1.0",
            "[[segment]]  # left button: enable",
            "seconds = 0.2",
            'buttons = ["left"]',
            "[[segment]]",
            "seconds = 0.4",
            f"[[segment]]  # this hand's motion on {axis}",
            "seconds = 1.5",
            f"{axis} = {deflection}",
            "[[segment]]  # release and hold still until the end",
            "seconds = 60.0",
            "",
        ]
    )


class Views:
    """The monitor's JSON stream, split by instrument."""

    def __init__(self) -> None:
        self.by: dict[str, procs.Observed] = {i: procs.Observed() for i in HANDS}

    def take(self, line: str) -> None:
        try:
            instrument = json.loads(line).get("instrument")
        except ValueError:
            return
        if instrument in self.by:
            self.by[instrument].take(line)


class _Run:
    """The processes of one bimanual run, started in order and stopped in reverse."""

    def __init__(self, out: Path, realtime_priority: int) -> None:
        self.out = out
        self.router_ep = f"tcp/127.0.0.1:{free_port()}"
        self.client = ["--mode", "client", "--connect", self.router_ep]
        self.rt = ["--realtime-priority", str(realtime_priority)]
        self.children: list[Child] = []
        self.views = Views()
        self.socks: dict[str, Path] = {}
        self.masters: dict[str, Child] = {}

    def start(self, name: str, args: list[str]) -> Child:
        child = Child(flexbridge_command(*args), name=name, log=self.out / f"{name}.log")
        self.children.append(child)
        return child

    def stop_all(self) -> None:
        for child in reversed(self.children):
            if child.p.poll() is None:
                child.stop(signal.SIGINT if child.name == "record" else signal.SIGTERM)

    def router(self) -> None:
        router = self.start("router", ["router", "--listen", self.router_ep, *self.rt])
        if not router.wait_line("listening on", 20):
            raise procs.DemoError("the router did not start (see router.log)")

    def slaves(self) -> None:
        for inst in HANDS:
            cfg = self.out / f"{inst}.toml"
            cfg.write_text(f'[instrument]\nid = "{inst}"\n', encoding="utf-8")
            self.socks[inst] = self.out / f"{inst}-bench.sock"
            args = ["slave", "--config", str(cfg), "--sim-socket", str(self.socks[inst])]
            slave = self.start(f"slave-{inst}", [*args, *self.rt, *self.client])
            if not slave.wait_line("INIT -> IDLE", 20):
                raise procs.DemoError(f"slave {inst} did not reach IDLE (see slave-{inst}.log)")

    def watchers(self, recording: Path) -> None:
        recorder = self.start("record", ["record", str(recording), "--all", *self.client])
        monitor = self.start("monitor", ["monitor", "--all", "--json", *self.client])
        threading.Thread(target=procs.follow, args=(monitor, self.views.take), daemon=True).start()
        if not recorder.wait_line("recording", 20):
            raise procs.DemoError("the recorder did not start (see record.log)")
        for inst in HANDS:
            procs.wait_until(
                lambda i=inst: self.views.by[i].states, 20, f"the first state of {inst}"
            )

    def hands(self) -> None:
        for inst, hand in HANDS.items():
            axis, deflection, _ = MOVES[inst]
            script, cfg = self.out / f"{hand}.toml", self.out / f"master-{hand}.toml"
            script.write_text(hand_script(axis, deflection), encoding="utf-8")
            cfg.write_text(
                f'[instrument]\nid = "{inst}"\n[master]\nid = "{hand}"\n', encoding="utf-8"
            )
            args = ["master", "--config", str(cfg), "--input", f"sim:{script}", "--quiet"]
            self.masters[inst] = self.start(f"master-{hand}", [*args, *self.rt, *self.client])
        for inst, hand in HANDS.items():
            procs.wait_until(
                lambda i=inst: self.views.by[i].state() == "TELEOP",
                20,
                f"{inst} in TELEOP ({hand} hand's enable)",
                self.views.by[inst],
            )

    def kill_one(self, inst: str, report: procs.Report) -> tuple[float, float]:
        """SIGKILL ``inst``'s master: it faults with its motors stopped; the other goes on.

        Returns (before, after) the signal: the FAULT's time is judged from the recording
        (:func:`procs.judge_kill`), not from the live view.
        """
        kill = self.masters[inst].kill_now()
        self.masters[inst].stop(signal.SIGKILL)
        view = self.views.by[inst]
        procs.wait_until(
            lambda: view.state() == "FAULT", 5, f"{inst}'s FAULT after its master died"
        )
        speeds = procs.bench_speeds(self.socks[inst])
        report.append(f"{inst}'s motors stopped: board speeds {speeds}")
        if any(speeds):
            raise procs.DemoError(f"{inst}'s motors still turning in FAULT: {speeds}")
        time.sleep(1.0)
        for other in HANDS:
            v = self.views.by[other]
            if other != inst and (v.state() != "TELEOP" or "FAULT" in v.path()):
                raise procs.DemoError(f"{other} left TELEOP when {inst}'s master died: {v.path()}")
            if other != inst:
                report.append(f"{other} stayed in TELEOP: " + " -> ".join(v.path()))
        return kill


def run_bimanual(out: Path, report: procs.Report, realtime_priority: int = 0) -> None:
    """The bimanual steps; raises procs.DemoError at the first that misbehaves."""
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "bimanual.mcap"
    recording.unlink(missing_ok=True)
    run = _Run(out, realtime_priority)
    try:
        run.router()
        report.append(f"router on {run.router_ep}: every process is its client")
        run.slaves()
        report.append("slaves lap1 and lap2 on their own simulated benches: IDLE")
        run.watchers(recording)
        run.hands()
        report.append("masters left -> lap1 and right -> lap2: both enabled, TELEOP")
        time.sleep(2.5)  # both hands move, then rest
        kill = run.kill_one(KILLED, report)
    finally:
        run.stop_all()
    # judged after the fact, from what the slaves published and the recorder kept whole:
    # a live view at a console's priority can lag seconds behind a busy machine, or lose
    # its session and with it the FAULT's first report
    _check_recording(recording, report)
    killed = f"{HANDS[KILLED]} master killed with SIGKILL"
    procs.judge_kill(
        recording, KILLED, kill, killed, report, slack_s=0.020
    )  # a hop through the router


def _check_hand(inst: str, hand: str, positions: list[list[float]], report: procs.Report) -> None:
    """The joint this hand drove moved; every other joint of its instrument stayed still.

    ``positions``: the instrument's measured_js positions, in order.
    """
    if not positions:
        raise procs.DemoError(f"{inst}: no measured_js")
    first, last = positions[0], positions[-1]
    moved = {j: math.degrees(last[j] - first[j]) for j in (0, 1, 3)}
    _, _, driven = MOVES[inst]
    names = {0: "bend", 1: "head", 3: "rod"}
    report.append(
        f"{hand} hand -> {inst}: " + ", ".join(f"{names[j]} {moved[j]:+.1f} deg" for j in (0, 1, 3))
    )
    if abs(moved[driven]) < MOVED_DEG:
        raise procs.DemoError(
            f"{inst}: {names[driven]} moved {moved[driven]:+.1f} deg, not the hand's"
        )
    others = [j for j in (0, 1, 3) if j != driven and abs(moved[j]) > STILL_DEG]
    if others:
        raise procs.DemoError(
            f"{inst}: {', '.join(names[j] for j in others)} moved though no hand asked it to"
        )


def _check_recording(recording: Path, report: procs.Report) -> None:
    """Both instruments recorded, each hand's joint moved, and its commands were its own.

    From the slaves' measured_js, first to last: the joint a hand drove moved and every
    other joint of its instrument stayed still; every servo_jv came from its own hand.
    """
    senders: dict[str, set[str]] = {i: set() for i in HANDS}
    counts: dict[str, int] = dict.fromkeys(HANDS, 0)
    joints: dict[str, list[list[float]]] = {i: [] for i in HANDS}
    for rec in read_messages(recording):
        where = parse_channel(rec.topic)
        if where is None or where[0] not in HANDS:
            continue
        counts[where[0]] += 1
        if where[1] == "servo_jv":
            senders[where[0]].add(rec.data["master"])
        elif where[1] == "measured_js" and rec.data.get("position"):
            joints[where[0]].append(rec.data["position"])
    for inst, hand in HANDS.items():
        _check_hand(inst, hand, joints[inst], report)
    report.append(
        f"recorded {recording}: "
        + ", ".join(
            f"{i} {n} messages, commands from {sorted(senders[i])}" for i, n in counts.items()
        )
    )
    for inst, hand in HANDS.items():
        if not counts[inst]:
            raise procs.DemoError(f"the recording has nothing of {inst}")
        if senders[inst] != {hand}:
            raise procs.DemoError(
                f"{inst} was commanded by {sorted(senders[inst])}, not only {hand}"
            )
