"""``flexbridge netem``: a TCP proxy that impairs the link between two endpoints (asyncio).

Every connection accepted on ``--listen`` is forwarded to ``--upstream``. Each direction
of each connection is a stream of chunks; every chunk is held until its delivery time:

* ``delay_ms`` each way (the round trip grows by twice that), plus ``jitter_ms`` drawn
  uniformly from [-jitter, +jitter] for each chunk. A TCP stream keeps its order, so a
  chunk is never delivered before the one ahead of it: jitter that would reorder
  becomes extra delay, as it does inside a real TCP connection.
* ``loss``: the probability that a chunk is "lost". TCP never loses a byte; it
  retransmits, and everything behind the lost segment waits. So a lost chunk is delivered
  ``loss_ms`` late (200 ms by default, Linux's minimum retransmission timeout), with the
  stream behind it.
* ``rate_kbps``: the bandwidth each way (0: unlimited). A chunk cannot finish before the
  previous one's bytes have been sent at this rate.
* ``blackhole``: read and throw away every byte both ways and close nothing, as a pulled
  cable or a dead switch does. The ends notice only through their own leases and
  timeouts. A stream that has lost bytes cannot be resumed: when the blackhole ends,
  Zenoh sees a broken stream, closes the link and connects again.

The settings change while it runs. ``--control PATH`` serves a Unix socket that takes
one JSON object per line (``{"delay_ms": 50}``) and answers the settings now in force
(``flexbridge netem set``/``show``). SIGUSR1 toggles the blackhole. Each change is
printed as one line.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import os
import random
import signal
import socket
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from flexbridge.common.args import error, host_port, number
from flexbridge.common.security import endpoint_is_loopback

CHUNK = 65536


@dataclass(frozen=True, slots=True)
class Impairment:
    """What the proxy does to each direction of every connection."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    loss_ms: float = 200.0
    rate_kbps: float = 0.0
    blackhole: bool = False

    def __post_init__(self) -> None:
        """Reject values that make no sense (negative times, a probability over 1)."""
        for name in ("delay_ms", "jitter_ms", "loss_ms", "rate_kbps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} = {value!r}: must be a number")
            if not 0.0 <= value <= 600_000.0:
                raise ValueError(f"{name} = {value!r}: must be between 0 and 600000")
        if isinstance(self.loss, bool) or not isinstance(self.loss, int | float):
            raise ValueError(f"loss = {self.loss!r}: must be a number")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss = {self.loss!r}: must be between 0 and 1")
        if not isinstance(self.blackhole, bool):
            raise ValueError(f"blackhole = {self.blackhole!r}: must be true or false")

    def changed(self, changes: dict[str, Any]) -> Impairment:
        """A copy with ``changes`` applied.

        Raises:
            ValueError: an unknown name or a bad value.
        """
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(
                f"unknown setting {', '.join(unknown)}; known: {', '.join(sorted(names))}"
            )
        return dataclasses.replace(self, **changes)

    def describe(self) -> str:
        """One line for the log."""
        rate = f"{self.rate_kbps:g} kbit/s" if self.rate_kbps else "unlimited"
        return (
            f"delay {self.delay_ms:g} ms each way, jitter {self.jitter_ms:g} ms, loss "
            f"{self.loss:g} (stall {self.loss_ms:g} ms), rate {rate}, blackhole "
            f"{'ON' if self.blackhole else 'off'}"
        )


def delivery_time(
    now: float, size: int, ahead: float, imp: Impairment, rng: random.Random
) -> float:
    """When a chunk of ``size`` bytes read at ``now`` is delivered (seconds, same clock).

    ``ahead`` is the delivery time of the chunk before it on the same stream: order is
    kept, so the result is never earlier.
    """
    t = now + imp.delay_ms / 1000.0
    if imp.jitter_ms:
        t += rng.uniform(-imp.jitter_ms, imp.jitter_ms) / 1000.0
    t = max(now, t)
    if imp.loss and rng.random() < imp.loss:
        t += imp.loss_ms / 1000.0
    if imp.rate_kbps:
        t = max(t, ahead + size * 8 / (imp.rate_kbps * 1000.0))
    return max(t, ahead)


@dataclass
class Counters:
    """What the proxy has done since it started."""

    connections: int = 0
    forwarded: int = 0
    dropped: int = 0
    """Bytes thrown away by the blackhole."""


