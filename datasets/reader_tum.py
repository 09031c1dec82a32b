"""Reading TUM RGB-D benchmark folders: ``rgb.txt``, ``depth.txt``, ``groundtruth.txt``, ``accelerometer.txt``.

Depth PNGs hold ``depth_factor`` units per metre (5000 by default, ``LogOptions.depth_scale_m``
overrides). The Kinect accelerometer has no gyroscope, so its samples carry NaN rates.

Intrinsics, the first that applies: ``LogOptions.intrinsics`` (``--intrinsics``); a
``calibration.txt`` (ETH3D style ``fx fy cx cy [k1 k2 p1 p2 k3]``); the freiburg1/2/3 preset
named in the folder's name (the name as given, else, when that names none, the name of the
folder it resolves to through symlinks, so every command reading the same folder picks the
same preset); else the ROS default 525/525/319.5/239.5. Presets and the ROS default are for
640x480 images and are scaled to the folder's image size.
"""

from __future__ import annotations

import heapq
import re
from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from . import codecs
from .calibration import (
    INTRINSICS_PRESETS,
    KINECT_READOUT_S,
    ROS_DEFAULT_INTRINSICS,
    fit_intrinsics,
)
from .errors import DataError, LogError
from .fileio import read_text
from .logs import Item, Log, LogOptions, StreamKind, TopicInfo
from .types import CameraIntrinsics, ImuSample, Trajectory, seconds_text_to_ns

__all__ = ["TUM_DEPTH_FACTOR", "TUM_INTRINSICS", "TumLog", "write_frame_subset"]

#: Depth PNG units per metre in the TUM RGB-D benchmark.
TUM_DEPTH_FACTOR = 5000.0

#: Colour-camera calibrations published with the benchmark, for 640x480 images.
TUM_INTRINSICS = INTRINSICS_PRESETS

_SEP = re.compile(r"[\s,]+")


def _read_list(path: Path, n_fields: int) -> list[tuple[int, list[str]]]:
    """``(stamp_ns, fields)`` per non-comment line of a TUM list file."""
    rows: list[tuple[int, list[str]]] = []
    text = read_text(path)
    previous = None
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        fields = _SEP.split(s)
        if len(fields) != n_fields:
            msg = f"{path}:{lineno}: expected {n_fields} fields, found {len(fields)}"
            raise LogError(msg)
        try:
            stamp = seconds_text_to_ns(fields[0])
        except DataError:
            msg = f"{path}:{lineno}: not a time stamp: {fields[0]!r}"
            raise LogError(msg) from None
        if previous is not None and stamp < previous:
            msg = (
                f"{path}:{lineno}: non-monotonic stamps ({fields[0]} after an earlier, later stamp)"
            )
            raise LogError(msg)
        previous = stamp
        rows.append((stamp, fields[1:]))
    return rows


