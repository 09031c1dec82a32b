"""Test helpers: write librealsense recorder bags (what ``realsense-viewer`` and ``rs2::recorder``
write) with rosbags' ROS 1 writer, from caller-provided images, stamps, intrinsics and extrinsics.

The topics, types and values follow librealsense's ``ros_writer`` (see the docstring of
:mod:`vico.datasets.librealsense`): a D435i-like device with the depth sensor on ``sensor_0``,
colour on ``sensor_1`` and the motion module on ``sensor_2``; static description at log time
1 ns (``ros::TIME_MIN``), frames at their capture time since the recording started, header
stamps the frame timestamps; extrinsics ``T_stream_pin`` on ``<Stream>_<i>/tf/0`` with the
depth stream as the pin of group 0 (or another stream: ``pin``).

``framing`` picks the image header of the writer generation: ``"legacy"`` (frame_id ``"0"``,
standard ``sensor_msgs/Image``) or ``"current"`` (frame_id ``"1"`` and a ``float32
depth_units`` appended after the image data, as librealsense's own serializer does).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from rosfixtures import build, header, image_msg, imu_msg, typestore, vector3

from vico.datasets.geometry import invert_pose, rotmat_to_quat
from vico.datasets.types import CameraIntrinsics

STREAM_INFO_MSG = """# This message defines meta information for a stream
# The stream type is expressed in the topic name

