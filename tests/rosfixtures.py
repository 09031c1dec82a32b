"""Test helpers: write tiny logs in every container vico reads (ROS 2 MCAP, ROS 1 MCAP, ROS 1 bag,
ROS 2 sqlite3 / mcap bag folders) with rosbags' writers and serializers, independent of vico's writer."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vico.datasets.types import CameraIntrinsics

CONTAINERS = ("mcap-ros2", "mcap-ros1", "bag1", "bag2-sqlite3", "bag2-mcap")

# the small camera of the reader tests
W, H = 32, 24
T0 = 1_600_000_000_000_000_000
DT = 33_333_333
K = CameraIntrinsics(W, H, 30.0, 30.0, 15.5, 11.5)


_TF_MESSAGE = "geometry_msgs/TransformStamped[] transforms\n"


def typestore(ros1: bool) -> Any:
    """rosbags' ROS 1 Noetic or ROS 2 Humble store (the ROS 1 one plus tf2_msgs/TFMessage)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(get_types_from_msg(_TF_MESSAGE, "tf2_msgs/msg/TFMessage"))
    return store


def build(store: Any, msgtype: str, **values: Any) -> Any:
    """A rosbags message of ``msgtype``; ``seq`` and ROS 1 upper-case CameraInfo names filled in."""
    cls = store.types[msgtype]
    names = {f.name for f in dataclasses.fields(cls)} - {"__msgtype__"}
    out = {}
    for name in names:
        low = name.lower()
        if name in values:
            out[name] = values[name]
        elif low in values:
            out[name] = values[low]
        elif name == "seq":
            out[name] = 0
        else:
            msg = f"missing field {name!r} for {msgtype}"
            raise KeyError(msg)
    return cls(**out)


def header(store: Any, stamp_ns: int, frame_id: str) -> Any:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return build(
        store,
        "std_msgs/msg/Header",
        stamp=build(store, "builtin_interfaces/msg/Time", sec=sec, nanosec=nsec),
        frame_id=frame_id,
    )


def image_msg(
    store: Any, stamp_ns: int, array: NDArray[Any], encoding: str, frame_id: str = "cam"
) -> Any:
    a = np.ascontiguousarray(array)
    height, width = a.shape[:2]
    step = a.strides[0]
    return build(
        store,
        "sensor_msgs/msg/Image",
        header=header(store, stamp_ns, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=np.frombuffer(a.tobytes(), np.uint8),
    )


def compressed_msg(store: Any, stamp_ns: int, fmt: str, data: bytes, frame_id: str = "cam") -> Any:
    return build(
        store,
        "sensor_msgs/msg/CompressedImage",
        header=header(store, stamp_ns, frame_id),
        format=fmt,
        data=np.frombuffer(data, np.uint8),
    )


def camera_info_msg(
    store: Any, stamp_ns: int, width: int, height: int, fx: float, fy: float, cx: float, cy: float
) -> Any:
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
        header=header(store, stamp_ns, "cam"),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]),
        r=np.eye(3).reshape(-1),
        p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0]),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def vector3(store: Any, v: Any) -> Any:
    return build(store, "geometry_msgs/msg/Vector3", x=float(v[0]), y=float(v[1]), z=float(v[2]))


