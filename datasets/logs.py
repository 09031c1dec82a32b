"""Opening recorded logs: ``open_log(path) -> Log``, stream detection, and time-ordered events.

A :class:`Log` yields :class:`RGBDFrame` and :class:`ImuSample` in time order
(:meth:`Log.events`), colour and depth paired by nearest stamp within a tolerance; it streams,
so memory does not grow with the length of the log. The reader is picked from one table by
suffix or folder contents (:data:`READERS`).
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import heapq
import json
import math
import re
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .errors import DataError, LogError
from .types import CameraIntrinsics, ImuSample, MarkerMap, RGBDFrame, Trajectory

if TYPE_CHECKING:
    from .depth_sync import DepthSync

__all__ = [
    "READERS",
    "EventStats",
    "Log",
    "LogOptions",
    "StreamKind",
    "TopicInfo",
    "open_log",
]


class StreamKind(enum.StrEnum):
    """What a topic carries, for vico."""

    RGB = "rgb"
    DEPTH = "depth"
    CAMERA_INFO = "camera_info"
    IMU = "imu"
    GROUND_TRUTH = "ground_truth"
    TF = "tf"


@dataclass(frozen=True, slots=True)
class LogOptions:
    """How to read a log; every field has a working default.

    Topic fields name streams explicitly (auto-detected when ``None``); ``gt_frames`` selects
    the ``tf`` pair ``(parent, child)`` that is ground truth; ``ground_truth_file`` is an
    external TUM file; ``depth_scale_m`` is the metres per unit of integer depth images
    (default 0.001 for ROS, 1/5000 for TUM folders).

    ``intrinsics`` overrides what the log says about its camera (camera_info, a TUM folder's
    preset or ``calibration.txt``); ``intrinsics_source`` says where they came from (shown as
    ``given (<source>)``), and ``scale_intrinsics`` scales them to the log's image size
    (presets) instead of requiring that size (calibration files). :meth:`with_intrinsics`
    sets all three from a preset name or a YAML file.

    ``depth_time_offset_s``: how long before its stamp each depth image was exposed, on the
    colour stamps' clock; depth stamps are moved back by it before colour and depth are paired
    and before depth-only frames are stamped. ``None`` measures it from the images
    (:mod:`vico.datasets.depth_sync`; 0 for one synchronized capture).
    """

    rgb_topic: str | None = None
    depth_topic: str | None = None
    camera_info_topic: str | None = None
    imu_topic: str | None = None
    gt_topic: str | None = None
    gt_frames: tuple[str, str] | None = None
    ground_truth_file: str | None = None
    pair_tolerance_s: float = 0.02
    reorder_window_s: float = 0.5
    depth_scale_m: float | None = None
    intrinsics: CameraIntrinsics | None = None
    intrinsics_source: str | None = None
    scale_intrinsics: bool = False
    gt_time_offset_s: float = 0.0
    gt_T_body_cam: tuple[tuple[float, ...], ...] | None = None
    depth_time_offset_s: float | None = None

    def __post_init__(self) -> None:
        if self.depth_time_offset_s is not None and not (
            math.isfinite(self.depth_time_offset_s) and abs(self.depth_time_offset_s) < 1.0
        ):
            msg = (
                "depth time offset must be a number of seconds under 1 in size, got "
                f"{self.depth_time_offset_s}"
            )
            raise DataError(msg)
        if not math.isfinite(self.gt_time_offset_s):
            msg = f"ground-truth time offset must be a finite number of seconds, got {self.gt_time_offset_s}"
            raise DataError(msg)
        if self.gt_T_body_cam is not None:
            from .calibration import check_rigid

            T = check_rigid(np.asarray(self.gt_T_body_cam, dtype=np.float64), "T_body_cam")
            object.__setattr__(self, "gt_T_body_cam", tuple(tuple(float(v) for v in r) for r in T))
        if not (self.pair_tolerance_s >= 0 and math.isfinite(self.pair_tolerance_s)):
            msg = f"pair tolerance must be a non-negative number of seconds, got {self.pair_tolerance_s}"
            raise DataError(msg)
        if not (self.reorder_window_s >= 0 and math.isfinite(self.reorder_window_s)):
            msg = f"reorder window must be a non-negative number of seconds, got {self.reorder_window_s}"
            raise DataError(msg)
        if self.depth_scale_m is not None and not (self.depth_scale_m > 0):
            msg = f"depth scale must be positive, got {self.depth_scale_m}"
            raise DataError(msg)

    def with_intrinsics(self, spec: str | Path | None) -> LogOptions:
        """These options with the intrinsics ``spec`` names: a preset (``freiburg1``, ``freiburg2``,
        ``freiburg3``; scaled to the log's image size) or a camera_info / flat YAML file (for
        the log's image size); ``None`` leaves them as they are. A bad spec raises :class:`LogError`."""
        if spec is None:
            return self
        from .calibration import is_intrinsics_preset, load_intrinsics

        preset = is_intrinsics_preset(spec)
        return dataclasses.replace(
            self,
            intrinsics=load_intrinsics(spec),
            intrinsics_source=f"--intrinsics {str(spec).strip().lower()}" if preset else str(spec),
            scale_intrinsics=preset,
        )


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One stream of a log as :meth:`Log.topics` lists it."""

    name: str
    msgtype: str
    count: int
    kind: StreamKind | None = None


@dataclass(slots=True)
class EventStats:
    """What the last :meth:`Log.events` pass produced and dropped."""

    frames: int = 0
    paired: int = 0
    unpaired_rgb: int = 0
    unpaired_depth: int = 0
    imu: int = 0

    def to_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


# ----------------------------------------------------------------------------- items


@dataclass(slots=True)
class Item:
    """A message on its way to becoming an event: its kind, header stamp and payload."""

    kind: StreamKind
    stamp_ns: int
    payload: Any
    topic: str = ""


_IMU_FIRST = 0
_FRAME_NEXT = 1


def _depth_shifted(items: Iterator[Item], shift_ns: int) -> Iterator[Item]:
    """``items`` with every depth image's stamp moved ``shift_ns`` back (to its exposure)."""
    for item in items:
        if item.kind is StreamKind.DEPTH:
            item = Item(item.kind, item.stamp_ns - shift_ns, item.payload, item.topic)
        yield item


#: Metadata record names vico writes into its MCAP logs and reads back.
METADATA_MARKER_MAP = "vico.marker_map"  # {"yaml": <MarkerMap YAML>}
METADATA_T_CAM_IMU = "vico.T_cam_imu"  # {"matrix": <JSON 4x4 rows>}
METADATA_INFO = "vico.info"  # free-form {str: str}
#: vico's synthetic logs: the scenario, seed, sizes, rates, sensor and IMU parameters (flat strings)
METADATA_SCENARIO = "vico.scenario"


_Ready = tuple[int, int, int, Callable[[], "RGBDFrame | ImuSample"]]  # stamp, order, seq, make


def _heap_retained(events: Iterator[RGBDFrame | ImuSample]) -> Iterator[RGBDFrame | ImuSample]:
    """``events`` with freed frame buffers kept mapped while they stream (no page faults per frame)."""
    from .memory import retained_heap

    with retained_heap():
        yield from events


def _constant(sample: ImuSample) -> Callable[[], ImuSample]:
    return lambda: sample


class Log(abc.ABC):
    """A recorded log. Use as a context manager; methods fail after :meth:`close`."""

    format: ClassVar[str] = "log"

    def __init__(self, path: Path, options: LogOptions) -> None:
        self.path = path
        self.options = options
        self.stats = EventStats()
        self.kind: str = type(self).format
        self._closed = False
        self._pass_gt: list[Any] | None = None
        self._depth_sync: DepthSync | None = None

    # -- life cycle
    def __enter__(self) -> Log:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        self._closed = True

    def _check_open(self) -> None:
        if self._closed:
            msg = f"{self.path}: log is closed"
            raise LogError(msg)

    def _error(self, text: str) -> LogError:
        return LogError(f"{self.path}: {text}")

    # -- what subclasses provide
    @abc.abstractmethod
    def topics(self) -> list[TopicInfo]:
        """Every stream in the log with its type, message count and detected kind."""

    @abc.abstractmethod
    def streams(self) -> dict[StreamKind, str | None]:
        """The stream chosen for each kind (topic name, file, or ``None``)."""

    def sensor_streams(self) -> dict[StreamKind, str | None]:
        """The colour, depth, camera_info and IMU streams (cheaper than :meth:`streams`)."""
        return self.streams()

    @abc.abstractmethod
    def time_range_ns(self) -> tuple[int, int]:
        """First and last stamp in the log [ns]."""

    @abc.abstractmethod
    def intrinsics(self) -> CameraIntrinsics | None:
        """The colour camera's intrinsics (the depth camera's for a depth-only log)."""

    def intrinsics_source(self) -> str:
        """Where :meth:`intrinsics` come from: ``given (...)`` when :attr:`LogOptions.intrinsics`
        is set, else the log's own (``camera_info`` here; readers say more)."""
        if self.options.intrinsics is not None:
            source = self.options.intrinsics_source
            return f"given ({source})" if source else "given"
        return "camera_info"

    def _given_intrinsics(self, image_size: tuple[int, int] | None) -> CameraIntrinsics:
        """:attr:`LogOptions.intrinsics` for the log's images of ``image_size`` (``None``: not
        known): scaled to it when :attr:`LogOptions.scale_intrinsics`, else it must match."""
        from .calibration import fit_intrinsics

        given = self.options.intrinsics
        assert given is not None
        if image_size is None:
            return given
        try:
            return fit_intrinsics(
                given,
                image_size,
                scale=self.options.scale_intrinsics,
                source=self.options.intrinsics_source or "the given intrinsics",
            )
        except LogError as exc:
            raise self._error(str(exc)) from None

    @abc.abstractmethod
    def _items(
        self, start_ns: int | None, end_ns: int | None, kinds: frozenset[StreamKind]
    ) -> Iterator[Item]:
        """RGB, depth and IMU items in log order (header stamps nearly sorted)."""

    @abc.abstractmethod
    def _decode_rgb(self, item: Item) -> NDArray[np.uint8]: ...

    @abc.abstractmethod
    def _decode_depth(self, item: Item) -> NDArray[np.float32]: ...

    def ground_truth(self) -> Trajectory | None:
        """The ground-truth trajectory ``T_world_camera``, or ``None`` when the log has none.

        The recorded poses are moved onto the camera as :meth:`corrected_ground_truth` says.
        """
        return self.corrected_ground_truth(self._ground_truth())

    @abc.abstractmethod
    def _ground_truth(self) -> Trajectory | None:
        """The recorded ground-truth poses, as the log has them."""

    def corrected_ground_truth(self, recorded: Trajectory | None) -> Trajectory | None:
        """``recorded`` on the camera: ``T_world_cam = T_world_body T_body_cam`` when motion
        capture tracked a marker body (``gt_T_body_cam``), and its stamps minus
        ``gt_time_offset_s`` (so that estimate stamps plus the offset match them, as evo's
        ``--t_offset``). ``None`` stays ``None``."""
        o = self.options
        if recorded is None or (o.gt_time_offset_s == 0.0 and o.gt_T_body_cam is None):
            return recorded
        stamps = recorded.stamps_ns - round(o.gt_time_offset_s * 1e9)
        poses = recorded.poses()
        if o.gt_T_body_cam is not None:
            poses = poses @ np.asarray(o.gt_T_body_cam, dtype=np.float64)
        out = Trajectory.from_poses(stamps, poses)
        return dataclasses.replace(out, duplicate_stamps=recorded.duplicate_stamps)

    def decoding_is_heavy(self) -> bool:
        """Whether decoding a frame costs enough (PNG or JPEG images, depth registration) that
        a reader process on another core pays for the hand-over (see
        :class:`~vico.datasets.shm_events.ProcessEvents`); raw images are not."""
        return False

    def depth_registration_source(self) -> str:
        """How the depth images relate to colour: registered in the log, or registered by vico
        (with which depth camera and extrinsic). Raises ``LogError`` when they cannot be."""
        return "registered in the log"

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records (name -> string mapping); empty for formats without them."""
        return {}

    def colour_readout(self) -> tuple[float | None, str]:
        """``(seconds, source)``: the colour camera's rolling-shutter readout time, first row to
        last (0: a global shutter), where the log tells it; ``(None, why)`` where it does not."""
        return None, "not known from the log"

    def depth_readout(self) -> tuple[float | None, str]:
        """``(seconds, source)``: the depth camera's rolling-shutter readout time, first row to
        last (0: a global shutter), where the log tells it; ``(None, why)`` where it does not."""
        return None, "not known from the log"

    def depth_sync(self) -> DepthSync:
        """When the depth images were exposed on the colour clock: ``depth_time_offset_s``
        when given, else measured from the images once (:func:`vico.datasets.depth_sync.estimate`)."""
        if self._depth_sync is not None:
            return self._depth_sync
        from .depth_sync import DepthSync, estimate

        given = self.options.depth_time_offset_s
        sync = DepthSync(given, "given") if given is not None else self._depth_sync_known()
        if sync is None:
            pass_gt, self._pass_gt = self._pass_gt, None  # not a ground-truth pass
            try:
                sync = estimate(self)
            finally:
                self._pass_gt = pass_gt
        self._depth_sync = sync
        return sync

    def _depth_sync_known(self) -> DepthSync | None:
        """The depth timing a format knows without looking at the images, or ``None``."""
        return None

    def frame_id(self) -> str:
        return ""

    def marker_map(self) -> MarkerMap | None:
        """The marker map the log carries (vico writes it into MCAP metadata), or ``None``."""
        record = self.metadata().get(METADATA_MARKER_MAP)
        if record is None:
            return None
        try:
            return MarkerMap.from_yaml(record.get("yaml", ""), f"{self.path}: marker map metadata")
        except DataError as exc:
            raise LogError(str(exc)) from None

    def T_cam_imu_source(self) -> str | None:
        """Where :meth:`T_cam_imu` comes from (``None`` when the log carries none)."""
        return "metadata" if METADATA_T_CAM_IMU in self.metadata() else None

    def T_cam_imu(self) -> NDArray[np.float64] | None:
        """The camera-IMU extrinsics the log carries (maps IMU-frame points into the camera frame)."""
        record = self.metadata().get(METADATA_T_CAM_IMU)
        if record is None:
            return None
        try:
            T = np.asarray(json.loads(record["matrix"]), dtype=float).reshape(4, 4)
        except (KeyError, ValueError, TypeError):
            raise self._error("T_cam_imu metadata is not a 4x4 matrix") from None
        if not np.isfinite(T).all() or not np.allclose(T[3], [0, 0, 0, 1]):
            raise self._error("T_cam_imu metadata is not a rigid transform")
        return T

    # -- events
    def events(
        self,
        start_ns: int | None = None,
        end_ns: int | None = None,
        *,
        rgb: bool = True,
        depth: bool = True,
        imu: bool = True,
        ground_truth: bool = False,
    ) -> Iterator[RGBDFrame | ImuSample]:
        """Frames and IMU samples with ``start_ns <= stamp <= end_ns``, in stamp order.

        Colour and depth are paired by nearest stamp within ``pair_tolerance_s`` (one to
        one); images left without a partner are counted in :attr:`stats`, not yielded. A log
        with only colour or only depth yields frames of that alone. At equal stamps IMU
        samples come first. ``rgb``/``depth``/``imu`` switch streams off (not decoded).
        With ``ground_truth`` the same pass gathers the ground-truth poses it reads, which
        :meth:`pass_ground_truth` returns afterwards (one read of the file instead of two).
        """
        self._check_open()
        streams = self.sensor_streams()
        want_rgb = rgb and streams.get(StreamKind.RGB) is not None
        want_depth = depth and streams.get(StreamKind.DEPTH) is not None
        shift_ns = round(self.depth_sync().offset_s * 1e9) if want_depth else 0
        want_imu = imu and streams.get(StreamKind.IMU) is not None
        if (rgb or depth) and not (want_rgb or want_depth) and not (imu and want_imu):
            raise self._error(
                "no colour or depth image stream found (name one with --rgb-topic / --depth-topic)"
            )
        intr = self.intrinsics() if (want_rgb or want_depth) else None
        if (want_rgb or want_depth) and intr is None:
            raise self._error(
                "no camera_info for the image stream; vico needs the camera intrinsics"
            )
        kinds = frozenset(
            k
            for k, on in (
                (StreamKind.RGB, want_rgb),
                (StreamKind.DEPTH, want_depth),
                (StreamKind.IMU, want_imu),
            )
            if on
        )
        self.stats = EventStats()
        self._pass_gt = [] if ground_truth else None
        items = self._items(start_ns, end_ns, kinds)
        if shift_ns:
            items = _depth_shifted(items, shift_ns)
        return _heap_retained(self._merge(items, kinds, intr, start_ns, end_ns))

    def pass_ground_truth(self) -> Trajectory | None:
        """The ground truth after an ``events(..., ground_truth=True)`` pass (readers whose ground
        truth is not in the message stream return the whole of it)."""
        return self.ground_truth()

    def _merge(
        self,
        items: Iterator[Item],
        kinds: frozenset[StreamKind],
        intr: CameraIntrinsics | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[RGBDFrame | ImuSample]:
        tol = round(self.options.pair_tolerance_s * 1e9)
        window = round(self.options.reorder_window_s * 1e9)
        paired_mode = StreamKind.RGB in kinds and StreamKind.DEPTH in kinds
        stats = self.stats
        ready: list[_Ready] = []
        rgb_q: deque[Item] = deque()
        depth_q: deque[Item] = deque()
        last: dict[StreamKind, int] = {}
        seq = 0
        max_seen = -(2**62)
        emitted = -(2**62)
        frame_id = self.frame_id()

        def frame(r: Item | None, d: Item | None) -> Callable[[], RGBDFrame]:
            def make() -> RGBDFrame:
                assert intr is not None
                stamp = r.stamp_ns if r is not None else d.stamp_ns  # type: ignore[union-attr]
                rgb = self._decode_rgb(r) if r is not None else None
                depth = self._decode_depth(d) if d is not None else None
                shape = (intr.height, intr.width)
                for name, image in (("colour", rgb), ("depth", depth)):
                    if image is not None and image.shape[:2] != shape:
                        raise self._error(
                            f"{name} image is {image.shape[1]}x{image.shape[0]} but the camera_info says "
                            f"{intr.width}x{intr.height}; vico needs depth registered to colour"
                        )
                return RGBDFrame(stamp, rgb, depth, intr, frame_id)

            return make

        def push(stamp: int, order: int, make: Callable[[], RGBDFrame | ImuSample]) -> None:
            nonlocal seq
            heapq.heappush(ready, (stamp, order, seq, make))
            seq += 1

        def in_range(stamp: int) -> bool:
            return (start_ns is None or stamp >= start_ns) and (end_ns is None or stamp <= end_ns)

        def decide(final: bool) -> None:
            """Pair every colour image whose partner can no longer change."""
            if not paired_mode:
                return
            depth_latest = last.get(StreamKind.DEPTH)
            while rgb_q:
                r = rgb_q[0]
                settled = (
                    final
                    or (depth_latest is not None and depth_latest > r.stamp_ns + tol)
                    or r.stamp_ns + tol < max_seen - window
                )
                if not settled:
                    break
                rgb_q.popleft()
                while depth_q and depth_q[0].stamp_ns < r.stamp_ns - tol:
                    depth_q.popleft()
                    stats.unpaired_depth += 1
                best = None
                best_gap = tol + 1
                for i, d in enumerate(depth_q):
                    if d.stamp_ns > r.stamp_ns + tol:
                        break
                    gap = abs(d.stamp_ns - r.stamp_ns)
                    if gap < best_gap:
                        best, best_gap = i, gap
                if best is None:
                    stats.unpaired_rgb += 1
                    continue
                for _ in range(best):
                    depth_q.popleft()
                    stats.unpaired_depth += 1
                d = depth_q.popleft()
                stats.paired += 1
                push(r.stamp_ns, _FRAME_NEXT, frame(r, d))
            if not rgb_q:
                # no colour image waits: depth older than any future colour image can use is done
                limit = max_seen - window - tol
                while depth_q and depth_q[0].stamp_ns < limit:
                    depth_q.popleft()
                    stats.unpaired_depth += 1

        def emit(final: bool) -> Iterator[RGBDFrame | ImuSample]:
            nonlocal emitted
            limit = max_seen - window
            if rgb_q:
                limit = min(limit, rgb_q[0].stamp_ns - 1)
            while ready and (final or ready[0][0] <= limit):
                stamp, _, _, make = heapq.heappop(ready)
                emitted = stamp
                event = make()
                if isinstance(event, RGBDFrame):
                    stats.frames += 1
                else:
                    stats.imu += 1
                yield event

        for item in items:
            stamp = item.stamp_ns
            previous = last.get(item.kind)
            if previous is not None and stamp < previous:
                raise self._error(
                    f"non-monotonic stamps on {item.topic or item.kind.value}: {stamp} ns after {previous} ns"
                )
            if stamp < emitted:
                raise self._error(
                    f"{item.topic or item.kind.value} at {stamp} ns arrives more than the reorder window "
                    f"({self.options.reorder_window_s} s) after later messages; stamps of this stream lag the others"
                )
            last[item.kind] = stamp
            max_seen = max(max_seen, stamp)
            if item.kind is StreamKind.IMU:
                if in_range(stamp):
                    push(stamp, _IMU_FIRST, _constant(item.payload))
            elif not paired_mode:
                if in_range(stamp):
                    if item.kind is StreamKind.RGB:
                        push(stamp, _FRAME_NEXT, frame(item, None))
                    else:
                        push(stamp, _FRAME_NEXT, frame(None, item))
            elif item.kind is StreamKind.RGB:
                if in_range(stamp):
                    rgb_q.append(item)
            else:
                depth_q.append(item)
            decide(final=False)
            yield from emit(final=False)
        decide(final=True)
        stats.unpaired_depth += len(depth_q)
        depth_q.clear()
        yield from emit(final=True)

    # -- trajectories
    def trajectory(self, topic: str, frames: tuple[str, str] | None = None) -> Trajectory:
        """The poses on ``topic`` (``tf`` topics need ``frames = (parent, child)``)."""
        raise self._error(f"this {self.kind} has no pose topics (asked for {topic!r})")

    def summary(self) -> dict[str, Any]:
        """What ``vico inspect`` prints: streams, counts, rates, detection, metadata."""
        start, end = self.time_range_ns()
        duration = max(0.0, (end - start) * 1e-9)
        streams = self.streams()
        readout_s, readout_source = self.colour_readout()
        depth_readout_s, depth_readout_source = self.depth_readout()
        topics = []
        for t in self.topics():
            rate = t.count / duration if duration > 0 and t.count > 1 else None
            topics.append(
                {
                    "name": t.name,
                    "type": t.msgtype,
                    "count": t.count,
                    "rate_hz": rate,
                    "kind": t.kind.value if t.kind else None,
                }
            )
        intr = None
        try:
            k = self.intrinsics()
            intr = k.to_dict() if k is not None else None
        except LogError as exc:
            intr = {"error": str(exc)}
        images = self._image_details()
        meta = self.metadata()
        marker_map = self.marker_map()
        T_cam_imu = self.T_cam_imu()
        try:
            depth_registration = self.depth_registration_source()
        except LogError as exc:
            depth_registration = f"error: {exc}"
        depth_timing: dict[str, Any] | None = None
        if streams.get(StreamKind.DEPTH) is not None:
            try:
                sync = self.depth_sync()
                depth_timing = {
                    "offset_s": sync.offset_s,
                    "source": sync.source,
                    "frames": sync.frames,
                }
            except LogError as exc:
                depth_timing = {"error": str(exc)}
        return {
            "path": str(self.path),
            "format": self.kind,
            "start_ns": start,
            "end_ns": end,
            "duration_s": duration,
            "topics": topics,
            "detected": {k.value: v for k, v in streams.items()},
            "images": images,
            "intrinsics": intr,
            "intrinsics_source": self.intrinsics_source(),
            "colour_readout": {"seconds": readout_s, "source": readout_source},
            "depth_readout": {"seconds": depth_readout_s, "source": depth_readout_source},
            "ground_truth": streams.get(StreamKind.GROUND_TRUTH),
            "marker_map": None
            if marker_map is None
            else {"markers": len(marker_map), "ids": [m.id for m in marker_map]},
            "T_cam_imu": None if T_cam_imu is None else T_cam_imu.tolist(),
            "T_cam_imu_source": self.T_cam_imu_source(),
            "depth_registration": depth_registration,
            "depth_timing": depth_timing,
            "metadata": meta,
        }

    def _image_details(self) -> dict[str, dict[str, Any]]:
        """Encoding and resolution of the chosen image streams (from their first message)."""
        return {}


# ----------------------------------------------------------------------------- detection

_GT_NAME = re.compile(
    r"(ground_?truth|groundtruth|(^|[/_])gt($|[/_])|vicon|mocap|optitrack|qualisys)", re.IGNORECASE
)
_NOT_CAMERA = re.compile(
    r"(infra|(^|/)ir(/|$)|confidence|disparity|rgb_to_depth|/mask)", re.IGNORECASE
)
_REGISTERED_DEPTH = re.compile(
    r"(aligned_depth_to_color|depth_to_rgb|depth_registered|registered)", re.IGNORECASE
)


def image_topic_kind(name: str) -> StreamKind | None:
    """Colour, depth, or neither, by the topic name of an image stream."""
    if _NOT_CAMERA.search(name):
        return None
    low = name.lower()
    if "depth" in low:
        return StreamKind.DEPTH
    if any(k in low for k in ("color", "colour", "rgb", "image")):
        return StreamKind.RGB
    return None


def image_topic_rank(name: str, kind: StreamKind, compressed: bool) -> float:
    """Lower is preferred: registered depth before raw depth, raw before compressed."""
    rank = 0.0
    if kind is StreamKind.DEPTH and not _REGISTERED_DEPTH.search(name):
        rank += 1.0
    if kind is StreamKind.RGB and ("mono" in name.lower() or "rect" in name.lower()):
        rank += 1.0
    if compressed:
        rank += 0.5
    return rank


def is_registered_depth_name(name: str) -> bool:
    """Whether a depth topic's name says its driver registered it to colour
    (``aligned_depth_to_color``, ``depth_to_rgb``, ``depth_registered``)."""
    return bool(_REGISTERED_DEPTH.search(name))


def is_gt_name(name: str) -> bool:
    return bool(_GT_NAME.search(name))


def namespace(topic: str) -> str:
    """``/camera/color/image_raw/compressed`` -> ``/camera/color``."""
    parts = topic.rstrip("/").split("/")
    while parts and parts[-1] in ("compressed", "compressedDepth", "theora"):
        parts.pop()
    return "/".join(parts[:-1])


def pick_one(path: Path, what: str, option: str, ranked: list[tuple[float, str]]) -> str | None:
    """The best-ranked candidate; an error listing the tie when several share the best rank."""
    if not ranked:
        return None
    ranked.sort()
    best = [name for rank, name in ranked if rank == ranked[0][0]]
    if len(best) > 1:
        msg = f"{path}: ambiguous {what} stream: {', '.join(best)}; choose one with {option}"
        raise LogError(msg)
    return best[0]


# ----------------------------------------------------------------------------- the table

_SUFFIX_READERS: dict[str, str] = {
    ".mcap": "vico.datasets.reader_mcap:McapLog",
    ".bag": "vico.datasets.reader_rosbags:RosbagLog",
}
_FOLDER_READERS: list[tuple[str, Callable[[Path], bool], str]] = [
    (
        "ROS 2 bag folder",
        lambda p: (p / "metadata.yaml").is_file(),
        "vico.datasets.reader_rosbags:RosbagLog",
    ),
    (
        "TUM RGB-D folder",
        lambda p: (p / "rgb.txt").is_file() or (p / "depth.txt").is_file(),
        "vico.datasets.reader_tum:TumLog",
    ),
]

#: How each kind of path is read: suffix -> reader, then folder tests in order.
READERS = {
    "suffix": _SUFFIX_READERS,
    "folder": [(name, target) for name, _, target in _FOLDER_READERS],
}


def _load(target: str) -> type[Log]:
    import importlib

    module, _, name = target.partition(":")
    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, Log)
    return cls


def reader_for(path: Path) -> type[Log]:
    """The reader class for ``path`` (by suffix, or by what a folder contains)."""
    if path.is_dir():
        for _, test, target in _FOLDER_READERS:
            if test(path):
                return _load(target)
        msg = f"{path}: not a log folder (no metadata.yaml of a ROS 2 bag, no rgb.txt/depth.txt of a TUM RGB-D folder)"
        raise LogError(msg)
    if not path.exists():
        msg = f"{path}: no such file or folder"
        raise LogError(msg)
    suffix_target = _SUFFIX_READERS.get(path.suffix.lower())
    if suffix_target is None:
        msg = f"{path}: unknown log format {path.suffix!r} (vico reads .mcap, .bag, ROS 2 bag folders and TUM RGB-D folders)"
        raise LogError(msg)
    return _load(suffix_target)


def open_log(path: str | Path, options: LogOptions | None = None, **overrides: Any) -> Log:
    """Open a log for reading; ``overrides`` are :class:`LogOptions` fields.

    Raises :class:`LogError` (naming the file) when the path is missing, of an unknown
    format, corrupt, or when an explicitly named stream does not exist.
    """
    p = Path(path)
    opts = options or LogOptions()
    if overrides:
        try:
            opts = dataclasses.replace(opts, **overrides)
        except TypeError as exc:
            msg = f"{p}: {exc}"
            raise LogError(msg) from None
        except DataError as exc:
            msg = f"{p}: {exc}"
            raise LogError(msg) from None
    cls = reader_for(p)
    return cls(p, opts)
