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
4. with ``--soak M``, runs the whole system for M minutes: a slave, a scripted master
   moving every axis back and forth, and a recorder (``--soak-split S``: ``record
   --split-minutes S``), at the first realtime variant; it samples each process's
   resident memory every 30 s and reports its growth per hour over the whole run and
   over its second half (a leak keeps its rate; a cache that fills levels off), the
   slave's FAULTs and what the recording holds.

Usage: ``python -m bench.stress [--demos N] [--hogs K] [--idle-minutes M]
[--realtime 20,0] [--reversals R] [--soak M [--soak-split S]]``. The figures go to
stdout as markdown tables; each run's logs are kept under ``--out``.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from bench._procs import flex, free_port
from bench._timing import table

FLEXBRIDGE = flex()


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
    port = free_port()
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


ENABLE = (
    'format = "split"',
    "logical_max = 350",
    "[[segment]]\nseconds = 1.0",
    '[[segment]]\nseconds = 0.2\nbuttons = ["left"]',
    "[[segment]]\nseconds = 0.5",
)
"""A scripted SpaceMouse's start: at rest, the enable button, at rest again."""


def reversal_script(path: Path) -> Path:
    """A scripted SpaceMouse: enable, then the rod at full speed, reversed every 0.4 s
    (the master's low-pass off for the rod's axis: each reversal a step)."""
    lines = list(ENABLE)
    for i in range(REVERSALS):
        lines.append(f"[[segment]]\nseconds = 0.4\nrx = {1.0 if i % 2 == 0 else -1.0}")
    lines.append("[[segment]]\nseconds = 0.5")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def run_reversals(out: Path, priority: int) -> tuple[list[tuple[str, str]], bool]:
    """One run of the reversal scenario: the slave's FAULTs (cause, detail), and whether
    it reached TELEOP."""
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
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


SOAK_SAMPLE_S = 30.0
"""How often the soak reads each process's resident memory."""
SOAK_WARMUP_S = 120.0
"""The soak's growth is counted from here: imports, caches and Zenoh's pools are filled."""


