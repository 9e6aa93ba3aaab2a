"""Dead-zone and low-pass filtering of the normalized axes, as pure functions.

* :func:`dead_zone`: values within ``width`` of zero become zero and the remaining range
  is rescaled, ``sign(x) (|x| - w) / (1 - w)``, so the output is continuous (no jump at
  the edge of the zone) and still reaches +-1 at full deflection.
* :func:`low_pass`: a first-order low-pass with cutoff ``fc`` Hz, exact at any sample
  interval: with ``a = 1 - exp(-2 pi fc dt)`` the step response after time ``t`` is
  ``1 - exp(-2 pi fc t)`` whatever the intervals were. A zero input is passed as zero at
  once (the surgeon let go: stop now, never coast down through the filter).
"""

from __future__ import annotations

import math


def dead_zone(x: float, width: float) -> float:
    """``x`` with the dead zone ``[-width, width]`` removed and the rest rescaled to [-1, 1]."""
    if not 0.0 <= width < 1.0:
        raise ValueError(f"dead-zone width {width}: must be in [0, 1)")
    magnitude = abs(x)
    if magnitude <= width:
        return 0.0
    return math.copysign(min(1.0, (magnitude - width) / (1.0 - width)), x)


def low_pass(previous: float, x: float, dt: float, cutoff_hz: float) -> float:
    """The filter's next output after ``dt`` seconds at input ``x``.

    ``cutoff_hz <= 0`` disables the filter. A zero input returns zero at once.
    """
    if x == 0.0:
        return 0.0
    if cutoff_hz <= 0 or dt <= 0:
        return x if cutoff_hz <= 0 else previous
    a = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
    return previous + a * (x - previous)
