"""systemd's notify protocol and journald priorities, with nothing but the standard library.

Under ``Type=notify`` systemd passes ``NOTIFY_SOCKET`` (a Unix datagram socket, ``@`` for
the abstract namespace) and, with ``WatchdogSec``, ``WATCHDOG_USEC``. :class:`Notifier`
sends ``READY=1`` once the slave is up, ``WATCHDOG=1`` from the control loop itself (so a
hung loop, not merely a live process, is what keeps it alive), ``STATUS=`` lines and
``STOPPING=1``. Outside systemd every call does nothing.

journald reads a ``<N>`` prefix on each line of a service's output as its priority
(``SyslogLevelPrefix``, on by default): :func:`journal_prefix` gives the prefix for a
logging level, so ``journalctl -p err`` shows every fault.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, Mapping

PRIORITIES = {
    logging.CRITICAL: 2,
    logging.ERROR: 3,
    logging.WARNING: 4,
    logging.INFO: 6,
    logging.DEBUG: 7,
}
"""Python logging level -> syslog priority (crit, err, warning, info, debug)."""


def journal_prefix(levelno: int) -> str:
    """``<N>``: the syslog priority journald gives a line of this logging level."""
    for level, prio in sorted(PRIORITIES.items(), reverse=True):
        if levelno >= level:
            return f"<{prio}>"
    return "<7>"


def under_journald(env: Mapping[str, str] | None = None, stream_fd: int = 2) -> bool:
    """Whether ``stream_fd`` is journald's stream (``JOURNAL_STREAM`` names its device:inode)."""
    env = os.environ if env is None else env
    value = env.get("JOURNAL_STREAM", "")
    if ":" not in value:
        return False
    try:
        st = os.fstat(stream_fd)
    except OSError:
        return False
    return value == f"{st.st_dev}:{st.st_ino}"


class Notifier:
    """sd_notify for one process; a no-op without ``NOTIFY_SOCKET``."""

    def __init__(
        self,
        env: Mapping[str, str] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Read the socket and the watchdog interval from ``env`` (the process's by default)."""
        env = os.environ if env is None else env
        self.clock = clock
        self.address = env.get("NOTIFY_SOCKET", "")
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and mine else 0.0
        """systemd's watchdog interval (0: none); pinged at a quarter of it."""
        self._last_ping = -1e9
        self._sock: socket.socket | None = None
        self.sent: list[str] = []
        """What was sent (for the tests and the status line)."""

    @property
    def enabled(self) -> bool:
        """Whether systemd listens."""
        return bool(self.address)

    def _send(self, text: str) -> None:
        if not self.address:
            return
        addr = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.sendto(text.encode(), addr)
            self.sent.append(text)
        except OSError:
            logging.getLogger("flexbridge.systemd").debug("sd_notify failed", exc_info=True)

    def ready(self, status: str = "") -> None:
        """The service is up."""
        self._send("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, text: str) -> None:
        """A one-line status for ``systemctl status``."""
        self._send(f"STATUS={text}")

    def watchdog(self, now: float | None = None) -> None:
        """Call from every loop cycle; pings systemd at a quarter of its interval."""
        if not self.watchdog_s:
            return
        now = self.clock() if now is None else now
        if now - self._last_ping >= self.watchdog_s / 4:
            self._last_ping = now
            self._send("WATCHDOG=1")

    def stopping(self) -> None:
        """The service is stopping."""
        self._send("STOPPING=1")

    def close(self) -> None:
        """Close the socket."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
