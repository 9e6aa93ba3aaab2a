"""Every Zenoh key expression flexbridge uses, built from the prefix and the instrument id.

Layout (``docs/protocol.md``): ``<prefix>/<instrument>/<name>``, default prefix
``flexbridge``. Everything a sender says on its own behalf carries the sender's id as the
key's last chunk (``servo_jv/<master>``, ``state_command/<sender>``,
``safety/<command>/<sender>``, ``alive/<role>/<id>``), so an access rule can bind a key
to one certificate, and the slave refuses a payload whose id is not the key's. Nothing
else in the code spells a key.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from flexbridge.common.states import CRTK_COMMANDS, ID_PATTERN, Command

DEFAULT_PREFIX = "flexbridge"
DEFAULT_INSTRUMENT = "lap1"
DEFAULT_MASTER = "master1"
"""A master's id when its configuration names none (``[master] id``)."""
ROLES = ("slave", "master", "monitor")
"""The roles that declare a liveliness token (``alive/<role>/<id>``)."""

_PREFIX_PATTERN = re.compile(r"[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*")


def _check_chunk(what: str, value: str) -> None:
    if ID_PATTERN.fullmatch(value) is None:
        raise ValueError(
            f"{what} = {value!r}: must be 1-64 letters, digits, '_', '.' or '-' "
            "(it becomes part of a Zenoh key expression)"
        )


class _Fixed:
    """A key of the instrument that takes no argument: ``<prefix>/<instrument>/<name>``."""

    def __init__(self, name: str, doc: str) -> None:
        self.name = name
        self.__doc__ = doc

    def __get__(self, keys: Keys | None, owner: type | None = None) -> str:
        if keys is None:
            raise AttributeError(f"{self.name} is a key of an instrument: ask a Keys object")
        return f"{keys.base}/{self.name}"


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

    def _of(self, head: str, what: str, ident: str) -> str:
        """``<base>/<head>/<ident>``, the id checked as a key chunk."""
        _check_chunk(what, ident)
        return self._key(f"{head}/{ident}")

    def servo_jv(self, master: str) -> str:
        """Joint-velocity commands of one master, master -> slave."""
        return self._of("servo_jv", "master id", master)

    servo_jv_all = _Fixed(
        "servo_jv/*", "Selector matching every master's command key (the slave's subscription)."
    )

    def command_key(self, command: Command, sender: str) -> str:
        """Where ``sender`` sends ``command``.

        CRTK's four go to ``state_command/<sender>``, the safety extensions each to
        ``safety/<command>/<sender>``, so that a rule can grant estop without reset or enable.
        """
        _check_chunk("sender id", sender)
        if command in CRTK_COMMANDS:
            return self._key(f"state_command/{sender}")
        return self._key(f"safety/{command.value}/{sender}")

    state_commands = _Fixed(
        "state_command/*", "Selector of every CRTK state-command key (the slave's queryable)."
    )
    safety_commands = _Fixed(
        "safety/*/*", "Selector of every safety-command key (the slave's queryable)."
    )

    def set_scale(self, sender: str) -> str:
        """Where ``sender`` asks the slave for a new motion scale (a query)."""
        return self._of("teleop/set_scale", "sender id", sender)

    set_scales = _Fixed(
        "teleop/set_scale/*", "Selector of every set_scale key (the slave's queryable)."
    )
    teleop = _Fixed("teleop", "The teleoperation's state: owner, presence, following, scale.")

    def commands_allowed_on(self, key: str) -> tuple[frozenset[Command], str] | None:
        """The commands a command key may carry and the sender it names, or None."""
        name = self.name_of(key)
        if name is None:
            return None
        parts = name.split("/")
        if ID_PATTERN.fullmatch(parts[-1]) is None:
            return None
        if len(parts) == 2 and parts[0] == "state_command":
            return frozenset(CRTK_COMMANDS), parts[1]
        if len(parts) == 3 and parts[0] == "safety" and parts[1] in ("reset", "estop"):
            return frozenset({Command(parts[1])}), parts[2]
        return None

    operating_state = _Fixed("operating_state", "The slave's operating state.")
    measured_js = _Fixed("measured_js", "Joint state from the encoders.")
    jaw_measured_js = _Fixed("jaw/measured_js", "The jaw estimate.")
    jaw_scissor = _Fixed("jaw/scissor", "The scissor linkage's details behind the jaw estimate.")
    setpoint_js = _Fixed("setpoint_js", "The velocities applied after limits.")
    diagnostics = _Fixed("diagnostics", "The slave's health report.")
    audit = _Fixed("diagnostics/audit", "One message per state command accepted or refused.")
    info = _Fixed("info", "The slave's info queryable.")
    link_ping = _Fixed("link/ping", "The slave's probes of the link, slave -> every master.")

    def link_pong(self, master: str) -> str:
        """One master's answers to the probes, master -> slave."""
        return self._of("link/pong", "master id", master)

    link_pong_all = _Fixed(
        "link/pong/*", "Selector of every master's answers (the slave's subscription)."
    )

    def link_quality(self, observer: str) -> str:
        """One end's view of the link: ``slave`` or a master's id."""
        return self._of("link/quality", "observer id", observer)

    link_quality_all = _Fixed(
        "link/quality/*", "Selector of every view of the link (monitors, the live view)."
    )

    def alive(self, role: str, ident: str) -> str:
        """The liveliness token of one process: ``alive/<role>/<id>``."""
        if role not in ROLES:
            raise ValueError(f"role = {role!r}: must be one of {', '.join(ROLES)}")
        _check_chunk(f"{role} id", ident)
        return self._key(f"alive/{role}/{ident}")

    def alive_slave(self, session_id: str) -> str:
        """The slave's liveliness token (its Zenoh session id: a twin has another)."""
        return self.alive("slave", session_id)

    def alive_master(self, master_id: str) -> str:
        """The liveliness token of one master."""
        return self.alive("master", master_id)

    def alive_all(self, role: str) -> str:
        """Selector matching every token of ``role``."""
        return self._key(f"alive/{role}/*")

    alive_masters = _Fixed("alive/master/*", "Selector matching every master's liveliness token.")
    alive_slaves = _Fixed(
        "alive/slave/*",
        "Selector matching every slave token of this instrument (one, unless a twin).",
    )

    def last_chunk(self, key: str, head: str) -> str | None:
        """The id after ``<base>/<head>/`` in ``key`` (exactly one chunk), or None."""
        start = self._key(head) + "/"
        if not key.startswith(start):
            return None
        rest = key[len(start) :]
        return rest if ID_PATTERN.fullmatch(rest) else None

    everything = _Fixed(
        "**", "Selector matching every key of this instrument (for monitors and recorders)."
    )

    def name_of(self, key: str) -> str | None:
        """The name after ``<prefix>/<instrument>/`` of a key, or None if not ours."""
        head = self.base + "/"
        return key[len(head) :] if key.startswith(head) else None
