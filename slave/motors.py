"""Every Motoron the motor table names, as one bank the control loop drives.

The I2C budget sets the shape. At 400 kHz a speed frame for one board takes about
0.2 ms and a status read about 0.25 ms, so the loop cannot write and read every board
every cycle at 1 kHz. Each cycle the bank:

* writes a board's two speeds (one Set all speeds frame) when they changed, or when
  ``keepalive_ms`` passed since its last frame, which keeps the board's own command
  timeout fed;
* reads one item of a round-robin schedule: a board's status flags and VIN (one
  4-byte read), or one motor's current sense;
* reads the gripper's current every cycle, for the grasp-force estimate.

Status flags are turned into fault causes by
:func:`~flexbridge.slave.board_status.fault_from_status` (pure).
"""

from __future__ import annotations

import errno
from collections.abc import Callable
from dataclasses import dataclass, field

from flexbridge.common.messages import BoardStatus
from flexbridge.common.states import FaultCause
from flexbridge.slave.board_status import fault_from_status
from flexbridge.slave.config import MotorSettings, SlaveConfig
from flexbridge.slave.i2c import I2CBus
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.driver import BoardSetup, FirmwareVersion, Motoron
from flexbridge.slave.motoron.errors import MotorBusError

_NACK = (errno.EREMOTEIO, errno.EIO, errno.ENXIO)
_CHANGES_KEPT = 64
"""Speed changes kept per motor between two reads (a read takes them all, every cycle)."""


def frame_due(target: list[int], sent: list[int], since_sent_s: float, keepalive_s: float) -> bool:
    """A board's speeds are sent when they changed or the keep-alive interval has passed."""
    return target != sent or since_sent_s >= keepalive_s


def is_nack(e: MotorBusError) -> bool:
    """Whether the bus error was a missing acknowledge (no board there)."""
    cause = e.__cause__
    return isinstance(cause, OSError) and cause.errno in _NACK


@dataclass
class BoardState:
    """What the bank knows of one board."""

    driver: Motoron
    speeds: list[int] = field(default_factory=lambda: [0, 0])
    sent_at: float = -1e9
    flags: int = 0
    vin: float | None = None
    errors: int = 0
    firmware: FirmwareVersion | None = None
    longest_gap_s: float = 0.0
    """The longest time between two frames to this board since its status was last read."""

    def unfed_s(self, now: float) -> float:
        """The longest the board has gone without a frame, up to ``now``."""
        return max(self.longest_gap_s, now - self.sent_at) if self.sent_at > -1e8 else 0.0

    def status(self) -> BoardStatus:
        """The board's entry in ``diagnostics``."""
        vin = self.vin if self.vin is None else max(0.0, min(100.0, self.vin))
        return BoardStatus(
            address=self.driver.address, status_flags=self.flags, vin=vin, errors=self.errors
        )


