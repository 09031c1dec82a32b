"""Log readers: round trips through every container and encoding, stream detection, pairing, ground truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from rosfixtures import (
    CONTAINERS,
    DT,
    T0,
    H,
    K,
    LogBuilder,
    W,
    camera_info_msg,
    image_msg,
    imu_msg,
    log_path,
    pose_message,
    rng_images,
    sensor_log,
    transform_stamped,
)

from vico.datasets import codecs
from vico.datasets.calibration import INTRINSICS_PRESETS, ROS_DEFAULT_INTRINSICS
from vico.datasets.errors import DataError, LogError
from vico.datasets.logs import LogOptions, StreamKind, open_log
from vico.datasets.mcap_writer import McapLogWriter
from vico.datasets.sim.sample import SAMPLE_TOPICS, write_sample_log
from vico.datasets.types import CameraIntrinsics, ImuSample, RGBDFrame


def frames_of(path: Path, **options: Any) -> list[RGBDFrame]:
    with open_log(path, **options) as log:
        return [e for e in log.events() if isinstance(e, RGBDFrame)]


# ----------------------------------------------------------------------------- encodings


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_colour_encodings_round_trip(tmp_path: Path, encoding: str) -> None:
    rgb, _ = rng_images()
    written = {
        "rgb8": rgb,
        "bgr8": rgb[:, :, ::-1],
        "rgba8": np.dstack([rgb, np.full((H, W), 7, np.uint8)]),
        "bgra8": np.dstack([rgb[:, :, ::-1], np.full((H, W), 7, np.uint8)]),
        "mono8": rgb[:, :, 0],
    }[encoding]
    expected = np.repeat(rgb[:, :, :1], 3, axis=2) if encoding == "mono8" else rgb
    path = tmp_path / "c.mcap"
    with McapLogWriter(path) as w:
        w.write_camera_info("/camera/color/camera_info", T0, K)
        w.write_image("/camera/color/image_raw", T0, written, encoding=encoding)
    (frame,) = frames_of(path)
    assert frame.depth_m is None
    np.testing.assert_array_equal(frame.rgb, expected)


@pytest.mark.parametrize("encoding", ["16UC1", "mono16", "32FC1"])
def test_depth_encodings_round_trip(tmp_path: Path, encoding: str) -> None:
    _, mm = rng_images()
    metres = np.where(mm == 0, np.nan, mm.astype(np.float32) / np.float32(1000.0)).astype(
        np.float32
    )
    path = tmp_path / "d.mcap"
    with McapLogWriter(path) as w:
        w.write_camera_info("/camera/depth/camera_info", T0, K)
        data = metres if encoding == "32FC1" else mm
        w.write_image("/camera/depth/image_rect_raw", T0, data, encoding=encoding)
    (frame,) = frames_of(path)
    assert frame.rgb is None
    np.testing.assert_array_equal(np.isnan(frame.depth_m), mm == 0)
    np.testing.assert_allclose(frame.depth_m, metres, rtol=1e-6)


@pytest.mark.parametrize("method", ["png", "jpeg"])
def test_compressed_colour_round_trip(tmp_path: Path, method: str) -> None:
    rgb, _ = rng_images()
    rgb = cv2.GaussianBlur(rgb, (5, 5), 0)  # JPEG-friendly content
    ok, buf = cv2.imencode(f".{'jpg' if method == 'jpeg' else 'png'}", rgb[:, :, ::-1])
    assert ok
    path = tmp_path / "cc.mcap"
    with McapLogWriter(path) as w:
        w.write_camera_info("/camera/color/camera_info", T0, K)
        w.write_compressed_image("/camera/color/image_raw/compressed", T0, method, buf.tobytes())
    (frame,) = frames_of(path)
    if method == "png":
        np.testing.assert_array_equal(frame.rgb, rgb)
    else:  # lossy: what libjpeg decodes, and close to the original
        np.testing.assert_array_equal(frame.rgb, cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])
        assert np.abs(frame.rgb.astype(int) - rgb).mean() < 10.0


@pytest.mark.parametrize(
    ("encoding", "method"), [("16UC1", "png"), ("16UC1", "rvl"), ("32FC1", "png")]
)
def test_compressed_depth_round_trip(tmp_path: Path, encoding: str, method: str) -> None:
    _, mm = rng_images()
    metres = np.where(mm == 0, np.nan, mm / 1000.0).astype(np.float32)
    fmt, data = codecs.encode_compressed_depth(metres, encoding=encoding, method=method)
    path = tmp_path / "cd.mcap"
    with McapLogWriter(path) as w:
        w.write_camera_info("/camera/depth/camera_info", T0, K)
        w.write_compressed_image("/camera/depth/image_rect_raw/compressedDepth", T0, fmt, data)
    (frame,) = frames_of(path)
    np.testing.assert_array_equal(np.isnan(frame.depth_m), mm == 0)
    # 16UC1 is exact; 32FC1 goes through the inverse-depth quantization
    tol = 1e-6 if encoding == "16UC1" else 5e-3
    np.testing.assert_allclose(frame.depth_m, metres, rtol=tol)


# ----------------------------------------------------------------------------- containers


@pytest.mark.parametrize("container", CONTAINERS)
def test_containers_round_trip_bit_exact(tmp_path: Path, container: str) -> None:
    b, rgbs, depths = sensor_log(container)
    path = b.write(log_path(tmp_path, container))
    with open_log(path) as log:
        assert log.streams()[StreamKind.RGB] == "/camera/color/image_raw"
        assert log.intrinsics() == CameraIntrinsics(
            W, H, K.fx, K.fy, K.cx, K.cy, "plumb_bob", (0.0,) * 5
        )
        events = list(log.events())
        stats = log.stats
        gt = log.ground_truth()
    frames = [e for e in events if isinstance(e, RGBDFrame)]
    imus = [e for e in events if isinstance(e, ImuSample)]
    assert stats.paired == len(frames) == 4
    assert stats.unpaired_rgb == stats.unpaired_depth == 0
    for frame, rgb, mm in zip(frames, rgbs, depths, strict=True):
        np.testing.assert_array_equal(frame.rgb, rgb)
        np.testing.assert_array_equal(np.isnan(frame.depth_m), mm == 0)
        np.testing.assert_allclose(frame.depth_m[mm > 0], mm[mm > 0] / 1000.0, rtol=1e-6)
        assert frame.frame_id == "cam"
    assert [e.stamp_ns for e in frames] == [T0 + i * DT for i in range(4)]
    stamps = [e.stamp_ns for e in events]
    assert stamps == sorted(stamps)
    assert len(imus) == 24
    np.testing.assert_allclose(imus[3].gyro_rad_s, [0.03, 0, 0])
    assert gt is not None
    np.testing.assert_allclose(gt.positions[:, 0], [0.0, 0.1, 0.2, 0.3])


def test_vico_writer_output_reads_back_through_rosbags_and_evo(tmp_path: Path) -> None:
    from evo.tools import file_interface
    from rosbags.rosbag2 import Reader

    path = write_sample_log(tmp_path / "s.mcap", frames=10, size=(32, 24))
    with open_log(path) as log:
        ours = log.ground_truth()
    assert ours is not None
    with Reader(path) as reader:
        assert set(SAMPLE_TOPICS.values()) <= set(reader.topics)
        theirs = file_interface.read_bag_trajectory(reader, SAMPLE_TOPICS["ground_truth"])
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        (conn,) = [c for c in reader.connections if c.topic == SAMPLE_TOPICS["rgb"]]
        _, _, raw = next(reader.messages(connections=[conn]))
        msg = reader.deserialize(raw, conn.msgtype)
        assert (msg.width, msg.height, msg.encoding) == (32, 24, "rgb8")
    # (evo reads tf only with a ROS installation's tf2_py, so the PoseStamped topic is compared)
    np.testing.assert_allclose(
        theirs.timestamps, ours.timestamps_s, rtol=0, atol=1e-6
    )  # float64 s at 1.7e9
    np.testing.assert_allclose(theirs.positions_xyz, ours.positions, atol=1e-12)
    np.testing.assert_allclose(
        theirs.orientations_quat_wxyz[:, [1, 2, 3, 0]], ours.quats_xyzw, atol=1e-12
    )


def test_mcap_metadata_and_compressions(tmp_path: Path) -> None:
    sizes = {}
    for compression in ("zstd", "lz4", "none"):
        path = write_sample_log(
            tmp_path / f"{compression}.mcap", frames=5, size=(64, 48), compression=compression
        )
        sizes[compression] = path.stat().st_size
        with open_log(path) as log:
            assert len(frames_of(path)) == 5
            np.testing.assert_array_equal(log.T_cam_imu(), np.eye(4))
            assert log.metadata()["vico.info"]["generator"] == "vico.datasets.sim.sample"
    assert sizes["zstd"] < sizes["none"]
    assert sizes["lz4"] < sizes["none"]


def test_writer_is_atomic(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"

    def fail_midway() -> None:
        with McapLogWriter(path) as w:
            w.write_pose("/p", T0, np.eye(4))
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        fail_midway()
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- detection

LAYOUTS: dict[str, dict[str, Any]] = {
    "realsense-ros1": {
        "topics": {
            "/camera/color/image_raw": "rgb8",
            "/camera/aligned_depth_to_color/image_raw": "16UC1",
            "/camera/depth/image_rect_raw": "16UC1",
            "/camera/infra1/image_rect_raw": "mono8",
            "/camera/color/camera_info": "info",
            "/camera/aligned_depth_to_color/camera_info": "info",
            "/camera/depth/camera_info": "info",
            "/camera/imu": "imu",
        },
        "container": "bag1",
        "expect": (
            "/camera/color/image_raw",
            "/camera/aligned_depth_to_color/image_raw",
            "/camera/color/camera_info",
            "/camera/imu",
        ),
    },
    "realsense-ros2": {
        "topics": {
            "/camera/camera/color/image_raw": "rgb8",
            "/camera/camera/aligned_depth_to_color/image_raw": "16UC1",
            "/camera/camera/color/camera_info": "info",
            "/camera/camera/aligned_depth_to_color/camera_info": "info",
            "/camera/camera/imu": "imu",
        },
        "container": "bag2-sqlite3",
        "expect": (
            "/camera/camera/color/image_raw",
            "/camera/camera/aligned_depth_to_color/image_raw",
            "/camera/camera/color/camera_info",
            "/camera/camera/imu",
        ),
    },
    "azure-kinect": {
        "topics": {
            "rgb/image_raw": "rgb8",
            "depth_to_rgb/image_raw": "16UC1",
            "depth/image_raw": "16UC1",
            "ir/image_raw": "mono16",
            "rgb_to_depth/image_raw": "rgb8",
            "rgb/camera_info": "info",
            "depth_to_rgb/camera_info": "info",
            "depth/camera_info": "info",
            "imu": "imu",
        },
        "container": "mcap-ros2",
        "expect": ("rgb/image_raw", "depth_to_rgb/image_raw", "rgb/camera_info", "imu"),
    },
    "tum-bag": {
        "topics": {
            "/camera/rgb/image_color": "rgb8",
            "/camera/depth/image": "32FC1",
            "/camera/rgb/camera_info": "info",
            "/camera/depth/camera_info": "info",
            "/imu": "imu",
            "/tf": "tf",
        },
        "container": "bag1",
        "expect": (
            "/camera/rgb/image_color",
            "/camera/depth/image",
            "/camera/rgb/camera_info",
            "/imu",
        ),
    },
}


def layout_log(tmp_path: Path, name: str) -> Path:
    spec = LAYOUTS[name]
    b = LogBuilder(spec["container"])
    s = b.store
    rgb, mm = rng_images()
    for i in range(2):
        t = T0 + i * DT
        for topic, what in spec["topics"].items():
            if what == "info":
                m = camera_info_msg(s, t, W, H, K.fx, K.fy, K.cx, K.cy)
                b.add(topic, "sensor_msgs/msg/CameraInfo", t, m)
            elif what == "imu":
                b.add(topic, "sensor_msgs/msg/Imu", t, imu_msg(s, t, (0, 0, 0), (0, 0, 9.8)))
            elif what == "tf":
                m = pose_message(s, "tf2_msgs/msg/TFMessage", t, (i, 0, 0), (0, 0, 0, 1))
                m.transforms[0].header.frame_id = "/world"
                m.transforms[0].child_frame_id = "/kinect"
                m.transforms.append(
                    transform_stamped(s, t, "/kinect", "/openni_camera", (0, 0, 0.1), (0, 0, 0, 1))
                )
                b.add(topic, "tf2_msgs/msg/TFMessage", t, m)
            else:
                data = {
                    "rgb8": rgb,
                    "mono8": rgb[:, :, 0],
                    "mono16": mm,
                    "16UC1": mm,
                    "32FC1": mm / np.float32(1000.0),
                }[what]
                b.add(topic, "sensor_msgs/msg/Image", t, image_msg(s, t, np.asarray(data), what))
    return b.write(log_path(tmp_path, spec["container"], name))


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_common_topic_layouts_are_detected(tmp_path: Path, name: str) -> None:
    path = layout_log(tmp_path, name)
    with open_log(path) as log:
        streams = log.sensor_streams()
        got = (
            streams[StreamKind.RGB],
            streams[StreamKind.DEPTH],
            streams[StreamKind.CAMERA_INFO],
            streams[StreamKind.IMU],
        )
        assert got == LAYOUTS[name]["expect"]
        frames = [e for e in log.events() if isinstance(e, RGBDFrame)]
        assert len(frames) == 2
        assert frames[0].rgb is not None
        assert frames[0].depth_m is not None
        if name == "tum-bag":
            assert log.streams()[StreamKind.GROUND_TRUTH] == "tf /world -> /kinect"
            gt = log.ground_truth()
            assert gt is not None
            np.testing.assert_allclose(gt.positions[:, 0], [0.0, 1.0])


def test_ambiguous_colour_topics_list_the_candidates(tmp_path: Path) -> None:
    b = LogBuilder("mcap-ros2")
    rgb, _ = rng_images()
    for topic in ("/left/color/image_raw", "/right/color/image_raw"):
        b.add(topic, "sensor_msgs/msg/Image", T0, image_msg(b.store, T0, rgb, "rgb8"))
    path = b.write(tmp_path / "two.mcap")
    with (
        open_log(path) as log,
        pytest.raises(
            LogError,
            match=r"ambiguous colour stream: /left/color/image_raw, /right/color/image_raw; choose one with --rgb-topic",
        ),
    ):
        log.streams()
    with open_log(path, rgb_topic="/right/color/image_raw") as log:
        assert log.sensor_streams()[StreamKind.RGB] == "/right/color/image_raw"


def test_explicit_missing_topic_is_named(tmp_path: Path) -> None:
    path = write_sample_log(tmp_path / "s.mcap", frames=2, size=(16, 12))
    with (
        open_log(path, imu_topic="/imu/data") as log,
        pytest.raises(
            LogError, match=r"no topic '/imu/data' in this log \(IMU topics: /camera/imu\)"
        ),
    ):
        log.sensor_streams()
    with (
        open_log(path, imu_topic="/ground_truth/pose") as log,
        pytest.raises(LogError, match="is geometry_msgs/msg/PoseStamped, not a IMU message"),
    ):
        log.sensor_streams()


# ----------------------------------------------------------------------------- ground truth


@pytest.mark.parametrize(
    "msgtype",
    [
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        "geometry_msgs/msg/TransformStamped",
        "nav_msgs/msg/Odometry",
        "tf2_msgs/msg/TFMessage",
    ],
)
@pytest.mark.parametrize("container", ["mcap-ros2", "bag1"])
def test_ground_truth_from_each_message_type(tmp_path: Path, msgtype: str, container: str) -> None:
    b = LogBuilder(container)
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    topic = "/tf" if msgtype.endswith("TFMessage") else "/mocap/pose"
    for i in range(5):
        t = T0 + i * 10_000_000
        b.add(topic, msgtype, t, pose_message(b.store, msgtype, t, (i, 2.0 * i, -1.0), q))
    path = b.write(log_path(tmp_path, container))
    with open_log(path) as log:
        gt = log.ground_truth()
    assert gt is not None
    np.testing.assert_array_equal(gt.stamps_ns, T0 + np.arange(5) * 10_000_000)
    np.testing.assert_allclose(gt.positions[:, 1], 2.0 * np.arange(5))
    np.testing.assert_allclose(np.abs(gt.quats_xyzw @ q), 1.0)


def test_ground_truth_from_named_tf_frames_and_external_file(tmp_path: Path) -> None:
    path = write_sample_log(tmp_path / "s.mcap", frames=6, size=(16, 12))
    with open_log(path, gt_frames=("world", "camera_gt")) as log:
        from_tf = log.ground_truth()
        assert log.streams()[StreamKind.GROUND_TRUTH] == "tf world -> camera_gt"
    with open_log(path) as log:
        from_topic = log.ground_truth()
    assert from_tf is not None
    assert from_topic is not None
    np.testing.assert_allclose(from_tf.positions, from_topic.positions)
    tum = tmp_path / "gt.tum"
    from_topic.write_tum(tum)
    with open_log(path, ground_truth_file=str(tum)) as log:
        ext = log.ground_truth()
    assert ext is not None
    np.testing.assert_array_equal(ext.stamps_ns, from_topic.stamps_ns)
    with (
        open_log(path, gt_frames=("world", "nobody")) as log,
        pytest.raises(
            LogError, match=r"no tf transform world -> nobody \(tf has: world->camera_gt\)"
        ),
    ):
        log.ground_truth()


# ----------------------------------------------------------------------------- pairing and order


def paired_log(
    tmp_path: Path, rgb_stamps: list[int], depth_stamps: list[int], imu_stamps: list[int] = ()
) -> Path:  # type: ignore[assignment]
    path = tmp_path / "p.mcap"
    rgb, mm = rng_images()
    with McapLogWriter(path) as w:
        w.write_camera_info("/camera/color/camera_info", T0, K)
        events = (
            [(t, "rgb") for t in rgb_stamps]
            + [(t, "depth") for t in depth_stamps]
            + [(t, "imu") for t in imu_stamps]
        )
        for t, what in sorted(events):
            if what == "rgb":
                w.write_image("/camera/color/image_raw", T0 + t, rgb)
            elif what == "depth":
                w.write_image(
                    "/camera/aligned_depth_to_color/image_raw", T0 + t, mm, encoding="16UC1"
                )
            else:
                w.write_imu("/camera/imu", T0 + t, (0, 0, 0), (0, 0, 9.8))
    return path


def test_pairing_by_nearest_stamp_within_tolerance(tmp_path: Path) -> None:
    ms = 1_000_000
    path = paired_log(
        tmp_path, [0, 33 * ms, 66 * ms, 100 * ms], [5 * ms, 30 * ms, 36 * ms, 90 * ms, 130 * ms]
    )
    with open_log(path) as log:
        frames = [e for e in log.events() if isinstance(e, RGBDFrame)]
        stats = log.stats
    # 0 pairs with 5; 33 with its nearest 36 (30 is dropped); 66 has nothing within 20 ms;
    # 100 pairs with 90; 130 is left over.
    assert [f.stamp_ns - T0 for f in frames] == [0, 33 * ms, 100 * ms]
    assert (stats.paired, stats.unpaired_rgb, stats.unpaired_depth) == (3, 1, 2)
    with open_log(path, pair_tolerance_s=0.04) as log:
        frames = [e for e in log.events() if isinstance(e, RGBDFrame)]
    assert len(frames) == 4


def test_events_interleave_imu_in_time_order_and_respect_range(tmp_path: Path) -> None:
    ms = 1_000_000
    path = paired_log(
        tmp_path, [0, 40 * ms, 80 * ms], [0, 40 * ms, 80 * ms], list(range(0, 100 * ms, 10 * ms))
    )
    with open_log(path) as log:
        kinds = [(e.stamp_ns - T0, type(e).__name__) for e in log.events()]
        ranged = [e.stamp_ns - T0 for e in log.events(T0 + 30 * ms, T0 + 60 * ms)]
        no_imu = [type(e).__name__ for e in log.events(imu=False)]
    assert kinds[:3] == [(0, "ImuSample"), (0, "RGBDFrame"), (10 * ms, "ImuSample")]
    assert [k for k, _ in kinds] == sorted(k for k, _ in kinds)
    assert ranged == [30 * ms, 40 * ms, 40 * ms, 50 * ms, 60 * ms]
    assert no_imu == ["RGBDFrame"] * 3


def test_colour_only_and_depth_only_logs(tmp_path: Path) -> None:
    path = paired_log(tmp_path, [0, DT], [5 * DT])
    with open_log(path) as log:
        rgb_only = list(log.events(depth=False))
        depth_only = list(log.events(rgb=False, imu=False))
    assert all(isinstance(e, RGBDFrame) and e.depth_m is None for e in rgb_only)
    assert len(rgb_only) == 2
    assert len(depth_only) == 1
    assert depth_only[0].rgb is None


# ----------------------------------------------------------------------------- TUM folders


def tum_folder(
    tmp_path: Path,
    name: str,
    *,
    rgb: bool = True,
    depth: bool = True,
    calibration: str | None = None,
) -> Path:
    folder = tmp_path / name
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    image, mm = rng_images()
    lines_rgb, lines_depth = ["# color images"], ["# depth maps"]
    for i in range(3):
        s = f"1305031102.{175304 + 33333 * i:06d}"
        cv2.imwrite(str(folder / "rgb" / f"{s}.png"), image[:, :, ::-1])
        cv2.imwrite(str(folder / "depth" / f"{s}.png"), (mm * 5).astype(np.uint16))
        lines_rgb.append(f"{s} rgb/{s}.png")
        lines_depth.append(f"{s} depth/{s}.png")
    if rgb:
        (folder / "rgb.txt").write_text("\n".join(lines_rgb) + "\n")
    if depth:
        (folder / "depth.txt").write_text("\n".join(lines_depth) + "\n")
    (folder / "groundtruth.txt").write_text(
        "# timestamp tx ty tz qx qy qz qw\n1305031102.1753 1.0 2.0 3.0 0 0 0 1\n1305031102.2753 1.1 2.0 3.0 0 0 0 1\n"
    )
    (folder / "accelerometer.txt").write_text(
        "# accel\n1305031102.180000 0.1 -9.8 0.2\n1305031102.190000 0.1 -9.7 0.2\n"
    )
    if calibration is not None:
        (folder / "calibration.txt").write_text(calibration)
    return folder


def test_tum_folder_reads_images_depth_factor_gt_and_accelerometer(tmp_path: Path) -> None:
    folder = tum_folder(tmp_path, "rgbd_dataset_freiburg1_xyz")
    image, mm = rng_images()
    with open_log(folder) as log:
        intr = log.intrinsics()
        events = list(log.events())
        gt = log.ground_truth()
    assert intr is not None
    assert intr == INTRINSICS_PRESETS["freiburg1"].scaled(W, H)  # published for 640x480
    assert intr.fx == pytest.approx(517.3 * W / 640)
    assert intr.distortion[0] == 0.2624
    assert (intr.width, intr.height) == (W, H)
    frames = [e for e in events if isinstance(e, RGBDFrame)]
    imus = [e for e in events if isinstance(e, ImuSample)]
    assert len(frames) == 3
    assert len(imus) == 2
    assert frames[0].stamp_ns == 1_305_031_102_175_304_000
    np.testing.assert_array_equal(frames[1].rgb, image)
    np.testing.assert_allclose(
        frames[1].depth_m[mm > 0], mm[mm > 0] / 1000.0, rtol=1e-6
    )  # 5000 per metre
    assert np.isnan(frames[1].depth_m[mm == 0]).all()
    np.testing.assert_allclose(imus[0].accel_m_s2, [0.1, -9.8, 0.2])
    assert np.isnan(imus[0].gyro_rad_s).all()
    assert gt is not None
    assert len(gt) == 2


def test_tum_folder_defaults_calibration_and_partial_folders(tmp_path: Path) -> None:
    with open_log(tum_folder(tmp_path, "my_scene")) as log:
        intr = log.intrinsics()
        assert intr == ROS_DEFAULT_INTRINSICS.scaled(W, H)
        assert log.intrinsics_source().startswith("ROS default 525/525/319.5/239.5")
    with open_log(
        tum_folder(tmp_path, "calibrated", calibration="500 501 16 12 0.1 0.01 0 0\n")
    ) as log:
        intr = log.intrinsics()
        assert intr is not None
        assert (intr.fx, intr.fy, intr.cx, intr.cy) == (
            500.0,
            501.0,
            16.0,
            12.0,
        )
        assert intr.distortion == (0.1, 0.01, 0.0, 0.0)
        assert log.intrinsics_source() == "calibration.txt"
    only_rgb = tum_folder(tmp_path, "only_rgb", depth=False)
    assert all(f.depth_m is None for f in frames_of(only_rgb))
    only_depth = tum_folder(tmp_path, "only_depth", rgb=False)
    depth_frames = frames_of(only_depth, depth_scale_m=0.001)
    assert all(f.rgb is None for f in depth_frames)
    _, mm = rng_images()
    np.testing.assert_allclose(depth_frames[0].depth_m[mm > 0], mm[mm > 0] * 5 / 1000.0, rtol=1e-6)


def test_tum_preset_by_the_name_as_given_then_the_resolved_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tum_folder(tmp_path, "rgbd_dataset_freiburg1_x")
    plain = tmp_path / "mylog"
    plain.symlink_to(target, target_is_directory=True)
    named = tmp_path / "scene_freiburg2"
    named.symlink_to(target, target_is_directory=True)
    freiburg1 = INTRINSICS_PRESETS["freiburg1"].scaled(W, H)
    with open_log(target) as log:
        assert log.intrinsics() == freiburg1
        assert log.intrinsics_source() == "freiburg1 preset (folder name)"
        assert log.streams()[StreamKind.CAMERA_INFO] == "freiburg1 preset (folder name)"
    with open_log(plain) as log:  # no freiburgN in "mylog": the folder it resolves to decides
        assert log.intrinsics() == freiburg1
        assert log.intrinsics_source() == (
            "freiburg1 preset (name of the resolved folder rgbd_dataset_freiburg1_x)"
        )
    with open_log(named) as log:  # the name as given wins
        assert log.intrinsics() == INTRINSICS_PRESETS["freiburg2"].scaled(W, H)
        assert log.intrinsics_source() == "freiburg2 preset (folder name)"
    monkeypatch.chdir(plain)
    with open_log(".") as log:  # "." has no name of its own
        assert log.intrinsics() == freiburg1


def test_tum_given_intrinsics_override_the_folder(tmp_path: Path) -> None:
    folder = tum_folder(tmp_path, "rgbd_dataset_freiburg1_x", calibration="500 501 16 12\n")
    options = LogOptions().with_intrinsics("freiburg3")
    with open_log(folder, options) as log:
        assert log.intrinsics() == INTRINSICS_PRESETS["freiburg3"].scaled(W, H)
        assert log.intrinsics_source() == "given (--intrinsics freiburg3)"
        frames = [e for e in log.events() if isinstance(e, RGBDFrame)]
        assert frames[0].intrinsics == INTRINSICS_PRESETS["freiburg3"].scaled(W, H)
        assert log.summary()["intrinsics_source"] == "given (--intrinsics freiburg3)"
    yaml_file = tmp_path / "cam.yaml"
    yaml_file.write_text(f"width: {W}\nheight: {H}\nfx: 40\nfy: 41\ncx: 15\ncy: 11\n")
    with open_log(folder, LogOptions().with_intrinsics(yaml_file)) as log:
        assert log.intrinsics() == CameraIntrinsics(W, H, 40, 41, 15, 11)
        assert log.intrinsics_source() == f"given ({yaml_file})"
    yaml_file.write_text("width: 640\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\n")
    with (
        open_log(folder, LogOptions().with_intrinsics(yaml_file)) as log,
        pytest.raises(
            LogError,
            match=rf"rgbd_dataset_freiburg1_x: {yaml_file}: intrinsics for 640x480 images, "
            rf"but the log's images are {W}x{H}",
        ),
    ):
        log.intrinsics()


@pytest.mark.parametrize("container", ["mcap-ros2", "bag1"])
def test_ros_log_given_intrinsics_override_camera_info(tmp_path: Path, container: str) -> None:
    b, _, _ = sensor_log(container)
    path = b.write(log_path(tmp_path, container))
    with open_log(path) as log:
        intr = log.intrinsics()
        assert intr is not None and (intr.fx, intr.cx) == (K.fx, K.cx)
        assert log.intrinsics_source() == "camera_info"
    given = tmp_path / "cam.yaml"
    given.write_text(
        f"image_width: {W}\nimage_height: {H}\ncamera_matrix: {{rows: 3, cols: 3, "
        "data: [40, 0, 16, 0, 41, 12, 0, 0, 1]}\ndistortion_model: plumb_bob\n"
        "distortion_coefficients: {rows: 1, cols: 5, data: [0.1, 0, 0, 0, 0]}\n"
    )
    expected = CameraIntrinsics(W, H, 40, 41, 16, 12, "plumb_bob", (0.1, 0, 0, 0, 0))
    with open_log(path, LogOptions().with_intrinsics(given)) as log:
        assert log.intrinsics() == expected
        assert log.intrinsics_source() == f"given ({given})"
        frames = [e for e in log.events() if isinstance(e, RGBDFrame)]
        assert frames and all(f.intrinsics == expected for f in frames)
    with open_log(path, LogOptions().with_intrinsics("freiburg2")) as log:
        assert log.intrinsics() == INTRINSICS_PRESETS["freiburg2"].scaled(W, H)
    given.write_text("width: 640\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\n")
    with (
        open_log(path, LogOptions().with_intrinsics(given)) as log,
        pytest.raises(
            LogError,
            match=r"cam\.yaml: intrinsics for 640x480 images, but the log's images are 32x24",
        ),
    ):
        list(log.events())


def test_compressed_images_give_the_size_for_given_intrinsics(tmp_path: Path) -> None:
    rgb, mm = rng_images()
    ok, buf = cv2.imencode(".png", rgb[:, :, ::-1])
    assert ok
    path = tmp_path / "cc.mcap"
    with McapLogWriter(path) as w:
        w.write_compressed_image("/camera/color/image_raw/compressed", T0, "png", buf.tobytes())
    with open_log(path, LogOptions().with_intrinsics("freiburg1")) as log:
        assert log.intrinsics() == INTRINSICS_PRESETS["freiburg1"].scaled(W, H)
    metres = np.where(mm == 0, np.nan, mm / 1000.0).astype(np.float32)
    fmt, data = codecs.encode_compressed_depth(metres, encoding="16UC1", method="png")
    path = tmp_path / "cd.mcap"
    with McapLogWriter(path) as w:
        w.write_compressed_image("/camera/depth/image_rect_raw/compressedDepth", T0, fmt, data)
    with open_log(path, LogOptions().with_intrinsics("freiburg2")) as log:
        assert log.intrinsics() == INTRINSICS_PRESETS["freiburg2"].scaled(W, H)


def test_ros_log_without_camera_info_says_so(tmp_path: Path) -> None:
    b = LogBuilder("mcap-ros2")
    rgb, _ = rng_images()
    b.add(
        "/camera/color/image_raw", "sensor_msgs/msg/Image", T0, image_msg(b.store, T0, rgb, "rgb8")
    )
    path = b.write(tmp_path / "noinfo.mcap")
    with open_log(path) as log:
        assert log.intrinsics() is None
        assert log.intrinsics_source() == "none (no camera_info stream)"
    with open_log(path, LogOptions().with_intrinsics("freiburg1")) as log:
        assert log.intrinsics() == INTRINSICS_PRESETS["freiburg1"].scaled(W, H)
        assert len([e for e in log.events() if isinstance(e, RGBDFrame)]) == 1


# ----------------------------------------------------------------------------- bad input


def test_bad_paths(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such file or folder"):
        open_log(tmp_path / "missing.mcap")
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(LogError, match=r"unknown log format '\.txt'"):
        open_log(tmp_path / "notes.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError, match="not a log folder"):
        open_log(tmp_path / "empty")


def test_truncated_and_corrupt_mcap(tmp_path: Path) -> None:
    good = write_sample_log(tmp_path / "good.mcap", frames=8, size=(32, 24))
    data = good.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError, match=r"cut\.mcap: not a valid MCAP file, truncated or corrupt"):
        open_log(cut)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    with pytest.raises(LogError, match=r"garbage\.mcap: "):
        open_log(garbage)


def test_truncated_bag(tmp_path: Path) -> None:
    b, _, _ = sensor_log("bag1")
    path = b.write(tmp_path / "x.bag")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(LogError, match=r"x\.bag: "), open_log(path) as log:
        list(log.events())


def test_unknown_encoding_names_topic(tmp_path: Path) -> None:
    b = LogBuilder("mcap-ros2")
    s = b.store
    b.add(
        "/camera/color/camera_info",
        "sensor_msgs/msg/CameraInfo",
        T0,
        camera_info_msg(s, T0, W, H, 30, 30, 15.5, 11.5),
    )
    m = image_msg(s, T0, np.zeros((H, W, 2), np.uint8), "yuv422")
    b.add("/camera/color/image_raw", "sensor_msgs/msg/Image", T0, m)
    path = b.write(tmp_path / "yuv.mcap")
    with (
        open_log(path) as log,
        pytest.raises(LogError, match=r"yuv\.mcap: /camera/color/image_raw at \d+ ns: .*yuv422"),
    ):
        list(log.events())


def test_non_monotonic_stamps(tmp_path: Path) -> None:
    b = LogBuilder("mcap-ros2")
    s = b.store
    rgb, _ = rng_images()
    b.add(
        "/camera/color/camera_info",
        "sensor_msgs/msg/CameraInfo",
        T0,
        camera_info_msg(s, T0, W, H, 30, 30, 15.5, 11.5),
    )
    b.add(
        "/camera/color/image_raw", "sensor_msgs/msg/Image", T0, image_msg(s, T0 + DT, rgb, "rgb8")
    )
    b.add(
        "/camera/color/image_raw", "sensor_msgs/msg/Image", T0 + DT, image_msg(s, T0, rgb, "rgb8")
    )
    path = b.write(tmp_path / "back.mcap")
    with (
        open_log(path) as log,
        pytest.raises(
            LogError, match=r"back\.mcap: non-monotonic stamps on /camera/color/image_raw"
        ),
    ):
        list(log.events())


def test_missing_camera_info_and_size_mismatch(tmp_path: Path) -> None:
    b = LogBuilder("mcap-ros2")
    rgb, _ = rng_images()
    b.add(
        "/camera/color/image_raw", "sensor_msgs/msg/Image", T0, image_msg(b.store, T0, rgb, "rgb8")
    )
    path = b.write(tmp_path / "noinfo.mcap")
    with open_log(path) as log, pytest.raises(LogError, match="no camera_info"):
        list(log.events())
    with (
        open_log(path, intrinsics=CameraIntrinsics(64, 48, 50, 50, 32, 24)) as log,
        pytest.raises(
            LogError,
            match=r"noinfo\.mcap: the given intrinsics: intrinsics for 64x48 images, but the log's images are 32x24",
        ),
    ):
        list(log.events())
    b = LogBuilder("mcap-ros2")
    b.add(
        "/camera/color/camera_info",
        "sensor_msgs/msg/CameraInfo",
        T0,
        camera_info_msg(b.store, T0, 64, 48, 50, 50, 32, 24),
    )
    b.add(
        "/camera/color/image_raw", "sensor_msgs/msg/Image", T0, image_msg(b.store, T0, rgb, "rgb8")
    )
    path = b.write(tmp_path / "bigger.mcap")
    with (
        open_log(path) as log,
        pytest.raises(LogError, match="colour image is 32x24 but the camera_info says 64x48"),
    ):
        list(log.events())


def test_closed_log_refuses_use(tmp_path: Path) -> None:
    path = write_sample_log(tmp_path / "s.mcap", frames=2, size=(16, 12))
    log = open_log(path)
    log.close()
    with pytest.raises(LogError, match="log is closed"):
        list(log.events())


def test_options_are_validated(tmp_path: Path) -> None:
    path = write_sample_log(tmp_path / "s.mcap", frames=2, size=(16, 12))
    with pytest.raises(LogError, match="pair tolerance must be a non-negative"):
        open_log(path, pair_tolerance_s=-1.0)
    with pytest.raises(LogError, match="unexpected keyword"):
        open_log(path, colour_topic="/x")
    assert LogOptions().pair_tolerance_s == 0.02


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_chunk_iteration_matches_the_mcap_library(tmp_path: Path, compression: str) -> None:
    """vico's own chunk walk yields what mcap's iter_messages yields, in the same order,
    also when chunks overlap in time, with equal log times, and for time ranges."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from vico.datasets.reader_mcap import McapLog

    path = tmp_path / "overlap.mcap"
    rng = np.random.default_rng(7)
    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[
        compression
    ]
    with path.open("wb") as f:
        w = Writer(f, chunk_size=300, compression=kind)
        w.start(profile="ros2", library="test")
        schema = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        channels = [w.register_channel(f"/t{i}", "cdr", schema) for i in range(3)]
        # log times jump back and forth, so chunks overlap; some times repeat exactly
        times = rng.integers(0, 2_000, 400) * 1_000_000
        for i, t in enumerate(times):
            w.add_message(
                channels[i % 3], int(t), bytes([i % 256]) * int(rng.integers(1, 90)), int(t)
            )
        w.finish()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert len(summary.chunk_indexes) > 10
    with path.open("rb") as f:
        expected = [
            (c.id, m.log_time, m.data)
            for _, c, m in make_reader(f).iter_messages(log_time_order=True)
        ]
    log = McapLog(path, LogOptions())
    ids = {c.id for c in summary.channels.values()}
    got = [(cid, t, bytes(d)) for cid, t, d in log._iter_chunks(ids, None, None)]
    assert got == expected
    lo, hi = 500_000_000, 900_000_000
    in_range = [m for m in expected if lo <= m[1] <= hi and m[0] != channels[1]]
    got = [(cid, t, bytes(d)) for cid, t, d in log._iter_chunks(ids - {channels[1]}, lo, hi)]
    assert got == in_range
    log.close()


