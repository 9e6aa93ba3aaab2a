"""``flexbridge kinematics``: the gripper model as a command-line tool.

    flexbridge kinematics at DL_MM [--json]
    flexbridge kinematics inverse THETA_TOTAL_DEG [--json]
    flexbridge kinematics table --from A --to B --step S [--format csv|json|md]
    flexbridge kinematics plot -o FILE.png
    flexbridge kinematics validate FILE.csv [--plot FILE.png] [--json]
    flexbridge kinematics synthesize FILE.csv --format pairs|markers
    flexbridge kinematics draw -o FILE.png [--pose Q1,Q2,Q4,JAW ...]
    flexbridge kinematics urdf [--instrument ID]

Every command takes ``--config FILE`` to use the ``[gripper.geometry]`` table (and, for
``draw`` and ``urdf``, the ``[bending.geometry]`` table) of a slave configuration instead
of the paper's.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from flexbridge.common.args import error, image_path
from flexbridge.common.config import id_problem, load_section
from flexbridge.common.errors import ConfigError, ModelRangeError
from flexbridge.common.kinematics.bending import PAPER_FLEXURE, BendingGeometry
from flexbridge.common.kinematics.body import InstrumentGeometry
from flexbridge.common.kinematics.gripper import (
    TABLE_I,
    GripperGeometry,
    GripperPose,
    delta_l_for_theta_total,
    forward,
    forward_array,
)
from flexbridge.tools import validate
from flexbridge.tools.kinematics_plot import (
    PlotUnavailableError,
    draw_instrument,
    plot_model,
    plot_validation,
)

MAX_TABLE_ROWS = 100_000

# (JSON key, markdown heading, GripperPose field, to degrees?)
COLUMNS: tuple[tuple[str, str, str, bool], ...] = (
    ("delta_l_mm", "dL [mm]", "delta_l_mm", False),
    ("alpha_deg", "alpha [deg]", "alpha_rad", True),
    ("theta_jaw_deg", "theta_jaw [deg]", "theta_jaw_rad", True),
    ("theta_total_deg", "theta_total [deg]", "theta_total_rad", True),
    ("width_mm", "W [mm]", "width_mm", False),
    ("alpha_a_deg", "alpha_A [deg]", "alpha_a_rad", True),
    ("alpha_b_deg", "alpha_B [deg]", "alpha_b_rad", True),
    ("force_ratio", "F_total/F_IN", "force_ratio", False),
)


def pose_record(pose: GripperPose) -> dict[str, float]:
    """A pose as the JSON record of ``kinematics at`` (degrees and mm)."""
    out: dict[str, float] = {}
    for key, _, attr, degrees in COLUMNS:
        value = getattr(pose, attr)
        out[key] = math.degrees(value) if degrees else value
    return out


def _geometry(args: argparse.Namespace) -> GripperGeometry:
    if args.config is None:
        return TABLE_I
    return load_section(GripperGeometry, args.config, "gripper.geometry")


def _bending(args: argparse.Namespace) -> BendingGeometry:
    if args.config is None:
        return PAPER_FLEXURE
    return load_section(BendingGeometry, args.config, "bending.geometry")


DEFAULT_POSES = ("0,0,0,30", "60,0,0,50", "90,45,20,80")
"""The picture's poses: q1, q2, q4 and the jaw angle, in degrees."""


def parse_pose(text: str) -> tuple[tuple[float, float, float, float], float]:
    """``Q1,Q2,Q4,JAW`` in degrees -> ((q1, q2, 0, q4) rad, jaw rad).

    Raises:
        ModelRangeError: not four numbers, or q1 or the jaw outside the models' ranges.
    """
    parts = text.split(",")
    try:
        q1, q2, q4, jaw = (float(p) for p in parts)
    except ValueError:
        raise ModelRangeError(
            f"--pose {text}: must be Q1,Q2,Q4,JAW in degrees, for example 60,0,0,40"
        ) from None
    if not all(math.isfinite(v) for v in (q1, q2, q4, jaw)):
        raise ModelRangeError(f"--pose {text}: every angle must be finite")
    if not (0 <= q1 <= 90 and 0 <= jaw <= 180 and abs(q2) <= 720 and abs(q4) <= 720):
        raise ModelRangeError(
            f"--pose {text}: q1 0 to 90, the jaw 0 to 180, q2 and q4 within +-720 degrees"
        )
    return (math.radians(q1), math.radians(q2), 0.0, math.radians(q4)), math.radians(jaw)


def _cmd_draw(args: argparse.Namespace) -> int:
    poses = [parse_pose(p) for p in (args.pose or DEFAULT_POSES)]
    out = draw_instrument(
        args.output,
        poses,
        geometry=InstrumentGeometry(bending=_bending(args), gripper=_geometry(args)),
    )
    print(f"wrote {out}")
    return 0


