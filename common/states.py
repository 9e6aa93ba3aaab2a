"""The vocabulary every process shares: the joints, the states, the commands, the faults.

The joints' physical bounds on the wire (:data:`JOINTS`), the slave's FSM states and their
CRTK view, the state commands and every named fault cause. Pure data, no I/O.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum


@dataclass(frozen=True, slots=True)
class JointSpec:
    """Name, unit and physical bounds of one joint on the wire.

    These bounds are sanity limits, well outside anything the instrument can do; a value
    beyond them is a corrupted or hostile payload. The operating limits, which are
    tighter, are the slave's configuration.
    """

    name: str
    unit: str
    position_min: float
    position_max: float
    velocity_max: float
    effort_max: float


JOINTS: tuple[JointSpec, ...] = (
    JointSpec("q1_bend", "rad", -math.pi, math.pi, 2 * math.pi, 100.0),
    JointSpec("q2_head", "rad", -4 * math.pi, 4 * math.pi, 4 * math.pi, 100.0),
    JointSpec("q3_slider", "m", -0.05, 0.05, 0.05, 1000.0),
    JointSpec("q4_rod", "rad", -4 * math.pi, 4 * math.pi, 4 * math.pi, 100.0),
)
JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in JOINTS)
N_JOINTS = len(JOINTS)

ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
"""Master and instrument ids: they become key-expression chunks, so no ``/ * $ ? #``."""


class FsmState(StrEnum):
    """The slave's state machine (paper Sec. IV-C)."""

    INIT = "INIT"
    IDLE = "IDLE"
    TELEOP = "TELEOP"
    FAULT = "FAULT"


class CrtkState(StrEnum):
    """The CRTK operating state, as CRTK clients and the dVRK know it."""

    DISABLED = "DISABLED"
    ENABLED = "ENABLED"
    PAUSED = "PAUSED"
    FAULT = "FAULT"


CRTK_VIEW: Mapping[FsmState, frozenset[CrtkState]] = {
    FsmState.INIT: frozenset({CrtkState.DISABLED}),
    FsmState.IDLE: frozenset({CrtkState.DISABLED}),
    # PAUSED: in TELEOP after the owner's explicit ``pause``, until its ``resume``.
    FsmState.TELEOP: frozenset({CrtkState.ENABLED, CrtkState.PAUSED}),
    FsmState.FAULT: frozenset({CrtkState.FAULT}),
}
"""Which CRTK states each FSM state may be reported as; INIT is also ``is_busy``."""


class Command(StrEnum):
    """State commands: CRTK's four on ``state_command``, flexbridge's two on ``safety/*``."""

    ENABLE = "enable"
    DISABLE = "disable"
    PAUSE = "pause"
    RESUME = "resume"
    RESET = "reset"
    ESTOP = "estop"


CRTK_COMMANDS = frozenset({Command.ENABLE, Command.DISABLE, Command.PAUSE, Command.RESUME})
"""The commands CRTK defines; they travel on ``state_command/<sender>``."""
SAFETY_COMMANDS = frozenset({Command.RESET, Command.ESTOP})
"""flexbridge's safety extensions; each travels on its own key, ``safety/<command>/<sender>``."""


class FaultCause(StrEnum):
    """Every named reason the slave can be in FAULT for."""

    INIT_FAILED = "init_failed"
    BOARD_MISSING = "board_missing"
    LOW_VIN = "low_vin"
    COMMAND_TIMEOUT = "command_timeout"
    MASTER_LOST = "master_lost"
    I2C_ERROR = "i2c_error"
    BOARD_RESET = "board_reset"
    MOTOR_FAULT = "motor_fault"
    NO_POWER = "no_power"
    LATCHED_ERROR = "latched_error"
    BOARD_TIMEOUT = "board_timeout"
    ENCODER_STUCK = "encoder_stuck"
    ENCODER_JUMP = "encoder_jump"
    LOOP_OVERRUN = "loop_overrun"
    ESTOP = "estop"
    TWIN_SLAVE = "twin_slave"
    INTERNAL_ERROR = "internal_error"


JAW_NAME = "jaw"
"""The one joint of ``jaw/measured_js``."""


Vector = tuple[float, float, float, float]
"""One value per joint, q1..q4 (rad, rad, m, rad or their rates)."""
ZERO: Vector = (0.0, 0.0, 0.0, 0.0)


def crtk_view(state: FsmState, *, paused: bool = False) -> tuple[CrtkState, bool]:
    """The CRTK state and ``is_busy`` reported for an FSM state (``paused``: by ``pause``)."""
    if state is FsmState.TELEOP:
        return (CrtkState.PAUSED if paused else CrtkState.ENABLED), False
    (only,) = CRTK_VIEW[state]
    return only, state is FsmState.INIT
