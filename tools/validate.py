"""The paper's validation method (Sec. V): measured jaw angles against the model.

Two CSV formats, told apart by their header (``docs/model.md`` has examples):

* **pairs**: columns ``delta_l_mm`` and ``theta_total_deg`` (CAD readings, or angles
  measured by any means);
* **markers**: 3-D marker positions in mm as a motion-capture system exports them,
  columns ``pivot_x pivot_y pivot_z`` (a marker on the head, at the jaw pivot),
  ``jaw_a_x ...`` and ``jaw_b_x ...`` (one marker on each jaw) and ``flange_x ...``
  (a marker on the moving flange of the slider). The jaw angle is the angle between the
  jaw vectors ``jaw_a - pivot`` and ``jaw_b - pivot``; the displacement is
  ``dL = D0 - |flange - pivot|``, where ``D0`` is that distance at ``dL = 0``: given, or
  else taken from the first row (start the recording with the slider at home).

Either format may add a ``source`` column (for example ``cad`` and ``optitrack``) to get
figures per source, and a ``t_s`` column, which is ignored. Lines starting with ``#`` are
comments. Errors are measured minus model, in degrees.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from flexbridge.common.errors import ModelRangeError
from flexbridge.common.kinematics.gripper import TABLE_I, GripperGeometry, forward_array

PAIR_COLUMNS = ("delta_l_mm", "theta_total_deg")
MARKERS = ("pivot", "jaw_a", "jaw_b", "flange")
MARKER_COLUMNS = tuple(f"{m}_{axis}" for m in MARKERS for axis in "xyz")
OPTIONAL_COLUMNS = ("source", "t_s")
DEFAULT_SOURCE = "measured"


class ValidationInputError(ValueError):
    """A validation file that cannot be read as either format; names file and line."""


@dataclass(frozen=True, slots=True)
class Samples:
    """Measured (dL, angle) samples, each with its source label."""

    delta_l_mm: npt.NDArray[np.float64]
    theta_total_deg: npt.NDArray[np.float64]
    source: tuple[str, ...]
    kind: str
    """``pairs`` or ``markers``: the format they were read from."""


@dataclass(frozen=True, slots=True)
class Metrics:
    """Error figures of one group of samples against the model (degrees)."""

    source: str
    n: int
    mae_deg: float
    rmse_deg: float
    max_abs_deg: float
    bias_deg: float


@dataclass(frozen=True, slots=True)
class Report:
    """The validation result: figures overall and per source, and what was left out."""

    overall: Metrics
    per_source: tuple[Metrics, ...]
    outside_reach: int
    """Samples whose dL lies outside the linkage's reach, so the model has no angle."""
    samples: Samples
    model_deg: npt.NDArray[np.float64]
    """The model's angle at each kept sample (NaN where outside reach)."""


