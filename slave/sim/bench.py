"""The simulated bench: the boards, the bus and the plant the slave's configuration describes.

:class:`SimBench` is both an I2C bus (``i2c_rdwr``) and an encoder source (``read``), so
the slave uses it exactly where it would use ``smbus2.SMBus`` and the GPIO decoder.
Every access first advances the plant to the clock's now; :meth:`SimBench.start` also
advances it from a thread every 4 ms, so the boards' own command timeouts fire
and the motors coast down even when nobody talks to the bus (the slave hung or died).

Faults are injected with :meth:`SimBench.inject` (tests, and ``flexbridge sim inject``
through :mod:`flexbridge.slave.sim.remote`):

=================  ======================================================
``nack ADDR``      the board stops acknowledging (unpowered, unplugged)
``corrupt ADDR``   its replies go out with a bad CRC
``brownout V``     every board's VIN drops to V volts (no-power under 4.5 V)
``reset ADDR``     a spontaneous board reset (every setting to default)
``motor_fault ADDR MOTOR``  a motor driver fault
``stuck ROLE``     that motor's encoder stops counting
``slip ROLE F``    that motor's encoder counts only the fraction F (0..1) of its motion
``clear``          every injected condition ends (VIN back to nominal)
=================  ======================================================
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from smbus2 import i2c_msg

from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.sim.bus import SimI2CBus
from flexbridge.slave.sim.motoron import MotoronEmulator
from flexbridge.slave.sim.plant import Channel, MotorModel, Plant

FAULTS = ("nack", "corrupt", "brownout", "reset", "motor_fault", "stuck", "slip", "clear")
"""What :meth:`SimBench.inject` can do."""

_STEP_S = 0.004  # the Motoron timeout's own resolution; every bus access also advances
_MIN_STEP_S = 0.0005
"""The plant steps only once this much time has passed: a loop cycle makes several bus
transfers within tens of microseconds, and stepping the plant for each cost more than the
slave's own work (its encoders are then at most this stale, well under one loop period)."""
_ROTATION_MARGIN_DEG = 10.0
_TENDON_MARGIN_MM = 0.5


class InjectError(ValueError):
    """A fault that cannot be injected (unknown name, address or role)."""


def _hard_stops(role: str, cfg: SlaveConfig) -> tuple[float, float]:
    lim, bend = cfg.limits, cfg.bending.geometry
    if role == "flexion":
        return -_TENDON_MARGIN_MM, bend.flexion_stroke_mm + _TENDON_MARGIN_MM
    if role == "extension":
        return -_TENDON_MARGIN_MM - 1.0, bend.extension_stroke_mm + _TENDON_MARGIN_MM
    if role == "head":
        return lim.head_min_deg - _ROTATION_MARGIN_DEG, lim.head_max_deg + _ROTATION_MARGIN_DEG
    if role == "rod":
        return lim.rod_min_deg - _ROTATION_MARGIN_DEG, lim.rod_max_deg + _ROTATION_MARGIN_DEG
    lo, hi = cfg.gripper.geometry.reach_mm
    return lo + 0.1, hi - 0.1


