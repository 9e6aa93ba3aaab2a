"""A TCP proxy on loopback that can cut the link silently (a blackhole), for link-loss tests.

Every accepted connection is forwarded to one upstream address. While ``blackhole`` is
set, bytes in both directions are read and thrown away and nothing is closed: what a
pulled cable or a dead switch looks like to both ends, which only their leases notice.
"""

from __future__ import annotations

import contextlib
import socket
import threading


class BlackholeProxy:
    """Listens on 127.0.0.1 (a free port) and forwards to ``upstream``."""

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self.blackhole = threading.Event()
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port: int = self._server.getsockname()[1]
        self._closed = threading.Event()
        self._sockets: list[socket.socket] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                down, _ = self._server.accept()
            except OSError:
                return
            try:
                up = socket.create_connection(self.upstream, timeout=2)
            except OSError:
                down.close()
                continue
            for s in (down, up):  # as Zenoh's own sockets: without it, Nagle's algorithm
                # holds each small write until the last is acknowledged, and a receiver that
                # also sends (the slave's link probes) delays its acknowledgements to ride on
                # them: commands then arrived in bursts every 50 ms, up to 47 ms late
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._sockets += [down, up]
            for a, b in ((down, up), (up, down)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                if not self.blackhole.is_set():
                    dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        self._closed.set()
        self._server.close()
        with self._lock:
            for s in self._sockets:
                with contextlib.suppress(OSError):
                    s.close()


def main() -> None:
    """Run as a process: ``netproxy.py UPSTREAM_PORT [PRIORITY]``; stdin lines cut/restore.

    Prints ``PORT <n>`` once listening and ``OK <command>`` after each command. With a
    priority it runs under SCHED_FIFO where allowed, so a busy test machine cannot stall
    the forwarding (and fake a cut the test did not make).
    """
    import sys

    from flexbridge.common.realtime import make_realtime

    if len(sys.argv) > 2:
        make_realtime(int(sys.argv[2]))
    proxy = BlackholeProxy(("127.0.0.1", int(sys.argv[1])))
    print(f"PORT {proxy.port}", flush=True)
    for line in sys.stdin:
        command = line.strip()
        if command == "cut":
            proxy.blackhole.set()
        elif command == "restore":
            proxy.blackhole.clear()
        print(f"OK {command}", flush=True)
    proxy.close()


if __name__ == "__main__":
    main()