def _chunked_log(tmp_path: Path) -> tuple[Path, set[int], list[tuple[int, int, bytes]]]:
    """A zstd MCAP of many small chunks, its channel ids and its messages in log-time order."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    path = tmp_path / "chunks.mcap"
    with path.open("wb") as f:
        w = Writer(f, chunk_size=400, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test")
        schema = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        channel = w.register_channel("/t", "cdr", schema)
        for i in range(200):
            w.add_message(channel, i * 1_000_000, bytes([i % 256]) * (20 + i % 50), i * 1_000_000)
        w.finish()
    with path.open("rb") as f:
        reader = make_reader(f)
        expected = [(c.id, m.log_time, m.data) for _, c, m in reader.iter_messages()]
    return path, {channel}, expected


@pytest.mark.parametrize("stall", ["never starts", "stops mid-chunk"])
def test_a_starved_prefetch_worker_does_not_stall_the_reader(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, stall: str
) -> None:
    """The idle-priority worker may get no CPU on a busy machine: the caller then loads the
    chunks itself (same messages, same order) instead of waiting for it."""
    import threading
    import time

    from vico.datasets import reader_mcap
    from vico.datasets.reader_mcap import McapLog

    path, ids, expected = _chunked_log(tmp_path)
    release = threading.Event()
    if stall == "never starts":
        monkeypatch.setattr(reader_mcap, "background_priority", lambda: release.wait(30))
    else:
        load = McapLog._load_chunk

        def slow_in_worker(self: McapLog, index: object) -> object:
            if threading.current_thread() is not threading.main_thread():
                release.wait(30)
            return load(self, index)  # type: ignore[arg-type]

        monkeypatch.setattr(McapLog, "_load_chunk", slow_in_worker)
    log = McapLog(path, LogOptions())
    assert len(log._summary.chunk_indexes) > 20
    t0 = time.perf_counter()
    try:
        got = [(cid, t, bytes(d)) for cid, t, d in log._iter_chunks(ids, None, None)]
        elapsed = time.perf_counter() - t0
    finally:
        release.set()
        log.close()
    assert got == expected
    assert elapsed < 5.0  # a waiting caller would have blocked for the worker's 30 s


def test_prefetch_worker_runs_at_idle_priority(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The thread that decompresses ahead puts itself below normal priority (SCHED_IDLE on
    Linux) before it loads anything; the caller's thread keeps its own. (Whether the worker
    then gets CPU depends on the machine's load: the starved case is the test above.)"""
    import os
    import threading

    from vico.datasets import reader_mcap
    from vico.datasets.reader_mcap import McapLog

    if not hasattr(os, "sched_getscheduler"):
        pytest.skip("no per-thread scheduling policy on this system")
    policies: list[int] = []
    started = threading.Event()
    real = reader_mcap.background_priority

    def record() -> None:
        real()
        policies.append(os.sched_getscheduler(0))
        started.set()

    monkeypatch.setattr(reader_mcap, "background_priority", record)
    path, ids, expected = _chunked_log(tmp_path)
    log = McapLog(path, LogOptions())
    try:
        got = [(cid, t, bytes(d)) for cid, t, d in log._iter_chunks(ids, None, None)]
        assert started.wait(30.0)
    finally:
        log.close()
    assert got == expected
    assert policies == [os.SCHED_IDLE]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_ground_truth_gathered_in_the_same_pass(tmp_path: Path) -> None:
    path = write_sample_log(tmp_path / "s.mcap", frames=90, size=(16, 12))
    with open_log(path) as log:
        whole = log.ground_truth()
        frames = [e for e in log.events(ground_truth=True) if isinstance(e, RGBDFrame)]
        passed = log.pass_ground_truth()
        t0, t1 = frames[40].stamp_ns, frames[45].stamp_ns
        list(log.events(t0, t1, ground_truth=True))
        ranged = log.pass_ground_truth()
    assert whole is not None and passed is not None and ranged is not None
    np.testing.assert_array_equal(passed.stamps_ns, whole.stamps_ns)
    np.testing.assert_array_equal(passed.positions, whole.positions)
    # a time range reads (about) that range, with the reorder margin around it
    assert ranged.stamps_ns[0] <= t0 and ranged.stamps_ns[-1] >= t1
    assert len(ranged) < len(whole)
    with open_log(path, gt_frames=("world", "camera_gt")) as log:
        list(log.events(ground_truth=True, rgb=False, depth=False))
        from_tf = log.pass_ground_truth()
    assert from_tf is not None
    np.testing.assert_allclose(from_tf.positions, whole.positions)


