"""librealsense recorder bags: the ``.bag`` files ``realsense-viewer`` and ``rs2::recorder`` write.

Pure functions over a log's topic table and decoded messages (no reader here): detect the
layout, map its topics to vico's streams, and turn its extrinsics, depth units and camera_info
into vico's conventions. :class:`~vico.datasets.reader_ros.RosLog` uses them.

The format, as librealsense's own source defines it (``src/media/readme.md``, the topic helpers
of ``src/media/ros/ros_file_format.h``, ``ros_writer.cpp`` / ``ros_writer.h`` which write it,
``ros_reader.cpp`` which reads it back, ``src/device.cpp`` for the extrinsics, and the message
headers of ``third-party/realsense-file/rosbag/msgs``):

* A ROS 1 bag. Newer librealsense versions also write the same topics into a ROS 2 sqlite3 bag
  (``ros2_reader``); nothing below depends on the container.
* ``/file_version`` (``std_msgs/UInt32``), one message: 2 and 3 (``ros_file_format.h``'s
  ``get_file_version`` of older releases), 4 (``ROS_FILE_WITH_RECOMMENDED_PROCESSING_BLOCKS``,
  newer ones). Version 1 files used other topics (``legacy_file_format``) and are not read here.
* Every topic of the device is under ``/device_<d>/`` (``d`` is always 0), sensors under
  ``/device_<d>/sensor_<s>/``, streams under ``/device_<d>/sensor_<s>/<Stream>_<i>/`` where
  ``<Stream>`` is ``rs2_stream_to_string`` (``Depth``, ``Color``, ``Infrared``, ``Fisheye``,
  ``Gyro``, ``Accel``, ``Pose``, ...) and ``i`` the stream index (``Infrared_1``,
  ``Infrared_2``; ``Depth_0``, ``Color_0``, ``Accel_0``, ``Gyro_0``). On a D435i the depth
  sensor ("Stereo Module") is ``sensor_0``, the colour sensor ("RGB Camera") ``sensor_1`` and
  the motion module ``sensor_2``, but nothing here relies on the sensor numbers.
* Device and sensor information: ``/device_<d>/info`` and ``/device_<d>/sensor_<s>/info``,
  ``diagnostic_msgs/KeyValue``, one message per ``rs2_camera_info`` (``Name``,
  ``Serial Number``, ``Product Id``, ...).
* Per stream: ``.../<Stream>_<i>/info`` (``realsense_msgs/StreamInfo``: ``uint32 fps``,
  ``string encoding``, ``bool is_recommended``); video streams ``.../info/camera_info``
  (``sensor_msgs/CameraInfo`` with only ``width``, ``height``, ``K`` (fx, ppx, fy, ppy),
  ``D`` (the five ``rs2_intrinsics`` coefficients) and ``distortion_model`` =
  ``rs2_distortion_to_string``: ``"None"``, ``"Brown Conrady"``, ``"Inverse Brown Conrady"``,
  ``"Modified Brown Conrady"``, ``"Ftheta"``, ``"Kannala Brandt4"``; ``R``, ``P`` and the
  header are left zero); motion streams ``.../imu_intrinsic`` (``realsense_msgs/ImuIntrinsic``:
  ``float32[12] data`` a 3x4 row-major scale/bias matrix, ``float32[3] noise_variances``,
  ``float32[3] bias_variances``; the readme says ``info/imu_intrinsic`` but ``ros_file_format.h``
  writes ``imu_intrinsic``).
* Frames: ``.../<Stream>_<i>/image/data`` (``sensor_msgs/Image``) with ``.../image/metadata``
  (``KeyValue``: ``system_time``, ``timestamp_domain`` and every supported
  ``rs2_frame_metadata_value``), and ``.../<Stream>_<i>/imu/data`` (``sensor_msgs/Imu``) with
  ``.../imu/metadata``. Accelerometer and gyroscope are two streams at their own rates
  (``Accel_0``: ``linear_acceleration`` only, ``Gyro_0``: ``angular_velocity`` only; the other
  fields are left zero), so vico unites them as it does realsense-ros' ``accel/sample`` and
  ``gyro/sample``.
* Stamps (``write_video_frame`` / ``write_motion_frame``): ``header.stamp`` is the frame
  timestamp (``get_frame_timestamp``, milliseconds in the frame's timestamp domain: hardware
  clock, or "global time" close to the host's clock), ``header.seq`` the frame number. The bag's
  record (log) time is something else: the capture time since recording started, and
  ``ros::TIME_MIN`` (1 ns) for the static description (info, stream info, camera_info,
  extrinsics, the initial option values, ``/file_version``). So vico stamps frames by their
  header, which is what librealsense's ``ros_reader`` does too.
* ``header.frame_id`` is no frame name. Older writers put ``"0"`` there (a placeholder that
  ``ros_writer.cpp`` marks for correction). Newer ones reuse the field as a version marker (``header.version``
  in librealsense's ``std_msgs/Header.h``) and write ``"1"``; with ``"1"``, their
  ``sensor_msgs/Image`` serializer appends a ``float32 depth_units`` after ``data`` (the
  depth frame's metres per unit, 0 on other streams) while the connection still declares the
  standard ``sensor_msgs/Image`` definition and md5. A strict ROS 1 decoder therefore sees 4
  bytes too many in such an image: :func:`split_ros1_image` takes them off.
* Image encodings (``convert(rs2_format, string&)`` in ``ros_file_format.h``): Z16 depth is
  ``mono16``; RGB8 / BGR8 / RGBA8 / BGRA8 colour are ``rgb8`` / ``bgr8`` / ``rgba8`` / ``bgra8``;
  Y8 and Y16 (infrared) are ``8UC1`` and ``16UC1``; RAW8 is ``mono8``; UYVY is ``yuv422``;
  every other format is its ``rs2_format_to_string`` name, e.g. ``YUYV``.
* Extrinsics (``write_extrinsics``): once per stream, on ``.../<Stream>_<i>/tf/<group>``, a
  ``geometry_msgs/Transform`` (no header). ``<group>`` is the index of the stream's extrinsics
  group, not a stream: every stream of a group is registered against the group's first stream,
  its "pin" stream (``device::register_stream_to_extrinsic_group``), and the message is
  ``device::get_extrinsics(stream)`` = ``try_fetch_extrinsics(pin, stream)``, the extrinsics
  *from the pin stream to this stream*. The readme says the same: "Extrinsic transformation
  between some point of reference (indexed by group_index) to the stream in the topic". An
  ``rs2_extrinsics`` from A to B maps a point of A into B (``rs2_transform_point_to_point``:
  ``p_B = R p_A + t``, ``R`` stored column-major); ``convert(rs2_extrinsics, Transform)`` copies
  ``t`` and writes the quaternion of that ``R`` (``rot2quat``, whose inverse ``quat2rot`` is
  the usual Hamilton quaternion-to-matrix). So the transform on ``<Stream>/tf/<g>`` is
  ``T_stream_pin`` (``p_stream = T @ p_pin``), and between two streams of one group
  ``T_a_b = T_a_pin @ inv(T_b_pin)``. On D400 cameras the pin of group 0 is usually the depth
  stream (its own transform the identity), but readers must not assume it.
* Options (version 3 and up): ``/device_<d>/sensor_<s>/option/<name>/value``
  (``std_msgs/Float32``, the value at the start and again whenever it changes) and
  ``.../option/<name>/description`` (``std_msgs/String``, once). ``<name>`` is
  ``rs2_option_to_string``, e.g. ``Depth Units``; version-4 writers replace its spaces by
  underscores (``Depth_Units``) and ``ros_reader`` accepts both. ``Depth Units`` of the depth
  sensor is the number of metres per unit of the Z16 depth image.
* Depth units without that option: librealsense documents no default for recordings. Its
  ROS 1 reader leaves the units of such a file's depth frames unset (zero, unless the newer
  writer's per-image ``depth_units`` says otherwise) and its ROS 2 reader assumes 0.01 for
  depth sensors without the option. So vico does not guess 0.001 (the usual D400 value):
  :func:`depth_units` is an error "unknown depth units" unless the user gives the scale.

What vico reads and how (:func:`map_layout`): the ``Color`` and ``Depth`` image streams, their
camera_info, the ``Accel`` and ``Gyro`` streams as one IMU, the extrinsics of those streams, and
``Depth Units`` of the depth stream's sensor. ``T_color_depth`` (``p_color = T @ p_depth``)
and ``T_cam_imu`` (colour from gyroscope, the frame of vico's united IMU samples) come from the
extrinsics as above. The librealsense distortion models map onto OpenCV's ``plumb_bob`` (what
vico's depth registration and localizers use) when they agree with it
(:func:`intrinsics_from_camera_info`).
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import DataError, LogError
from .geometry import invert_pose, pose_from_pq
from .types import CameraIntrinsics

__all__ = [
    "LAYOUT_NAME",
    "Layout",
    "StreamId",
    "T_color_depth",
    "T_color_imu",
    "decode_yuv422",
    "depth_units",
    "extrinsic",
    "file_version",
    "intrinsics_from_camera_info",
    "is_librealsense",
    "map_layout",
    "parse_stream_topic",
    "split_ros1_image",
    "stream_to_pin",
    "transform_matrix",
]

F64 = NDArray[np.float64]

LAYOUT_NAME = "librealsense recorder bag"
FILE_VERSION_TOPIC = "/file_version"
#: the file versions whose topics this module knows (1 is the legacy layout)
MIN_FILE_VERSION = 2
DEPTH_UNITS_OPTION = "Depth Units"

_IMAGE = "sensor_msgs/msg/Image"
_IMU = "sensor_msgs/msg/Imu"
_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
_TRANSFORM = "geometry_msgs/msg/Transform"
_FLOAT32 = "std_msgs/msg/Float32"
_UINT32 = "std_msgs/msg/UInt32"

_STREAM_TOPIC = re.compile(
    r"^/device_(?P<device>\d+)/sensor_(?P<sensor>\d+)/(?P<stream>[^/]+)_(?P<index>\d+)"
    r"(?:/(?P<rest>.+))?$"
)
_TF_REST = re.compile(r"^tf/(?P<group>\d+)$")


def _normalized(msgtype: str) -> str:
    """``sensor_msgs/Image`` -> ``sensor_msgs/msg/Image``."""
    parts = str(msgtype).split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else str(msgtype)


def _types(topics: Mapping[str, str] | Iterable[tuple[str, str]]) -> dict[str, str]:
    items = topics.items() if isinstance(topics, Mapping) else topics
    return {str(name): _normalized(msgtype) for name, msgtype in items}


@dataclass(frozen=True, order=True)
class StreamId:
    """One librealsense stream: ``/device_<device>/sensor_<sensor>/<stream>_<index>``."""

    device: int
    sensor: int
    stream: str  # rs2_stream_to_string: "Depth", "Color", "Infrared", "Accel", "Gyro", ...
    index: int

    @property
    def prefix(self) -> str:
        return f"/device_{self.device}/sensor_{self.sensor}/{self.stream}_{self.index}"

    @property
    def sensor_prefix(self) -> str:
        return f"/device_{self.device}/sensor_{self.sensor}"

    def __str__(self) -> str:
        return self.prefix


def parse_stream_topic(topic: str) -> tuple[StreamId, str] | None:
    """``(stream, rest)`` of a stream topic (``rest`` is e.g. ``image/data``, ``info``,
    ``info/camera_info``, ``tf/0``; empty for the stream prefix itself), ``None`` for any other
    topic (device and sensor info, options, ``/file_version``)."""
    m = _STREAM_TOPIC.match(topic)
    if m is None:
        return None
    sid = StreamId(int(m["device"]), int(m["sensor"]), m["stream"], int(m["index"]))
    return sid, m["rest"] or ""


def _data_streams(types: Mapping[str, str]) -> dict[StreamId, str]:
    """The streams that carry frames: image or IMU data topics, with their topic."""
    out: dict[StreamId, str] = {}
    for name, msgtype in types.items():
        parsed = parse_stream_topic(name)
        if parsed is None:
            continue
        sid, rest = parsed
        if (rest == "image/data" and msgtype == _IMAGE) or (rest == "imu/data" and msgtype == _IMU):
            out[sid] = name
    return out


def is_librealsense(topics: Mapping[str, str] | Iterable[tuple[str, str]]) -> bool:
    """Whether a log's ``topic -> message type`` table is a librealsense recording: a
    ``/file_version`` of type ``std_msgs/UInt32`` and frames on
    ``/device_<d>/sensor_<s>/<Stream>_<i>/image/data`` or ``.../imu/data``."""
    types = _types(topics)
    if types.get(FILE_VERSION_TOPIC) != _UINT32:
        return False
    return bool(_data_streams(types))


def file_version(path: str | Path, msg: Any) -> int:
    """The file version of a ``/file_version`` message; an error for versions this module does
    not know the topics of (1: the legacy layout)."""
    value = int(msg.data)
    if value < MIN_FILE_VERSION:
        text = (
            f"{path}: librealsense file version {value} (the legacy topic layout) is not "
            f"supported; versions {MIN_FILE_VERSION} and up are"
        )
        raise LogError(text)
    return value


@dataclass(frozen=True)
class Layout:
    """The streams of a librealsense recording that vico reads (see :func:`map_layout`)."""

    color: StreamId | None
    depth: StreamId | None
    accel: StreamId | None
    gyro: StreamId | None
    #: every stream that has extrinsics: its ``tf/<group>`` topic and the group index
    extrinsics: Mapping[StreamId, tuple[str, int]] = field(default_factory=dict)
    #: ``/device_<d>/sensor_<s>/option/Depth Units/value`` of the depth sensor, if recorded
    depth_units_topic: str | None = None
    #: camera_info topics of the colour and depth streams, where recorded
    color_info_topic: str | None = None
    depth_info_topic: str | None = None

    @property
    def color_topic(self) -> str | None:
        return None if self.color is None else f"{self.color.prefix}/image/data"

    @property
    def depth_topic(self) -> str | None:
        return None if self.depth is None else f"{self.depth.prefix}/image/data"

    @property
    def accel_topic(self) -> str | None:
        return None if self.accel is None else f"{self.accel.prefix}/imu/data"

    @property
    def gyro_topic(self) -> str | None:
        return None if self.gyro is None else f"{self.gyro.prefix}/imu/data"

    def extrinsics_topics(self) -> list[str]:
        """The ``tf`` topics of the streams vico reads (colour, depth, accelerometer, gyroscope)."""
        wanted = (self.color, self.depth, self.accel, self.gyro)
        return [self.extrinsics[s][0] for s in wanted if s is not None and s in self.extrinsics]

    def describe(self) -> str:
        """One line for ``vico inspect``."""
        parts = [
            f"{what} {s.stream}_{s.index} of sensor {s.sensor}"
            for what, s in (("colour", self.color), ("depth", self.depth))
            if s is not None
        ]
        if self.accel is not None and self.gyro is not None:
            parts.append(
                f"IMU {self.accel.stream}_{self.accel.index} + {self.gyro.stream}_{self.gyro.index}"
                f" of sensor {self.gyro.sensor}"
            )
        return f"{LAYOUT_NAME}: " + (", ".join(parts) if parts else "no colour, depth or IMU")


def _pick(path: str | Path, what: str, option: str, streams: list[StreamId]) -> StreamId | None:
    if not streams:
        return None
    if len(streams) > 1:
        listed = ", ".join(str(s) for s in sorted(streams))
        text = f"{path}: librealsense recorder bag with several {what} streams ({listed}); choose one with {option}"
        raise LogError(text)
    return streams[0]


def map_layout(path: str | Path, topics: Mapping[str, str] | Iterable[tuple[str, str]]) -> Layout:
    """The colour, depth, accelerometer and gyroscope streams of a librealsense recording, their
    camera_info and extrinsics topics and the depth sensor's ``Depth Units`` option topic.

    A stream type present more than once (two ``Color`` streams, or two devices) is an error
    naming them; a missing one is ``None`` (a depth-only or IMU-less recording).
    """
    types = _types(topics)
    data = _data_streams(types)
    by_kind: dict[str, list[StreamId]] = {}
    for sid, name in data.items():
        kind = "image" if name.endswith("/image/data") else "imu"
        by_kind.setdefault(f"{kind}:{sid.stream}", []).append(sid)
    color = _pick(path, "colour", "--rgb-topic", by_kind.get("image:Color", []))
    depth = _pick(path, "depth", "--depth-topic", by_kind.get("image:Depth", []))
    accel = _pick(path, "accelerometer", "--imu-topic", by_kind.get("imu:Accel", []))
    gyro = _pick(path, "gyroscope", "--imu-topic", by_kind.get("imu:Gyro", []))

    extrinsics: dict[StreamId, tuple[str, int]] = {}
    for name, msgtype in sorted(types.items()):
        parsed = parse_stream_topic(name)
        if parsed is None or msgtype != _TRANSFORM:
            continue
        sid, rest = parsed
        m = _TF_REST.match(rest)
        if m is None:
            continue
        if sid in extrinsics:
            text = f"{path}: {sid} has extrinsics on two topics ({extrinsics[sid][0]}, {name})"
            raise LogError(text)
        extrinsics[sid] = (name, int(m["group"]))

    def info(sid: StreamId | None) -> str | None:
        if sid is None:
            return None
        name = f"{sid.prefix}/info/camera_info"
        return name if types.get(name) == _CAMERA_INFO else None

    units = None
    if depth is not None:
        for spelling in (DEPTH_UNITS_OPTION, DEPTH_UNITS_OPTION.replace(" ", "_")):
            name = f"{depth.sensor_prefix}/option/{spelling}/value"
            if types.get(name) == _FLOAT32:
                units = name
                break
    return Layout(
        color=color,
        depth=depth,
        accel=accel,
        gyro=gyro,
        extrinsics=extrinsics,
        depth_units_topic=units,
        color_info_topic=info(color),
        depth_info_topic=info(depth),
    )


# ----------------------------------------------------------------------------- extrinsics


def transform_matrix(msg: Any) -> F64:
    """The 4x4 matrix of a ``geometry_msgs/Transform`` (translation, quaternion x, y, z, w).

    librealsense writes the quaternion of a float32 rotation matrix, so its norm is 1 to about
    1e-7; it is normalized. A norm off by more than 1e-3 is an error (not a rotation)."""
    t = msg.translation
    r = msg.rotation
    p = np.array([float(t.x), float(t.y), float(t.z)])
    q = np.array([float(r.x), float(r.y), float(r.z), float(r.w)])
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        text = "transform with non-finite values"
        raise LogError(text)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        text = f"transform whose quaternion has norm {norm:.6g}, not a rotation"
        raise LogError(text)
    return pose_from_pq(p, q / norm)


def stream_to_pin(
    path: str | Path, layout: Layout, stream: StreamId, transforms: Mapping[str, Any]
) -> tuple[F64, int]:
    """``(T_stream_pin, group)``: the recorded extrinsics of ``stream`` (``p_stream = T @
    p_pin``, the pin being the first stream of its extrinsics group) and the group index.

    ``transforms`` maps ``tf`` topics to their (first) decoded ``geometry_msgs/Transform``."""
    entry = layout.extrinsics.get(stream)
    if entry is None:
        text = f"{path}: no extrinsics recorded for {stream} (no {stream.prefix}/tf/<group> topic)"
        raise LogError(text)
    topic, group = entry
    msg = transforms.get(topic)
    if msg is None:
        text = f"{path}: {topic} holds no message"
        raise LogError(text)
    try:
        return transform_matrix(msg), group
    except LogError as exc:
        raise LogError(f"{path}: {topic}: {exc}") from None


def extrinsic(
    path: str | Path, layout: Layout, to: StreamId, frm: StreamId, transforms: Mapping[str, Any]
) -> F64:
    """``T_to_frm`` (``p_to = T @ p_frm``) from the two streams' recorded extrinsics:
    ``T_to_pin @ inv(T_frm_pin)``; an error when either is missing or the two are in different
    extrinsics groups (no common reference)."""
    T_to, g_to = stream_to_pin(path, layout, to, transforms)
    T_frm, g_frm = stream_to_pin(path, layout, frm, transforms)
    if g_to != g_frm:
        text = (
            f"{path}: no extrinsics between {frm} and {to}: they are in different extrinsics "
            f"groups ({layout.extrinsics[frm][0]} and {layout.extrinsics[to][0]})"
        )
        raise LogError(text)
    return T_to @ invert_pose(T_frm)


def T_color_depth(path: str | Path, layout: Layout, transforms: Mapping[str, Any]) -> F64:
    """``T_color_depth`` (``p_color = T @ p_depth``) of a recording with colour and depth."""
    if layout.color is None or layout.depth is None:
        text = f"{path}: no extrinsics between depth and colour: the recording has no {'colour' if layout.color is None else 'depth'} stream"
        raise LogError(text)
    try:
        return extrinsic(path, layout, layout.color, layout.depth, transforms)
    except LogError as exc:
        prefix = f"{path}: "
        text = str(exc).removeprefix(prefix)
        raise LogError(f"{path}: no extrinsics between depth and colour ({text})") from None


def T_color_imu(path: str | Path, layout: Layout, transforms: Mapping[str, Any]) -> F64 | None:
    """``T_cam_imu`` (colour from gyroscope: vico's united IMU samples are in the gyroscope's
    frame), or ``None`` when the recording has no colour, no IMU or no extrinsics for them.

    The accelerometer's recorded rotation must agree with the gyroscope's (to 1e-3 rad):
    vico's united samples put both vectors in one frame."""
    if layout.color is None or layout.gyro is None:
        return None
    if any(s not in layout.extrinsics for s in (layout.color, layout.gyro)):
        return None
    T = extrinsic(path, layout, layout.color, layout.gyro, transforms)
    if layout.accel is not None and layout.accel in layout.extrinsics:
        T_ga = extrinsic(path, layout, layout.gyro, layout.accel, transforms)
        angle = math.acos(max(-1.0, min(1.0, (float(np.trace(T_ga[:3, :3])) - 1.0) / 2.0)))
        if angle > 1e-3:
            text = (
                f"{path}: the accelerometer {layout.accel} is rotated {math.degrees(angle):.3f} "
                f"deg from the gyroscope {layout.gyro}; vico needs both in one frame"
            )
            raise LogError(text)
    return T


