"""librealsense recorder bags: the layout functions on fixture bags read with rosbags' reader,
and (below) the ROS readers on such bags end to end."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
from librealsense_fixtures import (
    ACCEL,
    COLOR,
    COLOR_K,
    DEPTH,
    DEPTH_K,
    GYRO,
    T_COLOR_DEPTH,
    T_COLOR_IMU,
    imu_samples,
    realsense_bag,
    realsense_store,
    rs_camera_info,
    synthetic_frames,
)
from rosfixtures import log_path, sensor_log

from vico.datasets import librealsense as rs
from vico.datasets.errors import LogError
from vico.datasets.geometry import invert_pose
from vico.datasets.types import CameraIntrinsics


def _bag(tmp_path: Path, **kwargs: Any) -> tuple[Path, Any]:
    color, cs, depth, ds = synthetic_frames(3)
    t0, t1 = cs[0] - 5_000_000, cs[-1] + 5_000_000
    kwargs.setdefault("accel", imu_samples(t0, t1, 63, lambda t: (0.1, -9.8, 0.2)))
    kwargs.setdefault("gyro", imu_samples(t0 + 1_000_000, t1, 200, lambda t: (0.01, 0.02, -0.03)))
    b = realsense_bag(color, cs, depth, ds, **kwargs)
    return b.write(tmp_path / "rec.bag"), b


def _read(path: Path) -> tuple[dict[str, str], dict[str, list[Any]]]:
    """``topic -> msgtype`` and ``topic -> decoded messages`` (images left out: the current
    writer's trailer does not decode with a strict reader) with rosbags' own reader."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path], default_typestore=realsense_store()) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        msgs: dict[str, list[Any]] = {}
        wanted = [c for c in reader.connections if not c.topic.endswith("/image/data")]
        for conn, _, raw in reader.messages(connections=wanted):
            msgs.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return types, msgs


def _transforms(layout: rs.Layout, msgs: dict[str, list[Any]]) -> dict[str, Any]:
    return {t: msgs[t][0] for t in layout.extrinsics_topics() if t in msgs}


# ----------------------------------------------------------------------------- detection


def test_detected_on_a_recorder_bag_and_not_on_the_realsense_ros_layout(tmp_path: Path) -> None:
    path, _ = _bag(tmp_path)
    types, _ = _read(path)
    assert rs.is_librealsense(types)
    assert rs.is_librealsense(types.items())
    ros_b, _, _ = sensor_log("bag1")
    ros_path = ros_b.write(log_path(tmp_path, "bag1", "ros"))
    ros_types, _ = _read(ros_path)
    assert "/camera/color/image_raw" in ros_types
    assert not rs.is_librealsense(ros_types)
    # a /file_version alone, or frames without it, is not the layout
    assert not rs.is_librealsense({"/file_version": "std_msgs/msg/UInt32"})
    no_version = {k: v for k, v in types.items() if k != "/file_version"}
    assert not rs.is_librealsense(no_version)
    # ROS 1 spellings of the types are accepted
    assert rs.is_librealsense({k: v.replace("/msg/", "/") for k, v in types.items()})


def test_stream_topics_parse_into_stream_ids() -> None:
    sid, rest = rs.parse_stream_topic("/device_0/sensor_1/Color_0/info/camera_info") or (None, "")
    assert sid == rs.StreamId(0, 1, "Color", 0) and rest == "info/camera_info"
    assert sid.prefix == "/device_0/sensor_1/Color_0"
    sid, rest = rs.parse_stream_topic("/device_0/sensor_0/Infrared_2/tf/0") or (None, "")
    assert sid == rs.StreamId(0, 0, "Infrared", 2) and rest == "tf/0"
    assert rs.parse_stream_topic("/device_0/sensor_0/Depth_0") == (
        rs.StreamId(0, 0, "Depth", 0),
        "",
    )
    for other in (
        "/device_0/info",
        "/device_0/sensor_0/info",
        "/device_0/sensor_0/option/Depth Units/value",
        "/device_0/sensor_0/option/Depth_Units/value",
        "/file_version",
        "/camera/color/image_raw",
    ):
        assert rs.parse_stream_topic(other) is None, other


# ----------------------------------------------------------------------------- mapping


def test_streams_are_mapped(tmp_path: Path) -> None:
    path, _ = _bag(tmp_path)
    types, _ = _read(path)
    layout = rs.map_layout(path, types)
    assert layout.color_topic == f"{COLOR}/image/data"
    assert layout.depth_topic == f"{DEPTH}/image/data"
    assert layout.color_info_topic == f"{COLOR}/info/camera_info"
    assert layout.depth_info_topic == f"{DEPTH}/info/camera_info"
    assert layout.accel_topic == f"{ACCEL}/imu/data"
    assert layout.gyro_topic == f"{GYRO}/imu/data"
    assert layout.depth_units_topic == "/device_0/sensor_0/option/Depth Units/value"
    assert sorted(layout.extrinsics_topics()) == sorted(
        f"{p}/tf/0" for p in (COLOR, DEPTH, ACCEL, GYRO)
    )
    assert all(group == 0 for _, group in layout.extrinsics.values())
    assert "colour Color_0 of sensor 1" in layout.describe()
    assert "IMU Accel_0 + Gyro_0 of sensor 2" in layout.describe()


def test_version_4_spells_option_names_with_underscores(tmp_path: Path) -> None:
    path, _ = _bag(tmp_path, file_version=4)
    types, msgs = _read(path)
    layout = rs.map_layout(path, types)
    assert layout.depth_units_topic == "/device_0/sensor_0/option/Depth_Units/value"
    assert rs.file_version(path, msgs["/file_version"][0]) == 4


def test_legacy_file_version_is_refused(tmp_path: Path) -> None:
    path, _ = _bag(tmp_path, file_version=1)
    _, msgs = _read(path)
    with pytest.raises(LogError, match=r"rec\.bag: librealsense file version 1 .* not supported"):
        rs.file_version(path, msgs["/file_version"][0])


def test_two_colour_streams_are_ambiguous(tmp_path: Path) -> None:
    path, b = _bag(tmp_path)
    types = b.topics()
    types["/device_0/sensor_3/Color_0/image/data"] = "sensor_msgs/msg/Image"
    with pytest.raises(
        LogError,
        match=r"rec\.bag: .* several colour streams \(/device_0/sensor_1/Color_0, /device_0/sensor_3/Color_0\)",
    ):
        rs.map_layout(path, types)


def test_a_depth_only_recording_has_no_colour_or_imu(tmp_path: Path) -> None:
    _, _, depth, ds = synthetic_frames(2)
    b = realsense_bag([], [], depth, ds)
    layout = rs.map_layout("d.bag", b.topics())
    assert layout.color is None and layout.accel is None and layout.gyro is None
    assert layout.depth_topic == f"{DEPTH}/image/data"
    with pytest.raises(
        LogError,
        match="d.bag: no extrinsics between depth and colour: the recording has no colour stream",
    ):
        rs.T_color_depth("d.bag", layout, {})


# ----------------------------------------------------------------------------- extrinsics


@pytest.mark.parametrize("pin", ["Depth", "Color", "Gyro"])
def test_T_color_depth_is_the_transform_written(tmp_path: Path, pin: str) -> None:
    path, _ = _bag(tmp_path, pin=pin)
    types, msgs = _read(path)
    layout = rs.map_layout(path, types)
    transforms = _transforms(layout, msgs)
    T = rs.T_color_depth(path, layout, transforms)
    np.testing.assert_allclose(T, T_COLOR_DEPTH, atol=2e-6)
    # the direction: a point 1 m before the depth camera lands at T's translation + R e_z in colour
    p_depth = np.array([0.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(T @ p_depth, T_COLOR_DEPTH @ p_depth, atol=2e-6)
    T_imu = rs.T_color_imu(path, layout, transforms)
    assert T_imu is not None
    np.testing.assert_allclose(T_imu, T_COLOR_IMU, atol=2e-6)


def test_recorded_extrinsics_go_from_the_pin_stream_to_the_stream(tmp_path: Path) -> None:
    """With depth the pin (as on a D400), depth's own transform is the identity and colour's is
    the extrinsics from depth to colour, i.e. T_color_depth itself, not its inverse."""
    path, _ = _bag(tmp_path, pin="Depth")
    types, msgs = _read(path)
    layout = rs.map_layout(path, types)
    transforms = _transforms(layout, msgs)
    assert layout.depth is not None and layout.color is not None
    T_depth_pin, _ = rs.stream_to_pin(path, layout, layout.depth, transforms)
    T_color_pin, _ = rs.stream_to_pin(path, layout, layout.color, transforms)
    np.testing.assert_allclose(T_depth_pin, np.eye(4), atol=1e-7)
    np.testing.assert_allclose(T_color_pin, T_COLOR_DEPTH, atol=2e-6)
    assert not np.allclose(T_color_pin, invert_pose(T_COLOR_DEPTH), atol=1e-3)
    # the raw message: translation is t of p_color = R p_depth + t (float32 as librealsense holds it)
    tf = msgs[f"{COLOR}/tf/0"][0]
    np.testing.assert_allclose(
        [tf.translation.x, tf.translation.y, tf.translation.z], T_COLOR_DEPTH[:3, 3], atol=1e-8
    )


def test_missing_extrinsics_are_errors_naming_what_is_missing(tmp_path: Path) -> None:
    path, b = _bag(tmp_path)
    b.drop(lambda t: t == f"{COLOR}/tf/0")
    layout = rs.map_layout(path, b.topics())
    with pytest.raises(
        LogError,
        match=r"rec\.bag: no extrinsics between depth and colour \(no extrinsics recorded for /device_0/sensor_1/Color_0 \(no /device_0/sensor_1/Color_0/tf/<group> topic\)\)",
    ):
        rs.T_color_depth(path, layout, {})
    assert rs.T_color_imu(path, layout, {}) is None  # optional: the log just has no T_cam_imu


def test_extrinsics_in_different_groups_do_not_relate(tmp_path: Path) -> None:
    path, b = _bag(tmp_path)
    b.messages = [
        (t.replace("/tf/0", "/tf/1") if t == f"{COLOR}/tf/0" else t, mt, lt, m)
        for t, mt, lt, m in b.messages
    ]
    b.write(path)
    types, msgs = _read(path)
    layout = rs.map_layout(path, types)
    with pytest.raises(
        LogError, match=r"no extrinsics between depth and colour .*different extrinsics groups"
    ):
        rs.T_color_depth(path, layout, _transforms(layout, msgs))


def test_a_tf_topic_without_message_and_a_bad_quaternion_are_errors(tmp_path: Path) -> None:
    path, _ = _bag(tmp_path)
    types, msgs = _read(path)
    layout = rs.map_layout(path, types)
    transforms = _transforms(layout, msgs)
    del transforms[f"{DEPTH}/tf/0"]
    with pytest.raises(
        LogError,
        match=r"rec\.bag: no extrinsics between depth and colour \(/device_0/sensor_0/Depth_0/tf/0 holds no message\)",
    ):
        rs.T_color_depth(path, layout, transforms)
    bad = msgs[f"{DEPTH}/tf/0"][0]
    bad.rotation.w, bad.rotation.x = 0.5, 0.0
    transforms[f"{DEPTH}/tf/0"] = bad
    with pytest.raises(LogError, match="quaternion has norm 0.5, not a rotation"):
        rs.T_color_depth(path, layout, transforms)


def test_an_accelerometer_rotated_from_the_gyroscope_is_an_error(tmp_path: Path) -> None:
    path, b = _bag(tmp_path)
    store = b.store
    from librealsense_fixtures import rs_transform

    from vico.datasets.geometry import pose_from_pq

    turned = pose_from_pq(np.zeros(3), np.array([0.0, 0.0, np.sin(0.01), np.cos(0.01)]))
    b.messages = [
        (t, mt, lt, rs_transform(store, turned) if t == f"{ACCEL}/tf/0" else m)
        for t, mt, lt, m in b.messages
    ]
    b.write(path)
    types, msgs = _read(path)
    layout = rs.map_layout(path, types)
    with pytest.raises(
        LogError,
        match=r"accelerometer /device_0/sensor_2/Accel_0 is rotated \d\.\d+ deg from the gyroscope",
    ):
        rs.T_color_imu(path, layout, _transforms(layout, msgs))


# ----------------------------------------------------------------------------- depth units


@pytest.mark.parametrize("units", [0.001, 0.0001, 0.00025])
def test_depth_units_are_read(tmp_path: Path, units: float) -> None:
    path, _ = _bag(tmp_path, depth_units=units)
    types, msgs = _read(path)
    layout = rs.map_layout(path, types)
    assert layout.depth_units_topic is not None
    values = [m.data for m in msgs[layout.depth_units_topic]]
    assert values[0] != units  # float32 on the wire
    assert rs.depth_units(path, layout, values) == units


def test_no_depth_units_is_unknown_not_a_guess(tmp_path: Path) -> None:
    path, _ = _bag(tmp_path, depth_units=None)
    types, _ = _read(path)
    layout = rs.map_layout(path, types)
    assert layout.depth_units_topic is None
    with pytest.raises(
        LogError,
        match=r"rec\.bag: unknown depth units: the recording has no /device_0/sensor_0/option/Depth Units/value topic .*--depth-scale",
    ):
        rs.depth_units(path, layout, [])


def test_depth_units_that_change_or_are_absent_or_zero_are_errors() -> None:
    layout = rs.map_layout("r.bag", realsense_bag(*synthetic_frames(1)).topics())
    with pytest.raises(
        LogError, match=r"r\.bag: unknown depth units: .*Depth Units/value holds no message"
    ):
        rs.depth_units("r.bag", layout, [])
    with pytest.raises(
        LogError, match=r"depth units change during the recording \(0\.001 -> 0\.0001\)"
    ):
        rs.depth_units("r.bag", layout, [0.001, 0.001, 0.0001])
    with pytest.raises(LogError, match="depth units 0.0 are not positive"):
        rs.depth_units("r.bag", layout, [0.0])


# ----------------------------------------------------------------------------- camera_info


def test_camera_info_intrinsics(tmp_path: Path) -> None:
    path, _ = _bag(tmp_path)
    types, msgs = _read(path)
    layout = rs.map_layout(path, types)
    assert layout.depth_info_topic is not None and layout.color_info_topic is not None
    depth_K = rs.intrinsics_from_camera_info(
        path, layout.depth_info_topic, msgs[layout.depth_info_topic][0]
    )
    color_K = rs.intrinsics_from_camera_info(
        path, layout.color_info_topic, msgs[layout.color_info_topic][0]
    )
    for got, want in ((depth_K, DEPTH_K), (color_K, COLOR_K)):
        assert (got.width, got.height) == (want.width, want.height)
        np.testing.assert_allclose(
            [got.fx, got.fy, got.cx, got.cy], [want.fx, want.fy, want.cx, want.cy], rtol=1e-6
        )
        assert got.distortion == ()


def test_distortion_models_map_onto_plumb_bob_or_are_refused() -> None:
    store = realsense_store()
    k = CameraIntrinsics(640, 480, 385.0, 385.0, 320.0, 240.0)
    radial = (-0.055, 0.066, 0.0, 0.0, -0.021)
    for model in ("Brown Conrady", "Inverse Brown Conrady", "Modified Brown Conrady"):
        got = rs.intrinsics_from_camera_info(
            "r.bag", "/ci", rs_camera_info(store, k, model, radial)
        )
        assert got.distortion_model == "plumb_bob"
        np.testing.assert_allclose(got.distortion, radial, atol=1e-7)
    # D455-like colour: small tangential terms; the two projections agree to << 0.05 px
    small = (-0.0556, 0.0665, -0.00047, 0.00041, -0.0213)
    got = rs.intrinsics_from_camera_info(
        "r.bag", "/ci", rs_camera_info(store, k, "Inverse Brown Conrady", small)
    )
    np.testing.assert_allclose(got.distortion, small, atol=1e-7)
    # large tangential terms make librealsense's model differ from OpenCV's
    large = (0.4, 0.3, 0.05, 0.05, 0.2)
    with pytest.raises(
        LogError,
        match=r"r\.bag: /ci: distortion model 'Modified Brown Conrady' .* differs from OpenCV's plumb_bob by up to",
    ):
        rs.intrinsics_from_camera_info(
            "r.bag", "/ci", rs_camera_info(store, k, "Modified Brown Conrady", large)
        )
    # the same coefficients in the Brown-Conrady model are OpenCV's own
    assert (
        rs.intrinsics_from_camera_info(
            "r.bag", "/ci", rs_camera_info(store, k, "Brown Conrady", large)
        ).distortion
        != ()
    )
    with pytest.raises(
        LogError, match=r"r\.bag: /ci: distortion model 'Kannala Brandt4' .* is not supported"
    ):
        rs.intrinsics_from_camera_info(
            "r.bag", "/ci", rs_camera_info(store, k, "Kannala Brandt4", (0.1, 0.01, 0.0, 0.0, 0.0))
        )
    # zeros in any model: a pinhole
    assert (
        rs.intrinsics_from_camera_info(
            "r.bag", "/ci", rs_camera_info(store, k, "Ftheta", (0.0,) * 5)
        ).distortion
        == ()
    )


# ----------------------------------------------------------------------------- image framing


def test_the_current_writers_depth_units_trailer_is_split_off(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Reader

    path, _ = _bag(tmp_path, framing="current", depth_units=0.0001)
    store = realsense_store()
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == f"{DEPTH}/image/data"]
        raws = [bytes(raw) for _, _, raw in reader.messages(connections=conns)]
    assert raws
    for raw in raws:
        with pytest.raises(Exception, match="size mismatch"):
            store.deserialize_ros1(raw, "sensor_msgs/msg/Image")  # what a strict reader sees
        body, units = rs.split_ros1_image(raw)
        assert units == pytest.approx(0.0001, rel=1e-6)
        msg = store.deserialize_ros1(bytes(body), "sensor_msgs/msg/Image")
        assert msg.header.frame_id == "1" and msg.encoding == "mono16"
        assert (msg.width, msg.height) == (DEPTH_K.width, DEPTH_K.height)


def test_a_legacy_image_has_no_trailer_and_malformed_ones_are_errors(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Reader

    path, _ = _bag(tmp_path, framing="legacy")
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == f"{COLOR}/image/data"]
        raw = next(bytes(r) for _, _, r in reader.messages(connections=conns))
    body, units = rs.split_ros1_image(raw)
    assert units is None and bytes(body) == raw
    with pytest.raises(LogError, match="truncated"):
        rs.split_ros1_image(raw[:-10])
    with pytest.raises(LogError, match="has 2 bytes after its data"):
        rs.split_ros1_image(raw + b"\0\0")
    assert rs.split_ros1_image(raw + struct.pack("<f", 0.5))[1] == 0.5


@pytest.mark.parametrize("encoding", ["YUYV", "yuv422"])
def test_packed_422_colour_decodes_to_rgb(encoding: str) -> None:
    from librealsense_fixtures import _encode_color

    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[:, :, 0] = 200  # flat red: chroma subsampling loses nothing
    rgb[:, :, 1] = 40
    rgb[:, :, 2] = 10
    packed = _encode_color(rgb, encoding)
    out = rs.decode_yuv422(encoding, 4, 6, 12, packed.tobytes())
    assert out.shape == (4, 6, 3)
    np.testing.assert_allclose(out.astype(int), rgb.astype(int), atol=3)
    with pytest.raises(LogError, match="malformed"):
        rs.decode_yuv422(encoding, 4, 5, 10, packed.tobytes())


# ----------------------------------------------------------------------------- end to end

#: a wall in front of the colour camera, tilted about its y axis (n . p = d, colour frame)
WALL_N = np.array([np.sin(0.25), 0.0, np.cos(0.25)])
WALL_D = 1.1


def wall_depth(k: CameraIntrinsics, T_color_cam: np.ndarray) -> np.ndarray:
    """Depth [m] along the optical axis of camera ``k`` (at ``T_color_cam``) of the wall."""
    v, u = np.mgrid[0 : k.height, 0 : k.width].astype(float)
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    R, t = T_color_cam[:3, :3], T_color_cam[:3, 3]
    return (WALL_D - WALL_N @ t) / (rays @ (R.T @ WALL_N))


T0_NS = 1_700_000_000_000_000_000


def accel_at(t_ns: int) -> tuple[float, float, float]:
    """A linear ramp: what interpolation to the gyroscope stamps must give back exactly."""
    s = (t_ns - T0_NS) * 1e-9
    return (0.1 + 2.0 * s, -9.81 + 0.5 * s, 0.3 - s)


def wall_recording(
    tmp_path: Path,
    *,
    n: int = 4,
    units: float | None = 0.0001,
    container: Literal["bag1", "mcap-ros1"] = "bag1",
    **kwargs: Any,
) -> tuple[Path, list[np.ndarray], list[int], list[int]]:
    """A librealsense bag of a wall: colour noise, depth of the wall in ``units``; returns the
    path, the raw depth images (in units), the colour stamps and the gyroscope stamps (the
    same messages in a ROS 1 MCAP with ``container="mcap-ros1"``)."""
    rng = np.random.default_rng(1)
    color = [rng.integers(0, 256, (COLOR_K.height, COLOR_K.width, 3), np.uint8) for _ in range(n)]
    metres = wall_depth(DEPTH_K, T_COLOR_DEPTH)
    raw = np.round(metres / (units or 0.001)).astype(np.uint16)
    raw[:2, :5] = 0  # invalid pixels
    depth = [raw.copy() for _ in range(n)]
    cs = [T0_NS + i * 33_333_333 for i in range(n)]
    ds = [t + 700_000 for t in cs]
    end = cs[-1] + 10_000_000
    accel = imu_samples(T0_NS - 20_000_000, end + 20_000_000, 63, accel_at)
    gyro = imu_samples(
        T0_NS + 1_000_000, end, 200, lambda t: (0.01 * (t - T0_NS) * 1e-9, 0.2, -0.1)
    )
    b = realsense_bag(color, cs, depth, ds, accel=accel, gyro=gyro, depth_units=units, **kwargs)
    name = "recording.bag" if container == "bag1" else "recording.mcap"
    return b.write(tmp_path / name, container), depth, cs, [t for t, _ in gyro]


@pytest.mark.parametrize(
    ("pin", "container", "framing"),
    [
        ("Depth", "bag1", "legacy"),
        ("Color", "bag1", "legacy"),
        ("Depth", "bag1", "current"),
        ("Depth", "mcap-ros1", "legacy"),
        ("Depth", "mcap-ros1", "current"),
    ],
)
def test_frames_have_depth_registered_to_colour_with_the_recorded_units(
    tmp_path: Path, pin: str, container: Literal["bag1", "mcap-ros1"], framing: str
) -> None:
    from vico.datasets.depth_registration import register_depth
    from vico.datasets.logs import StreamKind, open_log
    from vico.datasets.types import RGBDFrame

    path, depth, cs, _ = wall_recording(
        tmp_path, pin=pin, units=0.0001, container=container, framing=framing
    )
    with open_log(path) as log:
        assert log.streams()[StreamKind.RGB] == f"{COLOR}/image/data"
        assert log.streams()[StreamKind.DEPTH] == f"{DEPTH}/image/data"
        plan = log.depth_plan()  # type: ignore[attr-defined]
        assert plan is not None and plan.depth_info_topic == f"{DEPTH}/info/camera_info"
        np.testing.assert_allclose(plan.T_color_depth, T_COLOR_DEPTH, atol=2e-6)
        frames = [e for e in log.events(imu=False) if isinstance(e, RGBDFrame)]
        colour_K = log.intrinsics()
    assert [f.stamp_ns for f in frames] == cs  # header stamps, not the bag's log times
    assert colour_K is not None and (colour_K.width, colour_K.height) == (
        COLOR_K.width,
        COLOR_K.height,
    )
    raw_m = np.where(depth[0] > 0, depth[0] * 0.0001, np.nan).astype(np.float32)
    expected = register_depth(raw_m, plan.depth_K, colour_K, plan.T_color_depth)
    for f in frames:
        assert f.depth_m is not None and f.depth_m.shape == (COLOR_K.height, COLOR_K.width)
        np.testing.assert_array_equal(np.isnan(f.depth_m), np.isnan(expected))
        np.testing.assert_allclose(f.depth_m, expected, atol=1e-6)
    # the wall where the colour camera sees it: 0.1 mm units were applied, not 1 mm
    truth = wall_depth(COLOR_K, np.eye(4))
    seen = np.isfinite(frames[0].depth_m)
    assert seen.mean() > 0.85
    step = float(np.nanmax(np.abs(np.diff(raw_m, axis=1))))
    assert np.max(np.abs(frames[0].depth_m[seen] - truth[seen])) < step + 0.0002


def test_stamp_windows_select_frames_by_their_header_stamps(tmp_path: Path) -> None:
    from vico.datasets.logs import open_log
    from vico.datasets.types import RGBDFrame

    path, _, cs, _ = wall_recording(tmp_path)
    with open_log(path) as log:
        start, end = log.time_range_ns()
        # the bag logs since the recording started; the range is given in header stamps
        assert abs(start - cs[0]) < 100_000_000 and abs(end - cs[-1]) < 100_000_000
        frames = [e for e in log.events(cs[1], cs[2], imu=False) if isinstance(e, RGBDFrame)]
    assert [f.stamp_ns for f in frames] == cs[1:3]


def test_accelerometer_and_gyroscope_are_one_imu_stream(tmp_path: Path) -> None:
    from vico.datasets.logs import StreamKind, open_log
    from vico.datasets.types import ImuSample

    path, _, _, gyro_stamps = wall_recording(tmp_path)
    with open_log(path) as log:
        assert log.streams()[StreamKind.IMU] == f"{GYRO}/imu/data"
        assert log.imu_topics() == (f"{ACCEL}/imu/data", f"{GYRO}/imu/data")  # type: ignore[attr-defined]
        used = {t.name: t.kind for t in log.topics()}
        assert used[f"{ACCEL}/imu/data"] is StreamKind.IMU
        assert used[f"{GYRO}/imu/data"] is StreamKind.IMU
        samples = [e for e in log.events(rgb=False, depth=False) if isinstance(e, ImuSample)]
        T = log.T_cam_imu()
        assert log.T_cam_imu_source() == f"librealsense extrinsics ({COLOR}/tf <- {GYRO}/tf)"
    assert [s.stamp_ns for s in samples] == gyro_stamps
    for s in samples:
        np.testing.assert_allclose(s.accel_m_s2, accel_at(s.stamp_ns), atol=2e-5)  # float32
        assert s.gyro_rad_s[1] == pytest.approx(0.2)
    assert T is not None
    np.testing.assert_allclose(T, T_COLOR_IMU, atol=2e-6)


def test_inspect_json_shows_the_layout_imu_and_registration(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from vico.replay.cli import main

    path, _, _, _ = wall_recording(tmp_path)
    assert main(["inspect", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["format"] == "ROS 1 bag, librealsense recorder bag (file version 3)"
    assert summary["layout"].startswith("librealsense recorder bag: colour Color_0 of sensor 1")
    kinds = {t["name"]: t["kind"] for t in summary["topics"]}
    assert kinds[f"{ACCEL}/imu/data"] == kinds[f"{GYRO}/imu/data"] == "imu"
    assert kinds[f"{COLOR}/image/data"] == "rgb" and kinds[f"{DEPTH}/image/data"] == "depth"
    assert summary["detected"]["camera_info"] == f"{COLOR}/info/camera_info"
    reg = summary["depth_registration"]
    assert reg.startswith("registered to colour by vico: depth camera 106x60 fx 53.00")
    assert f"T_color_depth from librealsense extrinsics ({COLOR}/tf <- {DEPTH}/tf)" in reg
    assert "t = [0.0148, 0.0002, 0.0003] m" in reg
    assert reg.endswith("depth units 0.0001 m from /device_0/sensor_0/option/Depth Units/value")
    np.testing.assert_allclose(summary["T_cam_imu"], T_COLOR_IMU, atol=2e-6)
    assert summary["intrinsics"]["width"] == COLOR_K.width
    # and the table says it too
    assert main(["inspect", str(path)]) == 0
    assert "librealsense recorder bag (file version 3)" in capsys.readouterr().out


def test_replay_runs_on_a_recorder_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from vico.datasets.logs import open_log
    from vico.replay.cli import main

    path, _, cs, _ = wall_recording(tmp_path, n=6, framing="current")
    out = tmp_path / "out"
    with open_log(path) as log:
        first = log.time_range_ns()[0]  # in header stamps, like the frames
    assert cs[0] - 100_000_000 < first <= cs[0]
    start = (cs[1] - first) * 1e-9  # --start / --end are seconds from the log's start
    code = main(
        [
            "replay",
            str(path),
            "--localizer",
            "p2plane",
            "--initial",
            "identity",
            "--start",
            f"{start - 0.005:.3f}",
            "--end",
            f"{(cs[4] - first) * 1e-9 + 0.005:.3f}",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    written = list(out.rglob("*"))
    assert any(p.name == "poses.mcap" for p in written), written
    estimates = next(p for p in written if p.name == "estimates.parquet")
    import pandas as pd

    # p2plane reads depth alone: its frames carry the depth stamps, 0.7 ms after colour's
    assert pd.read_parquet(estimates)["stamp_ns"].tolist() == [t + 700_000 for t in cs[1:5]]


@pytest.mark.parametrize(
    ("case", "message"),
    [
        (
            "no depth units",
            "unknown depth units: the recording has no /device_0/sensor_0/option/Depth Units/value topic",
        ),
        (
            "no depth extrinsics",
            "no extrinsics between depth and colour (no extrinsics recorded for /device_0/sensor_0/Depth_0",
        ),
        (
            "no depth camera_info",
            "there is no camera_info for the depth images (looked for /device_0/sensor_0/Depth_0/info/camera_info)",
        ),
    ],
)
def test_what_is_missing_is_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str, message: str
) -> None:
    from vico.replay.cli import main

    if case == "no depth units":
        path, _, _, _ = wall_recording(tmp_path, units=None)
    else:
        path, _, _, _ = wall_recording(tmp_path)
        from rosbags.highlevel import AnyReader

        dropped = f"{DEPTH}/tf/0" if case == "no depth extrinsics" else f"{DEPTH}/info/camera_info"
        rewritten = tmp_path / "cut.bag"
        _copy_without(path, rewritten, dropped)
        path = rewritten
        with AnyReader([path], default_typestore=realsense_store()) as r:
            assert dropped not in {c.topic for c in r.connections}
    out = tmp_path / "out"
    code = main(
        [
            "replay",
            str(path),
            "--localizer",
            "p2plane",
            "--initial",
            "identity",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and str(path) in err
    assert len(err.strip().splitlines()) == 1
    if case == "no depth units":  # the user can give the scale
        code = main(
            [
                "replay",
                str(path),
                "--localizer",
                "p2plane",
                "--initial",
                "identity",
                "--out",
                str(out),
                "--quiet",
                "--depth-scale",
                "0.001",
            ]
        )
        assert code == 0, capsys.readouterr().err


def _copy_without(src: Path, dst: Path, topic: str) -> None:
    """``src`` rewritten without ``topic`` (raw bytes copied as recorded)."""
    from rosbags.rosbag1 import Reader, Writer

    store = realsense_store()
    with Reader(src) as reader, Writer(dst) as writer:
        conns = {}
        for c in reader.connections:
            if c.topic != topic:
                conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=store)
        for c, t, raw in reader.messages():
            if c.id in conns:
                writer.write(conns[c.id], t, raw)


def test_yuyv_colour_is_decoded(tmp_path: Path) -> None:
    from vico.datasets.logs import open_log
    from vico.datasets.types import RGBDFrame

    rgb = np.zeros((COLOR_K.height, COLOR_K.width, 3), np.uint8)
    rgb[:, : COLOR_K.width // 2] = (200, 40, 10)  # two flat halves: 4:2:2 loses nothing
    rgb[:, COLOR_K.width // 2 :] = (20, 90, 220)
    _, _, depth, ds = synthetic_frames(1, t0_ns=T0_NS)
    b = realsense_bag([rgb], [T0_NS], depth, ds, color_encoding="YUYV")
    path = b.write(tmp_path / "yuyv.bag")
    with open_log(path) as log:
        frames = [e for e in log.events(imu=False) if isinstance(e, RGBDFrame)]
    assert len(frames) == 1
    np.testing.assert_allclose(frames[0].rgb.astype(int), rgb.astype(int), atol=3)
