"""The ``Localizer`` protocol, what a localizer may ask of a log, and the class attributes it declares.

A localizer is built from its own typed config (a frozen dataclass, see
:mod:`vico.datasets.config`) and a :class:`LocalizerContext` holding what the log carries
(intrinsics, marker map, camera-IMU extrinsics, which streams exist). It is then fed IMU
samples and frames in time order and returns one :class:`PoseEstimate` per frame.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from vico.datasets.calibration import IMU_NOISE_KEYS, check_rigid, load_imu_noise, load_T_cam_imu
from vico.datasets.errors import DataError, LocalizerError
from vico.datasets.types import CameraIntrinsics, ImuSample, MarkerMap, PoseEstimate, RGBDFrame

if TYPE_CHECKING:
    from vico.datasets.logs import Log

__all__ = [
    "Localizer",
    "LocalizerContext",
    "Need",
    "ReportFrame",
    "check_config",
]


def check_config(
    config: Any,
    *,
    positive: tuple[str, ...] = (),
    fractions: tuple[str, ...] = (),
    depth_range: bool = False,
) -> None:
    """Raise :class:`LocalizerError` naming the first field of ``config`` out of its range.

    ``positive`` fields must be > 0, ``fractions`` in [0, 1]; with ``depth_range``,
    ``0 < min_depth_m < max_depth_m``.
    """
    for name in positive:
        if not getattr(config, name) > 0:
            msg = f"{name} must be positive, got {getattr(config, name)}"
            raise LocalizerError(msg)
    for name in fractions:
        if not 0.0 <= getattr(config, name) <= 1.0:
            msg = f"{name} must be in [0, 1], got {getattr(config, name)}"
            raise LocalizerError(msg)
    if depth_range and not 0 < config.min_depth_m < config.max_depth_m:
        msg = f"depth range [{config.min_depth_m}, {config.max_depth_m}] m is empty or negative"
        raise LocalizerError(msg)


class Need(enum.StrEnum):
    """Something a localizer needs from the log."""

    RGB = "rgb"  # colour images
    DEPTH = "depth"  # depth images registered to colour
    IMU = "imu"  # an IMU stream
    MARKER_MAP = "marker map"  # the poses of the fiducial markers in the world
    T_CAM_IMU = "T_cam_imu"  # camera-IMU extrinsics


class ReportFrame(enum.StrEnum):
    """Which frame a localizer's poses are in."""

    WORLD = "world"  # absolute (markers): the world frame of the marker map
    ODOMETRY = "odometry"  # relative: its first frame, or the world when given an initial pose


