"""What the ROS-message readers (MCAP, ROS 1 and ROS 2 bags) share: stream detection and decoding.

A backend lists its topics and yields decoded messages in log-time order; this class picks
the colour, depth, camera_info, IMU and ground-truth streams (by type and name, for the common
RealSense, Azure Kinect and TUM layouts), turns messages into vico items, and reads poses.

librealsense recorder bags (``realsense-viewer`` / ``rs2::recorder``) have a layout of their own,
detected from their topics and read through :mod:`vico.datasets.librealsense`: colour, depth
and their camera_info from the per-stream topics, the separate accelerometer and gyroscope as
one IMU, ``T_color_depth`` and ``T_cam_imu`` from the recorded stream extrinsics, and the depth
sensor's ``Depth Units`` as the depth scale. Their frames are stamped by their headers (the
device's frame timestamps) while the bag's log time is the capture time since the recording
started; time-range reads are shifted between the two.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from . import codecs
from . import librealsense as rs
from .errors import DataError, LogError, VicoError
from .logs import (
    Item,
    Log,
    StreamKind,
    TopicInfo,
    image_topic_kind,
    image_topic_rank,
    is_gt_name,
    is_registered_depth_name,
    namespace,
    pick_one,
)
from .rosmsg import (
    CAMERA_INFO_TYPES,
    COMPRESSED_TYPES,
    IMAGE_TYPES,
    IMU_TYPES,
    POSE_TYPES,
    TF_TYPES,
    CompressedImageMsg,
    ImageMsg,
    camera_info_to_intrinsics,
    compressed_image_from_msg,
    image_from_msg,
    imu_to_sample,
    pose_records,
    stamp_ns,
)
from .types import CameraIntrinsics, ImuSample, Trajectory

if TYPE_CHECKING:
    from .depth_registration import DepthRegistration
    from .tf_tree import TransformTree

__all__ = ["DepthPlan", "RawMessage", "RosLog"]

RawMessage = tuple[str, str, int, Any]  # topic, normalized msgtype, log time [ns], decoded message

_SENSOR_KINDS = (StreamKind.RGB, StreamKind.DEPTH, StreamKind.CAMERA_INFO, StreamKind.IMU)
# The ground-truth layout of the TUM RGB-D bags: motion capture of the Kinect body.
_KNOWN_GT_FRAMES = {("/world", "/kinect"), ("world", "kinect")}


@dataclass(frozen=True)
class DepthPlan:
    """How vico registers a log's depth images to its colour camera (see
    :meth:`RosLog.depth_plan`)."""

    depth_K: CameraIntrinsics  # the depth camera, as its own camera_info says
    depth_info_topic: str
    T_color_depth: NDArray[np.float64]  # p_color = T_color_depth @ p_depth
    extrinsic_source: str  # where T_color_depth came from

    def describe(self) -> str:
        t = self.T_color_depth[:3, 3]
        k = self.depth_K
        return (
            f"registered to colour by vico: depth camera {k.width}x{k.height} fx {k.fx:.2f} "
            f"(from {self.depth_info_topic}), T_color_depth from {self.extrinsic_source}, "
            f"t = [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}] m"
        )


def _same_camera(a: CameraIntrinsics, b: CameraIntrinsics) -> bool:
    """Same size and pinhole parameters (to 0.1 % of the focal length)."""
    if (a.width, a.height) != (b.width, b.height):
        return False
    tol = 1e-3 * max(a.fx, a.fy)
    return all(
        abs(x - y) <= tol for x, y in ((a.fx, b.fx), (a.fy, b.fy), (a.cx, b.cx), (a.cy, b.cy))
    )


class RosLog(Log):
    """A log of ROS messages; subclasses provide the container access."""

    # -- what backends provide
    @abc.abstractmethod
    def _raw_topics(self) -> list[tuple[str, str, int]]:
        """``(topic, normalized msgtype, message count)`` of every topic."""

    @abc.abstractmethod
    def _iter_decoded(
        self, topics: list[str], start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        """Decoded messages of ``topics`` with log time in ``[start_ns, end_ns]``, in log-time order."""

    # -- detection
    @cached_property
    def _types(self) -> dict[str, str]:
        return {name: msgtype for name, msgtype, _ in self._raw_topics()}

    @cached_property
    def _detected(self) -> dict[StreamKind, str | None]:
        o = self.options
        types = self._types
        layout = self._rs_layout
        images = [n for n, t in types.items() if t in IMAGE_TYPES or t in COMPRESSED_TYPES]
        result: dict[StreamKind, str | None] = {}

        def explicit(name: str, allowed: frozenset[str], what: str) -> str:
            if name not in types:
                candidates = [n for n, t in types.items() if t in allowed]
                listed = ", ".join(candidates) if candidates else "none"
                raise self._error(f"no topic {name!r} in this log ({what} topics: {listed})")
            if types[name] not in allowed:
                raise self._error(f"topic {name!r} is {types[name]}, not a {what} message")
            return name

        image_types = IMAGE_TYPES | COMPRESSED_TYPES
        for kind, option, flag in (
            (StreamKind.RGB, o.rgb_topic, "--rgb-topic"),
            (StreamKind.DEPTH, o.depth_topic, "--depth-topic"),
        ):
            if option is not None:
                result[kind] = explicit(option, image_types, "image")
                continue
            if layout is not None:
                result[kind] = layout.color_topic if kind is StreamKind.RGB else layout.depth_topic
                continue
            ranked = [
                (image_topic_rank(n, kind, types[n] in COMPRESSED_TYPES), n)
                for n in images
                if image_topic_kind(n) is kind
            ]
            result[kind] = pick_one(
                self.path, "colour" if kind is StreamKind.RGB else "depth", flag, ranked
            )

        infos = [n for n, t in types.items() if t in CAMERA_INFO_TYPES]
        if o.camera_info_topic is not None:
            result[StreamKind.CAMERA_INFO] = explicit(
                o.camera_info_topic, CAMERA_INFO_TYPES, "camera_info"
            )
        elif layout is not None:
            # the colour stream's camera_info (the depth stream's own is read for registration)
            rgb = result[StreamKind.RGB]
            if rgb is not None and rgb == layout.color_topic:
                result[StreamKind.CAMERA_INFO] = layout.color_info_topic
            elif rgb is None and result[StreamKind.DEPTH] == layout.depth_topic:
                result[StreamKind.CAMERA_INFO] = layout.depth_info_topic
            else:
                result[StreamKind.CAMERA_INFO] = None
        else:
            camera = result[StreamKind.RGB] or result[StreamKind.DEPTH]
            chosen = None
            if camera is not None:
                ns = namespace(camera)
                same = [n for n in infos if namespace(n) == ns]
                chosen = same[0] if len(same) == 1 else None
            if chosen is None and len(infos) == 1:
                chosen = infos[0]
            if chosen is None and camera is not None and infos:
                msg = f"cannot tell which camera_info belongs to {camera} ({', '.join(infos)}); choose one with --camera-info-topic"
                raise self._error(msg)
            result[StreamKind.CAMERA_INFO] = chosen

        imus = [n for n, t in types.items() if t in IMU_TYPES]
        if o.imu_topic is not None:
            result[StreamKind.IMU] = explicit(o.imu_topic, IMU_TYPES, "IMU")
        elif self._split_imu is not None:
            result[StreamKind.IMU] = self._split_imu[1]  # the gyroscope sets the stamps
        elif layout is not None:
            result[StreamKind.IMU] = None  # an accelerometer or gyroscope alone is half an IMU
        else:
            ranked_imu = [
                (0.0 if n.rstrip("/").split("/")[-1] in ("imu", "data") else 1.0, n) for n in imus
            ]
            result[StreamKind.IMU] = pick_one(self.path, "IMU", "--imu-topic", ranked_imu)

        if o.gt_topic is not None:
            result[StreamKind.GROUND_TRUTH] = explicit(o.gt_topic, POSE_TYPES | TF_TYPES, "pose")
        else:
            poses = [(0.0, n) for n, t in types.items() if t in POSE_TYPES and is_gt_name(n)]
            result[StreamKind.GROUND_TRUTH] = pick_one(
                self.path, "ground-truth", "--gt-topic", poses
            )
        return result

    @cached_property
    def _split_imu(self) -> tuple[str, str] | None:
        """``(accelerometer topic, gyroscope topic)`` when the log's IMU is two topics, as
        realsense-ros publishes it by default (``<ns>/accel/sample``, ``<ns>/gyro/sample``)
        and there is no single IMU topic of the usual names to prefer, or a librealsense
        recorder bag's ``Accel_<i>/imu/data`` and ``Gyro_<i>/imu/data``; else ``None``."""
        layout = self._rs_layout
        if layout is not None:
            if layout.accel_topic is None or layout.gyro_topic is None:
                return None
            return layout.accel_topic, layout.gyro_topic
        imus = [n for n, t in self._types.items() if t in IMU_TYPES]
        if any(n.rstrip("/").split("/")[-1] in ("imu", "data") for n in imus):
            return None

        def role(name: str) -> tuple[str, str] | None:
            parts = name.strip("/").split("/")
            for i, part in enumerate(parts):
                if part in ("accel", "gyro"):
                    return part, "/".join(parts[:i])
            return None

        accels = {ns: n for n in imus if (r := role(n)) and r[0] == "accel" for ns in [r[1]]}
        gyros = {ns: n for n in imus if (r := role(n)) and r[0] == "gyro" for ns in [r[1]]}
        pairs = [(accels[ns], gyros[ns]) for ns in accels if ns in gyros]
        return pairs[0] if len(pairs) == 1 else None

    def imu_topics(self) -> tuple[str, ...]:
        """The topics the IMU stream is read from (two when accelerometer and gyroscope are
        separate; the accelerometer is then interpolated to the gyroscope stamps)."""
        topic = self._detected[StreamKind.IMU]
        if topic is None:
            return ()
        if self._split_imu is not None and topic == self._split_imu[1]:
            return self._split_imu
        return (topic,)

    def streams(self) -> dict[StreamKind, str | None]:
        out = {k: self._detected[k] for k in _SENSOR_KINDS}
        out[StreamKind.GROUND_TRUTH] = self.ground_truth_source()
        return out

    def sensor_streams(self) -> dict[StreamKind, str | None]:
        return {k: self._detected[k] for k in _SENSOR_KINDS}

    def topics(self) -> list[TopicInfo]:
        chosen = {v: k for k, v in self._detected.items() if v is not None}
        chosen.update(dict.fromkeys(self.imu_topics(), StreamKind.IMU))
        return [TopicInfo(n, t, c, chosen.get(n)) for n, t, c in self._raw_topics()]

    # -- librealsense recorder bags
    @cached_property
    def _rs_layout(self) -> rs.Layout | None:
        """The streams of a librealsense recorder bag; ``None`` for any other layout."""
        if not rs.is_librealsense(self._types):
            return None
        layout = rs.map_layout(self.path, self._types)
        _ = self._rs_file_version  # a legacy (version 1) file is refused here
        return layout

    @cached_property
    def _rs_images(self) -> bool:
        """Whether ROS 1 images need :func:`~vico.datasets.librealsense.split_ros1_image` (a
        librealsense recorder bag, whose newer writers append the depth units to each image);
        from the topic names alone, so decoding can ask it."""
        return rs.is_librealsense(self._types)

    def _log_range_to_stamps(self, start_ns: int, end_ns: int) -> tuple[int, int]:
        """A backend's log-time range as header stamps: a librealsense bag logs its frames at
        the capture time since the recording started, and stamps them with the device clock."""
        if self._rs_layout is None:
            return start_ns, end_ns
        shift = self._rs_stamp_offset_ns
        return max(start_ns, self._rs_first_data_log_ns) + shift, end_ns + shift

    @cached_property
    def _rs_first_data_log_ns(self) -> int:
        """Log time of a librealsense bag's first image or IMU message (the description of the
        device before it, logged at 1 ns, is not part of the recording's time span)."""
        layout = self._rs_layout
        assert layout is not None
        topics = [
            t
            for t in (layout.color_topic, layout.depth_topic, layout.accel_topic, layout.gyro_topic)
            if t is not None
        ]
        for _, _, log_time, _ in self._iter_decoded(topics):
            return int(log_time)
        return 0

    @cached_property
    def _rs_file_version(self) -> int:
        for _, _, _, msg in self._iter_decoded([rs.FILE_VERSION_TOPIC]):
            return rs.file_version(self.path, msg)
        raise self._error(f"{rs.FILE_VERSION_TOPIC} holds no message")

    @cached_property
    def _rs_transforms(self) -> dict[str, Any]:
        """The first message of each extrinsics topic of the streams vico reads."""
        layout = self._rs_layout
        topics = [] if layout is None else layout.extrinsics_topics()
        out: dict[str, Any] = {}
        if topics:
            for topic, _, _, msg in self._iter_decoded(topics):
                out.setdefault(topic, msg)
        return out

    @cached_property
    def _rs_depth_units(self) -> float:
        layout = self._rs_layout
        assert layout is not None
        topic = layout.depth_units_topic
        values = (
            []
            if topic is None
            else [float(msg.data) for _, _, _, msg in self._iter_decoded([topic])]
        )
        return rs.depth_units(self.path, layout, values)

    @cached_property
    def _rs_stamp_offset_ns(self) -> int:
        """Header stamp minus log time of the first frame of a librealsense bag (which logs
        frames at their capture time since the recording started)."""
        layout = self._rs_layout
        assert layout is not None
        topic = layout.color_topic or layout.depth_topic or layout.gyro_topic
        if topic is None:
            return 0
        for _, _, log_time, msg in self._iter_decoded([topic]):
            stamp = getattr(msg, "stamp_ns", None)
            if stamp is None:
                stamp = stamp_ns(msg.header.stamp)
            return int(stamp) - int(log_time)
        return 0

    def _depth_scale(self) -> float:
        """Metres per unit of integer depth images: ``--depth-scale``, else a librealsense bag's
        ``Depth Units`` (an error when it has none), else millimetres."""
        if self.options.depth_scale_m is not None:
            return self.options.depth_scale_m
        layout = self._rs_layout
        if layout is not None and layout.depth is not None:
            return self._rs_depth_units
        return 0.001

    def _depth_scale_source(self) -> str:
        scale = self._depth_scale()
        layout = self._rs_layout
        if self.options.depth_scale_m is not None:
            return f"depth units {scale:g} m (--depth-scale)"
        if layout is not None and layout.depth_units_topic is not None:
            return f"depth units {scale:g} m from {layout.depth_units_topic}"
        return f"depth units {scale:g} m"

    def _camera_info_intrinsics(self, topic: str, msg: Any) -> CameraIntrinsics:
        if self._rs_layout is not None:  # librealsense's distortion model names
            return rs.intrinsics_from_camera_info(self.path, topic, msg)
        try:
            return camera_info_to_intrinsics(msg)
        except (LogError, DataError) as exc:
            raise self._error(f"{topic}: {exc}") from None

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        layout = self._rs_layout
        if layout is not None:
            out["format"] = (
                f"{out['format']}, {rs.LAYOUT_NAME} (file version {self._rs_file_version})"
            )
            out["layout"] = layout.describe()
        return out

    # -- tf
    @cached_property
    def _tf_pairs(self) -> dict[tuple[str, str], int]:
        tf_topics = [n for n, t in self._types.items() if t in TF_TYPES]
        pairs: dict[tuple[str, str], int] = {}
        if not tf_topics:
            return pairs
        for topic, msgtype, _, msg in self._iter_decoded(tf_topics):
            try:
                records = pose_records(msgtype, msg)
            except LogError as exc:
                raise self._error(f"{topic}: {exc}") from None
            for rec in records:
                key = (rec.parent, rec.child)
                pairs[key] = pairs.get(key, 0) + 1
        return pairs

    def _gt_tf_frames(self) -> tuple[str, str] | None:
        if self.options.gt_frames is not None:
            frames = self.options.gt_frames
            if frames not in self._tf_pairs:
                listed = ", ".join(f"{p}->{c}" for p, c in sorted(self._tf_pairs)) or "none"
                raise self._error(f"no tf transform {frames[0]} -> {frames[1]} (tf has: {listed})")
            return frames
        candidates = [
            (0.0, f"{p} -> {c}")
            for (p, c) in self._tf_pairs
            if is_gt_name(c) or is_gt_name(p) or (p, c) in _KNOWN_GT_FRAMES
        ]
        chosen = pick_one(self.path, "ground-truth tf", "--gt-frames PARENT CHILD", candidates)
        if chosen is None:
            return None
        parent, child = chosen.split(" -> ")
        return parent, child

    def _gt_plan(self) -> tuple[str, str | None, tuple[str, str] | None]:
        """Where ground truth comes from: ``("file", path, None)``, ``("topic", name, None)``,
        ``("tf", tf topic, frames)`` or ``("none", None, None)``.

        Order: an external file, an explicitly named topic, explicitly named tf frames, a
        detected ground-truth pose topic, a detected ground-truth tf transform.
        """
        o = self.options
        if o.ground_truth_file is not None:
            return "file", o.ground_truth_file, None
        topic = self._detected[StreamKind.GROUND_TRUTH]
        has_tf = any(t in TF_TYPES for t in self._types.values())
        if (
            topic is not None
            and self._types[topic] not in TF_TYPES
            and (o.gt_topic is not None or o.gt_frames is None)
        ):
            return "topic", topic, None
        if not has_tf:
            return "none", None, None
        frames = self._gt_tf_frames()
        if frames is None:
            return "none", None, None
        tf_topic = topic if topic is not None and self._types[topic] in TF_TYPES else "/tf"
        return "tf", tf_topic, frames

    def ground_truth_source(self) -> str | None:
        """Where :meth:`ground_truth` reads from: a file, a topic, or ``tf parent -> child``."""
        kind, where, frames = self._gt_plan()
        if kind == "tf" and frames is not None:
            return f"tf {frames[0]} -> {frames[1]}"
        return where

    def pass_ground_truth(self) -> Trajectory | None:
        """The ground truth gathered during the last ``events(..., ground_truth=True)`` pass
        (its time range), or the whole ground truth when it lives outside the message stream."""
        if self._pass_gt:
            collector = self._pass_gt[-1]
            return self.corrected_ground_truth(collector.trajectory() if collector.stamps else None)
        return self.ground_truth()

    def _ground_truth(self) -> Trajectory | None:
        self._check_open()
        kind, where, frames = self._gt_plan()
        if kind == "file" and where is not None:
            return Trajectory.read_tum(where)
        if kind == "topic" and where is not None:
            return self.trajectory(where)
        if kind == "tf" and where is not None:
            return self.trajectory(where, frames)
        return None

    def trajectory(self, topic: str, frames: tuple[str, str] | None = None) -> Trajectory:
        """The poses on ``topic`` (``PoseStamped``, ``PoseWithCovarianceStamped``,
        ``TransformStamped``, ``Odometry``; ``tf`` with ``frames = (parent, child)``)."""
        self._check_open()
        msgtype = self._types.get(topic)
        if msgtype is None:
            poses = [n for n, t in self._types.items() if t in POSE_TYPES or t in TF_TYPES]
            raise self._error(
                f"no topic {topic!r} in this log (pose topics: {', '.join(poses) or 'none'})"
            )
        if msgtype not in POSE_TYPES and msgtype not in TF_TYPES:
            raise self._error(f"topic {topic!r} is {msgtype}, which carries no pose")
        is_tf = msgtype in TF_TYPES
        if is_tf and frames is None:
            raise self._error(
                f"topic {topic!r} is tf: say which transform (parent, child) is the trajectory"
            )
        collector = _PoseCollector(self, topic, frames if is_tf else None)
        for _, mtype, log_time, msg in self._iter_decoded(collector.topics):
            collector.add(mtype, log_time, msg)
        return collector.trajectory()

    # -- camera
    @cached_property
    def _intrinsics(self) -> CameraIntrinsics | None:
        if self.options.intrinsics is not None:
            return self._given_intrinsics(self._image_size)
        topic = self._detected[StreamKind.CAMERA_INFO]
        if topic is None:
            return None
        for _, _, _, msg in self._iter_decoded([topic]):
            return self._camera_info_intrinsics(topic, msg)
        raise self._error(f"{topic} holds no messages")

    def intrinsics(self) -> CameraIntrinsics | None:
        self._check_open()
        return self._intrinsics

    def intrinsics_source(self) -> str:
        if self.options.intrinsics is None and self._detected[StreamKind.CAMERA_INFO] is None:
            return "none (no camera_info stream)"
        return super().intrinsics_source()

    @cached_property
    def _image_size(self) -> tuple[int, int] | None:
        """``(width, height)`` of the first colour image (depth for a depth-only log), or ``None``."""
        for kind in (StreamKind.RGB, StreamKind.DEPTH):
            msg = self._first_images.get(kind)
            if msg is None:
                continue
            if isinstance(msg, ImageMsg):
                return int(msg.width), int(msg.height)
            item = Item(kind, msg.stamp_ns, msg, self._detected[kind] or kind.value)
            image = self._decode_rgb(item) if kind is StreamKind.RGB else self._raw_depth(item)
            return int(image.shape[1]), int(image.shape[0])
        return None

    @cached_property
    def _first_images(self) -> dict[StreamKind, ImageMsg | CompressedImageMsg]:
        out: dict[StreamKind, ImageMsg | CompressedImageMsg] = {}
        for kind in (StreamKind.RGB, StreamKind.DEPTH):
            topic = self._detected[kind]
            if topic is None:
                continue
            for _, msgtype, _, msg in self._iter_decoded([topic]):
                out[kind] = self._image_payload(topic, msgtype, msg)
                break
        return out

    def frame_id(self) -> str:
        layout = self._rs_layout
        if layout is not None and layout.color is not None:
            return layout.color.prefix  # its header frame_id is a version marker, not a frame
        first = self._first_images.get(StreamKind.RGB) or self._first_images.get(StreamKind.DEPTH)
        return first.frame_id if first is not None else ""

    # -- extrinsics from /tf_static
    @cached_property
    def static_tf(self) -> TransformTree | None:
        """The tree of the log's ``/tf_static`` messages (``None`` without such a topic)."""
        from .tf_tree import TransformTree

        topics = [
            n
            for n, t in self._types.items()
            if t in TF_TYPES and n.rstrip("/").endswith("tf_static")
        ]
        if not topics:
            return None
        tree = TransformTree()
        try:
            for _, _, _, msg in self._iter_decoded(topics):
                tree.add_message(msg, static=True)
        except LogError as exc:
            raise self._error(f"{', '.join(topics)}: {exc}") from None
        return tree

    @cached_property
    def _imu_frame_id(self) -> str:
        topic = self._detected.get(StreamKind.IMU)
        if topic is None:
            return ""
        for _, _, _, msg in self._iter_decoded([topic]):
            if isinstance(msg, ImuSample):  # the readers' fast CDR path
                return msg.frame_id
            header = getattr(msg, "header", None)
            return str(getattr(header, "frame_id", "") or "")
        return ""

    def _tf_T_cam_imu(self) -> tuple[NDArray[np.float64], str] | None:
        tree = self.static_tf
        camera, imu = self.frame_id(), self._imu_frame_id
        if tree is None or not camera or not imu or not tree.can_transform(camera, imu):
            return None
        return tree.lookup(camera, imu), f"/tf_static ({camera} <- {imu})"

    def _rs_T_cam_imu(self) -> tuple[NDArray[np.float64], str] | None:
        """A librealsense bag's colour-from-gyroscope extrinsics, if it recorded them."""
        layout = self._rs_layout
        if layout is None:
            return None
        T = rs.T_color_imu(self.path, layout, self._rs_transforms)
        if T is None or layout.color is None or layout.gyro is None:
            return None
        return T, f"librealsense extrinsics ({layout.color}/tf <- {layout.gyro}/tf)"

    def T_cam_imu(self) -> NDArray[np.float64] | None:
        """The log's metadata record if it has one, else ``/tf_static`` between the colour
        image's frame and the IMU message's frame (as realsense-ros publishes them)."""
        found = super().T_cam_imu()
        if found is not None:
            return found
        recorded = self._rs_T_cam_imu()
        if recorded is not None:
            return recorded[0]
        from_tf = self._tf_T_cam_imu()
        return None if from_tf is None else from_tf[0]

    def T_cam_imu_source(self) -> str | None:
        source = super().T_cam_imu_source()
        if source is not None:
            return source
        recorded = self._rs_T_cam_imu()
        if recorded is not None:
            return recorded[1]
        from_tf = self._tf_T_cam_imu()
        return None if from_tf is None else from_tf[1]

    # -- depth registration
    @cached_property
    def _depth_info_topic(self) -> str | None:
        """The depth images' own camera_info (in the depth topic's namespace, not the colour's)."""
        depth = self._detected[StreamKind.DEPTH]
        if depth is None:
            return None
        layout = self._rs_layout
        if layout is not None and depth == layout.depth_topic:
            return layout.depth_info_topic
        colour_info = self._detected[StreamKind.CAMERA_INFO]
        ns = namespace(depth)
        same = [
            n
            for n, t in self._types.items()
            if t in CAMERA_INFO_TYPES and namespace(n) == ns and n != colour_info
        ]
        return same[0] if len(same) == 1 else None

    def _first_camera_info(self, topic: str) -> CameraIntrinsics:
        for _, _, _, msg in self._iter_decoded([topic]):
            return self._camera_info_intrinsics(topic, msg)
        raise self._error(f"{topic} holds no messages")

    @cached_property
    def _depth_size(self) -> tuple[int, int] | None:
        """``(width, height)`` of the first depth image as recorded (before any registration)."""
        msg = self._first_images.get(StreamKind.DEPTH)
        if msg is None:
            return None
        if isinstance(msg, ImageMsg):
            return int(msg.width), int(msg.height)
        item = Item(StreamKind.DEPTH, msg.stamp_ns, msg, self._detected[StreamKind.DEPTH] or "")
        image = self._raw_depth(item)
        return int(image.shape[1]), int(image.shape[0])

    def _camera_tree(self) -> TransformTree | None:
        """``/tf_static`` and ``/tf`` together (``/tf`` edges are looked up at their latest
        sample, as tf2's time 0); ``None`` without tf topics."""
        from .tf_tree import TransformTree

        tf_topics = [n for n, t in self._types.items() if t in TF_TYPES]
        if not tf_topics:
            return None
        tree = TransformTree()
        try:
            for topic, _, _, msg in self._iter_decoded(tf_topics):
                tree.add_message(msg, static=topic.rstrip("/").endswith("tf_static"))
        except LogError as exc:
            raise self._error(f"{', '.join(tf_topics)}: {exc}") from None
        return tree

    def _T_color_depth(
        self, colour_frame: str, depth_frame: str
    ) -> tuple[NDArray[np.float64], str]:
        """``T_color_depth`` and where it came from; an error naming both frames when no
        transform relates them."""
        layout = self._rs_layout
        if layout is not None:
            T = rs.T_color_depth(self.path, layout, self._rs_transforms)
            return T, f"librealsense extrinsics ({layout.color}/tf <- {layout.depth}/tf)"
        static = self.static_tf
        if static is not None and static.can_transform(colour_frame, depth_frame):
            return static.lookup(colour_frame, depth_frame), (
                f"/tf_static ({colour_frame} <- {depth_frame})"
            )
        tree = self._camera_tree()
        if tree is not None:
            try:
                T = tree.lookup(colour_frame, depth_frame)
            except LogError as exc:
                raise self._error(
                    f"depth images are in frame {depth_frame!r}, colour images in "
                    f"{colour_frame!r}, and the log's tf does not relate them ({exc}); vico needs "
                    "T_color_depth to register depth to colour"
                ) from None
            return T, f"tf ({colour_frame} <- {depth_frame})"
        raise self._error(
            f"depth images are in frame {depth_frame!r}, colour images in {colour_frame!r}, and "
            "the log has no /tf_static or /tf to relate them; vico needs T_color_depth to "
            "register depth to colour"
        )

    @cached_property
    def _depth_plan(self) -> DepthPlan | None:
        rgb_topic = self._detected[StreamKind.RGB]
        depth_topic = self._detected[StreamKind.DEPTH]
        rgb_msg = self._first_images.get(StreamKind.RGB)
        if rgb_topic is None or depth_topic is None or rgb_msg is None:
            return None
        colour_K = self._intrinsics
        size = self._depth_size
        if colour_K is None or size is None:
            return None  # events() says what is missing
        from .tf_tree import normalize_frame_id

        colour_frame = normalize_frame_id(rgb_msg.frame_id)
        depth_msg = self._first_images[StreamKind.DEPTH]
        depth_frame = normalize_frame_id(depth_msg.frame_id)
        layout = self._rs_layout
        if layout is not None and layout.color is not None and layout.depth is not None:
            # the header frame_id of a librealsense bag is a version marker ("0", "1"): the
            # streams are the frames, related by the recorded extrinsics
            colour_frame, depth_frame = str(layout.color), str(layout.depth)
        same_frame = not colour_frame or not depth_frame or colour_frame == depth_frame
        info_topic = self._depth_info_topic
        depth_K = self._first_camera_info(info_topic) if info_topic is not None else None
        colour_size = (colour_K.width, colour_K.height)
        if size == colour_size and (
            (depth_K is None and (same_frame or is_registered_depth_name(depth_topic)))
            or (depth_K is not None and _same_camera(depth_K, colour_K))
        ):
            # Registered by the driver: it gives depth the colour camera's frame or intrinsics.
            return None
        look = (
            f"{layout.depth.prefix}/info/camera_info"
            if layout is not None and layout.depth is not None
            else f"{namespace(depth_topic)}/camera_info"
        )
        if depth_K is None:
            if size != colour_size:
                why = (
                    f"depth images are {size[0]}x{size[1]} and colour images "
                    f"{colour_size[0]}x{colour_size[1]}"
                )
            else:
                why = (
                    f"depth images are in frame {depth_frame!r}, colour images in {colour_frame!r}"
                )
            raise self._error(
                f"{why}, and there is no camera_info for the depth images (looked for {look}); "
                "vico needs the depth intrinsics to register depth to colour"
            )
        assert info_topic is not None
        if (depth_K.width, depth_K.height) != size:
            raise self._error(
                f"{depth_topic}: depth images are {size[0]}x{size[1]} but {info_topic} says "
                f"{depth_K.width}x{depth_K.height}"
            )
        if same_frame:
            T = np.eye(4)
            source = "identity (depth and colour share their frame)"
        else:
            T, source = self._T_color_depth(colour_frame, depth_frame)
        return DepthPlan(depth_K, info_topic, T, source)

    def depth_plan(self) -> DepthPlan | None:
        """How vico registers depth to colour, or ``None`` when the log's depth images are
        registered already (same size and intrinsics as colour; or, without a camera_info of
        their own, colour's frame or a registered topic name such as ``aligned_depth_to_color``).

        Otherwise the depth images are back-projected with their own camera_info, moved with
        ``T_color_depth`` (from ``/tf_static``, else ``/tf``; identity when depth and colour
        share their frame id) and projected into the colour camera
        (:class:`~vico.datasets.depth_registration.DepthRegistration`). A depth stream that
        cannot be related to colour (no camera_info of its own, no transform between the frames)
        is an error naming what is missing.
        """
        self._check_open()
        return self._depth_plan

    def decoding_is_heavy(self) -> bool:
        chosen = [self._detected[StreamKind.RGB], self._detected[StreamKind.DEPTH]]
        if any(t is not None and self._types[t] in COMPRESSED_TYPES for t in chosen):
            return True
        try:
            return self._depth_plan is not None
        except LogError:
            return False  # events() reports it

    def depth_registration_source(self) -> str:
        plan = self.depth_plan()
        if plan is None:
            text = "registered in the log" if self._detected[StreamKind.DEPTH] else "no depth"
        else:
            text = plan.describe()
        if self._rs_layout is not None and self._detected[StreamKind.DEPTH] is not None:
            text += f"; {self._depth_scale_source()}"
        return text

    @cached_property
    def _registration(self) -> DepthRegistration:
        """The registration of this log's depth to colour (read-only: shared by every decoding
        thread)."""
        from .depth_registration import DepthRegistration

        plan = self._depth_plan
        colour_K = self._intrinsics
        assert plan is not None
        assert colour_K is not None
        return DepthRegistration(plan.depth_K, colour_K, plan.T_color_depth)

    def _image_details(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for kind, msg in self._first_images.items():
            if isinstance(msg, ImageMsg):
                out[kind.value] = {
                    "encoding": msg.encoding,
                    "width": msg.width,
                    "height": msg.height,
                }
            else:
                out[kind.value] = {"format": msg.format}
        return out

    # -- items and decoding
    def _image_payload(self, topic: str, msgtype: str, msg: Any) -> ImageMsg | CompressedImageMsg:
        try:
            if msgtype in COMPRESSED_TYPES:
                return compressed_image_from_msg(msg)
            return image_from_msg(msg)
        except LogError as exc:  # the converters report malformed messages as LogError
            raise self._error(f"{topic}: malformed image message ({exc})") from None

    def _items(
        self, start_ns: int | None, end_ns: int | None, kinds: frozenset[StreamKind]
    ) -> Iterator[Item]:
        if StreamKind.DEPTH in kinds:
            self.depth_plan()  # a depth stream that cannot be registered fails before any frame
            self._depth_scale()  # so do unknown depth units
        topic_kind: dict[str, StreamKind] = {}
        for k in kinds:
            name = self._detected[k]
            if name is not None:
                topic_kind[name] = k
        collector = None
        if self._pass_gt is not None:
            plan, where, frames = self._gt_plan()
            if plan in ("topic", "tf") and where is not None:
                collector = _PoseCollector(self, where, frames if plan == "tf" else None)
                self._pass_gt.append(collector)
                for name in collector.topics:
                    topic_kind.setdefault(name, StreamKind.GROUND_TRUTH)
        margin = round(self.options.reorder_window_s * 1e9) + round(
            self.options.pair_tolerance_s * 1e9
        )
        lo = None if start_ns is None else start_ns - margin
        hi = None if end_ns is None else end_ns + margin
        if self._rs_layout is not None and (lo is not None or hi is not None):
            # stamps are device time, log times the capture time since recording started: shift
            # by the first frame's difference, with 2 s of slack for latency and clock drift
            shift, slack = self._rs_stamp_offset_ns, 2_000_000_000
            lo = None if lo is None else max(0, lo - shift - slack)
            hi = None if hi is None else max(0, hi - shift + slack)
        united = None
        accel_topic = None
        if StreamKind.IMU in kinds and len(self.imu_topics()) == 2:
            from .imu_streams import UnitedImu

            accel_topic = self.imu_topics()[0]
            topic_kind[accel_topic] = StreamKind.IMU
            united = UnitedImu()
        gyro_frame = ""  # the united samples are in the gyroscope's frame
        for topic, msgtype, log_time, msg in self._iter_decoded(list(topic_kind), lo, hi):
            kind = topic_kind[topic]
            payload: ImageMsg | CompressedImageMsg | ImuSample
            if kind is StreamKind.GROUND_TRUTH:
                if collector is not None:
                    collector.add(msgtype, log_time, msg)
                continue
            if kind is StreamKind.IMU:
                try:
                    payload = imu_to_sample(msg)
                except LogError as exc:  # the converters report malformed messages as LogError
                    raise self._error(f"{topic}: malformed IMU message ({exc})") from None
                stamp = payload.stamp_ns
                if stamp == 0:
                    payload = ImuSample(
                        log_time, payload.gyro_rad_s, payload.accel_m_s2, payload.frame_id
                    )
                    stamp = log_time
                if united is not None:
                    if topic != accel_topic:
                        gyro_frame = payload.frame_id
                    try:
                        if topic == accel_topic:
                            ready = united.push_accel(stamp, payload.accel_m_s2)
                        else:
                            ready = united.push_gyro(stamp, payload.gyro_rad_s)
                    except LogError as exc:
                        raise self._error(f"{topic}: {exc}") from None
                    for sample in ready:
                        yield Item(
                            kind,
                            sample.stamp_ns,
                            ImuSample(
                                sample.stamp_ns,
                                sample.gyro_rad_s,
                                sample.accel_m_s2,
                                gyro_frame,
                            ),
                            topic,
                        )
                    continue
            else:
                payload = self._image_payload(topic, msgtype, msg)
                stamp = payload.stamp_ns if payload.stamp_ns != 0 else log_time
            yield Item(kind, stamp, payload, topic)

    def _decode_rgb(self, item: Item) -> NDArray[np.uint8]:
        m = item.payload
        try:
            if isinstance(m, CompressedImageMsg):
                return codecs.decode_compressed_color(m.format, m.data)
            if self._rs_layout is not None and m.encoding in ("YUYV", "yuv422"):
                # packed 4:2:2 colour, as librealsense records its YUYV and UYVY formats
                return rs.decode_yuv422(m.encoding, m.height, m.width, m.step, m.data)
            rgb = codecs.decode_color(m.encoding, m.height, m.width, m.step, m.data, m.is_bigendian)
            # a zero-copy view would keep the whole message buffer (a decompressed chunk) alive
            return rgb if rgb.flags.owndata else rgb.copy()
        except VicoError as exc:
            raise self._error(f"{item.topic} at {item.stamp_ns} ns: {exc}") from None

    def _decode_depth(self, item: Item) -> NDArray[np.float32]:
        depth = self._raw_depth(item)
        if self._depth_plan is None:
            return depth
        try:
            return self._registration(depth)
        except DataError as exc:
            raise self._error(f"{item.topic} at {item.stamp_ns} ns: {exc}") from None

    def _raw_depth(self, item: Item) -> NDArray[np.float32]:
        """The depth image [m] as recorded."""
        m = item.payload
        scale = self._depth_scale()
        try:
            if isinstance(m, CompressedImageMsg):
                return codecs.decode_compressed_depth(m.format, m.data, depth_scale_m=scale)
            return codecs.decode_depth(
                m.encoding, m.height, m.width, m.step, m.data, m.is_bigendian, depth_scale_m=scale
            )
        except VicoError as exc:
            raise self._error(f"{item.topic} at {item.stamp_ns} ns: {exc}") from None


class _PoseCollector:
    """Gathers the poses of one trajectory source (a pose topic, or one tf pair) from messages."""

    def __init__(self, log: RosLog, topic: str, frames: tuple[str, str] | None) -> None:
        self.log = log
        self.topic = topic
        self.frames = frames
        self.topics = (
            [n for n, t in log._types.items() if t in TF_TYPES] if frames is not None else [topic]
        )
        self.stamps: list[int] = []
        self.poses: list[NDArray[np.float64]] = []

    def add(self, msgtype: str, log_time: int, msg: Any) -> None:
        try:
            records = pose_records(msgtype, msg)
        except LogError as exc:
            raise self.log._error(f"{self.topic}: {exc}") from None
        for rec in records:
            if self.frames is not None and (rec.parent, rec.child) != self.frames:
                continue
            stamp = rec.stamp_ns if rec.stamp_ns != 0 else log_time
            if self.stamps and stamp == self.stamps[-1]:
                continue
            if self.stamps and stamp < self.stamps[-1]:
                raise self.log._error(
                    f"non-monotonic stamps on {self.topic}: {stamp} ns after {self.stamps[-1]} ns"
                )
            self.stamps.append(stamp)
            self.poses.append(rec.T)

    def trajectory(self) -> Trajectory:
        if not self.stamps:
            what = (
                f"{self.frames[0]} -> {self.frames[1]} on {self.topic}"
                if self.frames
                else self.topic
            )
            raise self.log._error(f"no poses for {what}")
        try:
            return Trajectory.from_poses(
                np.asarray(self.stamps, dtype=np.int64), np.stack(self.poses)
            )
        except DataError as exc:
            raise self.log._error(f"{self.topic}: {exc}") from None
