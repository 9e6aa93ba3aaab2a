"""``flexbridge plot``: a recording at a glance (matplotlib, the ``plot`` extra).

Four panels against time: the joints (q1, q2, q4 in deg; q3 in mm), the jaw angle and
opening, commanded (``servo_jv``) and applied (``setpoint_js``) velocities, and the
command-to-echo time (the recorder's receive times of a ``servo_jv`` and of the
``setpoint_js`` echoing its seq). FSM states are shaded bands; faults are red lines with
their cause.
"""

from __future__ import annotations

import argparse
import itertools
import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexbridge.common.args import error, image_path
from flexbridge.common.states import JOINT_NAMES
from flexbridge.console.record import RecordError, check_recording, of_instrument, read_messages

STATE_COLOURS = {"INIT": "#dddddd", "IDLE": "#e8f0fe", "TELEOP": "#e6f4ea", "FAULT": "#fce8e6"}
DEG = 180 / math.pi


class PlotError(Exception):
    """The recording cannot be plotted."""


@dataclass
class Series:
    """What the plot needs from a recording, times in seconds from its first message."""

    joints: list[tuple[float, list[float]]] = field(default_factory=list)
    jaw: list[tuple[float, float, float]] = field(default_factory=list)
    commanded: list[tuple[float, list[float]]] = field(default_factory=list)
    applied: list[tuple[float, list[float]]] = field(default_factory=list)
    echo: list[tuple[float, float]] = field(default_factory=list)
    states: list[tuple[float, str]] = field(default_factory=list)
    faults: list[tuple[float, str]] = field(default_factory=list)
    end: float = 0.0


def load_series(path: str | Path, instrument: str | None = None) -> Series:
    """The series of one instrument (the first one seen when None)."""
    s = Series()
    t0: int | None = None
    sent: dict[tuple[str, int], float] = {}
    last_state = ""
    for _, topic, rec in of_instrument(read_messages(path), instrument):
        if t0 is None:
            t0 = rec.log_time_ns
        t = (rec.log_time_ns - t0) / 1e9
        s.end = max(s.end, t)
        d = rec.data
        if topic == "measured_js" and d.get("position"):
            s.joints.append((t, d["position"]))
        elif topic == "jaw/scissor":
            s.jaw.append((t, d["theta_total"] * DEG, d["width"] * 1000))
        elif topic == "servo_jv":
            s.commanded.append((t, d["velocity"] if d["deadman"] else [0.0] * 4))
            sent[(d["master"], d["seq"])] = t
        elif topic == "setpoint_js":
            s.applied.append((t, d["velocity"]))
            t_cmd = sent.pop((d["master"], d["seq"]), None) if d.get("seq") is not None else None
            if t_cmd is not None:
                s.echo.append((t, (t - t_cmd) * 1000))
        elif topic == "operating_state" and d["fsm_state"] != last_state:
            s.states.append((t, d["fsm_state"]))
            if d["fsm_state"] == "FAULT":
                s.faults.append((t, d.get("fault") or "?"))
            last_state = d["fsm_state"]
    if t0 is None:
        raise PlotError(f"{path}: no messages")
    return s


NO_COMMANDS = (
    "no servo_jv in this recording: peer to peer a recorder hears a master only if that "
    "master connects to it too (flexbridge record --listen EP, flexbridge master --connect "
    "EP), or through a router"
)
NO_ECHO = "no setpoint_js echoed the seq of a recorded servo_jv"


def empty_panels(series: Series) -> dict[str, str]:
    """Why a panel is empty, by panel (``velocities``, ``echo``): said on the plot itself."""
    why: dict[str, str] = {}
    if not series.commanded:
        why["velocities"] = "commanded: " + NO_COMMANDS
        why["echo"] = NO_COMMANDS
    elif not series.echo:
        why["echo"] = NO_ECHO
    return why