@dataclass(frozen=True, slots=True, eq=False)
class LocalizerContext:
    """What a localizer may use from the log it runs on.

    ``source`` names the log in error messages; ``streams`` lists which of ``rgb``, ``depth``
    and ``imu`` the log has.
    """

    source: str = "<log>"
    intrinsics: CameraIntrinsics | None = None
    marker_map: MarkerMap | None = None
    T_cam_imu: NDArray[np.float64] | None = None
    streams: frozenset[str] = frozenset({"rgb", "depth", "imu"})
    #: the IMU's noise densities and random walks (vico's names, see
    #: :func:`~vico.datasets.calibration.load_imu_noise`) from ``--imu-noise`` or the log's
    #: own metadata, and where they came from; ``None``: the filter's defaults
    imu_noise: dict[str, float] | None = None
    imu_noise_source: str | None = None
    #: the colour camera's rolling-shutter readout time, first row to last [s] (0: a global
    #: shutter; ``None``: the log does not say), and where it came from
    #: (:meth:`~vico.datasets.logs.Log.colour_readout`)
    colour_readout_s: float | None = None
    colour_readout_source: str | None = None
    #: the same for the depth camera (:meth:`~vico.datasets.logs.Log.depth_readout`)
    depth_readout_s: float | None = None
    depth_readout_source: str | None = None

    @classmethod
    def from_log(
        cls,
        log: Log,
        *,
        marker_map: MarkerMap | str | Path | None = None,
        T_cam_imu: NDArray[np.float64] | str | Path | None = None,
        imu_noise: dict[str, float] | str | Path | None = None,
    ) -> LocalizerContext:
        """The context of an open log; a marker map, ``T_cam_imu`` or IMU noise given here
        (object or YAML file) overrides what the log carries."""
        from vico.datasets.logs import StreamKind

        streams = log.sensor_streams()
        available = frozenset(
            name
            for name, kind in (
                ("rgb", StreamKind.RGB),
                ("depth", StreamKind.DEPTH),
                ("imu", StreamKind.IMU),
            )
            if streams.get(kind) is not None
        )
        mm = MarkerMap.load(marker_map) if isinstance(marker_map, str | Path) else marker_map
        T = load_T_cam_imu(T_cam_imu) if isinstance(T_cam_imu, str | Path) else T_cam_imu
        if T is not None:
            try:
                T = check_rigid(T, "T_cam_imu")
            except DataError as exc:
                raise LocalizerError(f"{log.path}: {exc}") from None
        intrinsics = log.intrinsics() if available & {"rgb", "depth"} else None
        noise: dict[str, float] | None
        noise_source: str | None
        if isinstance(imu_noise, str | Path):
            noise, noise_source = load_imu_noise(imu_noise), str(imu_noise)
        elif imu_noise is not None:
            noise, noise_source = dict(imu_noise), "given"
        else:
            noise = imu_noise_from_log(log)
            noise_source = "the log's metadata" if noise is not None else None
        readout, readout_source = log.colour_readout()
        depth_readout, depth_readout_source = log.depth_readout()
        return cls(
            source=str(log.path),
            intrinsics=intrinsics,
            marker_map=mm if mm is not None else log.marker_map(),
            T_cam_imu=T if T is not None else log.T_cam_imu(),
            streams=available,
            imu_noise=noise,
            imu_noise_source=noise_source,
            colour_readout_s=readout,
            colour_readout_source=readout_source,
            depth_readout_s=depth_readout,
            depth_readout_source=depth_readout_source,
        )

    def check(self, name: str, needs: frozenset[Need]) -> None:
        """A :class:`LocalizerError` naming the log and the first need it does not meet."""
        for need in sorted(needs):
            missing = None
            if need in (Need.RGB, Need.DEPTH, Need.IMU) and need.value not in self.streams:
                what = {
                    Need.RGB: "colour images",
                    Need.DEPTH: "depth images",
                    Need.IMU: "an IMU stream",
                }[need]
                missing = f"{name} needs {what}, and the log has none"
            elif need is Need.MARKER_MAP and self.marker_map is None:
                missing = f"{name} needs a marker map: the log carries none, give one with --markers MAP.yaml"
            elif (
                need is Need.MARKER_MAP
                and self.marker_map is not None
                and len(self.marker_map) == 0
            ):
                missing = f"{name} needs a marker map with at least one marker"
            elif need is Need.T_CAM_IMU and self.T_cam_imu is None:
                missing = f"{name} needs the camera-IMU extrinsics: the log carries none, give them with --T-cam-imu FILE.yaml"
            if missing is not None:
                raise LocalizerError(f"{self.source}: {missing}")


@runtime_checkable
class Localizer(Protocol):
    """The whole contract of a camera localizer.

    Class attributes: ``name`` (registry key), ``description`` (one line), ``Config`` (its
    frozen config dataclass), ``needs`` (what it needs from the log), ``reports_in``
    (world or odometry frame).
    """

    name: ClassVar[str]
    description: ClassVar[str]
    Config: ClassVar[type[Any]]
    needs: ClassVar[frozenset[Need]]
    reports_in: ClassVar[ReportFrame]

    def reset(self, initial: PoseEstimate | None = None) -> None:
        """Forget all state; odometry localizers given ``initial`` report in the world frame."""
        ...

    def update_imu(self, sample: ImuSample) -> None:
        """Take one IMU sample (in time order with the frames); localizers without IMU ignore it."""
        ...

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        """Take one frame and return the camera pose estimate at its stamp."""
        ...


def imu_noise_from_log(log: Log) -> dict[str, float] | None:
    """The IMU noise a vico synthetic log was generated with (the ``imu`` key of its
    ``vico.scenario`` metadata record), or ``None`` (other logs, or a noiseless IMU, which no
    filter can be tuned to)."""
    import json

    from vico.datasets.logs import METADATA_SCENARIO

    record = log.metadata().get(METADATA_SCENARIO)
    text = record.get("imu") if record is not None else None
    if text is None:
        return None
    try:
        data = json.loads(text)
        values = {name: float(data[name]) for name in IMU_NOISE_KEYS}
    except (ValueError, TypeError, KeyError):
        msg = f"{log.path}: the imu metadata of vico.scenario is not a vico IMU model"
        raise LocalizerError(msg) from None
    if not all(math.isfinite(v) and v > 0 for v in values.values()):
        return None
    return values
