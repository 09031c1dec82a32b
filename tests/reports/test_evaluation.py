"""evaluate(): statuses, alignment before APE and RPE, NEES in the aligned frame, metrics.json keys and bytes."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vico.datasets.config import build_config
from vico.datasets.errors import ConfigError, EvaluationError, ReportError
from vico.datasets.types import PoseEstimate, Status, Trajectory
from vico.reports import (
    APE_RELATIONS,
    AlignMethod,
    EvalOptions,
    Statistic,
    evaluate,
    flatten_metrics,
    metrics_to_json,
    nest_metrics,
    read_metrics_json,
    write_metrics_json,
)

STATS = [s.value for s in Statistic]


def _stream(truth: Trajectory, statuses: str, cov: float | None = None) -> list[PoseEstimate]:
    names = {"T": Status.TRACKING, "P": Status.PREDICTED, "L": Status.LOST}
    poses = truth.poses()
    out = []
    for k, c in enumerate(statuses):
        if c == "L":
            out.append(PoseEstimate.lost(int(truth.stamps_ns[k])))
        else:
            C = None if cov is None else cov * np.eye(6)
            out.append(PoseEstimate(int(truth.stamps_ns[k]), poses[k], C, names[c]))
    return out


def test_estimate_equal_to_the_reference_scores_zero(tools: SimpleNamespace) -> None:
    truth = tools.random_trajectory(np.random.default_rng(0), 40)
    result = evaluate(truth, truth)
    m = flatten_metrics(result.to_metrics())
    for relation in APE_RELATIONS:
        assert m[f"ape.{relation.value}.max"] == pytest.approx(0.0, abs=1e-7)
    assert m["rpe.trans_part.rmse"] == pytest.approx(0.0, abs=1e-12)
    assert m["n_matched"] == 40
    assert m["availability.tracking"] == pytest.approx(1.0)
    assert m["jumps.max_m"] == pytest.approx(0.0, abs=1e-12)
    assert m["outliers"] == 0
    assert "nees.pose.anees" not in m  # no covariance, no NEES


def test_metrics_keys_are_the_documented_ones(tools: SimpleNamespace) -> None:
    rng = np.random.default_rng(1)
    truth = tools.random_trajectory(rng, 60)
    noisy = tools.perturbed(rng, truth, drop=0.0, stamp_jitter_s=0.0)
    stream = _stream(noisy, "T" * 30 + "P" * 10 + "L" * 5 + "T" * 15, cov=1e-4)
    keys = set(flatten_metrics(evaluate(truth, stream, EvalOptions(align="se3")).to_metrics()))
    expected = {f"ape.{r.value}.{s}" for r in APE_RELATIONS for s in STATS}
    expected |= {f"rpe.{r.value}.{s}" for r in APE_RELATIONS for s in STATS}
    expected |= {"rpe.delta", "rpe.delta_unit", "rpe.all_pairs", "rpe.n_pairs"}
    expected |= {
        f"alignment.{k}" for k in ("method", "rotation", "translation", "scale", "n_poses")
    }
    expected |= {f"association.{k}" for k in ("rule", "t_max_diff_s", "t_offset_s")}
    expected |= {
        f"availability.{k}" for k in ("tracking", "predicted", "lost", "gaps", "max_gap_s")
    }
    expected |= {"jumps.max_m", "jumps.max_deg", "outliers", "n_matched", "nees.n_epochs"}
    expected |= {"reference.duplicate_stamps"}
    expected |= {
        f"nees.{b}.{k}"
        for b in ("position", "orientation", "pose")
        for k in ("anees", "lower", "upper", "inside")
    }
    assert keys == expected


def test_statuses_lost_excluded_from_errors_but_counted_in_availability(
    tools: SimpleNamespace,
) -> None:
    truth = tools.random_trajectory(np.random.default_rng(2), 20, step_s=(0.1, 0.1))
    stream = _stream(truth, "TTTTTPPPPPLLLLLTTTTT")
    result = evaluate(truth, stream)
    assert result.n_matched == 15
    assert result.epochs["status"].tolist().count("PREDICTED") == 5
    a = result.availability
    assert a is not None
    # 19 intervals of 0.1 s: the 5 LOST ones cover 0.5 s
    assert a.tracking == pytest.approx(9 / 19)
    assert a.predicted == pytest.approx(5 / 19)
    assert a.lost == pytest.approx(5 / 19)
    assert a.n_gaps == 1 and a.max_gap_s == pytest.approx(0.5)


def test_alignment_applies_before_ape_and_rpe(tools: SimpleNamespace) -> None:
    truth = tools.random_trajectory(np.random.default_rng(3), 50)
    R = Rotation.from_euler("zyx", [0.5, 0.1, -0.2]).as_matrix()
    small = Trajectory(
        truth.stamps_ns,
        0.5 * truth.positions @ R.T + [1.0, 2.0, 3.0],
        (Rotation.from_matrix(R) * Rotation.from_quat(truth.quats_xyzw)).as_quat(),
    )
    raw = evaluate(truth, small)
    sim3 = evaluate(truth, small, EvalOptions(align=AlignMethod.SIM3))
    se3 = evaluate(truth, small, EvalOptions(align=AlignMethod.SE3))
    assert raw.rpe["trans_part"][Statistic.RMSE] > 1e-3  # type: ignore[index]
    assert se3.rpe["trans_part"][Statistic.RMSE] > 1e-3  # type: ignore[index]
    assert sim3.rpe["trans_part"][Statistic.RMSE] < 1e-12  # type: ignore[index]
    assert sim3.ape["trans_part"][Statistic.MAX] < 1e-12  # type: ignore[index]
    assert sim3.alignment.scale == pytest.approx(2.0)


def test_nees_is_invariant_to_the_alignment(tools: SimpleNamespace) -> None:
    rng = np.random.default_rng(4)
    truth = tools.random_trajectory(rng, 200)
    # position noise far below the path extent, so that the fitted se3 is the true transform
    sig = np.array([2e-5, 1e-5, 3e-5, 0.01, 0.02, 0.01])
    e = rng.normal(size=(200, 6)) * sig
    rot = Rotation.from_quat(truth.quats_xyzw) * Rotation.from_rotvec(-e[:, 3:])
    est = Trajectory(truth.stamps_ns, truth.positions - e[:, :3], rot.as_quat())
    cov = np.diag(sig**2)
    # the same estimate expressed in another world frame, covariance rotated with it
    R = Rotation.from_euler("xyz", [0.3, 1.0, -2.0]).as_matrix()
    moved_T = est.poses()
    moved_T[:, :3, :3] = R @ moved_T[:, :3, :3]
    moved_T[:, :3, 3] = est.positions @ R.T + 5.0
    C = np.zeros((6, 6))
    C[:3, :3] = R @ cov[:3, :3] @ R.T
    C[3:, 3:] = cov[3:, 3:]
    stream = [PoseEstimate(int(s), T, C) for s, T in zip(est.stamps_ns, moved_T, strict=True)]
    plain = [PoseEstimate(int(s), T, cov) for s, T in zip(est.stamps_ns, est.poses(), strict=True)]
    direct = evaluate(truth, plain).nees
    aligned = evaluate(truth, stream, EvalOptions(align=AlignMethod.SE3)).nees
    assert direct is not None and aligned is not None
    for a, b in zip(direct.blocks(), aligned.blocks(), strict=True):
        assert b.anees == pytest.approx(a.anees, rel=2e-2)
        assert b.inside == pytest.approx(a.inside, abs=0.02)
    assert direct.orientation.anees == pytest.approx(aligned.orientation.anees, rel=1e-4)
    # without carrying the covariance into the aligned frame the position NEES would change
    wrong = [PoseEstimate(int(s), T, cov) for s, T in zip(est.stamps_ns, moved_T, strict=True)]
    unrotated = evaluate(truth, wrong, EvalOptions(align=AlignMethod.SE3)).nees
    assert unrotated is not None
    assert abs(unrotated.position.anees / direct.position.anees - 1.0) > 0.1


def test_metrics_json_is_nested_sorted_and_deterministic(
    tools: SimpleNamespace, tmp_path: Path
) -> None:
    rng = np.random.default_rng(5)
    truth = tools.random_trajectory(rng, 30)
    est = tools.perturbed(rng, truth)
    result = evaluate(truth, est, EvalOptions(align="posyaw"))
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    write_metrics_json(a, result)
    write_metrics_json(
        b, flatten_metrics(evaluate(truth, est, EvalOptions(align="posyaw")).to_metrics())
    )
    assert a.read_bytes() == b.read_bytes()
    data = json.loads(a.read_text())
    assert list(data) == sorted(data)
    assert data["ape"]["trans_part"]["rmse"] == result.to_metrics()["ape"]["trans_part"]["rmse"]
    assert data["alignment"]["method"] == "posyaw"
    assert read_metrics_json(a) == data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json"]


def test_nesting_and_flattening_are_inverse() -> None:
    flat = {
        "log": "x",
        "ape.trans_part.rmse": 0.5,
        "timing.fps": 30.0,
        "alignment.rotation": [[1.0]],
    }
    nested = nest_metrics(flat)
    assert nested == {
        "log": "x",
        "ape": {"trans_part": {"rmse": 0.5}},
        "timing": {"fps": 30.0},
        "alignment": {"rotation": [[1.0]]},
    }
    assert flatten_metrics(nested) == flat
    assert json.loads(metrics_to_json({"a.b": float("nan")})) == {"a": {"b": None}}
    with pytest.raises(ReportError, match="'jumps.max_m' is below 'jumps'"):
        nest_metrics({"jumps": 1, "jumps.max_m": 2})


def test_options_come_from_build_config_with_one_line_errors() -> None:
    opts = build_config(EvalOptions, {"align": "sim3", "relations": ["trans_part"], "delta": 2})
    assert opts.align is AlignMethod.SIM3 and opts.delta == 2.0
    with pytest.raises(ConfigError, match="unknown field 'aling'"):
        build_config(EvalOptions, {"aling": "se3"})
    with pytest.raises(ConfigError, match="'foo' is not one of"):
        build_config(EvalOptions, {"relations": ["foo"]})
    with pytest.raises(EvaluationError, match="unknown delta unit 'weeks'"):
        EvalOptions(delta_unit="weeks")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="whole number of frames"):
        EvalOptions(delta=1.5)


def test_epochs_and_pairs_tables(tools: SimpleNamespace) -> None:
    rng = np.random.default_rng(6)
    truth = tools.random_trajectory(rng, 30)
    est = tools.perturbed(rng, truth, position_noise=0.2)
    result = evaluate(truth, est, EvalOptions(delta=2, outlier_m=0.3))
    ep = result.epochs
    assert len(ep) == result.n_matched
    assert int(ep["outlier"].sum()) == result.outliers == int((ep["ape_trans_part"] > 0.3).sum())
    assert np.isnan(ep["step_m"].iloc[0]) and np.isfinite(ep["step_m"].iloc[1:]).all()
    pairs = result.rpe_pairs
    assert len(pairs) == result.rpe_n_pairs
    assert (pairs["j"] - pairs["i"] == 2).all()
    assert pairs["rpe_trans_part"].pow(2).sum() == pytest.approx(
        result.rpe["trans_part"][Statistic.SSE]  # type: ignore[index]
    )
