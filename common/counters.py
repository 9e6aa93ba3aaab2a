"""The slave's diagnostics counters: one typed name each (``diagnostics.counters``).

A counter is raised by its :class:`Counter` member, never by a string: a misspelt name is
a type error (``mypy``) and a ``ValueError`` at run time, never a count that is kept and
never reported. Their meanings are in docs/protocol.md; every member is always present in
``diagnostics.counters``.
"""

from __future__ import annotations

from enum import StrEnum


class Counter(StrEnum):
    """Every counter the slave reports in ``diagnostics.counters``, in the report's order."""

    REJECTED_MALFORMED = "rejected_malformed"
    REJECTED_STALE_SEQ = "rejected_stale_seq"
    REJECTED_NOT_OWNER = "rejected_not_owner"
    REJECTED_TOO_MANY_MASTERS = "rejected_too_many_masters"
    REJECTED_IDENTITY = "rejected_identity"
    REJECTED_NO_TOKEN = "rejected_no_token"
    REJECTED_SEQ_JUMP = "rejected_seq_jump"
    REJECTED_STATE_COMMAND = "rejected_state_command"
    COMMANDS_APPLIED = "commands_applied"
    COMMANDS_EARLY = "commands_early"
    DEADMAN_RELEASED = "deadman_released"
    WATCHDOG_TIMEOUTS = "watchdog_timeouts"
    MASTER_LOST = "master_lost"
    I2C_ERRORS = "i2c_errors"
    ENCODER_FAULTS = "encoder_faults"
    ENCODER_EDGES_MISSED = "encoder_edges_missed"
    LIMIT_HITS = "limit_hits"
    STATE_COMMANDS_ACCEPTED = "state_commands_accepted"
    STATE_COMMANDS_REFUSED = "state_commands_refused"
    FAULTS = "faults"
    PUBLISH_ERRORS = "publish_errors"
    BOARD_TIMEOUTS_CLEARED = "board_timeouts_cleared"
    SILENCES_MASTER_SIDE = "silences_master_side"
    SILENCES_LINK_SIDE = "silences_link_side"
    SILENCES_LOST = "silences_lost"
    SILENCES_UNSENT = "silences_unsent"
    SILENCES_HELD_UP = "silences_held_up"
    TWIN_SLAVES = "twin_slaves"
    REJECTED_LINK_PONG = "rejected_link_pong"
    LINK_HOLDS = "link_holds"
    SCALE_CHANGES = "scale_changes"
    REJECTED_SET_SCALE = "rejected_set_scale"
