"""Extrinsics from ``/tf_static``: a realsense-ros recording carries ``T_cam_imu`` only there."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosfixtures import T0, build, log_path, sensor_log, transform_stamped

from vico.datasets.geometry import invert_pose, pose_from_pq
from vico.datasets.logs import open_log
from vico.localizers import LocalizerContext
from vico.replay.cli import main

#: camera_link -> the image frame ("cam") and -> the IMU frame ("imu"), as realsense-ros
#: publishes its optical frames (quaternions x, y, z, w)
P_CAM, Q_CAM = (0.0, 0.015, 0.0), (-0.5, 0.5, -0.5, 0.5)
P_IMU, Q_IMU = (-0.01174, -0.00552, 0.0051), (-0.5, 0.5, -0.5, 0.5)


def with_tf_static(container: str, tmp_path: Path) -> Path:
    b, _, _ = sensor_log(container)
    s = b.store
    msg = build(
        s,
        "tf2_msgs/msg/TFMessage",
        transforms=[
            transform_stamped(s, T0, "camera_link", "cam", P_CAM, Q_CAM),
            transform_stamped(s, T0, "camera_link", "imu", P_IMU, Q_IMU),
        ],
    )
    b.add("/tf_static", "tf2_msgs/msg/TFMessage", T0, msg)
    return b.write(log_path(tmp_path, container))


@pytest.mark.parametrize("container", ["mcap-ros2", "bag1", "ros2-sqlite3"])
def test_T_cam_imu_comes_from_tf_static(
    container: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = with_tf_static(container, tmp_path)
    # hand-composed: p_cam = inv(T_link_cam) T_link_imu p_imu
    expected = invert_pose(pose_from_pq(np.array(P_CAM), np.array(Q_CAM))) @ pose_from_pq(
        np.array(P_IMU), np.array(Q_IMU)
    )
    with open_log(path) as log:
        np.testing.assert_allclose(log.T_cam_imu(), expected, atol=1e-12)
        assert log.T_cam_imu_source() == "/tf_static (cam <- imu)"
        context = LocalizerContext.from_log(log)
    assert context.T_cam_imu is not None
    np.testing.assert_allclose(context.T_cam_imu, expected, atol=1e-12)
    assert main(["inspect", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["T_cam_imu_source"] == "/tf_static (cam <- imu)"


def test_no_tf_static_no_extrinsics(tmp_path: Path) -> None:
    b, _, _ = sensor_log("mcap-ros2")
    path = b.write(log_path(tmp_path, "mcap-ros2"))
    with open_log(path) as log:
        assert log.T_cam_imu() is None and log.T_cam_imu_source() is None
