"""The zero-copy CDR fast path gives the same fields as mcap-ros2-support's generic decoder."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from rosfixtures import compressed_msg, image_msg, imu_msg, typestore

from vico.datasets.errors import LogError
from vico.datasets.mcap_writer import ros2_msgdef
from vico.datasets.ros2_msgdefs import MSGDEFS
from vico.datasets.rosmsg import (
    normalize_msgtype,
    parse_cdr_compressed_image,
    parse_cdr_image,
    parse_cdr_imu,
)


def generic(msgtype: str, data: bytes) -> object:
    schema = Schema(id=1, name=msgtype, encoding="ros2msg", data=ros2_msgdef(msgtype).encode())
    return DecoderFactory().decoder_for("cdr", schema)(data)  # type: ignore[misc]


@pytest.mark.parametrize("frame_id", ["", "cam", "camera_color_optical_frame_x"])
@pytest.mark.parametrize(
    ("shape", "encoding"), [((3, 5, 3), "rgb8"), ((4, 7), "16UC1"), ((2, 3), "32FC1")]
)
def test_image_fast_path_matches_generic_decoder(
    frame_id: str, shape: tuple[int, ...], encoding: str
) -> None:
    store = typestore(ros1=False)
    rng = np.random.default_rng(0)
    array = rng.integers(0, 255, shape).astype(
        {"rgb8": np.uint8, "16UC1": np.uint16, "32FC1": np.float32}[encoding]
    )
    msg = image_msg(store, 1_234_567_890_123, array, encoding, frame_id)
    data = bytes(store.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    fast = parse_cdr_image(data)
    slow = generic("sensor_msgs/msg/Image", data)
    assert fast.stamp_ns == slow.header.stamp.sec * 10**9 + slow.header.stamp.nanosec  # type: ignore[attr-defined]
    assert (fast.frame_id, fast.height, fast.width, fast.encoding, fast.step) == (
        slow.header.frame_id,  # type: ignore[attr-defined]
        slow.height,  # type: ignore[attr-defined]
        slow.width,  # type: ignore[attr-defined]
        slow.encoding,  # type: ignore[attr-defined]
        slow.step,  # type: ignore[attr-defined]
    )
    assert bytes(fast.data) == bytes(slow.data) == array.tobytes()  # type: ignore[attr-defined]


def test_compressed_and_imu_fast_paths() -> None:
    store = typestore(ros1=False)
    msg = compressed_msg(store, 5_000_000_001, "16UC1; compressedDepth png", b"\x01\x02\x03")
    data = bytes(store.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))
    fast = parse_cdr_compressed_image(data)
    assert (fast.stamp_ns, fast.format, bytes(fast.data)) == (
        5_000_000_001,
        "16UC1; compressedDepth png",
        b"\x01\x02\x03",
    )
    imu = imu_msg(store, 7_000_000_002, (0.1, -0.2, 0.3), (1.0, 2.0, 9.81))
    data = bytes(store.serialize_cdr(imu, "sensor_msgs/msg/Imu"))
    sample = parse_cdr_imu(data)
    slow = generic("sensor_msgs/msg/Imu", data)
    assert sample.stamp_ns == 7_000_000_002
    np.testing.assert_array_equal(
        sample.gyro_rad_s,
        [slow.angular_velocity.x, slow.angular_velocity.y, slow.angular_velocity.z],
    )  # type: ignore[attr-defined]
    np.testing.assert_array_equal(sample.accel_m_s2, [1.0, 2.0, 9.81])


def test_big_endian_cdr_is_read() -> None:
    store = typestore(ros1=False)
    imu = imu_msg(store, 3, (0.5, 0.0, 0.0), (0.0, 0.0, 9.81))
    little = bytes(store.serialize_cdr(imu, "sensor_msgs/msg/Imu"))
    big = bytes(store.serialize_cdr(imu, "sensor_msgs/msg/Imu", little_endian=False))
    assert big[:2] == b"\x00\x00"
    assert parse_cdr_imu(big).gyro_rad_s[0] == parse_cdr_imu(little).gyro_rad_s[0] == 0.5


def test_truncated_cdr_raises_log_error() -> None:
    store = typestore(ros1=False)
    msg = image_msg(store, 1, np.zeros((2, 2, 3), np.uint8), "rgb8")
    data = bytes(store.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    for cut in (0, 3, 10, len(data) - 1):
        with pytest.raises(LogError, match="CDR"):
            parse_cdr_image(data[:cut])


def test_normalize_msgtype() -> None:
    assert normalize_msgtype("sensor_msgs/Image") == "sensor_msgs/msg/Image"
    assert normalize_msgtype("sensor_msgs/msg/Image") == "sensor_msgs/msg/Image"


def _generic_encode(msgtype: str, message: dict) -> bytes:  # type: ignore[type-arg]
    from mcap_ros2._dynamic import serialize_dynamic

    return bytes(serialize_dynamic(msgtype, ros2_msgdef(msgtype))[msgtype](message))


def _hdr(stamp_ns: int, frame_id: str) -> dict:  # type: ignore[type-arg]
    sec, nsec = divmod(stamp_ns, 10**9)
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}


@pytest.mark.parametrize("frame_id", ["", "w", "world", "lwr_base_x"])
def test_cdr_encoders_are_byte_identical_to_mcap_ros2(frame_id: str) -> None:
    from vico.datasets.rosmsg import (
        encode_joint_state,
        encode_point_stamped,
        encode_pose_stamped,
        encode_tf_message,
    )

    stamp = 1_700_000_001_234_567_891
    p, q = [0.1, -2.5, 3.25], [0.1, 0.2, 0.3, 0.927]
    pose = {
        "header": _hdr(stamp, frame_id),
        "pose": {
            "position": dict(zip("xyz", p, strict=True)),
            "orientation": dict(zip("xyzw", q, strict=True)),
        },
    }
    assert encode_pose_stamped(stamp, frame_id, p, q) == _generic_encode(
        "geometry_msgs/msg/PoseStamped", pose
    )
    point = {"header": _hdr(stamp, frame_id), "point": dict(zip("xyz", p, strict=True))}
    assert encode_point_stamped(stamp, frame_id, p) == _generic_encode(
        "geometry_msgs/msg/PointStamped", point
    )
    names = ["a", "joint_two", "j3"]
    joints = {
        "header": _hdr(stamp, frame_id),
        "name": names,
        "position": [1.0, 2.0, 3.0],
        "velocity": [-1.0, 0.5, 0.25],
        "effort": [],
    }
    assert encode_joint_state(
        stamp, frame_id, names, [1.0, 2.0, 3.0], [-1.0, 0.5, 0.25]
    ) == _generic_encode("sensor_msgs/msg/JointState", joints)
    tf = {
        "transforms": [
            {
                "header": _hdr(stamp, frame_id),
                "child_frame_id": child,
                "transform": {
                    "translation": dict(zip("xyz", p, strict=True)),
                    "rotation": dict(zip("xyzw", q, strict=True)),
                },
            }
            for child in ("camera_est", "c")
        ]
    }
    ours = encode_tf_message([(stamp, frame_id, child, p, q) for child in ("camera_est", "c")])
    assert ours == _generic_encode("tf2_msgs/msg/TFMessage", tf)


@pytest.mark.parametrize("frame_id", ["", "w", "world", "lwr_base_x"])
def test_pose_with_covariance_encoder_is_byte_identical_to_mcap_ros2(frame_id: str) -> None:
    from vico.datasets.rosmsg import encode_pose_with_covariance_stamped

    stamp = 1_700_000_001_234_567_891
    p, q = [0.1, -2.5, 3.25], [0.1, 0.2, 0.3, 0.927]
    cov = np.arange(36, dtype=float).reshape(6, 6) * 1e-3
    message = {
        "header": _hdr(stamp, frame_id),
        "pose": {
            "pose": {
                "position": dict(zip("xyz", p, strict=True)),
                "orientation": dict(zip("xyzw", q, strict=True)),
            },
            "covariance": cov.reshape(36).tolist(),
        },
    }
    assert encode_pose_with_covariance_stamped(stamp, frame_id, p, q, cov) == _generic_encode(
        "geometry_msgs/msg/PoseWithCovarianceStamped", message
    )


@pytest.mark.parametrize("frame_id", ["", "w", "world", "lwr_base_x"])
def test_series_encoders_equal_one_message_at_a_time(frame_id: str) -> None:
    from vico.datasets import rosmsg as rm

    rng = np.random.default_rng(3)
    n = 9
    # stamps across second boundaries, one exactly on a second, one before 1970
    stamps = np.array(
        [-1_500_000_000, 0, 999_999_999, 1_000_000_000]
        + [1_700_000_000_000_000_000 + int(x) for x in rng.integers(0, 3 * 10**9, n - 4)],
        dtype=np.int64,
    )
    p, q = rng.normal(size=(n, 3)), rng.normal(size=(n, 4))
    cov = rng.normal(size=(n, 6, 6))
    names = ["a", "joint_two", "j3"]
    j, jd = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    cases = [
        (
            rm.encode_pose_stamped_series(stamps, frame_id, p, q),
            [rm.encode_pose_stamped(int(t), frame_id, p[i], q[i]) for i, t in enumerate(stamps)],
        ),
        (
            rm.encode_pose_with_covariance_stamped_series(stamps, frame_id, p, q, cov),
            [
                rm.encode_pose_with_covariance_stamped(int(t), frame_id, p[i], q[i], cov[i])
                for i, t in enumerate(stamps)
            ],
        ),
        (
            rm.encode_point_stamped_series(stamps, frame_id, p),
            [rm.encode_point_stamped(int(t), frame_id, p[i]) for i, t in enumerate(stamps)],
        ),
        (
            rm.encode_joint_state_series(stamps, frame_id, names, j, jd),
            [
                rm.encode_joint_state(int(t), frame_id, names, j[i], jd[i])
                for i, t in enumerate(stamps)
            ],
        ),
        (
            rm.encode_tf_series(stamps, frame_id, "camera_gt", p, q),
            [
                rm.encode_tf_message([(int(t), frame_id, "camera_gt", p[i], q[i])])
                for i, t in enumerate(stamps)
            ],
        ),
    ]
    for series, single in cases:
        assert series == single
    assert rm.encode_point_stamped_series(stamps[:0], frame_id, p[:0]) == []


def test_series_encoder_rejects_stamps_beyond_ros_time() -> None:
    from vico.datasets.rosmsg import encode_point_stamped_series

    with pytest.raises(ValueError, match="int32"):
        encode_point_stamped_series(np.array([2**31 * 10**9]), "world", np.zeros((1, 3)))


@pytest.mark.parametrize("msgtype", sorted(MSGDEFS))
def test_held_message_definitions_equal_the_rosbags_humble_store(msgtype: str) -> None:
    from rosbags.typesys import Stores, get_typestore

    text, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(msgtype, ros_version=2)
    assert MSGDEFS[msgtype] == text
    assert ros2_msgdef(msgtype) == text


def test_other_message_types_come_from_the_rosbags_store() -> None:
    assert "sensor_msgs/msg/PointCloud2" not in MSGDEFS
    assert "PointField[] fields" in ros2_msgdef("sensor_msgs/msg/PointCloud2")
    with pytest.raises(LogError, match="unknown ROS 2 message type"):
        ros2_msgdef("no_msgs/msg/Nothing")


def _same(ours: object, theirs: object, where: str = "msg") -> None:
    """``ours`` has every field of the generic decoder's ``theirs``, with equal values."""
    if isinstance(theirs, int | float | str | bool):
        assert ours == theirs, where
        return
    if isinstance(theirs, list | tuple):
        assert len(ours) == len(theirs), where  # type: ignore[arg-type]
        for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):  # type: ignore[call-overload]
            _same(a, b, f"{where}[{i}]")
        return
    for name in theirs.__slots__ if hasattr(theirs, "__slots__") else vars(theirs):
        _same(getattr(ours, name), getattr(theirs, name), f"{where}.{name}")


