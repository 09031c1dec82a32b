"""ROS message access shared by the readers: a zero-copy CDR fast path for images, and converters.

Decoded messages come from three decoders (`mcap-ros2-support` for ROS 2 CDR in MCAP, rosbags
for bags and ROS 1 MCAP, and the fast path below for `Image` / `CompressedImage`). The
converters here read any of them by attribute, tolerating ROS 1 field spellings (`K` vs `k`,
`secs` vs `sec`), and turn them into vico's types.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Any, NamedTuple, ParamSpec, TypeVar

import numpy as np
from numpy.typing import NDArray

from .errors import LogError
from .geometry import pose_from_pq
from .types import CameraIntrinsics, ImuSample

__all__ = [
    "CdrWriter",
    "CompressedImageMsg",
    "ImageMsg",
    "PoseRecord",
    "camera_info_to_intrinsics",
    "cdr_series",
    "compressed_image_from_msg",
    "encode_joint_state",
    "encode_joint_state_series",
    "encode_point_stamped",
    "encode_point_stamped_series",
    "encode_pose_stamped",
    "encode_pose_stamped_series",
    "encode_pose_with_covariance_stamped",
    "encode_pose_with_covariance_stamped_series",
    "encode_tf_message",
    "encode_tf_series",
    "image_from_msg",
    "imu_to_sample",
    "parse_cdr_camera_info",
    "parse_cdr_compressed_image",
    "parse_cdr_image",
    "parse_cdr_imu",
    "parse_cdr_pose_stamped",
    "parse_cdr_tf_message",
    "pose_records",
    "stamp_ns",
]

F64 = NDArray[np.float64]

IMAGE_TYPES = frozenset({"sensor_msgs/msg/Image", "sensor_msgs/Image"})
COMPRESSED_TYPES = frozenset({"sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage"})
CAMERA_INFO_TYPES = frozenset({"sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo"})
IMU_TYPES = frozenset({"sensor_msgs/msg/Imu", "sensor_msgs/Imu"})
TF_TYPES = frozenset({"tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage", "tf/tfMessage"})
POSE_TYPES = frozenset(
    {
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/PoseStamped",
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        "geometry_msgs/PoseWithCovarianceStamped",
        "geometry_msgs/msg/TransformStamped",
        "geometry_msgs/TransformStamped",
        "nav_msgs/msg/Odometry",
        "nav_msgs/Odometry",
    }
)


def normalize_msgtype(name: str) -> str:
    """``sensor_msgs/Image`` -> ``sensor_msgs/msg/Image`` (ROS 1 spelling to ROS 2)."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


