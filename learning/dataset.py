"""``flexbridge dataset``: a teleoperation session as a LeRobot dataset, to train a policy.

The slave's own reports are the source: ``measured_js`` (the four joints' positions and
velocities), ``jaw/measured_js`` (the jaw angle and, where the gripper's current is read,
the grasp force), ``setpoint_js`` (the velocities it applied, and which master command it
applied) and ``operating_state`` (the episodes). The master's ``servo_jv`` is needed only
for ``--action command``. Every time is the slave's monotonic stamp, so the frames are
spaced as the instrument moved, not as the messages arrived.

Episodes: one per TELEOP session (from the state that entered TELEOP to the one that left
it), or one per ``--segment START:END`` (seconds from the recording's first slave stamp).

Frames: at ``fps``, from the episode's start, while a whole frame period fits before its
end. The state of a frame is interpolated linearly at its time between the bracketing
reports. Its action is the mean over the frame period (the next ``1/fps`` s) of the
velocity in force: the applied one (``setpoint_js``, the default) or the master's command
(deadman released reads zero), each held until the next. Replaying the actions at ``fps``
therefore integrates to the recorded path, up to what the instrument's limits cut.

The features (the names of :data:`STATE_NAMES` and :data:`ACTION_NAMES`, the camera key
:data:`CAMERA`) are those of the LeRobot plugin's robot (``integrations/lerobot``), so a
policy trained on a dataset made here drives the instrument through the plugin.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from flexbridge.common.args import error
from flexbridge.common.errors import FlexbridgeError
from flexbridge.common.states import JOINT_NAMES
from flexbridge.console.record import Recorded, RecordError, of_instrument, read_messages
from flexbridge.learning.camera import render

STATE_NAMES: tuple[str, ...] = (
    *(f"{j}.pos" for j in JOINT_NAMES),
    *(f"{j}.vel" for j in JOINT_NAMES),
    "jaw.angle",
)
"""``observation.state`` without the force: q1..q4 (rad, rad, m, rad), their rates, the jaw
angle theta_total (rad)."""
FORCE_NAME = "jaw.force"
"""The estimated total grasp force (N): the last element of the state where measured."""
ACTION_NAMES: tuple[str, ...] = tuple(f"{j}.vel" for j in JOINT_NAMES)
"""``action``: q1..q4 velocities (rad/s, rad/s, m/s, rad/s)."""
CAMERA = "instrument"
"""The synthetic camera's key: ``observation.images.instrument``."""
IMAGE_SIZE = (96, 96)
ACTION_SOURCES = ("setpoint", "command")
UNITS = {
    "q1_bend": "rad",
    "q2_head": "rad",
    "q3_slider": "m",
    "q4_rod": "rad",
    "jaw.angle": "rad",
    "jaw.force": "N",
    "velocities": "per second",
}


class DatasetError(FlexbridgeError):
    """The recording cannot become a dataset (no episode, no state, no commands)."""


FloatArray = npt.NDArray[np.float64]


@dataclass
class Streams:
    """The slave's reports of one instrument, by topic, on the slave's clock (s)."""

    instrument: str = ""
    js_t: list[float] = field(default_factory=list)
    position: list[list[float]] = field(default_factory=list)
    velocity: list[list[float]] = field(default_factory=list)
    jaw_t: list[float] = field(default_factory=list)
    jaw_angle: list[float] = field(default_factory=list)
    force_t: list[float] = field(default_factory=list)
    force: list[float] = field(default_factory=list)
    applied_t: list[float] = field(default_factory=list)
    applied: list[list[float]] = field(default_factory=list)
    applied_from: list[tuple[str, int] | None] = field(default_factory=list)
    commands: dict[tuple[str, int], list[float]] = field(default_factory=dict)
    states: list[tuple[float, str, str | None]] = field(default_factory=list)
    """(stamp, fsm_state, owner) on every change."""

    @property
    def start(self) -> float:
        """The first slave stamp seen."""
        firsts = [s[0] for s in (self.js_t, self.jaw_t, self.applied_t) if s]
        firsts += [self.states[0][0]] if self.states else []
        return min(firsts) if firsts else 0.0

    @property
    def end(self) -> float:
        """The last joint-state stamp."""
        return self.js_t[-1] if self.js_t else 0.0


def streams_from(records: Iterable[Recorded], instrument: str | None = None) -> Streams:
    """Sort a recording's messages into :class:`Streams` (the first instrument if None)."""
    s = Streams()
    for inst, topic, rec in of_instrument(records, instrument):
        s.instrument = inst
        add(s, topic, rec.data)
    return s