def _pose(rng: np.random.Generator) -> dict:  # type: ignore[type-arg]
    p, q = rng.normal(size=3), rng.normal(size=4)
    return {
        "position": dict(zip("xyz", p.tolist(), strict=True)),
        "orientation": dict(zip("xyzw", q.tolist(), strict=True)),
    }


@pytest.mark.parametrize("frame_id", ["", "w", "world", "mocap_origin_frame"])
def test_pose_stamped_and_tf_fast_paths_match_the_generic_decoder(frame_id: str) -> None:
    from vico.datasets.rosmsg import parse_cdr_pose_stamped, parse_cdr_tf_message

    rng = np.random.default_rng(len(frame_id))
    msg = {"header": _hdr(1_700_000_000_123_456_789, frame_id), "pose": _pose(rng)}
    data = _generic_encode("geometry_msgs/msg/PoseStamped", msg)
    _same(parse_cdr_pose_stamped(data), generic("geometry_msgs/msg/PoseStamped", data))
    for n in (0, 1, 3):
        transforms = []
        for i in range(n):
            pose = _pose(rng)
            transforms.append(
                {
                    "header": _hdr(10**9 * i + 7, frame_id * i),
                    "child_frame_id": "cam" + "x" * i,
                    "transform": {
                        "translation": pose["position"],
                        "rotation": pose["orientation"],
                    },
                }
            )
        data = _generic_encode("tf2_msgs/msg/TFMessage", {"transforms": transforms})
        ours = parse_cdr_tf_message(data)
        assert len(ours.transforms) == n
        _same(ours, generic("tf2_msgs/msg/TFMessage", data))