def imu_msg(store: Any, stamp_ns: int, gyro: Any, accel: Any, frame_id: str = "imu") -> Any:
    return build(
        store,
        "sensor_msgs/msg/Imu",
        header=header(store, stamp_ns, frame_id),
        orientation=build(store, "geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.array([-1.0] + [0.0] * 8),
        angular_velocity=vector3(store, gyro),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vector3(store, accel),
        linear_acceleration_covariance=np.zeros(9),
    )


def pose(store: Any, p: Any, q: Any) -> Any:
    return build(
        store,
        "geometry_msgs/msg/Pose",
        position=build(
            store, "geometry_msgs/msg/Point", x=float(p[0]), y=float(p[1]), z=float(p[2])
        ),
        orientation=build(
            store,
            "geometry_msgs/msg/Quaternion",
            x=float(q[0]),
            y=float(q[1]),
            z=float(q[2]),
            w=float(q[3]),
        ),
    )


def transform_stamped(store: Any, stamp_ns: int, parent: str, child: str, p: Any, q: Any) -> Any:
    return build(
        store,
        "geometry_msgs/msg/TransformStamped",
        header=header(store, stamp_ns, parent),
        child_frame_id=child,
        transform=build(
            store,
            "geometry_msgs/msg/Transform",
            translation=vector3(store, p),
            rotation=build(
                store,
                "geometry_msgs/msg/Quaternion",
                x=float(q[0]),
                y=float(q[1]),
                z=float(q[2]),
                w=float(q[3]),
            ),
        ),
    )


def pose_message(store: Any, msgtype: str, stamp_ns: int, p: Any, q: Any) -> Any:
    """A pose-carrying message of one of the ground-truth types vico reads."""
    kind = msgtype.split("/")[-1]
    if kind == "PoseStamped":
        return build(
            store, msgtype, header=header(store, stamp_ns, "world"), pose=pose(store, p, q)
        )
    if kind == "PoseWithCovarianceStamped":
        pwc = build(
            store,
            "geometry_msgs/msg/PoseWithCovariance",
            pose=pose(store, p, q),
            covariance=np.zeros(36),
        )
        return build(store, msgtype, header=header(store, stamp_ns, "world"), pose=pwc)
    if kind == "Odometry":
        pwc = build(
            store,
            "geometry_msgs/msg/PoseWithCovariance",
            pose=pose(store, p, q),
            covariance=np.zeros(36),
        )
        zero = vector3(store, (0, 0, 0))
        twc = build(
            store,
            "geometry_msgs/msg/TwistWithCovariance",
            twist=build(store, "geometry_msgs/msg/Twist", linear=zero, angular=zero),
            covariance=np.zeros(36),
        )
        return build(
            store,
            msgtype,
            header=header(store, stamp_ns, "world"),
            child_frame_id="body",
            pose=pwc,
            twist=twc,
        )
    if kind == "TransformStamped":
        return transform_stamped(store, stamp_ns, "world", "body", p, q)
    if kind == "TFMessage":
        return build(
            store,
            msgtype,
            transforms=[transform_stamped(store, stamp_ns, "world", "camera_gt", p, q)],
        )
    raise KeyError(msgtype)


@dataclass
class LogBuilder:
    """Collects messages, then writes them into any container (rosbags serializers, not vico's)."""

    container: str
    messages: list[tuple[str, str, int, Any]] = field(default_factory=list)

    @property
    def ros1(self) -> bool:
        return self.container in ("mcap-ros1", "bag1")

    @property
    def store(self) -> Any:
        return typestore(self.ros1)

    def add(self, topic: str, msgtype: str, log_time_ns: int, message: Any) -> None:
        self.messages.append((topic, msgtype, log_time_ns, message))

    def write(self, path: Path, *, mcap_compression: str = "zstd") -> Path:
        """Write the log; ``mcap_compression`` (``zstd``, ``lz4`` or ``none``) is the MCAP
        containers' chunk compression."""
        store = self.store
        msgs = sorted(self.messages, key=lambda m: m[2])
        topics: dict[str, str] = {}
        for topic, msgtype, _, _ in msgs:
            topics.setdefault(topic, msgtype)
        if self.container in ("mcap-ros2", "mcap-ros1"):
            from mcap.writer import CompressionType, Writer

            with path.open("wb") as f:
                w = Writer(f, compression=CompressionType[mcap_compression.upper()])
                w.start(profile="ros1" if self.ros1 else "ros2", library="test")
                channels = {}
                for topic, msgtype in topics.items():
                    text, _ = store.generate_msgdef(msgtype, ros_version=1 if self.ros1 else 2)
                    name = msgtype.replace("/msg/", "/") if self.ros1 else msgtype
                    sid = w.register_schema(
                        name, "ros1msg" if self.ros1 else "ros2msg", text.encode()
                    )
                    channels[topic] = w.register_channel(topic, "ros1" if self.ros1 else "cdr", sid)
                for topic, msgtype, t, m in msgs:
                    data = (
                        store.serialize_ros1(m, msgtype)
                        if self.ros1
                        else store.serialize_cdr(m, msgtype)
                    )
                    w.add_message(channels[topic], t, bytes(data), t)
                w.finish()
            return path
        if self.container == "bag1":
            from rosbags.rosbag1 import Writer as Writer1

            with Writer1(path) as w1:
                conns = {t: w1.add_connection(t, mt, typestore=store) for t, mt in topics.items()}
                for topic, msgtype, t, m in msgs:
                    w1.write(conns[topic], t, store.serialize_ros1(m, msgtype))
            return path
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if self.container == "bag2-mcap" else StoragePlugin.SQLITE3
        with Writer2(path, version=8, storage_plugin=plugin) as w2:
            conns = {t: w2.add_connection(t, mt, typestore=store) for t, mt in topics.items()}
            for topic, msgtype, t, m in msgs:
                w2.write(conns[topic], t, store.serialize_cdr(m, msgtype))
        return path


def rng_images(seed: int = 0) -> tuple[NDArray[np.uint8], NDArray[np.uint16]]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    mm = rng.integers(300, 5000, (H, W)).astype(np.uint16)
    mm[0, :5] = 0  # invalid pixels
    return rgb, mm


def sensor_log(
    container: str, n: int = 4, *, seed: int = 0
) -> tuple[LogBuilder, list[np.ndarray], list[np.ndarray]]:
    b = LogBuilder(container)
    s = b.store
    rgbs, depths = [], []
    for i in range(n):
        rgb, mm = rng_images(seed + i)
        t = T0 + i * DT
        rgbs.append(rgb)
        depths.append(mm)
        b.add(
            "/camera/color/camera_info",
            "sensor_msgs/msg/CameraInfo",
            t,
            camera_info_msg(s, t, W, H, K.fx, K.fy, K.cx, K.cy),
        )
        b.add(
            "/camera/color/image_raw",
            "sensor_msgs/msg/Image",
            t + 2_000_000,
            image_msg(s, t, rgb, "rgb8"),
        )
        b.add(
            "/camera/aligned_depth_to_color/image_raw",
            "sensor_msgs/msg/Image",
            t + 3_000_000,
            image_msg(s, t + 1_000_000, mm, "16UC1"),
        )
        b.add(
            "/ground_truth/pose",
            "geometry_msgs/msg/PoseStamped",
            t,
            pose_message(s, "geometry_msgs/msg/PoseStamped", t, (i * 0.1, 0, 1), (0, 0, 0, 1)),
        )
    for j in range(6 * n):
        t = T0 + j * 5_000_000
        b.add(
            "/camera/imu", "sensor_msgs/msg/Imu", t, imu_msg(s, t, (0.01 * j, 0, 0), (0, 0, 9.81))
        )
    return b, rgbs, depths


def log_path(tmp_path: Path, container: str, name: str = "log") -> Path:
    suffix = {"mcap-ros2": ".mcap", "mcap-ros1": ".mcap", "bag1": ".bag"}.get(container, "")
    return tmp_path / f"{name}{suffix}"
