"""``make stress``: the demo and an idle slave on a busy machine, with and without realtime.

Starts K CPU hogs (``python3 -c 'while True: pass'``, stopped by PID at the end, whatever
happens), then:

1. runs ``flexbridge demo`` N times for each realtime variant, interleaved run by run so
   that both see the same load, and reports the pass rate and every failure's cause (the
   demo's own ``FAILED:`` line, which names the fault and its detail);
2. runs an idle slave (IDLE, every speed zero) for M minutes per variant and counts what
   its log reports: FAULTs with their causes, board timeouts cleared in IDLE, stalls.

3. with ``--reversals R``, runs the scenario that once faulted ``encoder_stuck`` on a
   healthy encoder: a slave and a scripted master, the rod at full speed reversed every
   0.4 s, R times per realtime variant, and counts the slave's FAULTs by cause.

Usage: ``python -m bench.stress [--demos N] [--hogs K] [--idle-minutes M]
[--realtime 20,0] [--reversals R]``. The figures go to stdout as markdown tables; each
run's logs are kept under ``--out``.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from bench._timing import table

FLEXBRIDGE = [sys.executable, "-m", "flexbridge.tools"]


@contextmanager
def hogs(count: int) -> Iterator[list[int]]:
    """``count`` busy processes, killed by PID on the way out."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            os.kill(p.pid, signal.SIGKILL)
            p.wait()


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def run_demo(out: Path, priority: int) -> tuple[bool, str, float]:
    """One demo: (passed, the failure's cause or '', seconds)."""
    started = time.monotonic()
    demo = subprocess.Popen(
        [*FLEXBRIDGE, "demo", "--out", str(out), "--realtime-priority", str(priority)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        stdout, stderr = demo.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        _end(demo)
        return False, "the demo did not finish in 180 s", time.monotonic() - started
    except BaseException:
        _end(demo)  # SIGTERM first: the demo stops its own children
        raise
    done = subprocess.CompletedProcess(demo.args, demo.returncode, stdout, stderr)
    seconds = time.monotonic() - started
    if done.returncode == 0:
        return True, "", seconds
    failed = [line for line in done.stderr.splitlines() if "FAILED:" in line]
    why = failed[-1].split("FAILED:", 1)[1].strip() if failed else done.stderr.strip()[-200:]
    why = why.split(" (logs in ")[0]
    slave_log = out / "slave.log"
    if slave_log.exists():  # the slave's own word on who was silent, once it knew
        for line in slave_log.read_text(encoding="utf-8", errors="replace").splitlines():
            if "command_timeout explained:" in line:
                why += "; " + line.split("command_timeout explained:", 1)[1].strip()
                break
    return False, why, seconds


def _end(proc: subprocess.Popen[Any]) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


_FAULT = re.compile(r"FAULT: (\w+) \((.*)\)")
_DEMO_FAULT = re.compile(r"FAULT (\w+)")


def _cause(why: str) -> str:
    """A failure's cause name, for counting (the full text is printed per run)."""
    m = _DEMO_FAULT.search(why)
    if m is None:
        return why[:60]
    who = {
        "sent nothing": "the master stalled",
        "kept sending": "the link held commands up",
        "the machine paused": "the machine paused",
        "other programs": "other programs took the CPUs",
        "hypervisor": "hypervisor steal",
        "the slave's own threads": "the slave's own threads held the CPU",
    }
    found = [name for fragment, name in who.items() if fragment in why]
    return m.group(1) + (f" ({found[0]})" if found else "")


_STALL = re.compile(r"a cycle ran ([\d.]+) ms late")


def run_idle(minutes: float, priority: int, log: Path) -> dict[str, object]:
    """An idle slave for ``minutes``: what its log says happened."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with log.open("w", encoding="utf-8") as f:
        slave = subprocess.Popen(
            [
                *FLEXBRIDGE,
                "slave",
                "--listen",
                f"tcp/127.0.0.1:{port}",
                "--realtime-priority",
                str(priority),
            ],
            stdout=f,
            stderr=subprocess.STDOUT,
        )
        try:
            time.sleep(minutes * 60)
        finally:
            _end(slave)
    text = log.read_text(encoding="utf-8", errors="replace")
    faults = [m.groups() for m in _FAULT.finditer(text)]
    stalls = [float(x) for x in _STALL.findall(text)]
    return {
        "faults": faults,
        "cleared": text.count("command timeout latched while IDLE"),
        "stalls": len(stalls),
        "worst_stall_ms": max(stalls, default=0.0),
        "granted": "granted on all" in text,
    }


REVERSALS = 12
"""Full-speed rod reversals per run of the reversal scenario (one every 0.4 s)."""


def reversal_script(path: Path) -> Path:
    """A scripted SpaceMouse: enable, then the rod at full speed, reversed every 0.4 s
    (the master's low-pass off for the rod's axis: each reversal a step)."""
    lines = [
        'format = "split"',
        "logical_max = 350",
        "[[segment]]\nseconds = 1.0",
        '[[segment]]\nseconds = 0.2\nbuttons = ["left"]',
        "[[segment]]\nseconds = 0.5",
    ]
    for i in range(REVERSALS):
        lines.append(f"[[segment]]\nseconds = 0.4\nrx = {1.0 if i % 2 == 0 else -1.0}")
    lines.append("[[segment]]\nseconds = 0.5")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def run_reversals(out: Path, priority: int) -> tuple[list[tuple[str, str]], bool]:
    """One run of the reversal scenario: the slave's FAULTs (cause, detail), and whether
    it reached TELEOP."""
    out.mkdir(parents=True, exist_ok=True)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    script = reversal_script(out / "reversals.toml")
    config = out / "master.toml"  # full deflection: the rod's speed limit, 3 rad/s, and no
    # low-pass: each reversal a step from full speed one way to full speed the other
    config.write_text(
        "[mapping.q4_rod]\nmax_velocity = 3.0\n[filter.rx]\ncutoff_hz = 0.0\n", encoding="utf-8"
    )
    rt = ["--realtime-priority", str(priority)]
    with (out / "slave.log").open("w") as slave_log, (out / "master.log").open("w") as mlog:
        slave = subprocess.Popen(
            [*FLEXBRIDGE, "slave", "--listen", endpoint, *rt],
            stdout=slave_log,
            stderr=subprocess.STDOUT,
        )
        master = None
        try:
            deadline = time.monotonic() + 60
            while "INIT -> IDLE" not in (out / "slave.log").read_text(errors="replace"):
                if time.monotonic() > deadline or slave.poll() is not None:
                    return [("no_start", "the slave did not reach IDLE")], False
                time.sleep(0.1)
            master = subprocess.Popen(
                [
                    *FLEXBRIDGE,
                    "master",
                    "--input",
                    f"sim:{script}",
                    "--connect",
                    endpoint,
                    "--quiet",
                    *rt,
                ],
                stdout=mlog,
                stderr=subprocess.STDOUT,
            )
            time.sleep(2.0 + 0.4 * REVERSALS + 1.0)
        finally:
            if master is not None:
                _end(master)
            _end(slave)
    text = (out / "slave.log").read_text(encoding="utf-8", errors="replace")
    return [(m[1], m[2]) for m in _FAULT.finditer(text)], "-> TELEOP" in text


def _interrupted(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def _reversal_series(runs: int, variants: list[int], out: Path) -> None:
    """``runs`` of the reversal scenario per realtime variant, interleaved; the table."""
    if runs <= 0:
        return
    found: dict[int, list[tuple[list[tuple[str, str]], bool]]] = {v: [] for v in variants}
    for i in range(runs):
        for v in variants:
            faults, teleop = run_reversals(out / f"reversals-rt{v}-{i:02d}", v)
            found[v].append((faults, teleop))
            mark = "; ".join(f"{c}: {d}" for c, d in faults) or "no FAULT"
            print(f"reversals {i + 1}/{runs} realtime {v}: {mark} (load {_load()})", flush=True)
    rows = []
    for v, results in found.items():
        encoder = sum(1 for faults, _ in results for c, _ in faults if c.startswith("encoder"))
        other = collections.Counter(
            c for faults, _ in results for c, _ in faults if not c.startswith("encoder")
        )
        rows.append(
            [
                str(v) if v else "off",
                str(len(results)),
                str(sum(teleop for _, teleop in results)),
                str(encoder),
                "; ".join(f"{n}x {c}" for c, n in other.most_common()) or "-",
            ]
        )
    print()
    print(
        table(
            ["realtime priority", "runs", "reached TELEOP", "encoder faults", "other faults"],
            rows,
        )
    )
    print()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the stress series and print the tables."""
    parser = argparse.ArgumentParser(prog="python -m bench.stress", description=__doc__)
    parser.add_argument("--demos", type=int, default=20, help="demo runs per variant")
    parser.add_argument("--hogs", type=int, default=2, help="CPU hogs running throughout")
    parser.add_argument("--idle-minutes", type=float, default=30.0, help="0: no idle run")
    parser.add_argument(
        "--realtime", default="20,0", help="comma-separated priorities to compare (0: none)"
    )
    parser.add_argument(
        "--reversals", type=int, default=0, help="runs of the full-speed rod reversal scenario"
    )
    parser.add_argument("--out", default="out/stress", help="where the logs go")
    args = parser.parse_args(argv)
    for sig in (signal.SIGTERM, signal.SIGHUP):  # through the cleanup: hogs and demos end
        signal.signal(sig, _interrupted)
    variants = [int(x) for x in args.realtime.split(",") if x.strip()]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"## make stress: {args.hogs} CPU hogs on {os.cpu_count()} CPUs\n")
    results: dict[int, list[tuple[bool, str, float]]] = {v: [] for v in variants}
    with hogs(args.hogs) as pids:
        print(f"hogs: PIDs {', '.join(map(str, pids))}; load at start {_load()}\n")
        for i in range(args.demos):
            for v in variants:
                passed, why, seconds = run_demo(out / f"demo-rt{v}-{i:02d}", v)
                results[v].append((passed, why, seconds))
                mark = "pass" if passed else f"FAIL: {why}"
                print(
                    f"demo {i + 1}/{args.demos} realtime {v}: {mark} ({seconds:.1f} s, "
                    f"load {_load()})",
                    flush=True,
                )
        rows = []
        for v, runs in results.items():
            causes = collections.Counter(_cause(why) for ok, why, _ in runs if not ok)
            rows.append(
                [
                    str(v) if v else "off",
                    str(len(runs)),
                    str(sum(ok for ok, _, _ in runs)),
                    "; ".join(f"{n}x {why}" for why, n in causes.most_common()) or "-",
                ]
            )
        if args.demos > 0:
            print()
            print(table(["realtime priority", "demos", "passed", "failures (cause)"], rows))
        _reversal_series(args.reversals, variants, out)
        idle_rows = []
        if args.idle_minutes > 0:
            for v in variants:
                found = run_idle(args.idle_minutes, v, out / f"idle-rt{v}.log")
                faults = found["faults"]
                assert isinstance(faults, list)
                idle_rows.append(
                    [
                        str(v) if v else "off",
                        f"{args.idle_minutes:g}",
                        str(len(faults)),
                        "; ".join(f"{c}: {d}" for c, d in faults[:3]) or "-",
                        str(found["cleared"]),
                        str(found["stalls"]),
                        f"{found['worst_stall_ms']:.1f}",
                    ]
                )
                print(f"idle slave realtime {v}: {found}", flush=True)
            print()
            print(
                table(
                    [
                        "realtime priority",
                        "idle minutes",
                        "faults",
                        "causes",
                        "board timeouts cleared",
                        "stalls > 50 ms",
                        "worst stall [ms]",
                    ],
                    idle_rows,
                )
            )
        print(f"\nload at the end {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