def test_tum_frame_subset_is_a_camera_at_a_lower_rate(tmp_path: Path) -> None:
    """Every 2nd colour frame, each with its nearest depth image (once), the lists pointing at
    the original images, the ground truth linked; the original folder is untouched."""
    from vico.datasets.reader_tum import write_frame_subset

    folder = tmp_path / "rgbd_dataset_freiburg1_sub"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    image, mm = rng_images()
    rgb_stamps = [f"10.{i * 33333:06d}" for i in range(6)]
    # depth 4 ms after colour, one depth image missing (frame 4): colour 4 takes depth 3 or 5
    depth_stamps = [f"10.{i * 33333 + 4000:06d}" for i in range(6) if i != 4]
    for s in rgb_stamps:
        cv2.imwrite(str(folder / "rgb" / f"{s}.png"), image[:, :, ::-1])
    for s in depth_stamps:
        cv2.imwrite(str(folder / "depth" / f"{s}.png"), (mm * 5).astype(np.uint16))
    (folder / "rgb.txt").write_text(
        "# colour\n" + "".join(f"{s} rgb/{s}.png\n" for s in rgb_stamps)
    )
    (folder / "depth.txt").write_text("".join(f"{s} depth/{s}.png\n" for s in depth_stamps))
    (folder / "groundtruth.txt").write_text("10.0 0 0 0 0 0 0 1\n10.2 0 0 0 0 0 0 1\n")
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}

    out = write_frame_subset(folder, tmp_path / "out" / "rgbd_dataset_freiburg1_sub_every2", 2)
    rgb_lines = (out / "rgb.txt").read_text().splitlines()
    depth_lines = (out / "depth.txt").read_text().splitlines()
    assert [line.split()[0] for line in rgb_lines] == [
        "10.000000000",
        "10.066666000",
        "10.133332000",
    ]
    # colour 4 (10.133332) is nearest to depth 3 (10.103999, 29 ms) rather than depth 5 (37 ms)
    assert [line.split()[0] for line in depth_lines] == [
        "10.004000000",
        "10.070666000",
        "10.103999000",
    ]
    assert all(Path(line.split()[1]).is_absolute() for line in rgb_lines + depth_lines)
    assert (out / "groundtruth.txt").is_symlink()
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before
    with open_log(out) as log:
        frames = list(log.events(imu=False))
        assert log.intrinsics_source().startswith("freiburg1 preset")
        # colour 4's nearest depth is 29 ms away: beyond the 20 ms pairing, as in the original
        assert log.stats.unpaired_rgb == 1
    assert len(frames) == 2 and all(f.depth_m is not None for f in frames)
    # the first 3 colour frames, every frame: an excerpt, with every depth image from 0.1 s
    # before the first to 0.1 s after the last (depth 5, 0.104 s after the last, is left out)
    few = write_frame_subset(folder, tmp_path / "few", 1, frames=3)
    assert len((few / "rgb.txt").read_text().splitlines()) == 3
    assert [line.split()[0] for line in (few / "depth.txt").read_text().splitlines()] == [
        "10.004000000",
        "10.037333000",
        "10.070666000",
        "10.103999000",
    ]
    with pytest.raises(DataError, match="frame step"):
        write_frame_subset(folder, tmp_path / "bad", 0)


