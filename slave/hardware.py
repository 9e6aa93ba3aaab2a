"""The hardware backends, chosen by name: never a silent fallback from real to simulated.

=============  ==================================================================
``motoron``    ``smbus2.SMBus(boards.bus)`` and libgpiod quadrature decoding
``sim``        an in-process :class:`~flexbridge.slave.sim.bench.SimBench`
``sim-remote`` a bench in another process (``flexbridge sim serve``), over a socket
=============  ==================================================================
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from flexbridge.common.errors import FlexbridgeError
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.encoders import EncoderSource
from flexbridge.slave.i2c import I2CBus, LoggingBus


class HardwareError(FlexbridgeError):
    """A backend cannot be opened (no I2C device, no bench, no GPIO)."""


@dataclass
class Hardware:
    """What the slave drives: a bus and an encoder source (and the sim bench, if any)."""

    bus: I2CBus
    encoders: EncoderSource
    bench: Any = None


@contextlib.contextmanager
def open_hardware(
    cfg: SlaveConfig,
    backend: str,
    *,
    sim_socket: str | None = None,
    i2c_log: str | None = None,
) -> Iterator[Hardware]:
    """Open ``backend`` for ``cfg``'s motor table; close it on the way out.

    Raises:
        HardwareError: the backend cannot be opened.
    """
    with contextlib.ExitStack() as stack:
        log_file: TextIO | None = None
        if i2c_log:
            try:
                log_file = stack.enter_context(Path(i2c_log).open("a", encoding="utf-8"))
            except OSError as e:
                raise HardwareError(f"--i2c-log {i2c_log}: {e.strerror}") from None
        hw = _open(cfg, backend, sim_socket, stack)
        if log_file is not None:
            hw.bus = LoggingBus(hw.bus, log_file)
        yield hw


Opener = Callable[[SlaveConfig, str | None, contextlib.ExitStack], Hardware]
"""Opens one backend: (config, --sim-socket, the stack that closes it) -> its hardware."""


def _open_sim(cfg: SlaveConfig, sim_socket: str | None, stack: contextlib.ExitStack) -> Hardware:
    """The simulated bench in this process (served on ``sim_socket`` when given)."""
    from flexbridge.slave.sim.bench import SimBench  # noqa: PLC0415 - only when simulated

    bench = SimBench(cfg)
    bench.start()
    stack.callback(bench.stop)
    if sim_socket:
        from flexbridge.slave.sim.remote import BenchServer  # noqa: PLC0415

        try:
            server = BenchServer(bench, sim_socket)
        except OSError as e:
            raise HardwareError(f"--sim-socket {sim_socket}: {e.strerror or e}") from None
        stack.callback(server.close)
    return Hardware(bench, bench, bench)


def _open_sim_remote(
    cfg: SlaveConfig, sim_socket: str | None, stack: contextlib.ExitStack
) -> Hardware:
    """A simulated bench served by another process on ``sim_socket``."""
    from flexbridge.slave.sim.remote import BenchLinkError, RemoteBench  # noqa: PLC0415

    if not sim_socket:
        raise HardwareError("--hardware sim-remote needs --sim-socket PATH")
    try:
        remote = RemoteBench(sim_socket)
    except BenchLinkError as e:
        raise HardwareError(str(e)) from None
    stack.callback(remote.close)
    return Hardware(remote, remote, remote)


def _open_motoron(
    cfg: SlaveConfig, sim_socket: str | None, stack: contextlib.ExitStack
) -> Hardware:
    """The Motoron boards on ``/dev/i2c-N`` and the encoders on the GPIO chip."""
    try:
        from smbus2 import SMBus  # noqa: PLC0415
    except ImportError as e:  # pragma: no cover - smbus2 is a dependency
        raise HardwareError(f"smbus2 is not installed: {e}") from None
    from flexbridge.slave.encoders import EncoderError, GpiodEncoders  # noqa: PLC0415

    try:
        bus = SMBus(cfg.boards.bus)
    except OSError as e:
        raise HardwareError(f"/dev/i2c-{cfg.boards.bus}: {e.strerror or e}") from None
    stack.callback(bus.close)
    lines = {role: (m.encoder_a, m.encoder_b) for role, m in cfg.motors.enabled()}
    try:
        encoders = GpiodEncoders(cfg.encoders.chip, lines)
    except EncoderError as e:
        raise HardwareError(str(e)) from None
    stack.callback(encoders.close)
    return Hardware(bus, encoders)


OPENERS: dict[str, Opener] = {
    "sim": _open_sim,
    "sim-remote": _open_sim_remote,
    "motoron": _open_motoron,
}
"""Every backend of ``--hardware``, and how it opens."""


def _open(
    cfg: SlaveConfig, backend: str, sim_socket: str | None, stack: contextlib.ExitStack
) -> Hardware:
    opener = OPENERS.get(backend)
    if opener is None:
        raise HardwareError(f"unknown hardware {backend!r}; choose one of {', '.join(BACKENDS)}")
    return opener(cfg, sim_socket, stack)


BACKENDS = tuple(OPENERS)
"""The names ``--hardware`` takes."""