class SimBench:
    """Emulated Motorons on an emulated bus, with the plant behind them."""

    def __init__(self, cfg: SlaveConfig, clock: Callable[[], float] = time.monotonic) -> None:
        """A bench with a board at every address the motor table uses."""
        self.cfg = cfg
        self._clock = clock
        self._lock = threading.RLock()
        self.boards = {
            addr: MotoronEmulator(addr, clock, vin_volts=cfg.sim.vin_v)
            for addr in cfg.motors.boards
        }
        self.bus = SimI2CBus(list(self.boards.values()))
        channels = []
        for role, m in cfg.motors.enabled():
            lo, hi = _hard_stops(role, cfg)
            model = MotorModel(
                max_speed_rps=m.free_speed_rps,
                time_constant_s=cfg.sim.time_constant_s,
                stall_current_a=cfg.sim.stall_current_a,
                no_load_current_a=m.no_load_current_a,
                nominal_vin_v=m.nominal_vin_v,
                counts_per_rev=round(m.transmission.counts_per_motor_rev),
            )
            channels.append(
                Channel(
                    role,
                    self.boards[m.board],
                    m.channel,
                    m.transmission,
                    lo,
                    hi,
                    model,
                    wiring=m.direction * m.transmission.direction,
                )
            )
        self.plant = Plant(channels, clock())
        self._last = clock()
        self._edges: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cpu_s = 0.0
        self._depth = 0

    def cpu_seconds(self) -> float:
        """CPU time spent simulating so far (every thread): what the slave's figures exclude.

        On the Pi there is no plant or emulator; a benchmark of the slave subtracts this.
        """
        with self._lock:
            return self._cpu_s

    @contextlib.contextmanager
    def _simulating(self) -> Iterator[None]:
        """Hold the lock and count this thread's CPU time (once, however deeply nested)."""
        with self._lock:
            self._depth += 1
            start = time.thread_time() if self._depth == 1 else 0.0
            try:
                yield
            finally:
                self._depth -= 1
                if self._depth == 0:
                    self._cpu_s += time.thread_time() - start

    # --- the seams the slave uses ---

    def i2c_rdwr(self, *msgs: i2c_msg) -> None:
        """smbus2's combined transfer, on the emulated bus."""
        with self._simulating():
            self.advance()
            self.bus.i2c_rdwr(*msgs)

    def read(self) -> dict[str, int]:
        """Every motor's encoder count (the simulated encoder source)."""
        with self._simulating():
            self.advance()
            channels = self.plant.channels.items()
            self._edges = {name: c.edge_t for name, c in channels if c.edge_t is not None}
            return {name: c.counts for name, c in channels}

    def edge_times(self) -> dict[str, float]:
        """When each motor's count last changed, as of the last :meth:`read` (the clock's time)."""
        with self._lock:
            return dict(self._edges)

    def errors(self) -> int:
        """Missed encoder edges: none, the plant's counts are exact."""
        return 0

    def close(self) -> None:
        """Stop the stepping thread (the bench's state stays readable)."""
        self.stop()

    # --- time ---

    def advance(self) -> None:
        """Bring the plant and the boards to the clock's now."""
        with self._simulating():
            now = self._clock()
            dt = now - self._last
            if dt < _MIN_STEP_S:
                return
            self._last = now
            # long gaps are cut into steps, so the hard stops and ramps stay accurate
            steps = max(1, math.ceil(dt / 0.002))
            for _ in range(min(steps, 1000)):
                self.plant.step(dt / steps)
            self.plant.t = now

    def start(self) -> None:
        """Advance from a thread every 4 ms until :meth:`stop`."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sim-bench", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the stepping thread."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=1.0)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(_STEP_S):
            self.advance()

    # --- faults and inspection ---

    def _board(self, address: Any) -> MotoronEmulator:
        try:
            return self.boards[int(address)]
        except (KeyError, TypeError, ValueError):
            known = ", ".join(f"0x{a:02X}" for a in self.boards)
            raise InjectError(f"no simulated board at {address!r}; boards: {known}") from None

    def inject(self, fault: str, *args: Any) -> str:  # noqa: PLR0911, PLR0912 - one branch per fault
        """Inject ``fault`` (see the module docs); returns what was done.

        Raises:
            InjectError: unknown fault, board or role, or a missing argument.
        """
        with self._lock:
            self.advance()
            try:
                if fault == "nack":
                    board = self._board(args[0])
                    self.bus.nack(board.address)
                    return f"board 0x{board.address:02X} no longer acknowledges"
                if fault == "corrupt":
                    board = self._board(args[0])
                    board.corrupt_replies = True
                    return f"board 0x{board.address:02X} replies with bad CRCs"
                if fault == "brownout":
                    volts = float(args[0])
                    if not 0 <= volts <= 40:
                        raise InjectError(f"brownout {volts}: volts must be 0..40")
                    for b in self.boards.values():
                        b.inject_brown_out(volts)
                    return f"VIN dropped to {volts:g} V"
                if fault == "reset":
                    board = self._board(args[0])
                    board.inject_reset()
                    return f"board 0x{board.address:02X} reset"
                if fault == "motor_fault":
                    board = self._board(args[0])
                    motor = int(args[1])
                    if motor not in (1, 2):
                        raise InjectError(f"motor_fault: motor {motor}: must be 1 or 2")
                    board.inject_motor_fault(motor)
                    return f"board 0x{board.address:02X} motor {motor} faulting"
                if fault == "stuck":
                    role = str(args[0])
                    if role not in self.plant.channels:
                        raise InjectError(
                            f"stuck {role}: no such motor; motors: {', '.join(self.plant.channels)}"
                        )
                    self.plant.channels[role].stuck = True
                    return f"encoder of {role} stuck"
                if fault == "slip":
                    role, fraction = str(args[0]), float(args[1])
                    if role not in self.plant.channels:
                        raise InjectError(
                            f"slip {role}: no such motor; motors: {', '.join(self.plant.channels)}"
                        )
                    if not 0.0 <= fraction <= 1.0:
                        raise InjectError(f"slip {role} {fraction}: the fraction must be 0..1")
                    self.plant.channels[role].slip = fraction
                    return f"encoder of {role} counts {fraction:g} of its motion"
                if fault == "clear":
                    self._clear()
                    return "every injected fault cleared"
            except IndexError:
                raise InjectError(f"{fault}: missing argument") from None
            except ValueError as e:
                if isinstance(e, InjectError):
                    raise
                raise InjectError(f"{fault}: {e}") from None
        raise InjectError(f"unknown fault {fault!r}; faults: {', '.join(FAULTS)}")

    def _clear(self) -> None:
        for b in self.boards.values():
            self.bus.nack(b.address, on=False)
            b.corrupt_replies = False
            b.vin_volts = self.cfg.sim.vin_v
            for motor in (1, 2):
                b.inject_motor_fault(motor, active=False)
        for c in self.plant.channels.values():
            if c.stuck or c.slip != 1.0:
                c.heal_encoder()

    def snapshot(self) -> dict[str, Any]:
        """The bench as plain data: every board's status and speeds, every motor's state."""
        with self._lock:
            self.advance()
            boards = {
                f"0x{a:02X}": {
                    "status": b.status,
                    "vin": b.vin_volts,
                    "speed": [b.current_speed(1), b.current_speed(2)],
                    "target": [b.target_speed(1), b.target_speed(2)],
                }
                for a, b in self.boards.items()
            }
            motors = {
                name: {
                    "counts": c.counts,
                    "travel": c.travel,
                    "speed_rps": c.speed_rps,
                    "current_a": c.current_a,
                    "stuck": c.stuck,
                    "slip": c.slip,
                    "board_speed": c.board.current_speed(c.motor),
                }
                for name, c in self.plant.channels.items()
            }
            return {"t": self._clock(), "boards": boards, "motors": motors}

    def all_stopped(self) -> bool:
        """True when every board's current speed is zero."""
        with self._lock:
            self.advance()
            return all(b.current_speed(m) == 0 for b in self.boards.values() for m in (1, 2))
