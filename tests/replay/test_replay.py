"""``vico replay``: the whole results directory, metrics equal to ``vico evaluate``, readable poses.mcap."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vico.datasets.types import Trajectory
from vico.replay.cli import main
from vico.replay.outputs import OUTPUT_TOPICS, ros_pose_covariance
from vico.reports import resultsdir as rd

EVERY_FILE = {
    rd.ESTIMATE_TUM,
    rd.ESTIMATES,
    rd.REFERENCE_TUM,
    rd.ERRORS,
    rd.METRICS,
    rd.CONTROL,
    rd.CONTROL_GT,
    rd.CONFIG,
    rd.LOG_SUMMARY,
    rd.POSES_MCAP,
    rd.REPORT,
}


@pytest.fixture(scope="module")
def replayed(small_logs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("results")
    code = main(
        [
            "replay",
            str(small_logs["handheld"]),
            "--localizer",
            "marker-ekf",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    return out / "handheld" / "marker-ekf"


def test_replay_writes_every_file_and_prints_the_report(replayed: Path) -> None:
    assert {p.name for p in replayed.iterdir()} == EVERY_FILE
    metrics = json.loads((replayed / rd.METRICS).read_text())
    assert metrics["log"] == "handheld"
    assert metrics["localizer"] == "marker-ekf"
    assert metrics["n_matched"] > 40
    assert metrics["control"]["law"] == "ta"
    assert set(metrics["control_gt"]) >= {"e_P_max", "e_rp_max"}
    config = json.loads((replayed / rd.CONFIG).read_text())
    assert config["localizer"] == "marker-ekf"
    assert config["controller"] == "ta"
    assert config["evaluation"]["align"] == "none"  # markers report in the world frame


def test_metrics_equal_vico_evaluate_of_estimate_tum(
    replayed: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    code = main(
        [
            "evaluate",
            str(replayed / rd.REFERENCE_TUM),
            str(replayed / rd.ESTIMATE_TUM),
            "--align",
            "none",
            "--json",
        ]
    )
    assert code == 0
    theirs = json.loads(capsys.readouterr().out)
    ours = json.loads((replayed / rd.METRICS).read_text())
    flat_theirs = {
        k: v for k, v in _flatten(theirs).items() if k.startswith(("ape.", "rpe.", "alignment."))
    }
    flat_ours = _flatten(ours)
    assert flat_theirs
    for key, value in flat_theirs.items():
        if isinstance(value, float):
            # estimate.tum holds 12 decimals, so the two agree to about 1e-12
            assert flat_ours[key] == pytest.approx(value, rel=1e-9, abs=1e-8), key
        else:
            assert flat_ours[key] == value, key


def _flatten(data: dict, prefix: str = "") -> dict:  # type: ignore[type-arg]
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_poses_mcap_reads_back_through_rosbags_and_evo(replayed: Path) -> None:
    from evo.tools import file_interface
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    estimate = Trajectory.read_tum(replayed / rd.ESTIMATE_TUM)
    with Reader(replayed / rd.POSES_MCAP) as reader:
        assert {
            OUTPUT_TOPICS["estimate"],
            OUTPUT_TOPICS["joints"],
            OUTPUT_TOPICS["x_d"],
            "/tf",
        } <= set(reader.topics)
        theirs = file_interface.read_bag_trajectory(reader, OUTPUT_TOPICS["estimate"])
    np.testing.assert_allclose(theirs.positions_xyz, estimate.positions, atol=1e-9)
    np.testing.assert_allclose(
        np.abs(
            np.sum(theirs.orientations_quat_wxyz[:, [1, 2, 3, 0]] * estimate.quats_xyzw, axis=1)
        ),
        1.0,
        atol=1e-9,
    )
    np.testing.assert_allclose(theirs.timestamps, estimate.timestamps_s, atol=1e-6)
    with AnyReader(
        [replayed / rd.POSES_MCAP], default_typestore=get_typestore(Stores.ROS2_HUMBLE)
    ) as reader:
        conns = [c for c in reader.connections if c.topic == OUTPUT_TOPICS["joints"]]
        _, _, raw = next(reader.messages(connections=conns))
        joints = reader.deserialize(raw, conns[0].msgtype)
        assert len(joints.position) == 7 and joints.name[0] == "lwr_joint_1"
        tf = [c for c in reader.connections if c.topic == "/tf"]
        frames = {
            reader.deserialize(r, c.msgtype).transforms[0].child_frame_id
            for c, _, r in reader.messages(connections=tf)
        }
        assert frames == {"camera_est", "camera_gt"}


def test_ros_covariance_rotates_the_rotation_block() -> None:
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 deg about z
    C = np.diag([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    out = ros_pose_covariance(T, C)
    np.testing.assert_allclose(np.diag(out), [1.0, 2.0, 3.0, 0.2, 0.1, 0.3])  # body x is world y


def test_existing_results_need_force_and_bad_output_is_one_line(
    replayed: Path, small_logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = replayed.parent.parent
    before = (replayed / rd.METRICS).read_bytes()
    code = main(
        [
            "replay",
            str(small_logs["handheld"]),
            "--localizer",
            "marker-ekf",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "results already exist (--force replaces them)" in err[0]
    assert (replayed / rd.METRICS).read_bytes() == before
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = main(
        [
            "replay",
            str(small_logs["handheld"]),
            "--localizer",
            "marker",
            "--out",
            str(blocker / "sub"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "cannot write" in err[0]
    code = main(
        [
            "replay",
            str(small_logs["handheld"]),
            "--localizer",
            "marker",
            "--set",
            "bogus=1",
            "--out",
            str(tmp_path / "r"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "unknown field 'bogus'" in err[0]
    assert not (tmp_path / "r").exists()


def test_replay_is_deterministic(small_logs: dict[str, Path], tmp_path: Path) -> None:
    from vico.replay.run import ReplayOptions, replay

    options = ReplayOptions(
        localizer="marker-ekf-imu", controller="pg", write_report=False, write_mcap=False
    )
    a = replay(small_logs["marker-dropout"], tmp_path / "a", options)
    b = replay(small_logs["marker-dropout"], tmp_path / "b", options)
    for name in (rd.ESTIMATE_TUM, rd.REFERENCE_TUM):
        assert (a.out_dir / name).read_bytes() == (b.out_dir / name).read_bytes()
    strip = lambda m: {k: v for k, v in m.items() if k != "timing"}  # noqa: E731
    assert strip(a.metrics) == strip(b.metrics)