def _rows(text: str, label: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    lines = [(i, line) for i, line in enumerate(text.splitlines(), start=1)]
    kept = [(i, line) for i, line in lines if line.strip() and not line.lstrip().startswith("#")]
    if not kept:
        raise ValidationInputError(f"{label}: no header and no data")
    reader = csv.reader(io.StringIO("\n".join(line for _, line in kept)))
    parsed = list(reader)
    header = [h.strip() for h in parsed[0]]
    body = [(kept[k][0], [c.strip() for c in row]) for k, row in enumerate(parsed[1:], start=1)]
    return header, body


def _number(label: str, line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise ValidationInputError(
            f"{label}: line {line}: {column} = {cell!r}: not a number"
        ) from None
    if not math.isfinite(value):
        raise ValidationInputError(f"{label}: line {line}: {column} = {cell!r}: not finite")
    return value


def parse(text: str, *, label: str = "<csv>", flange_zero_mm: float | None = None) -> Samples:
    """Read samples from CSV text in either format.

    Raises:
        ValidationInputError: unknown columns, a format that cannot be told, a cell that
            is not a number, degenerate marker geometry, or no data rows.
    """
    header, body = _rows(text, label)
    columns = set(header)
    if len(columns) != len(header):
        raise ValidationInputError(f"{label}: a column name appears twice in the header")
    needed: tuple[str, ...]
    if set(PAIR_COLUMNS) <= columns:
        kind, needed = "pairs", PAIR_COLUMNS
    elif set(MARKER_COLUMNS) <= columns:
        kind, needed = "markers", MARKER_COLUMNS
    else:
        raise ValidationInputError(
            f"{label}: header {','.join(header)!r} is neither format: pairs need "
            f"{','.join(PAIR_COLUMNS)}; markers need {','.join(MARKER_COLUMNS)}"
        )
    unknown = columns - set(needed) - set(OPTIONAL_COLUMNS)
    if unknown:
        raise ValidationInputError(
            f"{label}: unknown column(s) {', '.join(sorted(unknown))} for the {kind} format"
        )
    if not body:
        raise ValidationInputError(f"{label}: a header but no data rows")
    index = {name: header.index(name) for name in header}
    values = np.empty((len(body), len(needed)), dtype=np.float64)
    sources: list[str] = []
    for r, (line, row) in enumerate(body):
        if len(row) != len(header):
            raise ValidationInputError(
                f"{label}: line {line}: {len(row)} cells, the header has {len(header)}"
            )
        for c, name in enumerate(needed):
            values[r, c] = _number(label, line, name, row[index[name]])
        label_cell = row[index["source"]] if "source" in index else ""
        sources.append(label_cell or DEFAULT_SOURCE)
    if kind == "pairs":
        return Samples(values[:, 0], values[:, 1], tuple(sources), kind)
    dl, angle = markers_to_samples(values.reshape(len(body), 4, 3), flange_zero_mm, label)
    return Samples(dl, angle, tuple(sources), kind)


def markers_to_samples(
    markers: npt.NDArray[np.float64], flange_zero_mm: float | None, label: str = "<markers>"
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """DL (mm) and jaw angle (deg) from marker positions, shape (rows, 4, 3), in MARKERS order.

    Raises:
        ValidationInputError: a jaw marker coincides with the pivot marker.
    """
    pivot, jaw_a, jaw_b, flange = (markers[:, k, :] for k in range(4))
    va, vb = jaw_a - pivot, jaw_b - pivot
    na, nb = np.linalg.norm(va, axis=1), np.linalg.norm(vb, axis=1)
    degenerate = (na < 1e-6) | (nb < 1e-6)
    if degenerate.any():
        raise ValidationInputError(
            f"{label}: data row {int(np.argmax(degenerate)) + 1}: a jaw marker sits on the pivot "
            "marker, so the jaw direction is undefined"
        )
    cos = np.einsum("ij,ij->i", va, vb) / (na * nb)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    distance = np.linalg.norm(flange - pivot, axis=1)
    d0 = float(distance[0]) if flange_zero_mm is None else flange_zero_mm
    return d0 - distance, angle


def _metrics(source: str, errors: npt.NDArray[np.float64]) -> Metrics:
    n = int(errors.size)
    if n == 0:
        return Metrics(source, 0, math.nan, math.nan, math.nan, math.nan)
    return Metrics(
        source=source,
        n=n,
        mae_deg=float(np.mean(np.abs(errors))),
        rmse_deg=float(np.sqrt(np.mean(errors**2))),
        max_abs_deg=float(np.max(np.abs(errors))),
        bias_deg=float(np.mean(errors)),
    )


def evaluate(samples: Samples, geometry: GripperGeometry = TABLE_I) -> Report:
    """Compare samples with the model; samples outside the reach are counted, not scored."""
    lo, hi = geometry.reach_mm
    inside = (samples.delta_l_mm >= lo) & (samples.delta_l_mm <= hi)
    model = np.full(samples.delta_l_mm.shape, np.nan)
    if inside.any():
        model[inside] = np.degrees(
            forward_array(samples.delta_l_mm[inside], geometry).theta_total_rad
        )
    errors = samples.theta_total_deg - model
    labels = np.asarray(samples.source)
    per_source = tuple(
        _metrics(s, errors[inside & (labels == s)]) for s in dict.fromkeys(samples.source)
    )
    overall = _metrics("all", errors[inside])
    if overall.n == 0:
        raise ModelRangeError(
            f"no sample lies within the linkage's reach, dL {lo:.3f} to {hi:.3f} mm: "
            "check the units (mm) and the flange zero"
        )
    return Report(overall, per_source, int((~inside).sum()), samples, model)


def load(path: str | Path, *, flange_zero_mm: float | None = None) -> Samples:
    """Read a validation CSV file (see :func:`parse`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValidationInputError(f"{path}: cannot read: {e}") from None
    return parse(text, label=str(path), flange_zero_mm=flange_zero_mm)


def format_report(report: Report) -> str:
    """The report as a plain-text table."""
    rows: Iterable[Metrics] = (*report.per_source, report.overall)
    lines = [
        f"{report.samples.kind} samples: {len(report.samples.source)}, "
        f"outside the model's reach: {report.outside_reach}",
        f"{'source':<12} {'n':>5} {'MAE [deg]':>10} {'RMSE [deg]':>11} "
        f"{'max [deg]':>10} {'bias [deg]':>11}",
    ]
    for m in rows:
        lines.append(
            f"{m.source:<12} {m.n:>5} {m.mae_deg:>10.3f} {m.rmse_deg:>11.3f} "
            f"{m.max_abs_deg:>10.3f} {m.bias_deg:>11.3f}"
        )
    return "\n".join(lines)


# --- synthetic data, for the docs and the tests ---

SYNTHETIC_KINDS = ("pairs", "markers")
SYNTHETIC_NOTE = "synthetic: made by `flexbridge kinematics synthesize`; not measured data"


def _rotation(rng: np.random.Generator) -> npt.NDArray[np.float64]:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    rot: npt.NDArray[np.float64] = q * np.sign(np.diag(r))
    if np.linalg.det(rot) < 0:
        rot[:, 0] = -rot[:, 0]
    return rot


def synthesize(
    kind: str,
    *,
    seed: int = 7,
    points: int = 60,
    noise: float | None = None,
    delta_l_max_mm: float = 6.0,
    flange_zero_mm: float = 40.0,
    geometry: GripperGeometry = TABLE_I,
) -> str:
    """A synthetic validation file in the ``pairs`` or ``markers`` format, as CSV text.

    ``pairs`` holds nine CAD-like samples (noise 0.1 deg by default) and an open-close
    sweep of ``points`` motion-capture-like samples (1.5 deg). ``markers`` holds one
    open-close cycle of marker positions in an arbitrary pose, with Gaussian noise on
    every coordinate (0.05 mm by default). Deterministic for a given seed.
    """
    rng = np.random.default_rng(seed)
    half = np.linspace(0.0, delta_l_max_mm, points // 2 + 1)
    cycle = np.concatenate([half, half[-2::-1]])[:points]
    args = f"--format {kind} --seed {seed} --points {points}"
    if noise is not None:
        args += f" --noise {noise:g}"
    out = io.StringIO()
    out.write(f"# {SYNTHETIC_NOTE} ({args})\n")
    writer = csv.writer(out, lineterminator="\n")
    if kind == "pairs":
        cad_dl = np.linspace(0.0, delta_l_max_mm, 9)
        sigma_cad, sigma_mocap = (0.1, 1.5) if noise is None else (noise, noise)
        writer.writerow(["source", *PAIR_COLUMNS])
        for source, dl, sigma in (("cad", cad_dl, sigma_cad), ("optitrack", cycle, sigma_mocap)):
            angle = np.degrees(forward_array(dl, geometry).theta_total_rad)
            angle = angle + rng.normal(0.0, sigma, size=dl.shape)
            for d, a in zip(dl, angle, strict=True):
                writer.writerow([source, f"{d:.4f}", f"{a:.4f}"])
        return out.getvalue()
    if kind != "markers":
        raise ValueError(f"kind = {kind!r}: must be pairs or markers")
    sigma = 0.05 if noise is None else noise
    rot, origin = _rotation(rng), rng.uniform(-200.0, 200.0, size=3)
    jaw = forward_array(cycle, geometry).theta_jaw_rad
    lj = geometry.jaw_length_mm
    zeros = np.zeros_like(jaw)
    local = np.stack(
        [
            np.zeros((len(cycle), 3)),
            np.stack([lj * np.cos(jaw), lj * np.sin(jaw), zeros], axis=1),
            np.stack([lj * np.cos(jaw), -lj * np.sin(jaw), zeros], axis=1),
            np.stack([-(flange_zero_mm - cycle), zeros, zeros], axis=1),
        ],
        axis=1,
    )
    world = local @ rot.T + origin + rng.normal(0.0, sigma, size=local.shape)
    writer.writerow(["t_s", "source", *MARKER_COLUMNS])
    for i, frame in enumerate(world):
        writer.writerow([f"{i * 0.01:.2f}", "optitrack", *(f"{x:.3f}" for x in frame.ravel())])
    return out.getvalue()
