"""flexbridge netem: the schedule (pure), and the proxy on real sockets, changed while it runs."""

from __future__ import annotations

import itertools
import json
import random
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from flexbridge.demos.children import free_port
from flexbridge.tools.netem import Impairment, delivery_time
from tests.processes import Proc, flexbridge


def test_a_chunk_is_delayed_and_never_overtakes_the_one_before() -> None:
    rng = random.Random(1)
    imp = Impairment(delay_ms=50, jitter_ms=20)
    ahead, t = 0.0, 0.0
    times = []
    for i in range(500):
        t = i * 0.001
        ahead = delivery_time(t, 100, ahead, imp, rng)
        times.append(ahead)
        assert ahead >= t + 0.030 - 1e-9  # delay - jitter at least
    assert times == sorted(times)  # a TCP stream keeps its order
    assert max(b - a for a, b in itertools.pairwise(times)) < 0.041


def test_loss_delivers_late_with_the_stream_behind_it() -> None:
    rng = random.Random(2)
    imp = Impairment(loss=1.0, loss_ms=200)
    first = delivery_time(0.0, 10, 0.0, imp, rng)
    assert first == pytest.approx(0.2)
    second = delivery_time(0.001, 10, first, Impairment(), rng)
    assert second == first  # head-of-line: it waits for the retransmission


def test_the_rate_limit_spaces_the_bytes() -> None:
    imp = Impairment(rate_kbps=80)  # 10 kB/s
    ahead = 0.0
    for _ in range(10):
        ahead = delivery_time(0.0, 1000, ahead, imp, random.Random(0))
    assert ahead == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"delay_ms": -1}, "delay_ms"),
        ({"loss": 1.5}, "loss"),
        ({"blackhole": 1}, "blackhole"),
        ({"delay_ms": True}, "delay_ms"),
        ({"bandwidth": 3}, "unknown setting bandwidth"),
    ],
)
def test_bad_settings_are_refused_by_name(change: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Impairment().changed(change)


class Echo:
    """A TCP echo server on loopback (the far end of the proxy)."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            threading.Thread(target=self._echo, args=(conn,), daemon=True).start()

    @staticmethod
    def _echo(conn: socket.socket) -> None:
        with conn:
            while data := conn.recv(4096):
                conn.sendall(data)


def _round_trip(port: int, timeout: float = 3.0) -> float | None:
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        t = time.monotonic()
        s.sendall(b"x")
        try:
            s.recv(1)
        except TimeoutError:
            return None
        return time.monotonic() - t


def _control(ctl: Path, *changes: str) -> dict[str, object]:
    action = (
        ("set", "--control", str(ctl), *changes) if changes else ("show", "--control", str(ctl))
    )
    out = subprocess.run(
        flexbridge("netem", *action),
        capture_output=True,
        text=True,
        check=True,
    )
    answer: dict[str, object] = json.loads(out.stdout)
    return answer


def test_the_proxy_delays_cuts_and_restores_while_it_runs(
    procs: Callable[[list[str]], Proc], tmp_path: Path
) -> None:
    echo = Echo()
    port, ctl = free_port(), tmp_path / "netem.sock"
    proxy = procs(
        flexbridge(
            "netem",
            "--listen",
            f"127.0.0.1:{port}",
            "--upstream",
            f"127.0.0.1:{echo.port}",
            "--control",
            str(ctl),
        )
    )
    proxy.expect("netem: 127.0.0.1")
    rtt = _round_trip(port)
    assert rtt is not None and rtt < 0.05
    answer = _control(ctl, "delay_ms=60")
    assert answer["settings"]["delay_ms"] == 60.0  # type: ignore[index]
    rtt = _round_trip(port)
    assert rtt is not None and 0.12 <= rtt < 0.5  # 60 ms each way
    _control(ctl, "delay_ms=0", "blackhole=true")
    assert _round_trip(port, timeout=0.5) is None  # silent: nothing back, nothing closed
    _control(ctl, "blackhole=false")
    rtt = _round_trip(port)  # a new connection is whole again
    assert rtt is not None and rtt < 0.05
    shown = subprocess.run(
        flexbridge("netem", "show", "--control", str(ctl)), capture_output=True, text=True
    )
    counters = json.loads(shown.stdout)["counters"]
    assert counters["dropped"] >= 1 and counters["connections"] == 4


def test_a_bad_change_is_refused_and_changes_nothing(
    procs: Callable[[list[str]], Proc], tmp_path: Path
) -> None:
    echo = Echo()
    port, ctl = free_port(), tmp_path / "netem.sock"
    procs(
        flexbridge(
            "netem",
            "--listen",
            f"127.0.0.1:{port}",
            "--upstream",
            f"127.0.0.1:{echo.port}",
            "--control",
            str(ctl),
            "--delay",
            "5",
        )
    ).expect("netem: 127.0.0.1")
    bad = subprocess.run(
        flexbridge("netem", "set", "--control", str(ctl), "loss=2"), capture_output=True, text=True
    )
    assert bad.returncode == 2 and "loss" in bad.stderr
    assert _control(ctl)["settings"]["delay_ms"] == 5.0  # type: ignore[index]


@pytest.mark.process
def test_netem_refuses_to_listen_beyond_loopback_unless_told() -> None:
    out = subprocess.run(
        flexbridge("netem", "--listen", "0.0.0.0:1", "--upstream", "127.0.0.1:2"),
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2 and "--insecure" in out.stderr