uint32 fps        # The nominal streaming rate, defined in Hz
string encoding   # Stream's data format
bool is_recommended # Is this stream recommended by RealSense SDK
"""

IMU_INTRINSIC_MSG = """# Motion device intrinsics: scale, bias, and variances
float32[12] data            # 3x4 Row-major matrix
float32[3] noise_variances  # Variance of noise for X, Y, and Z axis
float32[3] bias_variances   # Variance of bias for X, Y, and Z axis
"""

STATIC_NS = 1  # ros::TIME_MIN: librealsense's log time of the static description
DEPTH_SENSOR, COLOR_SENSOR, MOTION_SENSOR = 0, 1, 2
DEVICE = "/device_0"
DEPTH = f"{DEVICE}/sensor_{DEPTH_SENSOR}/Depth_0"
COLOR = f"{DEVICE}/sensor_{COLOR_SENSOR}/Color_0"
ACCEL = f"{DEVICE}/sensor_{MOTION_SENSOR}/Accel_0"
GYRO = f"{DEVICE}/sensor_{MOTION_SENSOR}/Gyro_0"
STREAMS = {"Depth": DEPTH, "Color": COLOR, "Accel": ACCEL, "Gyro": GYRO}

# a D435i's 848x480 depth and 640x480 colour, scaled down: depth and colour differ in size,
# focal length and principal point
DEPTH_K = CameraIntrinsics(106, 60, 53.0, 53.0, 52.6, 29.9, "plumb_bob", ())
COLOR_K = CameraIntrinsics(80, 60, 76.5, 76.4, 40.3, 30.2, "plumb_bob", ())
# colour about 15 mm to the side of depth, slightly rotated (p_color = T @ p_depth)
_R = np.array([[0.99998, -0.0052, 0.0031], [0.0052, 0.99998, 0.0007], [-0.0031, -0.0007, 0.99999]])
T_COLOR_DEPTH = np.eye(4)
T_COLOR_DEPTH[:3, :3] = np.linalg.svd(_R)[0] @ np.linalg.svd(_R)[2]
T_COLOR_DEPTH[:3, 3] = [0.0148, 0.0002, 0.0003]
# the IMU of a D435i: about 20 mm beside colour, axes as colour's
T_COLOR_IMU = np.eye(4)
T_COLOR_IMU[:3, 3] = [-0.0203, 0.0051, 0.0112]


def realsense_store() -> Any:
    """rosbags' ROS 1 store with librealsense's realsense_msgs registered."""
    from rosbags.typesys import get_types_from_msg

    store = typestore(True)
    for name, text in (
        ("realsense_msgs/msg/StreamInfo", STREAM_INFO_MSG),
        ("realsense_msgs/msg/ImuIntrinsic", IMU_INTRINSIC_MSG),
    ):
        if name not in store.types:
            store.register(get_types_from_msg(text, name))
    return store


def _f32(values: Any) -> NDArray[np.float64]:
    """Values rounded to float32 as librealsense holds them (rs2_intrinsics, rs2_extrinsics)."""
    return np.asarray(values, dtype=np.float32).astype(np.float64)


def rs_camera_info(store: Any, k: CameraIntrinsics, model: str, coeffs: Sequence[float]) -> Any:
    """A camera_info as ``write_streaming_info`` fills it: size, K, D, model; the rest zero."""
    K = np.zeros(9)
    K[0], K[2], K[4], K[5], K[8] = _f32([k.fx, k.cx, k.fy, k.cy, 1.0])
    roi = build(
        store,
        "sensor_msgs/msg/RegionOfInterest",
        x_offset=0,
        y_offset=0,
        height=0,
        width=0,
        do_rectify=False,
    )
    return build(
        store,
        "sensor_msgs/msg/CameraInfo",
        header=header(store, 0, ""),
        height=k.height,
        width=k.width,
        distortion_model=model,
        d=_f32(coeffs),
        k=K,
        r=np.zeros(9),
        p=np.zeros(12),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def rs_transform(store: Any, T: NDArray[np.float64]) -> Any:
    """``convert(rs2_extrinsics, geometry_msgs::Transform)``: translation and the quaternion of
    the (float32) rotation."""
    R = _f32(T[:3, :3])
    u, _, vt = np.linalg.svd(R)
    q = rotmat_to_quat(u @ vt)
    t = _f32(T[:3, 3])
    return build(
        store,
        "geometry_msgs/msg/Transform",
        translation=vector3(store, t),
        rotation=build(
            store,
            "geometry_msgs/msg/Quaternion",
            x=float(q[0]),
            y=float(q[1]),
            z=float(q[2]),
            w=float(q[3]),
        ),
    )


@dataclass
class RealsenseBag:
    """Messages of a librealsense recording, in the order ``ros_writer`` writes them; tests may
    drop or change some before :meth:`write`. Entries: ``(topic, msgtype, log time, message or
    raw ROS 1 bytes)``."""

    messages: list[tuple[str, str, int, Any]] = field(default_factory=list)

    @property
    def store(self) -> Any:
        return realsense_store()

    def add(self, topic: str, msgtype: str, log_time_ns: int, message: Any) -> None:
        self.messages.append((topic, msgtype, log_time_ns, message))

    def drop(self, predicate: Callable[[str], bool]) -> RealsenseBag:
        """Without the messages whose topic satisfies ``predicate``."""
        self.messages = [m for m in self.messages if not predicate(m[0])]
        return self

    def topics(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for topic, msgtype, _, _ in self.messages:
            out.setdefault(topic, msgtype)
        return out

    def write(self, path: Path, container: Literal["bag1", "mcap-ros1"] = "bag1") -> Path:
        """A ROS 1 bag (what librealsense writes), or the same messages in a ROS 1 MCAP."""
        from rosbags.rosbag1 import Writer

        store = self.store
        msgs = sorted(self.messages, key=lambda m: m[2])  # stable: ties keep the writer's order
        path.unlink(missing_ok=True)  # rewritten after a test changed some messages
        if container == "mcap-ros1":
            from mcap.writer import Writer as McapWriter

            with path.open("wb") as f:
                mw = McapWriter(f)
                mw.start(profile="ros1", library="test")
                channels = {}
                for topic, msgtype in self.topics().items():
                    text, _ = store.generate_msgdef(msgtype, ros_version=1)
                    sid = mw.register_schema(
                        msgtype.replace("/msg/", "/"), "ros1msg", text.encode()
                    )
                    channels[topic] = mw.register_channel(topic, "ros1", sid)
                for topic, msgtype, t, m in msgs:
                    raw = m if isinstance(m, bytes) else bytes(store.serialize_ros1(m, msgtype))
                    mw.add_message(channels[topic], t, raw, t)
                mw.finish()
            return path
        with Writer(path) as w:
            conns = {t: w.add_connection(t, mt, typestore=store) for t, mt in self.topics().items()}
            for topic, msgtype, t, m in msgs:
                raw = m if isinstance(m, bytes) else bytes(store.serialize_ros1(m, msgtype))
                w.write(conns[topic], t, raw)
        return path


def realsense_bag(
    color: Sequence[NDArray[np.uint8]],
    color_stamps_ns: Sequence[int],
    depth: Sequence[NDArray[np.uint16]],
    depth_stamps_ns: Sequence[int],
    *,
    color_K: CameraIntrinsics = COLOR_K,
    depth_K: CameraIntrinsics = DEPTH_K,
    T_color_depth: NDArray[np.float64] = T_COLOR_DEPTH,
    accel: Sequence[tuple[int, Sequence[float]]] = (),
    gyro: Sequence[tuple[int, Sequence[float]]] = (),
    T_color_imu: NDArray[np.float64] = T_COLOR_IMU,
    depth_units: float | None = 0.001,
    file_version: int = 3,
    pin: str = "Depth",
    framing: Literal["legacy", "current"] = "legacy",
    color_encoding: str = "rgb8",
    color_model: tuple[str, Sequence[float]] = ("Inverse Brown Conrady", (0.0,) * 5),
    depth_model: tuple[str, Sequence[float]] = ("Brown Conrady", (0.0,) * 5),
) -> RealsenseBag:
    """A librealsense recording of the given frames (colour RGB ``(H, W, 3)`` uint8 in
    ``color_encoding``, depth ``(h, w)`` uint16 in units of ``depth_units`` metres), IMU samples
    ``(stamp ns, xyz)`` (accelerometer [m/s^2] and gyroscope [rad/s] at their own rates),
    ``T_color_depth`` and ``T_color_imu`` (``p_color = T @ p_other``) as librealsense records
    them. ``depth_units=None`` leaves out the Depth Units option."""
    b = RealsenseBag()
    s = b.store
    frame_id = "0" if framing == "legacy" else "1"
    stamps = [*color_stamps_ns, *depth_stamps_ns, *(t for t, _ in accel), *(t for t, _ in gyro)]
    t_start = min(stamps) - 20_000_000 if stamps else 0

    def log_time(stamp: int, latency_ms: float) -> int:
        return stamp - t_start + round(latency_ms * 1e6)

    b.add(
        "/file_version",
        "std_msgs/msg/UInt32",
        STATIC_NS,
        build(s, "std_msgs/msg/UInt32", data=file_version),
    )

    def kv(topic: str, key: str, value: str, t: int = STATIC_NS) -> None:
        b.add(
            topic,
            "diagnostic_msgs/msg/KeyValue",
            t,
            build(s, "diagnostic_msgs/msg/KeyValue", key=key, value=value),
        )

    for key, value in (
        ("Name", "Intel RealSense D435I"),
        ("Serial Number", "036522070660"),
        ("Firmware Version", "05.13.00.50"),
        (
            "Physical Port",
            "/sys/devices/pci0000:00/0000:00:14.0/usb2/2-1/2-1:1.0/video4linux/video0",
        ),
        ("Product Id", "0B3A"),
        ("Product Line", "D400"),
        ("Usb Type Descriptor", "3.2"),
    ):
        kv(f"{DEVICE}/info", key, value)
    for sensor, name in (
        (DEPTH_SENSOR, "Stereo Module"),
        (COLOR_SENSOR, "RGB Camera"),
        (MOTION_SENSOR, "Motion Module"),
    ):
        kv(f"{DEVICE}/sensor_{sensor}/info", "Name", name)

    def stream_info(prefix: str, fps: int, encoding: str) -> None:
        b.add(
            f"{prefix}/info",
            "realsense_msgs/msg/StreamInfo",
            STATIC_NS,
            build(
                s, "realsense_msgs/msg/StreamInfo", fps=fps, encoding=encoding, is_recommended=True
            ),
        )

    if depth:
        stream_info(DEPTH, 30, "mono16")
        b.add(
            f"{DEPTH}/info/camera_info",
            "sensor_msgs/msg/CameraInfo",
            STATIC_NS,
            rs_camera_info(s, depth_K, *depth_model),
        )
    if color:
        stream_info(COLOR, 30, color_encoding)
        b.add(
            f"{COLOR}/info/camera_info",
            "sensor_msgs/msg/CameraInfo",
            STATIC_NS,
            rs_camera_info(s, color_K, *color_model),
        )
    for prefix, samples, fps in ((ACCEL, accel, 63), (GYRO, gyro, 200)):
        if not samples:
            continue
        stream_info(prefix, fps, "MOTION_XYZ32F")
        scale_bias = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0]], np.float32).ravel()
        b.add(
            f"{prefix}/imu_intrinsic",
            "realsense_msgs/msg/ImuIntrinsic",
            STATIC_NS,
            build(
                s,
                "realsense_msgs/msg/ImuIntrinsic",
                data=scale_bias,
                noise_variances=np.full(3, 1e-4, np.float32),
                bias_variances=np.full(3, 1e-6, np.float32),
            ),
        )

    def option(sensor: int, name: str, value: float, description: str) -> None:
        spelled = name.replace(" ", "_") if file_version >= 4 else name
        base = f"{DEVICE}/sensor_{sensor}/option/{spelled}"
        b.add(
            f"{base}/value",
            "std_msgs/msg/Float32",
            STATIC_NS,
            build(s, "std_msgs/msg/Float32", data=float(np.float32(value))),
        )
        b.add(
            f"{base}/description",
            "std_msgs/msg/String",
            STATIC_NS,
            build(s, "std_msgs/msg/String", data=description),
        )

    option(DEPTH_SENSOR, "Exposure", 8500.0, "Depth Exposure (usec)")
    option(
        DEPTH_SENSOR,
        "Emitter Enabled",
        1.0,
        "Emitter select, 0-disable all emitters, 1-enable laser",
    )
    if depth_units is not None:
        option(
            DEPTH_SENSOR,
            "Depth Units",
            depth_units,
            "Number of meters represented by a single depth unit",
        )
    option(COLOR_SENSOR, "Brightness", 0.0, "UVC image brightness")

    # extrinsics: T_stream_pin of every stream with frames, once, at TIME_MIN
    T_x_color = {
        "Depth": invert_pose(T_color_depth),
        "Color": np.eye(4),
        "Accel": invert_pose(T_color_imu),
        "Gyro": invert_pose(T_color_imu),
    }
    T_pin_color = T_x_color[pin]
    present = {"Depth": bool(depth), "Color": bool(color), "Accel": bool(accel), "Gyro": bool(gyro)}
    for name, prefix in STREAMS.items():
        if present[name]:
            T_stream_pin = T_x_color[name] @ invert_pose(T_pin_color)
            b.add(
                f"{prefix}/tf/0",
                "geometry_msgs/msg/Transform",
                STATIC_NS,
                rs_transform(s, T_stream_pin),
            )

    def image(
        prefix: str,
        seq: int,
        stamp: int,
        array: NDArray[Any],
        encoding: str,
        units: float,
        latency_ms: float,
    ) -> None:
        t = log_time(stamp, latency_ms)
        m = image_msg(s, stamp, array, encoding, frame_id)
        m.header.seq = seq
        raw = bytes(s.serialize_ros1(m, "sensor_msgs/msg/Image"))
        if framing == "current":
            raw += struct.pack("<f", units)
        b.add(f"{prefix}/image/data", "sensor_msgs/msg/Image", t, raw)
        meta = f"{prefix}/image/metadata"
        kv(meta, "system_time", f"{(stamp + 2_000_000) / 1e6:.6f}", t)
        kv(meta, "timestamp_domain", "Global Time", t)
        kv(meta, "Frame Counter", str(seq), t)

    for i, (rgb, stamp) in enumerate(zip(color, color_stamps_ns, strict=True)):
        image(COLOR, i + 1, stamp, _encode_color(rgb, color_encoding), color_encoding, 0.0, 9.0)
    for i, (mm, stamp) in enumerate(zip(depth, depth_stamps_ns, strict=True)):
        image(DEPTH, i + 1, stamp, np.asarray(mm, np.uint16), "mono16", depth_units or 0.0, 6.0)
    for prefix, samples in ((ACCEL, accel), (GYRO, gyro)):
        for i, (stamp, xyz) in enumerate(samples):
            a = xyz if prefix == ACCEL else (0.0, 0.0, 0.0)
            g = xyz if prefix == GYRO else (0.0, 0.0, 0.0)
            m = imu_msg(s, stamp, _f32(g), _f32(a), frame_id)
            m.header.seq = i + 1
            t = log_time(stamp, 1.0)
            b.add(f"{prefix}/imu/data", "sensor_msgs/msg/Imu", t, m)
            kv(f"{prefix}/imu/metadata", "timestamp_domain", "Global Time", t)
    return b


def _encode_color(rgb: NDArray[np.uint8], encoding: str) -> NDArray[np.uint8]:
    a = np.asarray(rgb, np.uint8)
    if encoding == "rgb8":
        return a
    if encoding == "bgr8":
        return np.ascontiguousarray(a[..., ::-1])
    if encoding in ("YUYV", "yuv422"):
        # BT.601 studio range, what cameras send and librealsense's and OpenCV's 4:2:2 unpacking read
        m = np.array(
            [[65.481, 128.553, 24.966], [-37.797, -74.203, 112.0], [112.0, -93.786, -18.214]]
        )
        yuv = np.clip(np.rint(a.astype(float) @ m.T / 255.0 + [16.0, 128.0, 128.0]), 0, 255)
        y, u, v = (yuv[..., i].astype(np.uint8) for i in range(3))
        u2 = ((u[:, 0::2].astype(np.uint16) + u[:, 1::2]) // 2).astype(np.uint8)
        v2 = ((v[:, 0::2].astype(np.uint16) + v[:, 1::2]) // 2).astype(np.uint8)
        out = np.empty((a.shape[0], a.shape[1], 2), np.uint8)
        out[..., 0] = y
        if encoding == "YUYV":  # Y0 U Y1 V
            out[:, 0::2, 1], out[:, 1::2, 1] = u2, v2
        else:  # UYVY: U Y0 V Y1
            out[..., 1] = y
            out[:, 0::2, 0], out[:, 1::2, 0] = u2, v2
        return out
    msg = f"fixture cannot encode {encoding!r}"
    raise ValueError(msg)


def synthetic_frames(
    n: int = 3, *, seed: int = 0, t0_ns: int = 1_700_000_000_000_000_000
) -> tuple[list[NDArray[np.uint8]], list[int], list[NDArray[np.uint16]], list[int]]:
    """``n`` random colour images (COLOR_K size) and depth images (DEPTH_K size, mm, a few
    invalid zeros) at 30 Hz, depth stamped 1 ms after colour, as a D435i's global time."""
    rng = np.random.default_rng(seed)
    color, depth, cs, ds = [], [], [], []
    for i in range(n):
        color.append(rng.integers(0, 256, (COLOR_K.height, COLOR_K.width, 3), dtype=np.uint8))
        mm = rng.integers(600, 3000, (DEPTH_K.height, DEPTH_K.width)).astype(np.uint16)
        mm[:3, :7] = 0
        depth.append(mm)
        cs.append(t0_ns + i * 33_333_333)
        ds.append(t0_ns + i * 33_333_333 + 1_000_000)
    return color, cs, depth, ds


def imu_samples(
    start_ns: int, end_ns: int, rate_hz: float, f: Callable[[int], Sequence[float]]
) -> list[tuple[int, Sequence[float]]]:
    step = round(1e9 / rate_hz)
    return [(t, f(t)) for t in range(start_ns, end_ns, step)]