# ----------------------------------------------------------------------------- depth units


def depth_units(path: str | Path, layout: Layout, values: Sequence[float]) -> float:
    """Metres per depth unit: the depth sensor's ``Depth Units`` option, whose ``values`` are
    the messages of :attr:`Layout.depth_units_topic` in log order.

    Errors: no such topic or no message ("unknown depth units", since librealsense documents no
    default), a non-positive value, or units that change during the recording. The float32
    value is rounded to 7 significant digits (``0.0010000000475`` -> ``0.001``)."""
    where = (
        f"{layout.depth.sensor_prefix}/option/{DEPTH_UNITS_OPTION}/value"
        if layout.depth is not None
        else "a Depth Units option"
    )
    if layout.depth_units_topic is None:
        text = f"{path}: unknown depth units: the recording has no {where} topic (librealsense documents no default); give the metres per depth unit with --depth-scale"
        raise LogError(text)
    if not values:
        text = f"{path}: unknown depth units: {layout.depth_units_topic} holds no message; give the metres per depth unit with --depth-scale"
        raise LogError(text)
    units = [float(f"{float(v):.7g}") for v in values]
    first = units[0]
    if not (math.isfinite(first) and first > 0):
        text = f"{path}: {layout.depth_units_topic}: depth units {first} are not positive"
        raise LogError(text)
    changed = [u for u in units if u != first]
    if changed:
        text = f"{path}: {layout.depth_units_topic}: depth units change during the recording ({first} -> {changed[0]}); vico reads one depth scale"
        raise LogError(text)
    return first


