"""realsense-ros' default IMU: accelerometer and gyroscope on two topics, read as one stream."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosfixtures import DT, T0, imu_msg, log_path, sensor_log

from vico.datasets.logs import StreamKind, open_log
from vico.datasets.types import ImuSample
from vico.replay.cli import main

ACCEL, GYRO = "/camera/accel/sample", "/camera/gyro/sample"


def accel_at(t_ns: int) -> np.ndarray:
    """A linear ramp: what interpolation must give back exactly."""
    t = (t_ns - T0) * 1e-9
    return np.array([0.1 + 2.0 * t, -9.81 + 0.5 * t, 0.3 - t])


def split_imu_log(container: str, tmp_path: Path) -> tuple[Path, list[int]]:
    b, _, _ = sensor_log(container)
    s = b.store
    # drop the united /camera/imu topic the fixture writes: realsense-ros does not publish it
    b.messages = [m for m in b.messages if m[0] != "/camera/imu"]
    end = T0 + 4 * DT
    accel_stamps = list(range(T0, end + 20_000_000, 15_873_016))  # 63 Hz
    gyro_stamps = list(range(T0 + 1_000_000, end, 5_000_000))  # 200 Hz
    for t in accel_stamps:
        b.add(ACCEL, "sensor_msgs/msg/Imu", t, imu_msg(s, t, (0, 0, 0), accel_at(t), "accel_frame"))
    for t in gyro_stamps:
        w = (0.01 * (t - T0) * 1e-9, 0.2, -0.1)
        b.add(GYRO, "sensor_msgs/msg/Imu", t, imu_msg(s, t, w, (0, 0, 0), "gyro_frame"))
    return b.write(log_path(tmp_path, container)), gyro_stamps


@pytest.mark.parametrize("container", ["mcap-ros2", "bag1", "ros2-sqlite3"])
def test_accel_and_gyro_topics_become_one_stream(
    container: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, gyro_stamps = split_imu_log(container, tmp_path)
    with open_log(path) as log:
        assert log.streams()[StreamKind.IMU] == GYRO
        used = {t.name: t.kind for t in log.topics()}
        assert used[ACCEL] is StreamKind.IMU and used[GYRO] is StreamKind.IMU
        samples = [e for e in log.events(rgb=False, depth=False) if isinstance(e, ImuSample)]
    # every gyro stamp inside the accelerometer's span, in order, the accel interpolated to it
    assert [s.stamp_ns for s in samples] == gyro_stamps
    for sample in samples:
        np.testing.assert_allclose(sample.accel_m_s2, accel_at(sample.stamp_ns), atol=1e-9)
        assert sample.gyro_rad_s[1] == 0.2 and sample.frame_id == "gyro_frame"
    assert main(["inspect", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["detected"]["imu"] == GYRO
    kinds = {t["name"]: t["kind"] for t in summary["topics"]}
    assert kinds[ACCEL] == kinds[GYRO] == "imu"


def test_a_named_imu_topic_is_read_alone(tmp_path: Path) -> None:
    from vico.datasets.logs import LogOptions

    path, _ = split_imu_log("mcap-ros2", tmp_path)
    with open_log(path, LogOptions(imu_topic=ACCEL)) as log:
        samples = [e for e in log.events(rgb=False, depth=False) if isinstance(e, ImuSample)]
    assert len(samples) > 0 and all(s.frame_id == "accel_frame" for s in samples)