class Proxy:
    """The proxy's state: the impairment in force, and its connections."""

    def __init__(self, upstream: tuple[str, int], imp: Impairment, seed: int | None = None) -> None:
        """Forward to ``upstream`` with ``imp``."""
        self.upstream = upstream
        self.imp = imp
        self.rng = random.Random(seed)
        self.counters = Counters()
        self._tasks: set[asyncio.Task[None]] = set()

    def update(self, changes: dict[str, Any]) -> Impairment:
        """Change the impairment (ValueError for a bad change, which changes nothing)."""
        self.imp = self.imp.changed(changes)
        print(f"netem: {self.imp.describe()}", flush=True)
        return self.imp

    async def handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One accepted connection: open the upstream one and pump both ways."""
        try:
            up_reader, up_writer = await asyncio.open_connection(*self.upstream)
        except OSError as e:
            print(f"netem: upstream {self.upstream[0]}:{self.upstream[1]}: {e}", flush=True)
            writer.close()
            return
        self.counters.connections += 1
        for w in (writer, up_writer):  # asyncio's default, said here: without it Nagle's
            # algorithm would add delay of its own (small writes held until acknowledged)
            sock = w.get_extra_info("socket")
            if sock is not None:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        pumps = [
            asyncio.create_task(self._pump(reader, up_writer)),
            asyncio.create_task(self._pump(up_reader, writer)),
        ]
        with contextlib.suppress(Exception):
            await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
        for task in pumps:
            task.cancel()
        for w in (writer, up_writer):
            with contextlib.suppress(Exception):
                w.close()

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Read chunks, schedule each, deliver them in order at their times."""
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[float, bytes] | None] = asyncio.Queue()
        sender = asyncio.create_task(self._deliver(queue, writer))
        ahead = 0.0
        try:
            while True:
                data = await reader.read(CHUNK)
                if not data:
                    break
                if self.imp.blackhole:
                    self.counters.dropped += len(data)
                    continue
                ahead = delivery_time(loop.time(), len(data), ahead, self.imp, self.rng)
                queue.put_nowait((ahead, data))
        finally:
            queue.put_nowait(None)
            with contextlib.suppress(Exception):
                await sender

    async def _deliver(
        self, queue: asyncio.Queue[tuple[float, bytes] | None], writer: asyncio.StreamWriter
    ) -> None:
        loop = asyncio.get_running_loop()
        while True:
            item = await queue.get()
            if item is None:
                return
            at, data = item
            wait = at - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            if self.imp.blackhole:  # it began while the chunk waited: thrown away too
                self.counters.dropped += len(data)
                continue
            writer.write(data)
            await writer.drain()
            self.counters.forwarded += len(data)

    async def control(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One control connection: a JSON object per line in, the settings per line out."""
        try:
            while line := await reader.readline():
                try:
                    changes = json.loads(line) if line.strip() else {}
                    if not isinstance(changes, dict):
                        raise ValueError("send one JSON object per line")
                    if changes:
                        self.update(changes)
                    answer: dict[str, Any] = {"ok": True, "settings": dataclasses.asdict(self.imp)}
                    answer["counters"] = dataclasses.asdict(self.counters)
                except (ValueError, TypeError) as e:
                    answer = {"ok": False, "error": str(e)}
                writer.write((json.dumps(answer) + "\n").encode())
                await writer.drain()
        finally:
            writer.close()


def build_parser(prog: str) -> argparse.ArgumentParser:
    """``flexbridge netem`` (run), ``set`` and ``show``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="A TCP proxy that adds delay, jitter, loss, a bandwidth limit or a "
        "silent blackhole between two endpoints, changeable while it runs.",
    )
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    run = sub.add_parser("run", help="run the proxy (the default)")
    _run_arguments(run)
    setp = sub.add_parser("set", help="change a running proxy: NAME=VALUE ...")
    setp.add_argument("--control", required=True, metavar="PATH", help="its control socket")
    setp.add_argument("changes", nargs="+", metavar="NAME=VALUE")
    show = sub.add_parser("show", help="print a running proxy's settings and counters")
    show.add_argument("--control", required=True, metavar="PATH", help="its control socket")
    return parser