@pytest.mark.parametrize("n_d", [0, 5, 8])
def test_camera_info_fast_path_matches_the_generic_decoder(n_d: int) -> None:
    from vico.datasets.rosmsg import camera_info_to_intrinsics, parse_cdr_camera_info

    rng = np.random.default_rng(n_d)
    msg = {
        "header": _hdr(42, "camera_color_optical_frame"[: 3 + n_d]),
        "height": 480,
        "width": 640,
        "distortion_model": "plumb_bob" if n_d != 8 else "rational_polynomial",
        "d": rng.normal(size=n_d).tolist(),
        "k": [500 + rng.normal(), 0.0, 320.5, 0.0, 505 + rng.normal(), 240.5, 0.0, 0.0, 1.0],
        "r": rng.normal(size=9).tolist(),
        "p": rng.normal(size=12).tolist(),
        "binning_x": 1,
        "binning_y": 2,
        "roi": {"x_offset": 3, "y_offset": 4, "height": 5, "width": 6, "do_rectify": True},
    }
    data = _generic_encode("sensor_msgs/msg/CameraInfo", msg)
    theirs = generic("sensor_msgs/msg/CameraInfo", data)
    ours = parse_cdr_camera_info(data)
    _same(ours, theirs)
    assert camera_info_to_intrinsics(ours) == camera_info_to_intrinsics(theirs)


def test_fast_paths_reject_truncated_messages() -> None:
    from vico.datasets.rosmsg import parse_cdr_camera_info, parse_cdr_tf_message

    rng = np.random.default_rng(0)
    pose = _pose(rng)
    transform = {
        "header": _hdr(1, "w"),
        "child_frame_id": "c",
        "transform": {"translation": pose["position"], "rotation": pose["orientation"]},
    }
    data = _generic_encode("tf2_msgs/msg/TFMessage", {"transforms": [transform]})
    with pytest.raises(LogError, match="truncated"):
        parse_cdr_tf_message(data[:-8])
    with pytest.raises(LogError, match="truncated"):
        parse_cdr_camera_info(data)
