"""A sim bench in its own process, reached over a Unix socket.

Real boards outlive the slave: when the slave process dies, the Motorons stop their
motors by their own command timeout. To test that, the bench must outlive the slave too,
so ``flexbridge sim serve`` runs a :class:`~flexbridge.slave.sim.bench.SimBench` and
serves it here, and the slave (``--hardware sim-remote --sim-socket PATH``) reaches it
with :class:`RemoteBench`, which has the same ``i2c_rdwr`` and ``read`` as the bench.
The same socket serves ``flexbridge sim status`` and ``flexbridge sim inject``; a slave
with an in-process bench (``--hardware sim --sim-socket PATH``) serves it too.

Wire format: each request and reply is a msgpack map preceded by its length (4 bytes,
big-endian). Requests: ``{"op": "rdwr", "msgs": [[addr, "w", bytes] | [addr, "r", n]]}``
-> ``{"ok": true, "reads": [bytes, ...]}`` or ``{"ok": false, "errno": n, "error": s}``;
``{"op": "counts"}`` -> ``{"ok": true, "counts": {role: n}, "edges": {role: t}}`` (when each
count last changed, CLOCK_MONOTONIC seconds); ``{"op": "snapshot"}``;
``{"op": "inject", "fault": s, "args": [..]}``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import socket
import struct
import threading
from pathlib import Path
from typing import Any

import msgpack
from smbus2 import i2c_msg

from flexbridge.common.errors import FlexbridgeError
from flexbridge.slave.i2c import is_read
from flexbridge.slave.sim.bench import InjectError, SimBench

_HEADER = struct.Struct(">I")
_MAX_FRAME = 1 << 20


class BenchLinkError(FlexbridgeError):
    """The bench process cannot be reached, or answered something unreadable."""


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    chunks = bytearray()
    while len(chunks) < n:
        chunk = sock.recv(n - len(chunks))
        if not chunk:
            raise ConnectionError("the peer closed the connection")
        chunks += chunk
    return bytes(chunks)


def send_frame(sock: socket.socket, obj: Any) -> None:
    """Send one length-prefixed msgpack frame."""
    data = msgpack.packb(obj, use_bin_type=True)
    sock.sendall(_HEADER.pack(len(data)) + data)


def recv_frame(sock: socket.socket) -> Any:
    """Receive one length-prefixed msgpack frame."""
    (length,) = _HEADER.unpack(_recv_exact(sock, _HEADER.size))
    if length > _MAX_FRAME:
        raise ConnectionError(f"frame of {length} bytes is over the {_MAX_FRAME} limit")
    return msgpack.unpackb(_recv_exact(sock, length), raw=False)


class BenchServer:
    """Serves one bench on a Unix socket, one thread per client."""

    def __init__(self, bench: SimBench, path: str | Path) -> None:
        """Listen on ``path`` (a stale socket file there is replaced)."""
        self.bench = bench
        self.path = str(path)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(self.path)
        self._sock.listen(8)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="bench-server", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            while True:
                try:
                    request = recv_frame(conn)
                except (ConnectionError, OSError, ValueError, msgpack.UnpackException):
                    return
                try:
                    send_frame(conn, self.handle(request))
                except OSError:
                    return

    def handle(self, request: Any) -> dict[str, Any]:  # noqa: PLR0911 - one reply per op
        """The reply to one request (never raises: errors become ``ok: false``)."""
        if not isinstance(request, dict):
            return {"ok": False, "error": "a request must be a map"}
        op = request.get("op")
        try:
            if op == "rdwr":
                return self._rdwr(request.get("msgs"))
            if op == "counts":
                counts = self.bench.read()
                return {"ok": True, "counts": counts, "edges": self.bench.edge_times()}
            if op == "snapshot":
                return {"ok": True, "snapshot": self.bench.snapshot()}
            if op == "inject":
                args = request.get("args") or []
                done = self.bench.inject(str(request.get("fault")), *args)
                return {"ok": True, "done": done}
        except InjectError as e:
            return {"ok": False, "error": str(e)}
        return {"ok": False, "error": f"unknown op {op!r}"}

    def _rdwr(self, spec: Any) -> dict[str, Any]:
        msgs: list[i2c_msg] = []
        if not isinstance(spec, list):
            return {"ok": False, "error": "msgs must be a list"}
        for item in spec:
            if not (isinstance(item, list) and len(item) == 3 and isinstance(item[0], int)):
                return {"ok": False, "error": f"bad message {item!r}"}
            addr, kind, data = item
            if kind == "w" and isinstance(data, bytes):
                msgs.append(i2c_msg.write(addr, data))
            elif kind == "r" and isinstance(data, int) and 0 < data <= 256:
                msgs.append(i2c_msg.read(addr, data))
            else:
                return {"ok": False, "error": f"bad message {item!r}"}
        try:
            self.bench.i2c_rdwr(*msgs)
        except OSError as e:
            return {"ok": False, "errno": e.errno, "error": e.strerror or str(e)}
        return {"ok": True, "reads": [bytes(m) for m in msgs if is_read(m)]}

    def close(self) -> None:
        """Stop serving and remove the socket file."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        self._sock.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)


