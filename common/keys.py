"""Every Zenoh key expression flexbridge uses, built from the prefix and the instrument id.

Layout (``docs/protocol.md``): ``<prefix>/<instrument>/<name>``, default prefix
``flexbridge``. Nothing else in the code spells a key.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from flexbridge.common.messages import ID_PATTERN

DEFAULT_PREFIX = "flexbridge"
DEFAULT_INSTRUMENT = "lap1"

_PREFIX_PATTERN = re.compile(r"[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*")


def _check_chunk(what: str, value: str) -> None:
    if ID_PATTERN.fullmatch(value) is None:
        raise ValueError(
            f"{what} = {value!r}: must be 1-64 letters, digits, '_', '.' or '-' "
            "(it becomes part of a Zenoh key expression)"
        )


@dataclass(frozen=True, slots=True)
class Keys:
    """The key expressions of one instrument."""

    instrument: str = DEFAULT_INSTRUMENT
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        """Reject ids and prefixes that are not plain key-expression chunks."""
        _check_chunk("instrument", self.instrument)
        if _PREFIX_PATTERN.fullmatch(self.prefix) is None:
            raise ValueError(
                f"prefix = {self.prefix!r}: must be '/'-separated chunks of letters, digits, "
                "'_', '.' or '-', with no wildcards"
            )

    @property
    def base(self) -> str:
        """``<prefix>/<instrument>``."""
        return f"{self.prefix}/{self.instrument}"

    def _key(self, name: str) -> str:
        return f"{self.base}/{name}"

    @property
    def servo_jv(self) -> str:
        """Joint-velocity commands, master -> slave."""
        return self._key("servo_jv")

    @property
    def state_command(self) -> str:
        """The slave's state-command queryable."""
        return self._key("state_command")

    @property
    def operating_state(self) -> str:
        """The slave's operating state."""
        return self._key("operating_state")

    @property
    def measured_js(self) -> str:
        """Joint state from the encoders."""
        return self._key("measured_js")

    @property
    def jaw_measured_js(self) -> str:
        """The jaw estimate."""
        return self._key("jaw/measured_js")

    @property
    def setpoint_js(self) -> str:
        """The velocities applied after limits."""
        return self._key("setpoint_js")

    @property
    def diagnostics(self) -> str:
        """The slave's health report."""
        return self._key("diagnostics")

    @property
    def info(self) -> str:
        """The slave's info queryable."""
        return self._key("info")

    @property
    def alive_slave(self) -> str:
        """The slave's liveliness token."""
        return self._key("alive/slave")

    def alive_master(self, master_id: str) -> str:
        """The liveliness token of one master."""
        _check_chunk("master id", master_id)
        return self._key(f"alive/master/{master_id}")

    @property
    def alive_masters(self) -> str:
        """Selector matching every master's liveliness token."""
        return self._key("alive/master/*")

    @property
    def everything(self) -> str:
        """Selector matching every key of this instrument (for monitors and recorders)."""
        return self._key("**")

    def name_of(self, key: str) -> str | None:
        """The name after ``<prefix>/<instrument>/`` of a key, or None if not ours."""
        head = self.base + "/"
        return key[len(head) :] if key.startswith(head) else None