class TumLog(Log):
    """A TUM RGB-D benchmark folder (either of ``rgb.txt`` and ``depth.txt`` may be missing)."""

    format = "TUM RGB-D folder"

    def __init__(self, path: Path, options: LogOptions) -> None:
        super().__init__(path, options)
        self._rgb = _read_list(path / "rgb.txt", 2) if (path / "rgb.txt").is_file() else []
        self._depth = _read_list(path / "depth.txt", 2) if (path / "depth.txt").is_file() else []
        accel_file = path / "accelerometer.txt"
        self._accel = _read_list(accel_file, 4) if accel_file.is_file() else []
        if not self._rgb and not self._depth:
            raise self._error("rgb.txt and depth.txt list no images")
        self._scale = options.depth_scale_m or 1.0 / TUM_DEPTH_FACTOR

    def topics(self) -> list[TopicInfo]:
        out = []
        for name, rows, kind in (
            ("rgb.txt", self._rgb, StreamKind.RGB),
            ("depth.txt", self._depth, StreamKind.DEPTH),
            ("accelerometer.txt", self._accel, StreamKind.IMU),
        ):
            if rows:
                out.append(TopicInfo(name, "TUM list", len(rows), kind))
        gt = self.path / "groundtruth.txt"
        if gt.is_file():
            out.append(
                TopicInfo(
                    "groundtruth.txt",
                    "TUM trajectory",
                    len(self._gt_lines),
                    StreamKind.GROUND_TRUTH,
                )
            )
        return out

    @cached_property
    def _gt_lines(self) -> list[str]:
        gt = self.path / "groundtruth.txt"
        text = gt.read_text(encoding="utf-8", errors="replace")
        return [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]

    def streams(self) -> dict[StreamKind, str | None]:
        gt: str | None = None
        if self.options.ground_truth_file is not None:
            gt = self.options.ground_truth_file
        elif (self.path / "groundtruth.txt").is_file():
            gt = "groundtruth.txt"
        return {
            StreamKind.RGB: "rgb.txt" if self._rgb else None,
            StreamKind.DEPTH: "depth.txt" if self._depth else None,
            StreamKind.CAMERA_INFO: self.intrinsics_source(),
            StreamKind.IMU: "accelerometer.txt" if self._accel else None,
            StreamKind.GROUND_TRUTH: gt,
        }

    def time_range_ns(self) -> tuple[int, int]:
        stamps = [
            rows[i][0] for rows in (self._rgb, self._depth, self._accel) if rows for i in (0, -1)
        ]
        return min(stamps), max(stamps)

    # -- camera
    @cached_property
    def _image_size(self) -> tuple[int, int]:
        rows, base = (self._rgb, "rgb") if self._rgb else (self._depth, "depth")
        image = self._imread(self.path / rows[0][1][0], cv2.IMREAD_UNCHANGED, base)
        return int(image.shape[1]), int(image.shape[0])

    @cached_property
    def _preset(self) -> tuple[str, str] | None:
        """``(preset, why)`` by folder name: the name as given, else the resolved folder's name.

        The one rule for every command: a symlink ``mylog -> rgbd_dataset_freiburg1_xyz`` gives
        freiburg1 whether a command opens the link or its target, and a link whose own name
        says ``freiburg2`` gives freiburg2 either way.
        """
        given = self.path.name
        for name in TUM_INTRINSICS:
            if name in given.lower():
                return name, "folder name"
        try:
            resolved = self.path.resolve().name
        except (OSError, RuntimeError):  # a symlink loop, an unreadable parent
            return None
        if resolved != given:
            for name in TUM_INTRINSICS:
                if name in resolved.lower():
                    return name, f"name of the resolved folder {resolved}"
        return None

    @cached_property
    def _intrinsics_source(self) -> str:
        if (self.path / "calibration.txt").is_file():
            return "calibration.txt"
        if self._preset is not None:
            name, why = self._preset
            return f"{name} preset ({why})"
        return "ROS default 525/525/319.5/239.5 (no freiburg1/2/3 in the folder name)"

    def intrinsics_source(self) -> str:
        if self.options.intrinsics is not None:
            return super().intrinsics_source()
        return self._intrinsics_source

    def colour_readout(self) -> tuple[float | None, str]:
        """The TUM RGB-D benchmark's freiburg folders were recorded with a Kinect v1 (freiburg1,
        freiburg2) or an Asus Xtion (freiburg3): rolling-shutter colour cameras
        (:data:`~vico.datasets.calibration.KINECT_READOUT_S`)."""
        if self._preset is not None:
            name, why = self._preset
            return KINECT_READOUT_S, f"Kinect v1 / Xtion colour camera ({name}, {why})"
        return super().colour_readout()

    def depth_readout(self) -> tuple[float | None, str]:
        """The Kinect v1 and the Xtion compute depth from the structured-light pattern seen by
        an infrared camera that reads its rows one after the other like the colour camera; its
        readout is taken to be the colour camera's (:data:`~vico.datasets.calibration.KINECT_READOUT_S`)."""
        if self._preset is not None:
            name, why = self._preset
            return KINECT_READOUT_S, f"Kinect v1 / Xtion infrared camera ({name}, {why})"
        return super().depth_readout()

    @cached_property
    def _intrinsics(self) -> CameraIntrinsics:
        if self.options.intrinsics is not None:
            return self._given_intrinsics(self._image_size)
        width, height = self._image_size
        calib = self.path / "calibration.txt"
        if not calib.is_file():
            preset = self._preset
            base = TUM_INTRINSICS[preset[0]] if preset is not None else ROS_DEFAULT_INTRINSICS
            return fit_intrinsics(base, (width, height), scale=True, source=self._intrinsics_source)
        fields = _SEP.split(calib.read_text(encoding="utf-8", errors="replace").strip())
        try:
            values = [float(v) for v in fields if v]
        except ValueError:
            raise self._error(
                "calibration.txt: expected numbers 'fx fy cx cy [distortion...]'"
            ) from None
        if len(values) < 4:
            raise self._error(
                f"calibration.txt: expected at least fx fy cx cy, found {len(values)} numbers"
            )
        fx, fy, cx, cy = values[:4]
        try:
            return CameraIntrinsics(width, height, fx, fy, cx, cy, "plumb_bob", tuple(values[4:]))
        except DataError as exc:
            raise self._error(f"calibration.txt: {exc}") from None

    def intrinsics(self) -> CameraIntrinsics | None:
        self._check_open()
        return self._intrinsics

    # -- items
    def _items(
        self, start_ns: int | None, end_ns: int | None, kinds: frozenset[StreamKind]
    ) -> Iterator[Item]:
        streams: list[Iterator[tuple[int, int, StreamKind, Any]]] = []
        if StreamKind.RGB in kinds:
            streams.append(((s, 0, StreamKind.RGB, f[0]) for s, f in self._rgb))
        if StreamKind.DEPTH in kinds:
            streams.append(((s, 1, StreamKind.DEPTH, f[0]) for s, f in self._depth))
        if StreamKind.IMU in kinds:
            streams.append(((s, 2, StreamKind.IMU, f) for s, f in self._accel))
        for stamp, _, kind, payload in heapq.merge(*streams, key=lambda r: (r[0], r[1])):
            if kind is StreamKind.IMU:
                try:
                    accel = np.array([float(v) for v in payload])
                except ValueError:
                    raise self._error(
                        f"accelerometer.txt: not a number in {' '.join(payload)!r}"
                    ) from None
                yield Item(
                    kind, stamp, ImuSample(stamp, np.full(3, np.nan), accel), "accelerometer.txt"
                )
            else:
                yield Item(
                    kind, stamp, payload, "rgb.txt" if kind is StreamKind.RGB else "depth.txt"
                )

    def _imread(self, path: Path, flags: int, what: str) -> NDArray[np.generic]:
        if not path.is_file():
            raise self._error(f"{what} image {path.name} listed but missing")
        image = cv2.imread(str(path), flags)
        if image is None:
            raise self._error(f"{what} image {path.name} cannot be decoded")
        return image

    def _decode_rgb(self, item: Item) -> NDArray[np.uint8]:
        image = self._imread(self.path / item.payload, cv2.IMREAD_COLOR, "colour")
        if image.dtype != np.uint8:
            raise self._error(f"colour image {item.payload} is not 8-bit")
        return np.asarray(
            cv2.cvtColor(np.asarray(image, dtype=np.uint8), cv2.COLOR_BGR2RGB), dtype=np.uint8
        )

    def _decode_depth(self, item: Item) -> NDArray[np.float32]:
        image = self._imread(self.path / item.payload, cv2.IMREAD_UNCHANGED, "depth")
        if image.ndim != 2 or image.dtype != np.uint16:
            raise self._error(f"depth image {item.payload} is not a 16-bit single-channel PNG")
        return codecs.decode_depth(
            "16UC1",
            image.shape[0],
            image.shape[1],
            image.strides[0],
            image.data,
            depth_scale_m=self._scale,
        )

    def _ground_truth(self) -> Trajectory | None:
        self._check_open()
        if self.options.ground_truth_file is not None:
            return Trajectory.read_tum(self.options.ground_truth_file)
        gt = self.path / "groundtruth.txt"
        if not gt.is_file():
            return None
        return Trajectory.read_tum(gt)

    def decoding_is_heavy(self) -> bool:
        return True  # PNG files

    def depth_registration_source(self) -> str:
        return "registered in the log (a TUM RGB-D folder's depth is registered to colour)"

    def summary(self) -> dict[str, Any]:
        """As :meth:`Log.summary`, plus ``ground_truth_duplicate_stamps``: the ground-truth poses
        dropped for repeating a stamp (the first is kept), or ``ground_truth_error`` when the
        ground truth cannot be read."""
        out = super().summary()
        if out.get("ground_truth") is not None:
            try:
                truth = self.ground_truth()
            except LogError as exc:
                out["ground_truth_error"] = str(exc)
            else:
                if truth is not None:
                    out["ground_truth_duplicate_stamps"] = truth.duplicate_stamps
        return out