class ImageMsg(NamedTuple):
    """The fields of a ``sensor_msgs/Image``; ``data`` is a view into the message buffer."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: bool
    step: int
    data: memoryview


class CompressedImageMsg(NamedTuple):
    """The fields of a ``sensor_msgs/CompressedImage``."""

    stamp_ns: int
    frame_id: str
    format: str
    data: memoryview


class PoseRecord(NamedTuple):
    """A stamped pose from any pose-carrying message: ``T_parent_child``."""

    stamp_ns: int
    parent: str
    child: str
    T: F64


# ----------------------------------------------------------------------------- CDR fast path


class _Cdr:
    """Sequential reader of a CDR (XCDR1) buffer; offsets align relative to the payload start."""

    __slots__ = ("buf", "endian", "pos")

    def __init__(self, data: bytes | memoryview) -> None:
        buf = memoryview(data).cast("B")
        if len(buf) < 4:
            msg = "CDR message shorter than its 4-byte encapsulation header"
            raise LogError(msg)
        kind = buf[1]
        if buf[0] != 0 or kind not in (0, 1):
            msg = f"unsupported CDR encapsulation {bytes(buf[:2]).hex()}"
            raise LogError(msg)
        self.endian = "<" if kind == 1 else ">"
        self.buf = buf[4:]
        self.pos = 0

    def _align(self, n: int) -> None:
        self.pos += (-self.pos) % n

    def u32(self) -> int:
        self._align(4)
        end = self.pos + 4
        if end > len(self.buf):
            msg = "CDR message truncated"
            raise LogError(msg)
        (value,) = struct.unpack_from(self.endian + "I", self.buf, self.pos)
        self.pos = end
        return int(value)

    def i32(self) -> int:
        self._align(4)
        end = self.pos + 4
        if end > len(self.buf):
            msg = "CDR message truncated"
            raise LogError(msg)
        (value,) = struct.unpack_from(self.endian + "i", self.buf, self.pos)
        self.pos = end
        return int(value)

    def u8(self) -> int:
        if self.pos >= len(self.buf):
            msg = "CDR message truncated"
            raise LogError(msg)
        value = self.buf[self.pos]
        self.pos += 1
        return int(value)

    def raw(self, n: int) -> memoryview:
        end = self.pos + n
        if n < 0 or end > len(self.buf):
            msg = "CDR message truncated"
            raise LogError(msg)
        view = self.buf[self.pos : end]
        self.pos = end
        return view

    def string(self) -> str:
        n = self.u32()
        raw = self.raw(n)
        try:
            return bytes(raw[:-1] if n and raw[-1] == 0 else raw).decode("utf-8")
        except UnicodeDecodeError:
            msg = "CDR string is not UTF-8"
            raise LogError(msg) from None

    def stamp_ns(self) -> int:
        sec = self.i32()
        nanosec = self.u32()
        return sec * 1_000_000_000 + nanosec

    def f64s(self, n: int) -> tuple[float, ...]:
        self._align(8)
        end = self.pos + 8 * n
        if n < 0 or end > len(self.buf):
            msg = "CDR message truncated"
            raise LogError(msg)
        values = struct.unpack_from(f"{self.endian}{n}d", self.buf, self.pos)
        self.pos = end
        return values

    def header(self) -> SimpleNamespace:
        sec = self.i32()
        nanosec = self.u32()
        return SimpleNamespace(
            stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id=self.string()
        )


def _vector3(values: Sequence[float]) -> SimpleNamespace:
    return SimpleNamespace(x=values[0], y=values[1], z=values[2])


def _quaternion(values: Sequence[float]) -> SimpleNamespace:
    return SimpleNamespace(x=values[0], y=values[1], z=values[2], w=values[3])


def parse_cdr_pose_stamped(data: bytes | memoryview) -> SimpleNamespace:
    """Parse a CDR-serialized ROS 2 ``geometry_msgs/msg/PoseStamped`` into an object with the
    generic decoder's field names (``header.stamp.sec``, ``pose.position.x``, ...)."""
    r = _Cdr(data)
    header = r.header()
    v = r.f64s(7)
    return SimpleNamespace(
        header=header, pose=SimpleNamespace(position=_vector3(v), orientation=_quaternion(v[3:]))
    )


def parse_cdr_tf_message(data: bytes | memoryview) -> SimpleNamespace:
    """Parse a CDR-serialized ROS 2 ``tf2_msgs/msg/TFMessage`` (its ``transforms``, each a
    ``geometry_msgs/TransformStamped``) with the generic decoder's field names."""
    r = _Cdr(data)
    n = r.u32()  # a count beyond the data fails on the first transform that is not there
    transforms = []
    for _ in range(n):
        header = r.header()
        child = r.string()
        v = r.f64s(7)
        transforms.append(
            SimpleNamespace(
                header=header,
                child_frame_id=child,
                transform=SimpleNamespace(translation=_vector3(v), rotation=_quaternion(v[3:])),
            )
        )
    return SimpleNamespace(transforms=transforms)


def parse_cdr_camera_info(data: bytes | memoryview) -> SimpleNamespace:
    """Parse a CDR-serialized ROS 2 ``sensor_msgs/msg/CameraInfo`` with the generic decoder's
    field names (``d`` is a list, ``k``, ``r``, ``p`` are tuples)."""
    r = _Cdr(data)
    header = r.header()
    height = r.u32()
    width = r.u32()
    model = r.string()
    d = list(r.f64s(r.u32()))  # f64s checks the count against the data before reading
    k, rect, proj = r.f64s(9), r.f64s(9), r.f64s(12)
    binning_x, binning_y = r.u32(), r.u32()
    x_offset, y_offset, roi_height, roi_width = r.u32(), r.u32(), r.u32(), r.u32()
    do_rectify = bool(r.u8())
    roi = SimpleNamespace(
        x_offset=x_offset,
        y_offset=y_offset,
        height=roi_height,
        width=roi_width,
        do_rectify=do_rectify,
    )
    return SimpleNamespace(
        header=header,
        height=height,
        width=width,
        distortion_model=model,
        d=d,
        k=k,
        r=rect,
        p=proj,
        binning_x=binning_x,
        binning_y=binning_y,
        roi=roi,
    )