class RemoteBench:
    """A client of :class:`BenchServer`: an I2C bus and an encoder source, over the socket."""

    def __init__(self, path: str | Path, timeout_s: float = 1.0) -> None:
        """Connect to the bench at ``path``.

        Raises:
            BenchLinkError: nothing listens there.
        """
        self.path = str(path)
        self._edges: dict[str, float] = {}
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout_s)
        try:
            self._sock.connect(self.path)
        except OSError as e:
            self._sock.close()
            raise BenchLinkError(f"{self.path}: no sim bench answers: {e.strerror or e}") from None
        self._lock = threading.Lock()

    def call(self, request: dict[str, Any]) -> dict[str, Any]:
        """Send one request and return its reply.

        Raises:
            BenchLinkError: the link broke or the reply is not a map.
        """
        with self._lock:
            try:
                send_frame(self._sock, request)
                reply = recv_frame(self._sock)
            except (OSError, ConnectionError, ValueError, msgpack.UnpackException) as e:
                raise BenchLinkError(f"{self.path}: sim bench link lost: {e}") from None
        if not isinstance(reply, dict):
            raise BenchLinkError(f"{self.path}: the bench's reply is not a map")
        return reply

    def i2c_rdwr(self, *msgs: i2c_msg) -> None:
        """smbus2's combined transfer, carried out by the bench process.

        A NACK comes back as the same ``OSError`` the kernel raises; a broken link also
        raises ``OSError`` (EIO), as a bus whose controller vanished would.
        """
        spec = [[m.addr, "r", m.len] if is_read(m) else [m.addr, "w", bytes(m)] for m in msgs]
        try:
            reply = self.call({"op": "rdwr", "msgs": spec})
        except BenchLinkError as e:
            raise OSError(5, str(e)) from None
        if not reply.get("ok"):
            raise OSError(int(reply.get("errno") or 5), str(reply.get("error")))
        reads = iter(reply.get("reads", []))
        for m in msgs:
            if is_read(m):
                data = next(reads, b"")
                ctypes.memmove(m.buf, data, min(len(data), m.len))

    def read(self) -> dict[str, int]:
        """Every motor's encoder count.

        Raises:
            BenchLinkError: the bench is gone.
        """
        reply = self.call({"op": "counts"})
        counts, edges = reply.get("counts"), reply.get("edges", {})
        if not isinstance(counts, dict) or not isinstance(edges, dict):
            raise BenchLinkError(f"{self.path}: bad counts reply")
        self._edges = {str(k): float(v) for k, v in edges.items()}
        return {str(k): int(v) for k, v in counts.items()}

    def edge_times(self) -> dict[str, float]:
        """When each motor's count last changed, as of the last :meth:`read`."""
        return dict(self._edges)

    def errors(self) -> int:
        """Missed encoder edges: none on the bench."""
        return 0

    def snapshot(self) -> dict[str, Any]:
        """The bench's state (see :meth:`SimBench.snapshot`)."""
        snap = self.call({"op": "snapshot"}).get("snapshot")
        if not isinstance(snap, dict):
            raise BenchLinkError(f"{self.path}: bad snapshot reply")
        return snap

    def inject(self, fault: str, *args: Any) -> str:
        """Inject a fault in the bench.

        Raises:
            InjectError: the bench refused it.
        """
        reply = self.call({"op": "inject", "fault": fault, "args": list(args)})
        if not reply.get("ok"):
            raise InjectError(str(reply.get("error")))
        return str(reply.get("done"))

    def close(self) -> None:
        """Close the connection."""
        self._sock.close()
