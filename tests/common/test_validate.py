"""The paper's validation method: CSV formats, marker geometry, metrics, synthetic data."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexbridge.common.kinematics import forward
from flexbridge.tools import validate as v
from flexbridge.tools.kinematics import main

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"
PAIRS = EXAMPLES / "validation_pairs_synthetic.csv"
MARKERS = EXAMPLES / "validation_markers_synthetic.csv"


def exact_pairs(dls: list[float], offset_deg: float = 0.0) -> str:
    rows = [f"{d},{math.degrees(forward(d).theta_total_rad) + offset_deg}" for d in dls]
    return "delta_l_mm,theta_total_deg\n" + "\n".join(rows) + "\n"


def test_exact_data_scores_zero() -> None:
    report = v.evaluate(v.parse(exact_pairs([0.5, 1.0, 3.0, 5.0])))
    assert report.overall.n == 4
    assert report.overall.mae_deg == pytest.approx(0.0, abs=1e-9)


def test_metrics_by_hand() -> None:
    # errors +1, -1, +3 deg: MAE 5/3, RMSE sqrt(11/3), max 3, bias 1
    dls = [1.0, 2.0, 3.0]
    text = "delta_l_mm,theta_total_deg\n" + "\n".join(
        f"{d},{math.degrees(forward(d).theta_total_rad) + e}"
        for d, e in zip(dls, [1, -1, 3], strict=True)
    )
    m = v.evaluate(v.parse(text)).overall
    assert (m.mae_deg, m.max_abs_deg, m.bias_deg) == pytest.approx((5 / 3, 3.0, 1.0))
    assert m.rmse_deg == pytest.approx(math.sqrt(11 / 3))


def test_per_source_figures_and_outside_reach_counted() -> None:
    text = "source,delta_l_mm,theta_total_deg\n" + "\n".join(
        [
            f"cad,1.0,{math.degrees(forward(1.0).theta_total_rad)}",
            f"mocap,2.0,{math.degrees(forward(2.0).theta_total_rad) + 2}",
            "mocap,15.0,10",
        ]
    )
    report = v.evaluate(v.parse(text))
    by = {m.source: m for m in report.per_source}
    assert by["cad"].mae_deg == pytest.approx(0.0, abs=1e-9)
    assert by["mocap"].n == 1 and by["mocap"].mae_deg == pytest.approx(2.0)
    assert report.outside_reach == 1


def test_markers_give_the_angle_between_jaw_vectors_and_the_distance_change() -> None:
    # jaws at +-30 deg about the x axis, pivot at the origin; flange 1.5 mm closer than at zero
    s30, c30 = math.sin(math.radians(30)), math.cos(math.radians(30))
    header = ",".join(v.MARKER_COLUMNS)
    row0 = [0, 0, 0, 20, 0, 0, 20, 0, 0, -40, 0, 0]
    row1 = [0, 0, 0, 20 * c30, 20 * s30, 0, 20 * c30, -20 * s30, 0, -38.5, 0, 0]
    text = header + "\n" + "\n".join(",".join(map(str, r)) for r in (row0, row1))
    samples = v.parse(text)
    assert samples.kind == "markers"
    assert samples.theta_total_deg == pytest.approx([0.0, 60.0])
    assert samples.delta_l_mm == pytest.approx([0.0, 1.5])
    given_zero = v.parse(text, flange_zero_mm=41.0)
    assert given_zero.delta_l_mm == pytest.approx([1.0, 2.5])


def test_marker_geometry_is_invariant_to_pose() -> None:
    text = MARKERS.read_text()
    a = v.parse(text)
    # rotate and shift every marker: the angles and distances must not change
    lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
    header, body = lines[0].split(","), [ln.split(",") for ln in lines[1:]]
    rot = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    moved = []
    for row in body:
        coords = np.array([float(row[header.index(c)]) for c in v.MARKER_COLUMNS]).reshape(4, 3)
        coords = coords @ rot.T + np.array([500.0, -20.0, 3.0])
        moved.append(",".join(f"{x:.6f}" for x in coords.ravel()))
    b = v.parse(",".join(v.MARKER_COLUMNS) + "\n" + "\n".join(moved))
    assert b.theta_total_deg == pytest.approx(a.theta_total_deg, abs=1e-4)
    assert b.delta_l_mm == pytest.approx(a.delta_l_mm, abs=1e-4)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "no header and no data"),
        ("a,b\n1,2\n", "neither format"),
        ("delta_l_mm,theta_total_deg\n", "a header but no data rows"),
        ("delta_l_mm,theta_total_deg\n1.0,abc\n", "line 2: theta_total_deg = 'abc': not a number"),
        (
            "# c\ndelta_l_mm,theta_total_deg\n1.0,nan\n",
            "line 3: theta_total_deg = 'nan': not finite",
        ),
        ("delta_l_mm,theta_total_deg\n1.0\n", "line 2: 1 cells, the header has 2"),
        ("delta_l_mm,theta_total_deg,colour\n1,2,red\n", "unknown column"),
        ("delta_l_mm,delta_l_mm,theta_total_deg\n1,1,2\n", "appears twice"),
    ],
)
def test_bad_files_name_the_problem(text: str, message: str) -> None:
    with pytest.raises(v.ValidationInputError, match=message):
        v.parse(text)


def test_marker_on_the_pivot_is_rejected() -> None:
    row = ",".join(["0"] * 12)
    with pytest.raises(v.ValidationInputError, match="jaw marker sits on the pivot"):
        v.parse(",".join(v.MARKER_COLUMNS) + "\n" + row)


def test_all_samples_outside_reach_is_an_error() -> None:
    from flexbridge.common.errors import ModelRangeError

    with pytest.raises(ModelRangeError, match="no sample lies within"):
        v.evaluate(v.parse("delta_l_mm,theta_total_deg\n50,10\n"))


@pytest.mark.parametrize(("path", "kind"), [(PAIRS, "pairs"), (MARKERS, "markers")])
def test_shipped_examples_are_labelled_and_reproducible(path: Path, kind: str) -> None:
    text = path.read_text()
    assert text.startswith("# synthetic:")
    assert v.synthesize(kind) == text, (
        f"regenerate with: flexbridge kinematics synthesize {path.name} --format {kind}"
    )


def test_synthetic_data_recovers_its_noise_level() -> None:
    report = v.evaluate(v.parse(v.synthesize("pairs", points=2000)))
    by = {m.source: m for m in report.per_source}
    assert by["optitrack"].rmse_deg == pytest.approx(1.5, rel=0.1)
    assert by["cad"].rmse_deg < 0.3
    markers = v.evaluate(v.parse(v.synthesize("markers", noise=0.0), flange_zero_mm=40.0))
    # only the file's 0.001 mm rounding is left; near the closed jaw the angle moves about
    # 23 deg per mm of dL, so that is worth a few hundredths of a degree
    assert markers.overall.max_abs_deg < 0.05


def test_validate_cli_json_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "fig13.png"
    assert main(["validate", str(PAIRS), "--json", "--plot", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["kind"] == "pairs" and out["samples"] == 69
    assert [m["source"] for m in out["metrics"]] == ["all", "cad", "optitrack"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_validate_cli_text_and_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["validate", str(MARKERS)]) == 0
    assert "MAE [deg]" in capsys.readouterr().out
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n1,2\n")
    assert main(["validate", str(bad)]) == 2
    assert "neither format" in capsys.readouterr().err
    assert main(["validate", str(tmp_path / "absent.csv")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_synthesize_cli(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "s.csv"
    assert (
        main(["synthesize", str(out), "--format", "markers", "--seed", "3", "--points", "10"]) == 0
    )
    assert v.parse(out.read_text()).kind == "markers"
    assert main(["synthesize", str(out), "--points", "1"]) == 2
    assert main(["synthesize", str(out), "--seed", "-1"]) == 2
    assert main(["synthesize", str(out), "--noise", "nan"]) == 2
    assert "must be >= 0" in capsys.readouterr().err
    before = out.read_text()
    assert main(["synthesize", str(out), "--seed", "4"]) == 2  # never over a file
    assert "exists already" in capsys.readouterr().err
    assert out.read_text() == before


@pytest.mark.parametrize("d0", ["0", "-3", "nan"])
def test_flange_zero_must_be_a_distance(capsys: pytest.CaptureFixture[str], d0: str) -> None:
    assert main(["validate", str(MARKERS), "--flange-zero-mm", d0]) == 2
    assert "--flange-zero-mm" in capsys.readouterr().err