def add(s: Streams, topic: str, d: dict[str, object]) -> None:
    """Take one message (as JSON data) into the streams; others are ignored."""
    stamp = d.get("stamp_mono")
    if topic == "servo_jv":
        velocity = list(d["velocity"]) if d.get("deadman") else [0.0] * 4  # type: ignore[call-overload]
        s.commands[(str(d["master"]), int(d["seq"]))] = velocity  # type: ignore[call-overload]
        return
    if not isinstance(stamp, int | float) or stamp <= 0:
        return  # 0: the data is invalid (CRTK)
    t = float(stamp)
    if topic == "measured_js":
        pos, vel = d.get("position"), d.get("velocity")
        if isinstance(pos, list) and len(pos) == 4 and isinstance(vel, list) and len(vel) == 4:
            if s.js_t and t <= s.js_t[-1]:
                return
            s.js_t.append(t)
            s.position.append([float(x) for x in pos])
            s.velocity.append([float(x) for x in vel])
    elif topic == "jaw/measured_js":
        pos, effort = d.get("position"), d.get("effort")
        if isinstance(pos, list) and pos and (not s.jaw_t or t > s.jaw_t[-1]):
            s.jaw_t.append(t)
            s.jaw_angle.append(float(pos[0]))
        if isinstance(effort, list) and effort and (not s.force_t or t > s.force_t[-1]):
            s.force_t.append(t)
            s.force.append(float(effort[0]))
    elif topic == "setpoint_js":
        if s.applied_t and t <= s.applied_t[-1]:
            return
        s.applied_t.append(t)
        s.applied.append([float(x) for x in d["velocity"]])  # type: ignore[attr-defined]
        seq = d.get("seq")
        s.applied_from.append((str(d["master"]), int(seq)) if isinstance(seq, int) else None)
    elif topic == "operating_state":
        state, owner = str(d["fsm_state"]), d.get("owner")
        if not s.states or s.states[-1][1] != state or s.states[-1][2] != owner:
            s.states.append((t, state, owner if isinstance(owner, str) else None))


@dataclass(frozen=True, slots=True)
class Span:
    """One episode's time span on the slave's clock (s), and where it came from."""

    start: float
    end: float
    why: str


def teleop_spans(s: Streams) -> list[Span]:
    """One span per TELEOP session: from entering TELEOP to leaving it (or the last report)."""
    spans: list[Span] = []
    begun: tuple[float, str | None] | None = None
    for t, state, owner in s.states:
        if state == "TELEOP" and begun is None:
            begun = (t, owner)
        elif state != "TELEOP" and begun is not None:
            spans.append(Span(begun[0], t, f"TELEOP of {begun[1]}, until {state}"))
            begun = None
    if begun is not None and s.end > begun[0]:
        spans.append(Span(begun[0], s.end, f"TELEOP of {begun[1]}, until the recording ended"))
    return spans


def segment_spans(s: Streams, segments: Sequence[tuple[float, float]]) -> list[Span]:
    """The given segments, in seconds from the recording's first slave stamp."""
    t0 = s.start
    return [Span(t0 + a, t0 + b, f"segment {a:g}:{b:g} s") for a, b in segments]


def _held_mean(t: FloatArray, values: FloatArray, starts: FloatArray, period: float) -> FloatArray:
    """Mean over [start, start + period) of the piecewise-constant signal values[i] from t[i].

    Before the first sample the signal is taken as the first value.
    """
    # the integral of the held signal at any time: a cumulative sum at the sample times
    dt = np.diff(t)
    area = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values[:-1] * dt[:, None], 0)])

    def integral(at: FloatArray) -> FloatArray:
        i = np.clip(np.searchsorted(t, at, side="right") - 1, 0, len(t) - 1)
        before = at < t[0]
        out: FloatArray = area[i] + values[i] * (at - t[i])[:, None]
        out[before] = values[0] * (at[before] - t[0])[:, None]
        return out

    result: FloatArray = (integral(starts + period) - integral(starts)) / period
    return result


def _interp(t: FloatArray, values: FloatArray, at: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(at, t, values[:, j]) for j in range(values.shape[1])])


@dataclass
class Episode:
    """One episode resampled at ``fps``: what a LeRobot dataset stores per frame."""

    span: Span
    fps: int
    times: FloatArray
    """Each frame's slave stamp (s)."""
    state: FloatArray
    """(frames, len(state names)) float."""
    action: FloatArray
    """(frames, 4) float."""
    images: list[npt.NDArray[np.uint8]] | None = None

    @property
    def frames(self) -> int:
        """How many frames it has."""
        return len(self.times)


