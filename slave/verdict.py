"""A judgment's outcome: the FAULT the loop must enter, with its true cause.

Every safety judgment of the slave (:mod:`.silence`, :mod:`.stall`, :mod:`.board_status`,
:mod:`.plausibility`) is a pure function that returns a :class:`Verdict` or None; the
supervisor carries it out.
"""

from __future__ import annotations

from dataclasses import dataclass

from flexbridge.common.counters import Counter
from flexbridge.common.states import FaultCause


@dataclass(frozen=True, slots=True)
class Verdict:
    """A fault the loop must enter.

    Attributes:
        cause: the FAULT cause.
        detail: who or what, how long, how far.
        counter: the diagnostics counter the event raises (None for none).
    """

    cause: FaultCause
    detail: str
    counter: Counter | None = None
