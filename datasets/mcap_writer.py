"""Writing ROS 2 MCAP logs with standard messages, plus vico's metadata records.

What vico writes (synthetic logs, replay outputs) is plain ROS 2 MCAP: `sensor_msgs/msg/Image`,
`CameraInfo`, `Imu`, `tf2_msgs/msg/TFMessage`, `geometry_msgs/msg/PoseStamped`, ... so that
vico, rosbags, evo and Foxglove read it. vico's extras (marker map, camera-IMU extrinsics,
free-form info) go into MCAP metadata records.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer
from numpy.typing import ArrayLike, NDArray

from .codecs import encode_depth_16uc1
from .errors import LogError
from .geometry import pose_to_pq
from .logs import METADATA_INFO, METADATA_MARKER_MAP, METADATA_T_CAM_IMU  # names vico writes
from .rosmsg import encode_pose_stamped, encode_tf_message
from .types import CameraIntrinsics, MarkerMap

__all__ = [
    "METADATA_INFO",
    "METADATA_MARKER_MAP",
    "METADATA_T_CAM_IMU",
    "McapLogWriter",
    "ros2_msgdef",
]

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}

_IMAGE_LAYOUT: dict[str, tuple[np.dtype[Any], int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "rgba8": (np.dtype(np.uint8), 4),
    "bgra8": (np.dtype(np.uint8), 4),
    "mono8": (np.dtype(np.uint8), 1),
    "mono16": (np.dtype(np.uint16), 1),
    "16UC1": (np.dtype(np.uint16), 1),
    "32FC1": (np.dtype(np.float32), 1),
}


@cache
def ros2_msgdef(msgtype: str) -> str:
    """The ROS 2 message definition text (with its dependencies) of ``pkg/msg/Type``."""
    from .ros2_msgdefs import MSGDEFS

    known = MSGDEFS.get(msgtype)
    if known is not None:
        return known
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    try:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
    except Exception as exc:
        msg = f"unknown ROS 2 message type {msgtype!r}"
        raise LogError(msg) from exc
    return str(text)


def _stamp(stamp_ns: int) -> dict[str, int]:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": _stamp(stamp_ns), "frame_id": frame_id}


def _vector3(v: ArrayLike) -> dict[str, float]:
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return {"x": x, "y": y, "z": z}


class McapLogWriter:
    """A ROS 2 MCAP log, written atomically: the file appears when the writer closes cleanly.

    Use as a context manager; an exception inside the block leaves nothing behind. Message
    ``log_time`` is the header stamp unless given.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: str = "zstd",
        chunk_size: int = 4 * 1024 * 1024,
        overwrite: bool = True,
    ) -> None:
        self.path = Path(path)
        if compression not in _COMPRESSION:
            msg = f"{self.path}: unknown compression {compression!r} (valid: {', '.join(_COMPRESSION)})"
            raise LogError(msg)
        if self.path.exists() and not overwrite:
            msg = f"{self.path}: already exists"
            raise LogError(msg)
        if not self.path.parent.is_dir():
            msg = f"{self.path}: the folder {self.path.parent} does not exist"
            raise LogError(msg)
        try:
            fd, tmp = tempfile.mkstemp(
                prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent
            )
        except OSError as exc:
            msg = f"{self.path}: cannot write ({exc.strerror})"
            raise LogError(msg) from None
        self._tmp = Path(tmp)
        self._file = os.fdopen(fd, "wb")
        self._writer = Ros2Writer(
            self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression]
        )
        self._schemas: dict[str, Any] = {}
        self._closed = False
        self.message_count = 0

    # -- context manager
    def __enter__(self) -> McapLogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._tmp.chmod(0o644)
            self._tmp.replace(self.path)
        except BaseException:
            self._discard()
            raise

    def abort(self) -> None:
        """Drop everything written so far."""
        if self._closed:
            return
        self._closed = True
        self._discard()

    def _discard(self) -> None:
        with contextlib.suppress(Exception):
            self._file.close()
        with contextlib.suppress(FileNotFoundError):
            self._tmp.unlink()

    # -- generic
    def write(self, topic: str, msgtype: str, message: dict[str, Any], log_time_ns: int) -> None:
        """Write one message of ROS 2 type ``msgtype`` (e.g. ``sensor_msgs/msg/Image``)."""
        if self._closed:
            msg = f"{self.path}: writer is closed"
            raise LogError(msg)
        schema = self._schemas.get(msgtype)
        if schema is None:
            schema = self._writer.register_msgdef(msgtype, ros2_msgdef(msgtype))
            self._schemas[msgtype] = schema
        t = int(log_time_ns)
        self._writer.write_message(topic, schema, message, log_time=t, publish_time=t)
        self.message_count += 1

    def write_cdr(self, topic: str, msgtype: str, data: bytes, log_time_ns: int) -> None:
        """Write one message already serialized as ROS 2 CDR (see the encoders of ``rosmsg``)."""
        self.write_cdr_on(self.cdr_channel(topic, msgtype), data, log_time_ns)

    def cdr_channel(self, topic: str, msgtype: str) -> int:
        """The id of ``topic``'s CDR channel of type ``msgtype`` (registered on first use)."""
        if self._closed:
            msg = f"{self.path}: writer is closed"
            raise LogError(msg)
        schema = self._schemas.get(msgtype)
        if schema is None:
            schema = self._writer.register_msgdef(msgtype, ros2_msgdef(msgtype))
            self._schemas[msgtype] = schema
        channels = self._writer._channel_ids  # shared with the generic path: one channel per topic
        if topic not in channels:
            channels[topic] = self._writer._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=schema.id
            )
        return int(channels[topic])

    def write_cdr_on(self, channel: int, data: bytes, log_time_ns: int) -> None:
        """Write one CDR message on a channel from :meth:`cdr_channel` (for long series)."""
        if self._closed:
            msg = f"{self.path}: writer is closed"
            raise LogError(msg)
        t = int(log_time_ns)
        self._writer._writer.add_message(
            channel_id=channel, log_time=t, data=data, publish_time=t, sequence=0
        )
        self.message_count += 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record (string keys and values)."""
        self._writer._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def set_marker_map(self, marker_map: MarkerMap) -> None:
        self.add_metadata(METADATA_MARKER_MAP, {"yaml": marker_map.to_yaml()})

    def set_T_cam_imu(self, T_cam_imu: ArrayLike) -> None:
        """The camera-IMU extrinsics: maps points of the IMU frame into the camera frame."""
        T = np.asarray(T_cam_imu, dtype=float).reshape(4, 4)
        self.add_metadata(METADATA_T_CAM_IMU, {"matrix": json.dumps(T.tolist())})

    # -- typed messages
    def write_image(
        self,
        topic: str,
        stamp_ns: int,
        image: NDArray[Any],
        *,
        encoding: str = "rgb8",
        frame_id: str = "camera_color_optical_frame",
        log_time_ns: int | None = None,
    ) -> None:
        """A ``sensor_msgs/msg/Image`` of the array ``image`` in ``encoding``."""
        layout = _IMAGE_LAYOUT.get(encoding)
        if layout is None:
            msg = f"cannot write image encoding {encoding!r} (valid: {', '.join(_IMAGE_LAYOUT)})"
            raise LogError(msg)
        dtype, channels = layout
        array = np.ascontiguousarray(image, dtype=dtype.newbyteorder("<"))
        if array.ndim == 2:
            array = array[:, :, None]
        if array.ndim != 3 or array.shape[2] != channels:
            msg = f"image of shape {np.shape(image)} does not fit encoding {encoding!r}"
            raise LogError(msg)
        height, width = array.shape[:2]
        self.write(
            topic,
            "sensor_msgs/msg/Image",
            {
                "header": _header(stamp_ns, frame_id),
                "height": height,
                "width": width,
                "encoding": encoding,
                "is_bigendian": 0,
                "step": width * channels * dtype.itemsize,
                "data": array.tobytes(),
            },
            stamp_ns if log_time_ns is None else log_time_ns,
        )

    def write_depth(
        self,
        topic: str,
        stamp_ns: int,
        depth_m: NDArray[np.float32],
        *,
        encoding: str = "16UC1",
        frame_id: str = "camera_color_optical_frame",
        log_time_ns: int | None = None,
    ) -> None:
        """A depth image [m, NaN invalid] as ``16UC1`` (mm, 0 invalid) or ``32FC1`` (m, NaN invalid)."""
        if encoding == "16UC1":
            data: NDArray[Any] = encode_depth_16uc1(depth_m)
        elif encoding == "32FC1":
            data = np.asarray(depth_m, dtype=np.float32)
        else:
            msg = f"depth is written as 16UC1 or 32FC1, not {encoding!r}"
            raise LogError(msg)
        self.write_image(
            topic, stamp_ns, data, encoding=encoding, frame_id=frame_id, log_time_ns=log_time_ns
        )

    def write_compressed_image(
        self,
        topic: str,
        stamp_ns: int,
        fmt: str,
        data: bytes,
        *,
        frame_id: str = "camera_color_optical_frame",
        log_time_ns: int | None = None,
    ) -> None:
        """A ``sensor_msgs/msg/CompressedImage`` with ``format`` ``fmt`` (jpeg, png, compressedDepth)."""
        self.write(
            topic,
            "sensor_msgs/msg/CompressedImage",
            {"header": _header(stamp_ns, frame_id), "format": fmt, "data": bytes(data)},
            stamp_ns if log_time_ns is None else log_time_ns,
        )

    def write_camera_info(
        self,
        topic: str,
        stamp_ns: int,
        intrinsics: CameraIntrinsics,
        *,
        frame_id: str = "camera_color_optical_frame",
        log_time_ns: int | None = None,
    ) -> None:
        """A ``sensor_msgs/msg/CameraInfo`` of the pinhole intrinsics."""
        k = intrinsics
        self.write(
            topic,
            "sensor_msgs/msg/CameraInfo",
            {
                "header": _header(stamp_ns, frame_id),
                "height": k.height,
                "width": k.width,
                "distortion_model": k.distortion_model,
                "d": [float(v) for v in k.distortion],
                "k": [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "p": [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
                "binning_x": 0,
                "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
            },
            stamp_ns if log_time_ns is None else log_time_ns,
        )

    def write_imu(
        self,
        topic: str,
        stamp_ns: int,
        gyro_rad_s: ArrayLike,
        accel_m_s2: ArrayLike,
        *,
        frame_id: str = "imu",
        gyro_variance: float = 0.0,
        accel_variance: float = 0.0,
        log_time_ns: int | None = None,
    ) -> None:
        """A ``sensor_msgs/msg/Imu`` without orientation (orientation_covariance[0] = -1)."""
        self.write(
            topic,
            "sensor_msgs/msg/Imu",
            {
                "header": _header(stamp_ns, frame_id),
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,
                "angular_velocity": _vector3(gyro_rad_s),
                "angular_velocity_covariance": (np.eye(3) * gyro_variance).reshape(-1).tolist(),
                "linear_acceleration": _vector3(accel_m_s2),
                "linear_acceleration_covariance": (np.eye(3) * accel_variance).reshape(-1).tolist(),
            },
            stamp_ns if log_time_ns is None else log_time_ns,
        )

    def write_pose(
        self,
        topic: str,
        stamp_ns: int,
        T_world_body: ArrayLike,
        *,
        frame_id: str = "world",
        log_time_ns: int | None = None,
    ) -> None:
        """A ``geometry_msgs/msg/PoseStamped``."""
        p, q = pose_to_pq(np.asarray(T_world_body, dtype=float))
        self.write_cdr(
            topic,
            "geometry_msgs/msg/PoseStamped",
            encode_pose_stamped(stamp_ns, frame_id, p, q),
            stamp_ns if log_time_ns is None else log_time_ns,
        )

    def write_tf(
        self,
        stamp_ns: int,
        transforms: list[tuple[str, str, ArrayLike]],
        *,
        static: bool = False,
        log_time_ns: int | None = None,
    ) -> None:
        """A ``tf2_msgs/msg/TFMessage`` on ``/tf`` (or ``/tf_static``): ``(parent, child, T_parent_child)``."""
        entries = []
        for parent, child, T in transforms:
            p, q = pose_to_pq(np.asarray(T, dtype=float))
            entries.append((stamp_ns, parent, child, p, q))
        self.write_cdr(
            "/tf_static" if static else "/tf",
            "tf2_msgs/msg/TFMessage",
            encode_tf_message(entries),
            stamp_ns if log_time_ns is None else log_time_ns,
        )
