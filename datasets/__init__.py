"""vico.datasets: core types, log readers and writers, synthetic logs."""

from .errors import (
    ConfigError,
    ControlError,
    DataError,
    EvaluationError,
    LocalizerError,
    LogError,
    ReportError,
    ScenarioError,
    VicoError,
)
from .logs import Log, LogOptions, open_log
from .types import (
    CameraIntrinsics,
    ImuSample,
    Marker,
    MarkerMap,
    PoseEstimate,
    RGBDFrame,
    Status,
    Trajectory,
)

__all__ = [
    "CameraIntrinsics",
    "ConfigError",
    "ControlError",
    "DataError",
    "EvaluationError",
    "ImuSample",
    "LocalizerError",
    "Log",
    "LogError",
    "LogOptions",
    "Marker",
    "MarkerMap",
    "PoseEstimate",
    "RGBDFrame",
    "ReportError",
    "ScenarioError",
    "Status",
    "Trajectory",
    "VicoError",
    "open_log",
]