def resample(
    s: Streams,
    span: Span,
    fps: int,
    *,
    action: str = "setpoint",
    force: bool = True,
    camera: bool = False,
) -> Episode | None:
    """The episode of ``span`` at ``fps``, or None where no whole frame fits.

    Raises:
        DatasetError: ``action`` is ``command`` and the recording holds no command that
            the slave applied in this span.
    """
    period = 1.0 / fps
    js_t = np.asarray(s.js_t)
    start = max(span.start, js_t[0])
    end = min(span.end, js_t[-1])
    n = math.floor((end - start) / period + 1e-9)
    if n < 1:
        return None
    times = start + np.arange(n) * period
    columns = [
        _interp(js_t, np.asarray(s.position), times),
        _interp(js_t, np.asarray(s.velocity), times),
    ]
    if s.jaw_t:
        columns.append(np.interp(times, s.jaw_t, s.jaw_angle)[:, None])
    else:
        columns.append(np.zeros((n, 1)))
    if force:
        if s.force_t:
            columns.append(np.interp(times, s.force_t, s.force)[:, None])
        else:
            columns.append(np.zeros((n, 1)))
    state = np.hstack(columns)
    act_t, act_v = _action_signal(s, action, span)
    actions = _held_mean(act_t, act_v, times, period)
    images = None
    if camera:
        jaw = state[:, 8]
        images = [
            render(q[0], q[1], q[3], j, size=IMAGE_SIZE) for q, j in zip(state, jaw, strict=True)
        ]
    return Episode(span, fps, times, state, actions, images)


def _action_signal(s: Streams, action: str, span: Span) -> tuple[FloatArray, FloatArray]:
    if not s.applied_t:
        raise DatasetError("no setpoint_js in this recording: the actions cannot be known")
    t = np.asarray(s.applied_t)
    if action == "setpoint":
        return t, np.asarray(s.applied)
    # the master's command that the slave applied, deadman released reading zero
    inside = [
        src for src, at in zip(s.applied_from, t, strict=True) if span.start <= at <= span.end
    ]
    if not any(src is not None and src in s.commands for src in inside):
        raise DatasetError(
            "--action command: this recording holds no servo_jv that the slave applied "
            "(peer to peer a recorder hears a master only if the master connects to it "
            "too); use --action setpoint, the velocities the slave applied"
        )
    zero = [0.0] * 4
    values = [s.commands.get(src, zero) if src is not None else zero for src in s.applied_from]
    return t, np.asarray(values, dtype=np.float64)


def episodes_of(
    s: Streams,
    fps: int,
    action: str = "setpoint",
    segments: Sequence[tuple[float, float]] = (),
    camera: bool = False,
) -> list[Episode]:
    """Every episode of the recording (TELEOP sessions, or the given segments).

    Raises:
        DatasetError: no joint state, or no episode with a whole frame.
    """
    if len(s.js_t) < 2:
        raise DatasetError(
            "no measured_js in this recording: record the slave's state (flexbridge record)"
        )
    spans = segment_spans(s, segments) if segments else teleop_spans(s)
    if not spans:
        raise DatasetError(
            "no TELEOP session in this recording (the slave never entered TELEOP while it "
            "was recorded); name the episodes with --segment START:END"
        )
    force = bool(s.force_t)
    episodes = [resample(s, span, fps, action=action, force=force, camera=camera) for span in spans]
    kept = [e for e in episodes if e is not None]
    if not kept:
        raise DatasetError(f"no episode lasts one frame at {fps} fps")
    return kept


def state_names(force: bool) -> tuple[str, ...]:
    """The names of ``observation.state``, with the grasp force where it is measured."""
    return (*STATE_NAMES, FORCE_NAME) if force else STATE_NAMES


# --- the command line ---


def segment(text: str) -> tuple[float, float]:
    """``START:END`` in seconds, START < END (argparse type)."""
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected START:END in seconds, e.g. 2.5:14"
        ) from None
    if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
        raise argparse.ArgumentTypeError(f"{text!r}: needs 0 <= START < END")
    return a, b


