"""Finding and opening a SpaceMouse through hidapi: the real HID backend.

On Linux the ``hidraw`` module of the PyPI ``hidapi`` package is used: it shares the
device with every other reader (spacenavd keeps working). The ``hid`` module of the same
package is the **libusb** backend, which detaches the kernel driver; it is used only
where hidraw does not exist, or when ``[spacemouse] backend = "libusb"`` asks for it
(docs/master.md).

A device is anything with hidapi's ``read(size, timeout_ms)`` and ``close()``; the
simulated ones in :mod:`flexbridge.master.sim` are the same shape.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from flexbridge.common.errors import FlexbridgeError
from flexbridge.master.spacemouse import DEVICES, EXCLUDED, Motion, decode, is_spacemouse

UDEV_HINT = """\
The device is there but cannot be opened: /dev/hidraw* is root-only by default.
Add /etc/udev/rules.d/70-spacemouse.rules (the number must be below 73):
  SUBSYSTEM=="hidraw", ATTRS{idVendor}=="256f", MODE="0660", GROUP="plugdev", TAG+="uaccess"
  SUBSYSTEM=="hidraw", ATTRS{idVendor}=="046d", ATTRS{idProduct}=="c62[5-9b]", \
    MODE="0660", GROUP="plugdev", TAG+="uaccess"
then: sudo udevadm control --reload-rules && sudo udevadm trigger, and replug it.
A service or an SSH session has no seat: add that user to the plugdev group."""


class DeviceError(FlexbridgeError):
    """No SpaceMouse, or one that cannot be opened."""


class HidDevice(Protocol):
    """What the master reads: hidapi's device API (``hid.device``/``hidraw.device``)."""

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        """One report (report id first), or [] when none arrived within ``timeout_ms``."""
        ...

    def close(self) -> None:
        """Release the device."""
        ...


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """One HID interface of a known 6-DoF device."""

    path: bytes
    vendor_id: int
    product_id: int
    name: str
    interface: int
    usage_page: int
    usage: int

    @property
    def ids(self) -> str:
        """``vvvv:pppp``."""
        return f"{self.vendor_id:04x}:{self.product_id:04x}"

    @property
    def is_motion_interface(self) -> bool:
        """False only when the backend says it is not a multi-axis controller."""
        return (self.usage_page, self.usage) in ((0, 0), (0x01, 0x08))


def hid_module(backend: str = "auto") -> Any:
    """The hidapi module for ``backend`` (auto: hidraw on Linux, hid elsewhere).

    Raises:
        DeviceError: the module cannot be imported.
    """
    name = {"hidraw": "hidraw", "libusb": "hid"}.get(backend)
    if name is None:
        name = "hidraw" if sys.platform.startswith("linux") else "hid"
    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise DeviceError(
            f"hidapi's {name} module is not available ({e}); pip install 'flexbridge[master]'"
        ) from None


def list_devices(backend: str = "auto") -> list[DeviceInfo]:
    """Every interface of every known 6-DoF device, in enumeration order."""
    hid = hid_module(backend)
    found = []
    for d in hid.enumerate():
        vid, pid = int(d.get("vendor_id", 0)), int(d.get("product_id", 0))
        if (vid, pid) in EXCLUDED or not is_spacemouse(vid, pid):
            continue
        found.append(
            DeviceInfo(
                path=bytes(d["path"]),
                vendor_id=vid,
                product_id=pid,
                name=d.get("product_string") or DEVICES[(vid, pid)].name,
                interface=int(d.get("interface_number", -1)),
                usage_page=int(d.get("usage_page", 0)),
                usage=int(d.get("usage", 0)),
            )
        )
    return found


def open_path(path: bytes, backend: str = "auto") -> Any:
    """Open one interface, non-blocking.

    Raises:
        DeviceError: it cannot be opened (permissions, gone).
    """
    hid = hid_module(backend)
    dev = hid.device()
    try:
        dev.open_path(path)
    except (OSError, ValueError) as e:
        raise DeviceError(f"{path.decode(errors='replace')}: cannot open: {e}") from None
    dev.set_nonblocking(True)
    return dev


def can_open(info: DeviceInfo, backend: str = "auto") -> str | None:
    """None when the interface opens, else why not."""
    try:
        open_path(info.path, backend).close()
    except DeviceError as e:
        return str(e)
    return None


def report_descriptor(dev: Any) -> bytes | None:
    """The device's report descriptor, where the backend can read it (hidapi >= 0.14)."""
    getter = getattr(dev, "get_report_descriptor", None)
    if getter is None:
        return None
    try:
        return bytes(getter())
    except (OSError, ValueError):
        return None


def choose(devices: list[DeviceInfo], spec: str) -> list[DeviceInfo]:
    """The interfaces to open for ``spec``: a path, an index into the devices, or "" (first).

    Devices are grouped by vendor and product id, so a device with several motion-capable
    interfaces (the Universal Receiver has five) gives all of them, and :class:`FirstMotion`
    keeps the one that delivers motion. Two identical devices (their serial strings are
    empty) also fall in one group: name one by its path to tell them apart.

    Raises:
        DeviceError: nothing matches.
    """
    if not devices:
        raise DeviceError("no SpaceMouse found (flexbridge spacemouse list shows what hidapi sees)")
    if spec and not spec.isdigit():
        chosen = [d for d in devices if d.path.decode(errors="replace") == spec]
        if not chosen:
            raise DeviceError(f"{spec}: not a SpaceMouse interface; see flexbridge spacemouse list")
        return chosen
    physical: dict[tuple[int, int], list[DeviceInfo]] = {}
    for d in devices:
        if d.is_motion_interface:
            physical.setdefault((d.vendor_id, d.product_id), []).append(d)
    groups = list(physical.values())
    index = int(spec) if spec else 0
    if index >= len(groups):
        raise DeviceError(f"device index {index}: only {len(groups)} SpaceMouse device(s) found")
    return groups[index]


class FirstMotion:
    """Several interfaces of one device, read together until one delivers motion."""

    def __init__(self, devices: list[Any]) -> None:
        """Read from every device in ``devices`` until one sends a motion report."""
        self._devices = list(devices)
        self._locked: Any | None = self._devices[0] if len(self._devices) == 1 else None

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        """A report from the chosen interface (or, before that, from any)."""
        if self._locked is not None:
            return list(self._locked.read(max_length, timeout_ms))
        for dev in self._devices:
            data = list(dev.read(max_length, 0))
            if data:
                if isinstance(decode(data), Motion):
                    self._locked = dev
                    for other in self._devices:
                        if other is not dev:
                            other.close()
                    self._devices = [dev]
                return data
        return []

    def get_report_descriptor(self) -> list[int]:
        """The first interface's descriptor."""
        return list(self._devices[0].get_report_descriptor())

    def close(self) -> None:
        """Close every interface still open."""
        for dev in self._devices:
            dev.close()


def opener(spec: str, backend: str = "auto") -> Callable[[], HidDevice]:
    """A function that finds and opens the SpaceMouse ``spec`` names (for reconnects)."""

    def open_it() -> HidDevice:
        chosen = choose(list_devices(backend), spec)
        opened: list[Any] = []
        errors: list[str] = []
        for info in chosen:
            try:
                opened.append(open_path(info.path, backend))
            except DeviceError as e:
                errors.append(str(e))
        if not opened:
            raise DeviceError(errors[0] + "\n" + UDEV_HINT)
        return FirstMotion(opened)

    return open_it


__all__ = ["DeviceError", "DeviceInfo", "FirstMotion", "HidDevice", "opener"]