# ----------------------------------------------------------------------------- camera_info


def _project_rs(xy: F64, k: tuple[float, ...]) -> F64:
    """librealsense's forward distortion of ``rs2_project_point_to_pixel`` for the modified and
    inverse Brown-Conrady models: radial first, tangential on the radially scaled point."""
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    f = 1 + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 * r2 * r2
    x, y = x * f, y * f
    dx = x + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x)
    dy = y + 2 * k[3] * x * y + k[2] * (r2 + 2 * y * y)
    return np.stack([dx, dy], axis=1)


def _project_cv(xy: F64, k: tuple[float, ...]) -> F64:
    """OpenCV's ``plumb_bob`` (k1, k2, p1, p2, k3): tangential on the undistorted point."""
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    f = 1 + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 * r2 * r2
    dx = x * f + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x)
    dy = y * f + 2 * k[3] * x * y + k[2] * (r2 + 2 * y * y)
    return np.stack([dx, dy], axis=1)


#: the largest difference [px] between librealsense's projection and OpenCV's over the image
#: for which a modified / inverse Brown-Conrady camera is read as plumb_bob
MAX_MODEL_DIFFERENCE_PX = 0.05


def intrinsics_from_camera_info(path: str | Path, topic: str, msg: Any) -> CameraIntrinsics:
    """Intrinsics of a librealsense ``camera_info`` in vico's (OpenCV ``plumb_bob``) terms.

    * all-zero coefficients, or model ``None``: a pinhole camera;
    * ``Brown Conrady``: the same polynomial as OpenCV (k1, k2, p1, p2, k3), taken as is;
    * ``Modified Brown Conrady`` / ``Inverse Brown Conrady``: librealsense projects both with the
      radial term first and the tangential terms on the radially distorted point; OpenCV puts
      the tangential terms on the undistorted point. The two agree exactly without tangential
      coefficients, and to a small fraction of a pixel with the small ones of RealSense colour
      cameras; the coefficients are taken as ``plumb_bob`` when the two projections differ by
      at most :data:`MAX_MODEL_DIFFERENCE_PX` over the image, else it is an error;
    * any other model with non-zero coefficients (``Ftheta``, ``Kannala Brandt4``): an error.
    """
    where = f"{path}: {topic}"
    K = np.asarray(getattr(msg, "K", getattr(msg, "k", ())), dtype=float).reshape(-1)
    if K.shape != (9,):
        raise LogError(f"{where}: camera_info K has {K.shape[0]} values, not 9")
    D = tuple(float(v) for v in np.asarray(getattr(msg, "D", getattr(msg, "d", ())), dtype=float))
    model = str(msg.distortion_model)
    width, height = int(msg.width), int(msg.height)
    try:
        pinhole = CameraIntrinsics(
            width, height, float(K[0]), float(K[4]), float(K[2]), float(K[5])
        )
    except DataError as exc:
        raise LogError(f"{where}: {exc}") from None
    if not any(D) or model == "None":
        return pinhole
    if len(D) != 5:
        raise LogError(f"{where}: distortion model {model!r} with {len(D)} coefficients, not 5")
    if model == "Brown Conrady":
        return CameraIntrinsics(
            width, height, pinhole.fx, pinhole.fy, pinhole.cx, pinhole.cy, "plumb_bob", D
        )
    if model in ("Modified Brown Conrady", "Inverse Brown Conrady"):
        u, v = np.meshgrid(np.linspace(0, width - 1, 25), np.linspace(0, height - 1, 25))
        xy = np.stack(
            [(u.ravel() - pinhole.cx) / pinhole.fx, (v.ravel() - pinhole.cy) / pinhole.fy], 1
        )
        diff = (_project_rs(xy, D) - _project_cv(xy, D)) * np.array([pinhole.fx, pinhole.fy])
        worst = float(np.max(np.hypot(diff[:, 0], diff[:, 1])))
        if worst > MAX_MODEL_DIFFERENCE_PX:
            text = (
                f"{where}: distortion model {model!r} with coefficients {list(D)} differs from "
                f"OpenCV's plumb_bob by up to {worst:.3f} px; vico cannot model it"
            )
            raise LogError(text)
        return CameraIntrinsics(
            width, height, pinhole.fx, pinhole.fy, pinhole.cx, pinhole.cy, "plumb_bob", D
        )
    raise LogError(
        f"{where}: distortion model {model!r} with coefficients {list(D)} is not supported"
    )