def test_tum_folder_ground_truth_with_repeated_stamps_is_read_and_inspect_shows_the_count(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from vico.replay.cli import main

    folder = tum_folder(tmp_path, "rgbd_dataset_freiburg2_desk")
    (folder / "groundtruth.txt").write_text(
        "# timestamp tx ty tz qx qy qz qw\n"
        "1305031102.1753 1.0 2.0 3.0 0 0 0 1\n"
        "1305031102.1753 1.5 2.0 3.0 0 0 0 1\n"
        "1305031102.2753 1.1 2.0 3.0 0 0 0 1\n"
    )
    with open_log(folder) as log:
        gt = log.ground_truth()
    assert gt is not None and len(gt) == 2 and gt.duplicate_stamps == 1
    assert gt.positions[:, 0].tolist() == [1.0, 1.1]
    assert main(["inspect", str(folder), "--json"]) == 0
    assert '"ground_truth_duplicate_stamps": 1' in capsys.readouterr().out
    assert main(["inspect", str(folder)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "ground-truth duplicates" in out and "1 poses at a stamp already taken" in out
    # a stamp going backwards: inspect still summarizes, naming file and line
    (folder / "groundtruth.txt").write_text(
        "1305031102.2753 1.1 2.0 3.0 0 0 0 1\n1305031102.1753 1.0 2.0 3.0 0 0 0 1\n"
    )
    assert main(["inspect", str(folder), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ground_truth_error"].startswith(f"{folder / 'groundtruth.txt'}:2: stamp ")
    assert main(["inspect", str(folder)]) == 0
    assert "ground-truth error" in capsys.readouterr().out