def fps_value(text: str) -> int:
    """A whole frame rate, 1 to 1000 (LeRobot stores fps as an integer)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a whole number of frames per second") from None
    if not 1 <= value <= 1000:
        raise argparse.ArgumentTypeError(f"{value}: between 1 and 1000 fps")
    return value


def add_dataset_arguments(parser: Any, prefix: str = "") -> None:
    """The dataset options, shared by ``flexbridge dataset`` and ``record --dataset``."""
    parser.add_argument(
        f"--{prefix}fps", type=fps_value, default=30, help="frames per second (default 30)"
    )
    parser.add_argument(
        f"--{prefix}task",
        default="teleoperate the instrument",
        help="the task text of every episode (LeRobot's single_task)",
    )
    parser.add_argument(
        f"--{prefix}action",
        choices=ACTION_SOURCES,
        default="setpoint",
        help="setpoint: the velocities the slave applied (default); command: the master's",
    )
    parser.add_argument(
        f"--{prefix}camera",
        action="store_true",
        help=f"add the synthetic camera (observation.images.{CAMERA}, "
        f"{IMAGE_SIZE[0]}x{IMAGE_SIZE[1]}), the instrument drawn from its joints",
    )
    parser.add_argument(
        f"--{prefix}segment",
        type=segment,
        action="append",
        default=[],
        metavar="START:END",
        help="an episode of its own, seconds from the recording's start (repeatable); "
        "default: one episode per TELEOP session",
    )


def options(args: argparse.Namespace, prefix: str = "") -> dict[str, Any]:
    """:func:`write_dataset`'s options from those of :func:`add_dataset_arguments`.

    ``prefix``: of their destinations, ``dataset_`` for ``record --dataset-*``.
    """
    return {
        "fps": getattr(args, f"{prefix}fps"),
        "task": getattr(args, f"{prefix}task"),
        "action": getattr(args, f"{prefix}action"),
        "camera": getattr(args, f"{prefix}camera"),
        "segments": getattr(args, f"{prefix}segment"),
    }


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge dataset``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Turn a recording (flexbridge record) into a LeRobot dataset (v3.0).",
    )
    parser.add_argument("recording", help="an MCAP file from flexbridge record")
    parser.add_argument("--out", required=True, help="the dataset's folder (must not exist)")
    parser.add_argument(
        "--instrument", default=None, help="the instrument (default: the first one recorded)"
    )
    add_dataset_arguments(parser)
    return parser


def write_dataset(
    recording: str | Path | Sequence[str | Path],
    out: str | Path,
    *,
    fps: int = 30,
    task: str = "teleoperate the instrument",
    action: str = "setpoint",
    camera: bool = False,
    segments: Sequence[tuple[float, float]] = (),
    instrument: str | None = None,
) -> tuple[Path, list[Episode]]:
    """Write the dataset of a recording (or its split parts, in order); returns its episodes.

    Raises:
        DatasetError: the recording holds no usable episode.
        RecordError: the recording cannot be read.
        FileExistsError: ``out`` exists.
    """
    from flexbridge.learning.lerobot_format import DatasetWriter, Feature  # noqa: PLC0415

    parts = [recording] if isinstance(recording, str | Path) else list(recording)
    s = streams_from(itertools.chain.from_iterable(read_messages(p) for p in parts), instrument)
    episodes = episodes_of(s, fps, action, segments, camera)
    force = bool(s.force_t)
    features = [
        Feature.vector("observation.state", state_names(force)),
        Feature.vector("action", ACTION_NAMES),
    ]
    if camera:
        features.append(Feature.image(f"observation.images.{CAMERA}", IMAGE_SIZE))
    writer = DatasetWriter(
        out,
        fps=fps,
        features=features,
        robot_type="flexbridge",
        extra={
            "flexbridge": {
                "source": [Path(p).name for p in parts],
                "instrument": s.instrument,
                "action": action,
                "units": UNITS,
                "episodes": [e.span.why for e in episodes],
            }
        },
    )
    for e in episodes:
        columns: dict[str, object] = {"observation.state": e.state, "action": e.action}
        if e.images is not None:
            columns[f"observation.images.{CAMERA}"] = e.images
        writer.add_episode(columns, task=task, times=e.times - e.times[0])
    return writer.finish(), episodes


def describe(path: Path, episodes: Sequence[Episode]) -> str:
    """What was written, one line per episode."""
    frames = sum(e.frames for e in episodes)
    fps = episodes[0].fps
    lines = [f"{path}: {len(episodes)} episodes, {frames} frames at {fps} fps"]
    for i, e in enumerate(episodes):
        lines.append(f"  episode {i}: {e.frames} frames ({e.frames / fps:.2f} s), {e.span.why}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge dataset") -> int:
    """Entry point of ``flexbridge dataset``."""
    args = build_parser(prog).parse_args(argv)
    try:
        path, episodes = write_dataset(
            args.recording, args.out, instrument=args.instrument, **options(args)
        )
    except (DatasetError, RecordError) as e:
        return error(prog, str(e), 1)
    except FileExistsError as e:
        return error(prog, f"{e}: a dataset is never overwritten; choose another --out", 1)
    print(describe(path, episodes))
    print(
        f"open it: LeRobotDataset('local/{path.name}', root={str(path)!r}); train: docs/lerobot.md",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