class MotorBank:
    """The boards of the motor table and the motors on them."""

    def __init__(
        self, bus: I2CBus, cfg: SlaveConfig, clock: Callable[[], float] | None = None
    ) -> None:
        """Drivers for every board the enabled motors use (no bus traffic yet).

        ``clock`` stamps each frame when its write completed (:meth:`take_changes`);
        without one, a frame is stamped with the ``now`` it was sent at.
        """
        self._clock = clock
        b = cfg.boards
        self.setup = BoardSetup(
            command_timeout_ms=b.command_timeout_ms,
            accel=b.accel,
            decel=b.decel,
            min_vin_v=b.min_vin_v,
            error_response=p.ErrorResponse[b.error_response.upper()],
        )
        self.keepalive_s = b.keepalive_ms / 1000.0
        self.motors: dict[str, MotorSettings] = dict(cfg.motors.enabled())
        self._on_board: dict[int, list[tuple[str, int]]] = {}
        """Each board's motors: (role, index of its channel in the frame)."""
        for role, m in self.motors.items():
            self._on_board.setdefault(m.board, []).append((role, m.channel - 1))
        self._changes: dict[str, list[tuple[float, int]]] = {role: [] for role in self.motors}
        """Each motor's speed changes not yet taken: (when written, speed)."""
        self.boards = {
            addr: BoardState(Motoron(bus, addr, read_delay_s=b.read_delay_ms / 1000.0))
            for addr in cfg.motors.boards
        }
        self.current_a: dict[str, float] = {}
        self._schedule: list[tuple[str, int | str]] = [("status", a) for a in self.boards]
        self._schedule += [("current", r) for r in self.motors if r != "gripper"]
        self._next = 0

    def configure(self) -> None:
        """INIT's checks on every board: firmware, the careful set-up, VIN and status.

        Raises:
            MotorBusError: a transfer failed (``is_nack`` tells a missing board).
            BoardCheckError: low VIN, no power or a motor fault.
        """
        for board in self.boards.values():
            board.firmware = board.driver.firmware_version()
            board.vin = board.driver.configure(self.setup)
            board.flags = board.driver.status_flags()
            board.speeds = [0, 0]
            board.sent_at = -1e9
        self.current_a.clear()

    def command(self, speeds: dict[str, int], now: float, *, force: bool = False) -> int:
        """Send every board whose speeds changed or whose keep-alive is due; returns frames sent.

        ``speeds`` maps motor roles to Motoron speeds; a role not named gets 0. ``force``
        sends every board regardless.

        Raises:
            MotorBusError: a transfer failed (the board's error count is raised first).
        """
        wanted: dict[int, list[int]] = {a: [0, 0] for a in self.boards}
        for role, m in self.motors.items():
            wanted[m.board][m.channel - 1] = speeds.get(role, 0)
        sent = 0
        for addr, board in self.boards.items():
            target = wanted[addr]
            if not force and not frame_due(
                target, board.speeds, now - board.sent_at, self.keepalive_s
            ):
                continue
            try:
                board.driver.set_all_speeds(target)
            except MotorBusError:
                board.errors += 1
                raise
            written = self._clock() if self._clock is not None else now
            for role, i in self._on_board[addr]:
                if target[i] != board.speeds[i]:
                    log = self._changes[role]
                    log.append((written, target[i]))
                    del log[:-_CHANGES_KEPT]
            if board.sent_at > -1e8:
                board.longest_gap_s = max(board.longest_gap_s, now - board.sent_at)
            board.speeds, board.sent_at = target, now
            sent += 1
        return sent

    def take_changes(self, role: str, until: float) -> list[tuple[float, int]]:
        """The motor's speed changes written up to ``until``, oldest first, as (when, speed).

        Each is taken once: what the encoder plausibility check integrates between two
        reads. A change written after ``until`` stays for the next call.
        """
        log = self._changes[role]
        if not log:
            return []
        n = 0
        while n < len(log) and log[n][0] <= until:
            n += 1
        taken, log[:] = log[:n], log[n:]
        return taken

    def sent_speed(self, role: str) -> int:
        """The speed last sent to a motor's board for that motor."""
        m = self.motors[role]
        return self.boards[m.board].speeds[m.channel - 1]

    def stop(self) -> list[MotorBusError]:
        """Coast every motor now, board by board; returns the boards that failed (best effort)."""
        failed = []
        for board in self.boards.values():
            try:
                board.driver.coast_now()
                board.speeds = [0, 0]
            except MotorBusError as e:
                board.errors += 1
                failed.append(e)
        return failed

    def _read_current(self, role: str) -> None:
        m = self.motors[role]
        board = self.boards[m.board]
        try:
            self.current_a[role] = board.driver.current_sense_amps(m.channel)
        except MotorBusError:
            board.errors += 1
            raise

    def poll(self) -> int | None:
        """One round-robin read, plus the gripper's current; the board whose status was read.

        Raises:
            MotorBusError: a transfer failed.
        """
        if "gripper" in self.motors:
            self._read_current("gripper")
        if not self._schedule:
            return None
        kind, what = self._schedule[self._next]
        self._next = (self._next + 1) % len(self._schedule)
        if kind == "current":
            self._read_current(str(what))
            return None
        self.read_status(int(what))
        return int(what)

    def read_status(self, address: int) -> BoardState:
        """Read one board's status flags and VIN now.

        Raises:
            MotorBusError: a transfer failed.
        """
        board = self.boards[address]
        try:
            board.flags, board.vin = board.driver.status_and_vin()
        except MotorBusError:
            board.errors += 1
            raise
        if not board.flags & p.Status.COMMAND_TIMEOUT_LATCHED:
            board.longest_gap_s = 0.0  # kept while a latched timeout awaits its verdict
        return board

    def status_fault(self, address: int) -> tuple[FaultCause, str] | None:
        """The fault the board's last status read shows, or None."""
        board = self.boards[address]
        return fault_from_status(board.flags, board.vin, self.setup.min_vin_v)

    def rearm(self, address: int) -> None:
        """Clear a board's latched stop (its speeds are zero first).

        Raises:
            MotorBusError: a transfer failed.
        """
        board = self.boards[address]
        try:
            board.driver.rearm()
        except MotorBusError:
            board.errors += 1
            raise
        board.speeds = [0, 0]
        board.longest_gap_s = 0.0

    def statuses(self) -> tuple[BoardStatus, ...]:
        """Every board's entry in ``diagnostics``."""
        return tuple(b.status() for b in self.boards.values())

    def errors(self) -> int:
        """I2C errors on every board since start."""
        return sum(b.errors for b in self.boards.values())