def _explain(fig: Any, axes: Any, series: Series) -> dict[str, str]:
    """The legend of the states' colours, and why an empty panel is empty, on the figure."""
    empty = empty_panels(series)
    for panel, ax in (("velocities", axes[2]), ("echo", axes[3])):
        if panel in empty:
            ax.text(
                0.5,
                0.5,
                textwrap.fill(empty[panel], 90),
                transform=ax.transAxes,
                ha="center",
                va="center",
                fontsize=8,
                color="#555555",
            )
    from matplotlib.lines import Line2D  # noqa: PLC0415 - with matplotlib, above
    from matplotlib.patches import Patch  # noqa: PLC0415

    handles: list[Any] = [Patch(color=c, label=name) for name, c in STATE_COLOURS.items()]
    handles.append(Line2D([], [], color="red", lw=1, label="a FAULT, its cause beside it"))
    fig.legend(handles=handles, loc="upper right", ncol=5, fontsize=8, title="FSM state")
    return empty


def plot(series: Series, out: str | Path, title: str = "") -> dict[str, str]:
    """Draw the four panels into ``out``, with a legend of the FSM states' colours.

    Returns :func:`empty_panels`: what the plot says about its empty panels.

    Raises:
        PlotError: matplotlib is missing.
    """
    try:
        import matplotlib  # noqa: PLC0415

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # noqa: PLC0415
    except ImportError:
        raise PlotError("plotting needs matplotlib: pip install 'flexbridge[plot]'") from None
    fig, axes = plt.subplots(4, 1, figsize=(11, 11), sharex=True)
    spans = [*series.states, (series.end, "")]
    for ax in axes:
        for (t_a, state), (t_b, _) in itertools.pairwise(spans):
            ax.axvspan(t_a, t_b, color=STATE_COLOURS.get(state, "#ffffff"), lw=0)
        for t, _cause in series.faults:
            ax.axvline(t, color="red", lw=1)
    for t, cause in series.faults:
        axes[0].annotate(
            f"FAULT {cause}",
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            color="red",
            fontsize=8,
            va="top",
            rotation=90,
        )
    ax = axes[0]
    if series.joints:
        ts = [t for t, _ in series.joints]
        scale = (DEG, DEG, 1000.0, DEG)
        for i, name in enumerate(JOINT_NAMES):
            unit = "mm" if i == 2 else "deg"
            ax.plot(ts, [p[i] * scale[i] for _, p in series.joints], label=f"{name} [{unit}]")
    ax.set_ylabel("joints")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[1]
    if series.jaw:
        ts = [t for t, *_ in series.jaw]
        ax.plot(ts, [a for _, a, _ in series.jaw], label="theta_total [deg]")
        ax.plot(ts, [w for *_, w in series.jaw], label="opening W [mm]")
    ax.set_ylabel("jaw")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[2]
    for data, style, what in (
        (series.commanded, ":", "commanded"),
        (series.applied, "-", "applied"),
    ):
        if data:
            ts = [t for t, _ in data]
            for i, name in enumerate(JOINT_NAMES):
                factor = 1000.0 if i == 2 else 1.0
                ax.plot(ts, [v[i] * factor for _, v in data], style, label=f"{what} {name}")
    ax.set_ylabel("velocity [rad/s; mm/s]")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    ax = axes[3]
    if series.echo:
        ax.plot([t for t, _ in series.echo], [e for _, e in series.echo], ".", ms=2)
    ax.set_ylabel("command -> echo [ms]")
    ax.set_xlabel("time [s]")
    empty = _explain(fig, axes, series)
    fig.suptitle(title or "flexbridge recording", x=0.02, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return empty


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge plot``."""
    parser = argparse.ArgumentParser(
        prog=prog, description="Plot a recording: joints, jaw, velocities, echo time, states."
    )
    parser.add_argument("recording", help="a .mcap file from flexbridge record")
    parser.add_argument(
        "-o", "--out", required=True, type=image_path, help="the image to write (.png, .svg, .pdf)"
    )
    parser.add_argument("--instrument", help="which instrument (default: the first in the file)")
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge plot") -> int:
    """Entry point of ``flexbridge plot``."""
    args = build_parser(prog).parse_args(argv)
    try:
        check_recording(args.recording)
        series = load_series(args.recording, args.instrument)
        empty = plot(series, args.out, title=Path(args.recording).name)
    except (PlotError, RecordError) as e:
        return error(prog, e, 2)
    except OSError as e:
        return error(prog, f"{args.out}: {e.strerror}", 1)
    print(f"wrote {args.out}")
    for panel, why in empty.items():
        print(f"  {panel} panel empty: {why}")
    return 0