def _cmd_urdf(args: argparse.Namespace) -> int:
    from flexbridge.bridges.model3d import urdf  # noqa: PLC0415 - the console's

    why = id_problem(args.instrument)
    if why:
        raise ConfigError(f"--instrument {args.instrument}: {why}")
    geometry = InstrumentGeometry(bending=_bending(args), gripper=_geometry(args))
    sys.stdout.write(urdf(args.instrument, geometry))
    return 0


def _cmd_at(args: argparse.Namespace) -> int:
    record = pose_record(forward(args.dl_mm, _geometry(args)))
    if args.json:
        print(json.dumps(record))
        return 0
    width = max(len(heading) for _, heading, _, _ in COLUMNS)
    for key, heading, _, _ in COLUMNS:
        print(f"{heading:<{width}}  {record[key]:10.4f}")
    return 0


def _cmd_inverse(args: argparse.Namespace) -> int:
    dl = delta_l_for_theta_total(math.radians(args.theta_total_deg), _geometry(args))
    if args.json:
        print(json.dumps({"theta_total_deg": args.theta_total_deg, "delta_l_mm": dl}))
    else:
        print(f"{dl:.6f}")
    return 0


def _table_points(start: float, stop: float, step: float) -> np.ndarray[Any, np.dtype[np.float64]]:
    if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step)):
        raise ModelRangeError("--from, --to and --step must be finite numbers")
    if step <= 0:
        raise ModelRangeError(f"--step {step:g}: must be > 0")
    if stop < start:
        raise ModelRangeError(f"--to {stop:g} is below --from {start:g}")
    count = math.floor((stop - start) / step + 1e-9) + 1
    if count > MAX_TABLE_ROWS:
        raise ModelRangeError(f"{count} rows: at most {MAX_TABLE_ROWS}; use a larger --step")
    return start + step * np.arange(count, dtype=np.float64)


