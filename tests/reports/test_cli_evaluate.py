"""``vico evaluate``: TUM, KITTI and estimates.parquet inputs, table and JSON output, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from vico.datasets.types import PoseEstimate, Status, Trajectory
from vico.replay.cli import main
from vico.reports import EvalOptions, evaluate, flatten_metrics, write_estimates_parquet


@pytest.fixture
def pair(tools: SimpleNamespace, tmp_path: Path) -> SimpleNamespace:
    rng = np.random.default_rng(42)
    reference = tools.random_trajectory(rng, 80)
    estimate = tools.perturbed(rng, reference, rotation=tools.random_rotation(rng))
    ref_path, est_path = tmp_path / "ref.tum", tmp_path / "est.tum"
    reference.write_tum(ref_path)
    estimate.write_tum(est_path)
    return SimpleNamespace(
        reference=Trajectory.read_tum(ref_path),
        estimate=Trajectory.read_tum(est_path),
        ref=str(ref_path),
        est=str(est_path),
        dir=tmp_path,
    )


def _json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["evaluate", *args, "--json"]) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out)


def test_json_output_equals_the_library(
    pair: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    data = _json(capsys, pair.ref, pair.est, "--align", "se3", "--delta", "2")
    expected = evaluate(
        pair.reference, pair.estimate, EvalOptions(align="se3", delta=2)
    ).to_metrics()
    assert data == json.loads(json.dumps(expected))
    assert data["rpe"]["delta"] == 2.0 and data["rpe"]["delta_unit"] == "f"
    assert data["alignment"]["method"] == "se3"


def test_table_output(pair: SimpleNamespace, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", pair.ref, pair.est, "--align", "sim3"]) == 0
    out = capsys.readouterr().out
    rmse = evaluate(pair.reference, pair.estimate, EvalOptions(align="sim3")).ape
    value = rmse["trans_part"]["rmse"]  # type: ignore[index]
    assert "APE" in out and "RPE, delta 1 f" in out and "sim3 on" in out
    assert f"{value:.4g}" in out
    assert "availability" in out and "outliers" in out


def test_out_writes_metrics_json_and_options_reach_the_library(
    pair: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    out = pair.dir / "metrics.json"
    data = _json(
        capsys,
        pair.ref,
        pair.est,
        "--align", "posyaw",
        "--n-align", "20",
        "--association", "greedy",
        "--t-max-diff", "0.005",
        "--delta", "0.5",
        "--delta-unit", "m",
        "--all-pairs",
        "--relation", "trans_part,angle_deg",
        "--relation", "point_distance_error_ratio",
        "--out", str(out),
    )  # fmt: skip
    assert json.loads(out.read_text()) == data
    flat = flatten_metrics(data)
    assert flat["association.rule"] == "greedy" and flat["association.t_max_diff_s"] == 0.005
    assert flat["alignment.n_poses"] == 20 and flat["rpe.all_pairs"] is True
    assert set(data["ape"]) == {"trans_part", "angle_deg"}
    assert set(data["rpe"]) >= {"trans_part", "angle_deg", "point_distance_error_ratio"}


def test_kitti_estimate_takes_the_reference_stamps(
    pair: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    kitti = pair.dir / "est.txt"
    truth = pair.reference
    noisy = Trajectory(truth.stamps_ns + 123, truth.positions + 0.01, truth.quats_xyzw)
    noisy.write_kitti(kitti)
    data = _json(capsys, pair.ref, str(kitti))
    assert data["n_matched"] == len(truth)
    assert data["ape"]["trans_part"]["max"] == pytest.approx(np.sqrt(3) * 0.01, rel=1e-6)
    short = pair.dir / "short.txt"
    truth[:10].write_kitti(short)
    assert main(["evaluate", pair.ref, str(short)]) == 2
    err = capsys.readouterr().err
    assert "matched by index" in err and "10 poses" in err and "80" in err


def test_estimates_parquet_with_statuses_and_covariance(
    pair: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = pair.reference
    poses = truth.poses()
    stream = [
        PoseEstimate(int(s), T, 1e-4 * np.eye(6), Status.TRACKING)
        if k % 4
        else PoseEstimate.lost(int(s))
        for k, (s, T) in enumerate(zip(truth.stamps_ns, poses, strict=True))
    ]
    path = pair.dir / "estimates.parquet"
    write_estimates_parquet(path, stream)
    data = _json(capsys, pair.ref, str(path))
    assert data["n_matched"] == 60
    assert data["availability"]["lost"] > 0.2
    assert data["nees"]["pose"]["anees"] == pytest.approx(0.0, abs=1e-9)


def _one_line_error(capsys: pytest.CaptureFixture[str], args: list[str]) -> str:
    assert main(["evaluate", *args]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("vico: error: ")
    assert "Traceback" not in captured.err
    return lines[0]


def test_no_matching_stamps(pair: SimpleNamespace, capsys: pytest.CaptureFixture[str]) -> None:
    line = _one_line_error(capsys, [pair.ref, pair.est, "--t-offset", "100"])
    assert "found no matching stamps" in line and "t_max_diff 0.01 s" in line
    assert "t_offset 100 s" in line and "1000..1" in line


def test_too_few_poses_to_align(pair: SimpleNamespace, capsys: pytest.CaptureFixture[str]) -> None:
    line = _one_line_error(capsys, [pair.ref, pair.est, "--align", "se3", "--n-align", "2"])
    assert "too few poses to align with se3" in line


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("1.0 0 0 nan 0 0 0 1\n", "NaN or infinite pose"),
        ("1.0 0 0 0 0 0 0 1.5\n", "non-unit quaternion"),
        ("1.0 0 0 0 0 0 1\n", "neither a TUM"),
    ],
)
def test_bad_pose_files(
    pair: SimpleNamespace, capsys: pytest.CaptureFixture[str], text: str, pattern: str
) -> None:
    bad = pair.dir / "bad.tum"
    bad.write_text(text)
    line = _one_line_error(capsys, [pair.ref, str(bad)])
    assert str(bad) in line and pattern in line


@pytest.mark.parametrize(
    ("option", "pattern"),
    [
        (["--relation", "position"], "'position' is not one of 'trans_part'"),
        (["--delta-unit", "km"], "'km' is not one of 'f', 'm', 's', 'deg', 'rad'"),
        (["--align", "affine"], "'affine' is not one of 'se3'"),
        (["--association", "closest"], "'closest' is not one of 'nearest'"),
        (["--delta", "0"], "delta = 0.0 is out of range"),
    ],
)
def test_bad_options(
    pair: SimpleNamespace, capsys: pytest.CaptureFixture[str], option: list[str], pattern: str
) -> None:
    assert pattern in _one_line_error(capsys, [pair.ref, pair.est, *option])


def test_missing_file_and_topic_on_a_file(
    pair: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = str(pair.dir / "nope.tum")
    assert f"{missing}: no such file" in _one_line_error(capsys, [pair.ref, missing])
    line = _one_line_error(capsys, [pair.ref, pair.est, "--est-topic", "/pose"])
    assert "only applies to logs" in line
