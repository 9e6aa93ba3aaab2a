"""The slave's diagnostics counters, owned by the node and raised by every part.

Zenoh's callback threads (the inbox) and the loop both raise them, so they are guarded by
a lock of their own, a leaf: nothing is called while it is held. A counter is named by its
:class:`~flexbridge.common.counters.Counter` member only.
"""

from __future__ import annotations

import threading

from flexbridge.common.counters import Counter


class Counters:
    """Every diagnostics counter, from zero; thread-safe."""

    def __init__(self) -> None:
        """Every counter at zero."""
        self._lock = threading.Lock()
        self._values = dict.fromkeys(Counter, 0)

    def add(self, name: Counter, n: int = 1) -> None:
        """Raise ``name`` by ``n``.

        Raises:
            ValueError: ``name`` is not a :class:`Counter` (a misspelt name is never kept).
        """
        key = name if name.__class__ is Counter else Counter(name)
        with self._lock:
            self._values[key] += n

    def __getitem__(self, name: Counter) -> int:
        """The counter's value now."""
        with self._lock:
            return self._values[Counter(name)]

    def snapshot(self) -> dict[str, int]:
        """A copy of every counter, by its wire name, in the report's order."""
        with self._lock:
            return {c.value: v for c, v in self._values.items()}