def format_table(rows: list[dict[str, float]], fmt: str) -> str:
    """Rows of pose records as csv, json or a markdown table."""
    keys = [key for key, _, _, _ in COLUMNS]
    if fmt == "json":
        return json.dumps(rows, indent=1)
    if fmt == "csv":
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(keys)
        writer.writerows([[f"{r[k]:.6f}" for k in keys] for r in rows])
        return out.getvalue().rstrip("\n")
    headings = [heading for _, heading, _, _ in COLUMNS]
    lines = ["| " + " | ".join(headings) + " |", "|" + "|".join("---:" for _ in headings) + "|"]
    lines += ["| " + " | ".join(f"{r[k]:.3f}" for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def _cmd_table(args: argparse.Namespace) -> int:
    geometry = _geometry(args)
    poses = forward_array(_table_points(args.start, args.stop, args.step), geometry)
    rows = [pose_record(poses.row(i)) for i in range(len(poses))]
    print(format_table(rows, args.format))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    geometry = _geometry(args)
    span = (
        None
        if args.start is None and args.stop is None
        else (
            geometry.usable_mm[0] if args.start is None else args.start,
            geometry.usable_mm[1] if args.stop is None else args.stop,
        )
    )
    if span is not None:
        forward_array(np.asarray(span), geometry)  # range check with the model's message
    out = plot_model(args.output, geometry, span)
    print(f"wrote {out}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    d0 = args.flange_zero_mm
    if d0 is not None and not (math.isfinite(d0) and d0 > 0):
        raise ModelRangeError(f"--flange-zero-mm {d0:g}: must be a distance > 0 mm")
    geometry = _geometry(args)
    samples = validate.load(args.file, flange_zero_mm=d0)
    report = validate.evaluate(samples, geometry)
    if args.json:
        metrics = [report.overall, *report.per_source]
        print(
            json.dumps(
                {
                    "kind": samples.kind,
                    "samples": len(samples.source),
                    "outside_reach": report.outside_reach,
                    "metrics": [
                        {
                            "source": m.source,
                            "n": m.n,
                            "mae_deg": m.mae_deg,
                            "rmse_deg": m.rmse_deg,
                            "max_abs_deg": m.max_abs_deg,
                            "bias_deg": m.bias_deg,
                        }
                        for m in metrics
                    ],
                }
            )
        )
    else:
        print(validate.format_report(report))
    if args.plot:
        out = plot_validation(args.plot, report, geometry)
        print(f"wrote {out}", file=sys.stderr if args.json else sys.stdout)
    return 0


def _cmd_synthesize(args: argparse.Namespace) -> int:
    if args.seed < 0:
        raise ModelRangeError(f"--seed {args.seed}: must be >= 0")
    if not 2 <= args.points <= MAX_TABLE_ROWS:
        raise ModelRangeError(f"--points {args.points}: must be between 2 and {MAX_TABLE_ROWS}")
    if args.noise is not None and not (math.isfinite(args.noise) and args.noise >= 0):
        raise ModelRangeError(f"--noise {args.noise:g}: must be >= 0")
    text = validate.synthesize(
        args.format, seed=args.seed, points=args.points, noise=args.noise, geometry=_geometry(args)
    )
    try:  # never over a file that exists (a measurement, perhaps), as record and certs
        with open(args.output, "x", encoding="utf-8") as f:
            f.write(text)
    except FileExistsError:
        raise ModelRangeError(
            f"{args.output}: exists already; synthesize never overwrites (remove it or name "
            "another file)"
        ) from None
    print(f"wrote {args.output} ({args.format}, synthetic)")
    return 0


def _output_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "-o", "--output", required=True, type=image_path, metavar="FILE.png", help="image to write"
    )


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge kinematics``."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--config",
        metavar="FILE",
        help="use the [gripper.geometry] table of this slave.toml (default: paper Table I)",
    )
    parser = argparse.ArgumentParser(
        prog=prog,
        description="The instrument's models: the scissor-linkage gripper of the paper "
        "(Sec. III, Table I), and the whole instrument in 3D (draw, urdf).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("at", parents=[common], help="evaluate the model at one dL")
    p.add_argument("dl_mm", type=float, metavar="DL_MM", help="slider displacement dL [mm]")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_at)

    p = sub.add_parser("inverse", parents=[common], help="the dL that gives a jaw angle")
    p.add_argument(
        "theta_total_deg",
        type=float,
        metavar="THETA_TOTAL_DEG",
        help="angle between the jaws [deg], 0 to 180",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_inverse)

    p = sub.add_parser("table", parents=[common], help="tabulate the model over a dL range")
    p.add_argument(
        "--from",
        dest="start",
        type=float,
        default=0.0,
        metavar="A",
        help="first dL [mm] (default 0)",
    )
    p.add_argument(
        "--to", dest="stop", type=float, default=10.0, metavar="B", help="last dL [mm] (default 10)"
    )
    p.add_argument(
        "--step", type=float, default=0.5, metavar="S", help="dL step [mm] (default 0.5)"
    )
    p.add_argument(
        "--format", choices=("csv", "json", "md"), default="md", help="output format (default md)"
    )
    p.set_defaults(run=_cmd_table)

    p = sub.add_parser(
        "plot", parents=[common], help="plot theta_total, W and the force ratio against dL"
    )
    _output_argument(p)
    p.add_argument(
        "--from",
        dest="start",
        type=float,
        metavar="A",
        help="first dL [mm] (default: the closed jaw)",
    )
    p.add_argument(
        "--to",
        dest="stop",
        type=float,
        metavar="B",
        help="last dL [mm] (default: the widest usable opening)",
    )
    p.set_defaults(run=_cmd_plot)

    p = sub.add_parser(
        "validate",
        parents=[common],
        help="measured jaw angles against the model: MAE, RMSE, max error",
    )
    p.add_argument("file", metavar="FILE.csv", help="pairs or marker CSV (docs/model.md)")
    p.add_argument("--plot", metavar="FILE.png", help="also plot the data over the model")
    p.add_argument(
        "--flange-zero-mm",
        type=float,
        metavar="D0",
        help="marker format: pivot-flange distance at dL = 0 (default: first row)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_validate)

    p = sub.add_parser(
        "synthesize",
        parents=[common],
        help="write a synthetic validation file (labelled synthetic)",
    )
    p.add_argument("output", metavar="FILE.csv", help="file to write")
    p.add_argument("--format", choices=validate.SYNTHETIC_KINDS, default="pairs")
    p.add_argument("--seed", type=int, default=7, help="random seed (default 7)")
    p.add_argument("--points", type=int, default=60, help="samples in the sweep (default 60)")
    p.add_argument(
        "--noise",
        type=float,
        help="noise sigma: deg for pairs, mm for markers (default 0.1/1.5 deg, 0.05 mm)",
    )
    p.set_defaults(run=_cmd_synthesize)

    p = sub.add_parser(
        "draw", parents=[common], help="draw the instrument at some poses (a PNG, matplotlib)"
    )
    _output_argument(p)
    p.add_argument(
        "--pose",
        action="append",
        metavar="Q1,Q2,Q4,JAW",
        help="a pose in degrees: bend, head, rod, angle between the jaws; one panel each "
        f"(default: {' '.join(DEFAULT_POSES)})",
    )
    p.set_defaults(run=_cmd_draw)

    p = sub.add_parser(
        "urdf", parents=[common], help="print the instrument's URDF (ROS, Foxglove's URDF layer)"
    )
    p.add_argument("--instrument", default="lap1", help="the instrument id it is named for")
    p.set_defaults(run=_cmd_urdf)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge kinematics") -> int:
    """Entry point of ``flexbridge kinematics``."""
    args = build_parser(prog).parse_args(argv)
    try:
        status: int = args.run(args)
    except (ModelRangeError, ConfigError, validate.ValidationInputError, PlotUnavailableError) as e:
        return error(prog, e, 2)
    except BrokenPipeError:
        raise  # the reader went away (| head): the dispatcher stops quietly
    except OSError as e:
        return error(prog, e, 1)
    return status
