"""The master's view of the slave: what it heard on the slave's keys, kept for the loop.

Zenoh's callback threads write it (operating_state, setpoint_js echoes, the slave's link
probes and its own link figures, the slave tokens); the loop and the status line read it.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flexbridge.common.errors import ProtocolError
from flexbridge.common.link import RoundTrips, SeqLoss
from flexbridge.common.messages import LinkPing, LinkQuality, OperatingState, SetpointJs
from flexbridge.common.session import is_put
from flexbridge.common.states import FsmState

log = logging.getLogger("flexbridge.master")

LINK_WINDOW_S = 2.0
"""The window of this master's link figures (round trips, jitter, loss)."""


@dataclass
class SlaveView:
    """What the master knows of the slave (written by Zenoh callbacks)."""

    state: FsmState | None = None
    """The slave's own state (INIT, IDLE, TELEOP, FAULT); None until it is heard."""
    crtk: str = "?"
    """Its CRTK state."""
    fault: str | None = None
    fault_detail: str = ""
    owner: str | None = None
    is_homed: bool = False
    """CRTK's is_homed, as the slave last reported it."""
    masters: tuple[str, ...] | None = None
    """The master ids the slave sees alive (None until its first operating_state)."""
    trips: RoundTrips = field(default_factory=lambda: RoundTrips(LINK_WINDOW_S))
    """The command round trips (now minus the echoed stamp of this master's command)."""
    pings: SeqLoss = field(default_factory=lambda: SeqLoss(LINK_WINDOW_S))
    """The slave's link probes heard: their seq gaps are the loss this master sees."""
    link: LinkQuality | None = None
    """The slave's own view of the link (its speed scale), from ``link/quality/slave``."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    """Guards ``trips`` and ``pings`` (Zenoh's threads write, the loop reads)."""
    last_reply: str = ""
    slaves: set[str] = field(default_factory=set)
    """The slave tokens seen for the instrument: more than one is a twin."""
    master: str = ""
    """This master's id: only the echoes of its own commands are its round trips."""
    instrument: str = ""
    clock: Callable[[], float] = time.monotonic

    @property
    def twin(self) -> bool:
        """Two slaves answer for one instrument: never enable, never move."""
        return len(self.slaves) > 1

    # --- Zenoh's callbacks ---

    def on_state(self, sample: Any) -> None:
        """operating_state: the slave's state, fault, owner and the masters it sees."""
        try:
            s = OperatingState.decode(bytes(sample.payload.to_bytes()))
        except ProtocolError:
            return
        self.state, self.crtk = s.fsm_state, str(s.state)
        self.fault = None if s.fault is None else str(s.fault)
        self.fault_detail, self.owner = s.fault_detail, s.owner
        self.is_homed = s.is_homed
        self.masters = s.masters

    def on_setpoint(self, sample: Any) -> None:
        """setpoint_js: the echo of this master's command is one round trip."""
        try:
            s = SetpointJs.decode(bytes(sample.payload.to_bytes()))
        except ProtocolError:
            return
        if s.master == self.master and s.cmd_stamp_mono is not None:
            now = self.clock()
            with self.lock:
                self.trips.add(now, now - s.cmd_stamp_mono)

    def on_ping(self, ping: LinkPing, now: float) -> None:
        """A link probe of the slave's, heard (its seq gaps are this master's loss)."""
        with self.lock:
            self.pings.add(now, ping.seq)

    def on_slave_link(self, sample: Any) -> None:
        """link/quality/slave: the slave's own view of the link."""
        with contextlib.suppress(ProtocolError):
            self.link = LinkQuality.decode(bytes(sample.payload.to_bytes()))

    def on_slave_token(self, sample: Any) -> None:
        """A slave's liveliness token for the instrument appeared or went away."""
        key = str(sample.key_expr)
        if not is_put(sample):
            self.slaves.discard(key)
            return
        self.slaves.add(key)
        if self.twin:
            log.error(
                "two slaves declare instrument %s: %s; holding still until one is stopped",
                self.instrument,
                ", ".join(sorted(self.slaves)),
            )

    def link_quality(self, now: float, epoch: float, seq: int) -> LinkQuality:
        """The master's own view of the link over the window (on ``link/quality/<id>``)."""
        with self.lock:
            stats = self.trips.stats(now)
            loss = self.pings.loss(now)
        if stats.samples:
            reason = "command echoes timed"
        elif self.state is None:
            reason = "no slave heard"
        else:
            reason = "no echo of this master's commands in the window"
        return LinkQuality(
            stamp_mono=now,
            stamp_epoch=epoch,
            seq=seq,
            observer=self.master,
            peer=self.instrument,
            window_s=LINK_WINDOW_S,
            **stats.fields(),
            loss=loss,
            speed_scale=None,
            reason=reason,
        )