#: Files a frame subset shares with its original folder (linked, not copied).
_SHARED_FILES = ("groundtruth.txt", "accelerometer.txt", "calibration.txt")


def write_frame_subset(
    folder: str | Path,
    out: str | Path,
    step: int = 1,
    frames: int | None = None,
    *,
    depth_offset_s: float | None = None,
) -> Path:
    """A TUM folder ``out`` holding every ``step``-th of the first ``frames`` colour images of
    ``folder``, with the stamps as recorded.

    With ``step`` 1 it is an excerpt: it keeps every depth image from a tenth of a second
    before the first colour image to a tenth after the last, so it pairs as the whole folder
    does. With a larger ``step`` it is the recording a camera at ``1 / step`` of the frame
    rate would have made, the standard robustness sweep (``step`` times the motion per frame):
    each colour image keeps the one depth image exposed nearest to it (each depth image once).
    A depth image's exposure is its stamp minus ``depth_offset_s`` (``None``: the folder's
    own, measured by :meth:`~vico.datasets.logs.Log.depth_sync` on the whole folder, where
    every depth image is a candidate). The lists name the original images by absolute path
    and the ground truth, accelerometer and calibration files are symbolic links: nothing is
    copied and the original is not touched.
    """
    src, dst = Path(folder), Path(out)
    if step < 1:
        msg = f"frame step must be at least 1, got {step}"
        raise DataError(msg)
    rgb = _read_list(src / "rgb.txt", 2)[:frames:step]
    depth = _read_list(src / "depth.txt", 2)
    stamps = np.array([s for s, _ in depth], dtype=np.int64)
    wanted = np.array([s for s, _ in rgb], dtype=np.int64)
    chosen = []
    if step == 1 and len(wanted):
        margin = 100_000_000
        chosen = [d for d in depth if wanted[0] - margin <= d[0] <= wanted[-1] + margin]
    elif len(stamps) and len(wanted):
        if depth_offset_s is None:
            with TumLog(src, LogOptions()) as log:
                depth_offset_s = log.depth_sync().offset_s
        exposed = stamps - round(depth_offset_s * 1e9)
        right = np.clip(np.searchsorted(exposed, wanted), 1, len(exposed) - 1)
        left = right - 1
        nearest = np.where(
            np.abs(exposed[left] - wanted) <= np.abs(exposed[right] - wanted), left, right
        )
        if len(exposed) == 1:
            nearest = np.zeros(len(wanted), np.intp)
        chosen = [depth[i] for i in dict.fromkeys(int(i) for i in nearest)]
    dst.mkdir(parents=True)
    for name, rows in (("rgb.txt", rgb), ("depth.txt", chosen)):
        lines = [
            f"{stamp // 10**9}.{stamp % 10**9:09d} {(src / f[0]).resolve()}" for stamp, f in rows
        ]
        (dst / name).write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    for name in _SHARED_FILES:
        if (src / name).is_file():
            (dst / name).symlink_to((src / name).resolve())
    return dst
