"""Cost of one evaluation of the gripper model, scalar and vectorized, against baselines.

Baselines, measured in the same run: one ``math.acos`` call for the scalar form (the
model makes four transcendental calls and some arithmetic), and ``np.arccos`` over the
same array for the vectorized form.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from bench._timing import per_call_s, table
from flexbridge.common.kinematics import (
    Transmission,
    bend_from_tendons,
    delta_l_for_theta_total,
    forward,
    forward_array,
    jaw_from_counts,
)

SIZES = (1, 100, 10_000, 1_000_000)


def run() -> str:
    """Time the models; return the tables."""
    acos = per_call_s(lambda: math.acos(0.748))
    transmission = Transmission()
    scalar_rows = []
    for name, fn in (
        ("forward(dL)", lambda: forward(2.0)),
        ("delta_l_for_theta_total", lambda: delta_l_for_theta_total(1.0)),
        ("jaw_from_counts", lambda: jaw_from_counts(2880, transmission)),
        ("bend_from_tendons", lambda: bend_from_tendons(2.7, 2.6)),
    ):
        t = per_call_s(fn)
        scalar_rows.append(
            [name, f"{t * 1e6:.2f}", f"{t / acos:.0f}x", f"{100 * t * 1e6 / 5000:.3f}%"]
        )
    out = ["### Gripper and bending models, scalar (one evaluation)\n"]
    out.append(f"baseline: one math.acos call = {acos * 1e9:.0f} ns\n")
    out.append(
        table(["function", "per call [us]", "vs math.acos", "share of a 5 ms tick"], scalar_rows)
    )

    one_scalar = per_call_s(lambda: forward(2.0))
    vector_rows = []
    for n in SIZES:
        dl = np.linspace(0.0, 10.0, n)
        t = per_call_s(partial(forward_array, dl))
        base = per_call_s(partial(np.arccos, dl / 12.0))
        scalar_loop = one_scalar * n
        vector_rows.append(
            [
                f"{n:,}",
                f"{t * 1e6:.1f}",
                f"{t / n * 1e9:.1f}",
                f"{t / base:.1f}x",
                f"{scalar_loop / t:.1f}x",
            ]
        )
    out.append("\n### Gripper model, vectorized (forward_array)\n")
    out.append(
        table(
            [
                "elements",
                "per call [us]",
                "per element [ns]",
                "vs np.arccos (baseline)",
                "speed-up over scalar loop",
            ],
            vector_rows,
        )
    )
    return "\n".join(out)