def soak_script(path: Path, seconds: float) -> Path:
    """A scripted SpaceMouse: enable, then each axis in turn back and forth (0.5 s each
    way, at 60 %), for ``seconds``: every joint moves and comes back, so none reaches a
    limit however long the soak."""
    lines = list(ENABLE)
    axes = ("rx", "ry", "rz", "tz")
    for i in range(int(seconds / 0.5) + 1):
        axis = axes[(i // 2) % len(axes)]
        lines.append(f"[[segment]]\nseconds = 0.5\n{axis} = {0.6 if i % 2 == 0 else -0.6}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def rss_kb(pid: int) -> int:
    """A process's resident memory (``VmRSS``, kB); 0 once it has gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def growth_mb_per_h(samples: list[tuple[float, int]]) -> float:
    """The least-squares slope of (seconds, kB) samples, in MB per hour (0 for fewer than 2)."""
    if len(samples) < 2:
        return 0.0
    n = len(samples)
    mt = sum(t for t, _ in samples) / n
    mk = sum(k for _, k in samples) / n
    var = sum((t - mt) ** 2 for t, _ in samples)
    if var == 0:
        return 0.0
    slope = sum((t - mt) * (k - mk) for t, k in samples) / var  # kB per second
    return slope * 3600 / 1000


def run_soak(out: Path, minutes: float, priority: int, split: float) -> None:
    """The whole system for ``minutes``: each process's memory over time, as a table."""
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    seconds = minutes * 60
    script = soak_script(out / "soak.toml", seconds + 60)
    rt = ["--realtime-priority", str(priority)]
    quiet = ["--quiet", *rt]
    recording = out / "soak.mcap"
    for old in out.glob("soak*.mcap"):
        old.unlink()
    split_args = ["--split-minutes", f"{split:g}"] if split > 0 else []
    procs: dict[str, subprocess.Popen[Any]] = {}
    logs = {name: (out / f"soak-{name}.log").open("w") for name in ("slave", "master", "record")}
    samples: dict[str, list[tuple[float, int]]] = {name: [] for name in logs}
    try:
        procs["slave"] = subprocess.Popen(
            [*FLEXBRIDGE, "slave", "--listen", endpoint, *rt],
            stdout=logs["slave"],
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + 60
        while "INIT -> IDLE" not in (out / "soak-slave.log").read_text(errors="replace"):
            if time.monotonic() > deadline or procs["slave"].poll() is not None:
                print("soak: the slave did not reach IDLE", flush=True)
                return
            time.sleep(0.1)
        procs["record"] = subprocess.Popen(
            [*FLEXBRIDGE, "record", str(recording), "--connect", endpoint, *split_args],
            stdout=logs["record"],
            stderr=subprocess.STDOUT,
        )
        procs["master"] = subprocess.Popen(
            [*FLEXBRIDGE, "master", "--input", f"sim:{script}", "--connect", endpoint, *quiet],
            stdout=logs["master"],
            stderr=subprocess.STDOUT,
        )
        start = time.monotonic()
        while (elapsed := time.monotonic() - start) < seconds:
            time.sleep(min(SOAK_SAMPLE_S, seconds - elapsed))
            t = time.monotonic() - start
            for name, proc in procs.items():
                samples[name].append((t, rss_kb(proc.pid)))
            mb = ", ".join(f"{n} {samples[n][-1][1] / 1000:.1f}" for n in procs)
            print(f"soak {t / 60:.1f}/{minutes:g} min: RSS [MB] {mb} (load {_load()})", flush=True)
    finally:
        for name in ("record", "master", "slave"):  # the recorder first: no master_lost in it
            if name in procs:
                procs[name].send_signal(signal.SIGINT)
                try:
                    procs[name].wait(timeout=30)
                except subprocess.TimeoutExpired:
                    _end(procs[name])
        for f in logs.values():
            f.close()
    _soak_report(out, minutes, priority, split, samples)


def _soak_report(
    out: Path,
    minutes: float,
    priority: int,
    split: float,
    samples: dict[str, list[tuple[float, int]]],
) -> None:
    """The soak's table, its FAULTs and the recorder's last line."""
    seconds = minutes * 60
    text = (out / "soak-slave.log").read_text(encoding="utf-8", errors="replace")
    faults = [m.groups() for m in _FAULT.finditer(text)]
    rows = []
    for name, got in samples.items():
        warm = [(t, k) for t, k in got if t >= SOAK_WARMUP_S]
        half = [(t, k) for t, k in got if t >= seconds / 2]
        if not warm:
            continue
        rows.append(
            [
                name,
                f"{warm[0][1] / 1000:.1f}",
                f"{warm[-1][1] / 1000:.1f}",
                f"{growth_mb_per_h(warm):+.2f}",
                f"{growth_mb_per_h(half):+.2f}",
            ]
        )
    print()
    print(
        f"### Soak: {minutes:g} min, slave at realtime {priority or 'off'}, every axis moving, "
        f"recorder{f' split every {split:g} min' if split else ''}\n"
    )
    print(
        table(
            [
                "process",
                f"RSS at {SOAK_WARMUP_S / 60:g} min [MB]",
                "RSS at the end [MB]",
                "growth [MB/h]",
                "growth, second half [MB/h]",
            ],
            rows,
        )
    )
    tail = (out / "soak-record.log").read_text(encoding="utf-8", errors="replace").strip()
    print(f"\nslave FAULTs: {len(faults)}" + "".join(f"; {c}: {d}" for c, d in faults[:3]))
    print("recorder: " + (tail.splitlines()[-1] if tail else "(no output)") + "\n", flush=True)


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
    parser.add_argument(
        "--soak", type=float, default=0.0, help="minutes of the whole system's memory soak"
    )
    parser.add_argument(
        "--soak-split", type=float, default=0.0, help="the soak's record --split-minutes"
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
        if args.soak > 0:
            run_soak(out / "soak", args.soak, variants[0] if variants else 0, args.soak_split)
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