_IMPAIRMENTS = (
    # flag, most, default, metavar, help
    ("--delay", 600_000, 0.0, "MS", "added delay each way (ms)"),
    ("--jitter", 600_000, 0.0, "MS", "uniform +-jitter on each chunk's delay (ms)"),
    ("--loss", 1, 0.0, "P", "probability that a chunk is lost (and retransmitted late)"),
    (
        "--loss-ms",
        600_000,
        200.0,
        "MS",
        "how late a lost chunk arrives (default 200: Linux's minimum RTO)",
    ),
    ("--rate", 10_000_000, 0.0, "KBPS", "bandwidth each way in kbit/s (0: unlimited)"),
)
"""The impairments a run starts with (each changeable while it runs: ``netem set``)."""


def _run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", type=host_port, required=True, metavar="HOST:PORT")
    p.add_argument("--upstream", type=host_port, required=True, metavar="HOST:PORT")
    for flag, most, default, metavar, help_ in _IMPAIRMENTS:
        p.add_argument(flag, type=number(0, most), default=default, metavar=metavar, help=help_)
    p.add_argument("--blackhole", action="store_true", help="start with the link cut")
    p.add_argument("--control", metavar="PATH", help="serve the control socket here")
    p.add_argument("--seed", type=int, help="seed of the jitter and loss draws")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="allow --listen beyond loopback (it relays whatever it is given)",
    )


def _parse_value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "on", "yes"):
        return True
    if low in ("false", "off", "no"):
        return False
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{text!r}: must be a number or true/false") from None


async def _serve(args: argparse.Namespace) -> int:
    imp = Impairment(args.delay, args.jitter, args.loss, args.loss_ms, args.rate, args.blackhole)
    proxy = Proxy(args.upstream, imp, args.seed)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    loop.add_signal_handler(
        signal.SIGUSR1, lambda: proxy.update({"blackhole": not proxy.imp.blackhole})
    )
    try:
        server = await asyncio.start_server(proxy.handle, *args.listen)
    except OSError as e:
        print(
            f"netem: --listen {args.listen[0]}:{args.listen[1]}: {e.strerror or e}", file=sys.stderr
        )
        return 1
    control = None
    if args.control:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(args.control)
        control = await asyncio.start_unix_server(proxy.control, path=args.control)
        os.chmod(args.control, 0o600)
    host, port = args.listen
    print(
        f"netem: {host}:{port} -> {args.upstream[0]}:{args.upstream[1]}; {imp.describe()}",
        flush=True,
    )
    async with server:
        await stop.wait()
    if control is not None:
        control.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(args.control)
    c = proxy.counters
    print(
        f"netem: stopped after {c.connections} connection(s), {c.forwarded} bytes "
        f"forwarded, {c.dropped} dropped",
        flush=True,
    )
    return 0


def ask(control: str, changes: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """Send ``changes`` (empty: none) to the proxy at ``control``; its answer.

    Raises:
        OSError: no proxy listens there.
    """
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(control)
        s.sendall((json.dumps(changes) + "\n").encode())
        data = b""
        while not data.endswith(b"\n"):
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    answer: dict[str, Any] = json.loads(data)
    return answer


def _changes(items: list[str]) -> dict[str, Any]:
    """``NAME=VALUE`` items as a change (ValueError for a malformed one)."""
    changes: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"{item!r}: must be NAME=VALUE")
        try:
            changes[name.replace("-", "_")] = _parse_value(value)
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None
    return changes


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge netem") -> int:
    """Entry point of ``flexbridge netem``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("run", "set", "show", "-h", "--help"):
        argv = ["run", *argv]
    args = build_parser(prog).parse_args(argv)
    if args.action == "run":
        host, port = args.listen
        if not endpoint_is_loopback(f"tcp/{host}:{port}") and not args.insecure:
            print(
                f"{prog}: error: --listen {args.listen[0]}: beyond loopback it relays "
                "anything to the upstream; add --insecure if that is meant",
                file=sys.stderr,
            )
            return 2
        return asyncio.run(_serve(args))
    try:
        answer = ask(args.control, _changes(args.changes) if args.action == "set" else {})
    except ValueError as e:
        return error(prog, e, 2)
    except OSError as e:
        return error(prog, f"--control {args.control}: {e.strerror or e}", 1)
    if not answer.get("ok"):
        return error(prog, f"{answer.get('error')}", 2)
    print(json.dumps(answer, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