def parse_cdr_image(data: bytes | memoryview) -> ImageMsg:
    """Parse a CDR-serialized ROS 2 ``sensor_msgs/msg/Image`` without copying its pixels."""
    r = _Cdr(data)
    stamp = r.stamp_ns()
    frame_id = r.string()
    height = r.u32()
    width = r.u32()
    encoding = r.string()
    is_bigendian = bool(r.u8())
    step = r.u32()
    n = r.u32()
    return ImageMsg(stamp, frame_id, height, width, encoding, is_bigendian, step, r.raw(n))


def parse_cdr_imu(data: bytes | memoryview) -> ImuSample:
    """Parse a CDR-serialized ROS 2 ``sensor_msgs/msg/Imu`` into an :class:`ImuSample`."""
    r = _Cdr(data)
    stamp = r.stamp_ns()
    frame_id = r.string()
    r._align(8)
    end = r.pos + 37 * 8
    if end > len(r.buf):
        msg = "CDR message truncated"
        raise LogError(msg)
    dtype = np.dtype("<f8") if r.endian == "<" else np.dtype(">f8")
    values = np.frombuffer(r.buf, dtype=dtype, count=37, offset=r.pos)
    # orientation (4), its covariance (9), angular_velocity (3), covariance (9), linear_acceleration (3), ...
    return ImuSample(
        stamp, values[13:16].astype(np.float64), values[25:28].astype(np.float64), frame_id
    )


def parse_cdr_compressed_image(data: bytes | memoryview) -> CompressedImageMsg:
    """Parse a CDR-serialized ROS 2 ``sensor_msgs/msg/CompressedImage`` without copying its data."""
    r = _Cdr(data)
    stamp = r.stamp_ns()
    frame_id = r.string()
    fmt = r.string()
    n = r.u32()
    return CompressedImageMsg(stamp, frame_id, fmt, r.raw(n))


# ----------------------------------------------------------------------------- converters

_P = ParamSpec("_P")
_R = TypeVar("_R")


def _converter(func: Callable[_P, _R]) -> Callable[_P, _R]:
    """Report a decoded message that lacks the fields of its type as a :class:`LogError`.

    A log whose schema text is damaged still decodes (the decoder builds classes from whatever
    definition it finds), but the objects miss fields or hold the wrong types; that is a
    problem of the log, not a bug, so it must reach the user as one line.
    """

    @functools.wraps(func)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        try:
            return func(*args, **kwargs)
        except (AttributeError, TypeError, ValueError, OverflowError) as exc:
            msg = f"message does not match its type (damaged schema?): {exc}"
            raise LogError(msg) from None

    return wrapper


def _field(msg: Any, *names: str) -> Any:
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    msg_text = f"message of type {type(msg).__name__} has none of the fields {', '.join(names)}"
    raise LogError(msg_text)


def stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` (ROS 2 ``sec/nanosec`` or ROS 1 ``secs/nsecs``)."""
    sec = int(_field(stamp, "sec", "secs"))
    nsec = int(_field(stamp, "nanosec", "nsecs"))
    return sec * 1_000_000_000 + nsec


def _buffer(data: Any) -> memoryview:
    if isinstance(data, np.ndarray):
        return memoryview(np.ascontiguousarray(data, dtype=np.uint8).data).cast("B")
    if isinstance(data, list | tuple):
        return memoryview(bytes(data))
    return memoryview(data).cast("B")


@_converter
def image_from_msg(msg: Any) -> ImageMsg:
    """:class:`ImageMsg` of a decoded ``sensor_msgs/Image`` (any decoder)."""
    if isinstance(msg, ImageMsg):
        return msg
    return ImageMsg(
        stamp_ns(msg.header.stamp),
        str(msg.header.frame_id),
        int(msg.height),
        int(msg.width),
        str(msg.encoding),
        bool(msg.is_bigendian),
        int(msg.step),
        _buffer(msg.data),
    )


@_converter
def compressed_image_from_msg(msg: Any) -> CompressedImageMsg:
    """:class:`CompressedImageMsg` of a decoded ``sensor_msgs/CompressedImage`` (any decoder)."""
    if isinstance(msg, CompressedImageMsg):
        return msg
    return CompressedImageMsg(
        stamp_ns(msg.header.stamp), str(msg.header.frame_id), str(msg.format), _buffer(msg.data)
    )


@_converter
def camera_info_to_intrinsics(msg: Any) -> CameraIntrinsics:
    """Pinhole intrinsics of a ``sensor_msgs/CameraInfo`` (``K``, ``D``; ROS 1 or ROS 2 names)."""
    K = np.asarray(_field(msg, "k", "K"), dtype=float).reshape(-1)
    if K.shape != (9,):
        msg_text = f"camera_info K has {K.shape[0]} values, not 9"
        raise LogError(msg_text)
    D = tuple(float(v) for v in np.asarray(_field(msg, "d", "D"), dtype=float).reshape(-1))
    return CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        fx=float(K[0]),
        fy=float(K[4]),
        cx=float(K[2]),
        cy=float(K[5]),
        distortion_model=str(msg.distortion_model) or "plumb_bob",
        distortion=D,
    )


def _xyz(v: Any) -> F64:
    return np.array([float(v.x), float(v.y), float(v.z)])


def _quat(q: Any) -> F64:
    return np.array([float(q.x), float(q.y), float(q.z), float(q.w)])


@_converter
def imu_to_sample(msg: Any) -> ImuSample:
    """:class:`ImuSample` of a ``sensor_msgs/Imu`` (stamped by its header)."""
    if isinstance(msg, ImuSample):
        return msg
    return ImuSample(
        stamp_ns(msg.header.stamp),
        _xyz(msg.angular_velocity),
        _xyz(msg.linear_acceleration),
        str(getattr(msg.header, "frame_id", "") or ""),
    )


def _pose_T(pose: Any) -> F64:
    q = _quat(pose.orientation)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-9:
        msg = "pose with a zero or NaN quaternion"
        raise LogError(msg)
    return pose_from_pq(_xyz(pose.position), q / norm)


def _transform_T(tr: Any) -> F64:
    q = _quat(tr.rotation)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-9:
        msg = "transform with a zero or NaN quaternion"
        raise LogError(msg)
    return pose_from_pq(_xyz(tr.translation), q / norm)


@_converter
def pose_records(msgtype: str, msg: Any) -> list[PoseRecord]:
    """The stamped poses a pose-carrying message holds (``tf`` messages may hold several)."""
    kind = normalize_msgtype(msgtype).split("/")[-1]
    if kind == "PoseStamped":
        return [
            PoseRecord(stamp_ns(msg.header.stamp), str(msg.header.frame_id), "", _pose_T(msg.pose))
        ]
    if kind == "PoseWithCovarianceStamped":
        return [
            PoseRecord(
                stamp_ns(msg.header.stamp), str(msg.header.frame_id), "", _pose_T(msg.pose.pose)
            )
        ]
    if kind == "Odometry":
        return [
            PoseRecord(
                stamp_ns(msg.header.stamp),
                str(msg.header.frame_id),
                str(msg.child_frame_id),
                _pose_T(msg.pose.pose),
            )
        ]
    if kind == "TransformStamped":
        return [
            PoseRecord(
                stamp_ns(msg.header.stamp),
                str(msg.header.frame_id),
                str(msg.child_frame_id),
                _transform_T(msg.transform),
            )
        ]
    if kind in ("TFMessage", "tfMessage"):
        return [
            PoseRecord(
                stamp_ns(t.header.stamp),
                str(t.header.frame_id),
                str(t.child_frame_id),
                _transform_T(t.transform),
            )
            for t in msg.transforms
        ]
    msg_text = f"message type {msgtype!r} carries no pose"
    raise LogError(msg_text)


# ----------------------------------------------------------------------------- CDR encoding fast path


class CdrWriter:
    """Little-endian CDR (XCDR1) serialization of the simple, high-rate messages vico writes.

    Byte-identical to ``mcap-ros2-support``'s generic encoder (a test checks it), several
    times faster per message; alignment is relative to the payload after the 4-byte header.
    ``marks`` records where each header stamp and each float block starts, so a series of
    messages of one layout can be filled in from arrays (:func:`cdr_series`).
    """

    __slots__ = ("buf", "marks")

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")
        self.marks: list[tuple[str, int, int]] = []  # (kind, offset, number of values)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def u32(self, value: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", value)

    def i32(self, value: int) -> None:
        self._align(4)
        self.buf += struct.pack("<i", value)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.buf += raw

    def f64s(self, values: Any) -> None:
        self._align(8)
        array = np.ascontiguousarray(values, dtype="<f8").reshape(-1)
        self.marks.append(("f64", len(self.buf), array.shape[0]))
        self.buf += array.tobytes()

    def header(self, stamp_ns: int, frame_id: str) -> None:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self._align(4)
        self.marks.append(("stamp", len(self.buf), 2))
        self.i32(sec)
        self.u32(nanosec)
        self.string(frame_id)

    def data(self) -> bytes:
        return bytes(self.buf)


def cdr_series(first: CdrWriter, stamps_ns: Any, blocks: Any) -> list[bytes]:
    """One message per stamp, laid out like ``first`` (a message written with any stamp).

    Every header stamp ``first`` wrote is set to the message's stamp and its float blocks, in
    order, to the rows of ``blocks`` (one array of shape ``(n, size)`` per block); the rest
    (frame ids, names, counts) is copied. Byte-identical to encoding each message on its own.
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    n = stamps.shape[0]
    if n == 0:
        return []
    template = np.frombuffer(bytes(first.buf), dtype=np.uint8)
    length = template.shape[0]
    out = np.empty((n, length), dtype=np.uint8)
    out[:] = template
    sec, nanosec = np.divmod(stamps, 1_000_000_000)
    if sec.min() < -(2**31) or sec.max() >= 2**31:
        msg = "stamps beyond the int32 seconds of ROS 2 time"
        raise ValueError(msg)
    floats = [m for m in first.marks if m[0] == "f64"]
    if len(floats) != len(blocks):
        msg = f"the layout has {len(floats)} float blocks, {len(blocks)} given"
        raise ValueError(msg)
    for kind, offset, _ in first.marks:
        if kind == "stamp":
            out[:, offset : offset + 4] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
            out[:, offset + 4 : offset + 8] = nanosec.astype("<u4").view(np.uint8).reshape(n, 4)
    for (_, offset, size), block in zip(floats, blocks, strict=True):
        values = np.ascontiguousarray(np.asarray(block, dtype=float).reshape(n, size), dtype="<f8")
        out[:, offset : offset + 8 * size] = values.view(np.uint8).reshape(n, 8 * size)
    blob = out.tobytes()
    return [blob[i * length : (i + 1) * length] for i in range(n)]


def _stamped_floats(stamp_ns: int, frame_id: str, *parts: Any) -> CdrWriter:
    """A header, then one float block of ``parts`` (PoseStamped, PointStamped, ...WithCovariance)."""
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.f64s(np.concatenate([np.asarray(part, float).reshape(-1) for part in parts]))
    return w


def _joint_state(
    stamp_ns: int, frame_id: str, names: Any, position: Any, velocity: Any
) -> CdrWriter:
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.u32(len(names))
    for name in names:
        w.string(name)
    for values in (position, velocity):
        array = np.asarray(values, float).reshape(-1)
        w.u32(array.shape[0])
        w.f64s(array)
    w.u32(0)
    return w


def _tf_message(transforms: Any) -> CdrWriter:
    w = CdrWriter()
    w.u32(len(transforms))
    for stamp_ns, parent, child, translation, quat in transforms:
        w.header(stamp_ns, parent)
        w.string(child)
        w.f64s(
            np.concatenate(
                [np.asarray(translation, float).reshape(3), np.asarray(quat, float).reshape(4)]
            )
        )
    return w


def encode_pose_stamped(stamp_ns: int, frame_id: str, position: Any, quat_xyzw: Any) -> bytes:
    """CDR of ``geometry_msgs/msg/PoseStamped``."""
    return _stamped_floats(
        stamp_ns, frame_id, np.reshape(position, 3), np.reshape(quat_xyzw, 4)
    ).data()


def encode_point_stamped(stamp_ns: int, frame_id: str, point: Any) -> bytes:
    """CDR of ``geometry_msgs/msg/PointStamped``."""
    return _stamped_floats(stamp_ns, frame_id, np.reshape(point, 3)).data()


def encode_pose_with_covariance_stamped(
    stamp_ns: int, frame_id: str, position: Any, quat_xyzw: Any, covariance: Any
) -> bytes:
    """CDR of ``geometry_msgs/msg/PoseWithCovarianceStamped`` (covariance 6x6, row-major)."""
    return _stamped_floats(
        stamp_ns,
        frame_id,
        np.reshape(position, 3),
        np.reshape(quat_xyzw, 4),
        np.reshape(covariance, 36),
    ).data()


def encode_joint_state(
    stamp_ns: int, frame_id: str, names: Any, position: Any, velocity: Any
) -> bytes:
    """CDR of ``sensor_msgs/msg/JointState`` (no efforts)."""
    return _joint_state(stamp_ns, frame_id, names, position, velocity).data()


def encode_tf_message(transforms: Any) -> bytes:
    """CDR of ``tf2_msgs/msg/TFMessage`` from ``(stamp_ns, parent, child, translation, quat_xyzw)``."""
    return _tf_message(transforms).data()


# -- series: many messages of one layout at once (the layout from the one-message writers above)


def _rows(values: Any, size: int) -> NDArray[np.float64]:
    return np.asarray(values, dtype=float).reshape(-1, size)


def _stamped_floats_series(
    stamps_ns: Any, frame_id: str, values: NDArray[np.float64]
) -> list[bytes]:
    if values.shape[0] == 0:
        return []
    return cdr_series(_stamped_floats(0, frame_id, values[0]), stamps_ns, [values])


def encode_pose_stamped_series(
    stamps_ns: Any, frame_id: str, positions: Any, quats_xyzw: Any
) -> list[bytes]:
    """:func:`encode_pose_stamped` for ``n`` stamps, positions ``(n, 3)`` and quaternions ``(n, 4)``."""
    poses = np.hstack([_rows(positions, 3), _rows(quats_xyzw, 4)])
    return _stamped_floats_series(stamps_ns, frame_id, poses)


def encode_pose_with_covariance_stamped_series(
    stamps_ns: Any, frame_id: str, positions: Any, quats_xyzw: Any, covariances: Any
) -> list[bytes]:
    """:func:`encode_pose_with_covariance_stamped` for ``n`` stamps (covariances ``(n, 6, 6)``)."""
    values = np.hstack([_rows(positions, 3), _rows(quats_xyzw, 4), _rows(covariances, 36)])
    return _stamped_floats_series(stamps_ns, frame_id, values)


def encode_point_stamped_series(stamps_ns: Any, frame_id: str, points: Any) -> list[bytes]:
    """:func:`encode_point_stamped` for ``n`` stamps and points ``(n, 3)``."""
    return _stamped_floats_series(stamps_ns, frame_id, _rows(points, 3))


def encode_joint_state_series(
    stamps_ns: Any, frame_id: str, names: Any, positions: Any, velocities: Any
) -> list[bytes]:
    """:func:`encode_joint_state` for ``n`` stamps, positions and velocities ``(n, joints)``."""
    q, q_dot = _rows(positions, len(names)), _rows(velocities, len(names))
    if q.shape[0] == 0:
        return []
    return cdr_series(_joint_state(0, frame_id, names, q[0], q_dot[0]), stamps_ns, [q, q_dot])


def encode_tf_series(
    stamps_ns: Any, parent: str, child: str, translations: Any, quats_xyzw: Any
) -> list[bytes]:
    """:func:`encode_tf_message` of one transform ``parent -> child`` for each of ``n`` stamps."""
    poses = np.hstack([_rows(translations, 3), _rows(quats_xyzw, 4)])
    if poses.shape[0] == 0:
        return []
    template = _tf_message([(0, parent, child, poses[0, :3], poses[0, 3:])])
    return cdr_series(template, stamps_ns, [poses])