# ----------------------------------------------------------------------------- images


def split_ros1_image(raw: bytes | memoryview) -> tuple[memoryview, float | None]:
    """A ROS 1 serialized ``sensor_msgs/Image`` without the ``float32 depth_units`` that newer
    librealsense writers append after ``data`` (header frame_id ``"1"``), and that value
    (``None`` when the message has no such trailer).

    Errors (``LogError``) for a message that is too short for its own fields or has other
    trailing bytes than those four."""
    buf = memoryview(raw).cast("B")
    n = len(buf)
    pos = 12  # header: uint32 seq, time stamp (uint32 secs, uint32 nsecs)

    def u32(at: int) -> int:
        if at + 4 > n:
            text = f"image message of {n} bytes is truncated"
            raise LogError(text)
        return int(struct.unpack_from("<I", buf, at)[0])

    pos += 4 + u32(pos)  # frame_id
    pos += 8  # height, width
    pos += 4 + u32(pos)  # encoding
    pos += 1 + 4  # is_bigendian, step
    pos += 4 + u32(pos)  # data
    if pos > n:
        text = f"image message of {n} bytes is truncated"
        raise LogError(text)
    if pos == n:
        return buf, None
    if n - pos != 4:
        text = f"image message has {n - pos} bytes after its data (librealsense appends 4)"
        raise LogError(text)
    return buf[:pos], float(struct.unpack_from("<f", buf, pos)[0])


def decode_yuv422(
    encoding: str, height: int, width: int, step: int, data: bytes | memoryview
) -> NDArray[np.uint8]:
    """RGB of the packed 4:2:2 colour formats librealsense records: ``YUYV`` (its
    ``rs2_format_to_string``) and ``yuv422`` (the ROS name it gives UYVY)."""
    import cv2

    codes = {"YUYV": cv2.COLOR_YUV2RGB_YUYV, "yuv422": cv2.COLOR_YUV2RGB_UYVY}
    if encoding not in codes:
        text = f"encoding {encoding!r} is not YUYV or yuv422"
        raise LogError(text)
    if width % 2 or step < 2 * width or len(data) < step * height:
        text = (
            f"{encoding} image {width}x{height} with step {step} and {len(data)} bytes is malformed"
        )
        raise LogError(text)
    rows = np.frombuffer(data, np.uint8, count=step * height).reshape(height, step)
    packed = np.ascontiguousarray(rows[:, : 2 * width]).reshape(height, width, 2)
    return np.asarray(cv2.cvtColor(packed, codes[encoding]), dtype=np.uint8)
