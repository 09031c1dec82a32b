"""Ground truth as motion capture records it: a marker body, not the optical frame, and its own clock.

``--gt-T-body-cam FILE.yaml`` moves the recorded poses onto the camera (``T_world_cam =
T_world_body T_body_cam``) and ``--t-offset S`` puts the two clocks together (the estimate
stamps plus S are the ground truth's clock, as evo's ``--t_offset``), on replay, benchmark and
evaluate.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from vico.datasets.geometry import invert_pose, pose_from_pq
from vico.datasets.logs import LogOptions, open_log
from vico.datasets.types import Trajectory
from vico.replay.cli import main

#: a tracker body 12 cm above and 3 cm behind the lens, turned 20 degrees about the optical axis
T_BODY_CAM = pose_from_pq(
    np.array([0.0, -0.12, -0.03]),
    np.array([0.0, 0.0, np.sin(np.radians(10)), np.cos(np.radians(10))]),
)


def write_T(path: Path, T: np.ndarray) -> Path:
    path.write_text(yaml.safe_dump({"T_body_cam": T.tolist()}))
    return path


def test_the_log_reports_the_camera_on_the_camera_clock(small_logs: dict[str, Path]) -> None:
    log_path = small_logs["handheld"]
    with open_log(log_path) as log:
        raw = log.ground_truth()
    assert raw is not None
    options = LogOptions(gt_T_body_cam=tuple(map(tuple, T_BODY_CAM)), gt_time_offset_s=0.05)
    with open_log(log_path, options) as log:
        moved = log.ground_truth()
        near = log.pass_ground_truth()
    assert moved is not None and near is not None
    np.testing.assert_array_equal(moved.stamps_ns, raw.stamps_ns - 50_000_000)
    np.testing.assert_allclose(moved.poses(), raw.poses() @ T_BODY_CAM, atol=1e-12)
    with pytest.raises(Exception, match="T_body_cam is not a rigid transform"):
        LogOptions(gt_T_body_cam=tuple(map(tuple, 2.0 * np.eye(4))))


def test_evaluate_moves_a_body_reference_onto_the_camera(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    stamps = (1_000_000_000 + np.arange(60) * 33_333_333).astype(np.int64)
    cams = []
    for i in range(60):
        q = rng.normal(size=4)
        cams.append(
            pose_from_pq(np.array([0.01 * i, 0.3 * np.sin(i / 9), 1.0]), q / np.linalg.norm(q))
        )
    cam = Trajectory.from_poses(stamps, np.array(cams))
    body = Trajectory.from_poses(stamps, cam.poses() @ invert_pose(T_BODY_CAM))
    body.write_tum(tmp_path / "mocap.tum")
    cam.write_tum(tmp_path / "est.tum")
    T = write_T(tmp_path / "T.yaml", T_BODY_CAM)

    def ate(*extra: str) -> float:
        out = tmp_path / f"m{len(extra)}.json"
        args = [
            "evaluate",
            str(tmp_path / "mocap.tum"),
            str(tmp_path / "est.tum"),
            "--out",
            str(out),
        ]
        assert main([*args, *extra]) == 0
        return float(json.loads(out.read_text())["ape"]["trans_part"]["rmse"])

    assert ate() > 0.05  # the body is 12 cm from the lens and the camera turns
    assert ate("--gt-T-body-cam", str(T)) < 1e-9


@pytest.mark.parametrize("command", ["replay", "benchmark", "evaluate"])
def test_a_bad_body_to_camera_file_is_one_line(
    command: str, small_logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"T_body_cam": (2.0 * np.eye(4)).tolist()}))
    log = str(small_logs["handheld"])
    out = tmp_path / "out"
    args = {
        "replay": ["replay", log, "--localizer", "marker", "--out", str(out), "--quiet"],
        "benchmark": ["benchmark", log, "--localizers", "marker", "--out", str(out), "--quiet"],
        "evaluate": ["evaluate", log, log, "--out", str(out / "m.json")],
    }[command]
    code = main([*args, "--gt-T-body-cam", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "bad.yaml" in err[0] and "not a rigid transform" in err[0]
    assert not out.exists() or not any(out.rglob("*.json"))
    code = main([*args, "--gt-T-body-cam", str(tmp_path / "missing.yaml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "missing.yaml: no such file" in err[0]
