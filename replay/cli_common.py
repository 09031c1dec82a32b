"""Options and helpers shared by the ``vico`` commands: log stream selection, console output."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from vico.datasets.logs import LogOptions

__all__ = [
    "ESTIMATE",
    "CameraInfoTopic",
    "DepthScale",
    "DepthTopic",
    "GroundTruthFile",
    "GtFrames",
    "GtTBodyCam",
    "GtTopic",
    "ImuTopic",
    "Intrinsics",
    "PairTolerance",
    "RgbTopic",
    "TOffset",
    "estimates_T_body_cam",
    "make_log_options",
]

RgbTopic = Annotated[
    str | None, typer.Option("--rgb-topic", help="Colour image topic (auto-detected when omitted).")
]
DepthTopic = Annotated[
    str | None, typer.Option("--depth-topic", help="Depth image topic, registered to colour.")
]
CameraInfoTopic = Annotated[
    str | None, typer.Option("--camera-info-topic", help="camera_info topic of the colour camera.")
]
ImuTopic = Annotated[str | None, typer.Option("--imu-topic", help="IMU topic.")]
GtTopic = Annotated[
    str | None,
    typer.Option("--gt-topic", help="Ground-truth pose topic (PoseStamped, Odometry, tf, ...)."),
]
GtFrames = Annotated[
    tuple[str, str] | None,
    typer.Option(
        "--gt-frames", help="Ground truth as the tf transform PARENT CHILD.", metavar="PARENT CHILD"
    ),
]
GroundTruthFile = Annotated[
    Path | None, typer.Option("--ground-truth", help="Ground truth from a TUM trajectory file.")
]
PairTolerance = Annotated[
    float, typer.Option("--pair-tolerance", help="Colour/depth pairing tolerance [s].")
]
DepthScale = Annotated[
    float | None,
    typer.Option(
        "--depth-scale", help="Metres per unit of integer depth images (0.001 ROS, 0.0002 TUM)."
    ),
]

#: The value of ``--gt-T-body-cam`` that asks for hand-eye calibration instead of a file.
ESTIMATE = "estimate"

GtTBodyCam = Annotated[
    str | None,
    typer.Option(
        "--gt-T-body-cam",
        help="YAML with T_body_cam (4x4, or translation + quaternion_xyzw): the camera in the "
        "motion-capture body frame; the ground truth becomes T_world_body T_body_cam. The "
        "literal 'estimate' solves T_body_cam from the estimates and the (time-shifted) ground "
        "truth by hand-eye calibration (AX = XB over pose pairs 1 s apart; the motion must turn "
        "about two non-parallel axes), prints it and evaluates with it.",
        metavar="FILE.yaml|estimate",
    ),
]
TOffset = Annotated[
    float,
    typer.Option(
        "--t-offset",
        help="Seconds added to the estimate stamps to put them on the ground truth's clock "
        "(evo's --t_offset): the ground truth is shifted by minus this.",
    ),
]
Intrinsics = Annotated[
    str | None,
    typer.Option(
        "--intrinsics",
        help=(
            "Camera intrinsics, overriding the log's (camera_info, calibration.txt, the folder-name "
            "preset): freiburg1, freiburg2 or freiburg3 (the TUM RGB-D calibrations for 640x480, "
            "scaled to the log's image size), or a YAML file (a ROS camera_info YAML as "
            "camera_calibration writes it, or width, height, fx, fy, cx, cy[, distortion_model, "
            "distortion]) for the log's image size."
        ),
        metavar="freiburg1|freiburg2|freiburg3|FILE.yaml",
    ),
]


def estimates_T_body_cam(gt_T_body_cam: str | Path | None) -> bool:
    """Whether ``--gt-T-body-cam`` asks for hand-eye calibration (the literal ``estimate``)."""
    return gt_T_body_cam is not None and str(gt_T_body_cam) == ESTIMATE


def make_log_options(
    rgb_topic: str | None = None,
    depth_topic: str | None = None,
    camera_info_topic: str | None = None,
    imu_topic: str | None = None,
    gt_topic: str | None = None,
    gt_frames: tuple[str, str] | None = None,
    ground_truth: Path | None = None,
    pair_tolerance: float = 0.02,
    depth_scale: float | None = None,
    intrinsics: str | None = None,
    gt_T_body_cam: str | Path | None = None,
    t_offset: float = 0.0,
) -> LogOptions:
    """:class:`LogOptions` from the shared command-line options (bad values raise ``LogError``;
    ``intrinsics`` and ``gt_T_body_cam`` are read here, so a bad preset or file fails before
    any work). ``gt_T_body_cam`` = ``estimate`` leaves the ground truth on the body (see
    :func:`estimates_T_body_cam`): the command solves ``T_body_cam`` after localization."""
    from vico.datasets.errors import DataError, LogError
    from vico.datasets.logs import LogOptions

    kwargs: dict[str, Any] = {
        "rgb_topic": rgb_topic,
        "depth_topic": depth_topic,
        "camera_info_topic": camera_info_topic,
        "imu_topic": imu_topic,
        "gt_topic": gt_topic,
        "gt_frames": tuple(gt_frames) if gt_frames else None,
        "ground_truth_file": str(ground_truth) if ground_truth is not None else None,
        "pair_tolerance_s": pair_tolerance,
        "depth_scale_m": depth_scale,
        "gt_time_offset_s": t_offset,
    }
    if gt_T_body_cam is not None and not estimates_T_body_cam(gt_T_body_cam):
        from vico.datasets.calibration import load_transform

        kwargs["gt_T_body_cam"] = tuple(map(tuple, load_transform(gt_T_body_cam, "T_body_cam")))
    try:
        options = LogOptions(**kwargs)
    except DataError as exc:
        raise LogError(str(exc)) from None
    return options.with_intrinsics(intrinsics)
