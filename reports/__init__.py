"""vico.reports: trajectory metrics, result files and HTML reports."""

from .alignment import Alignment, AlignMethod, align, umeyama
from .association import Association, AssociationRule, associate, interpolate_trajectory
from .availability import Availability, Jumps, availability, jumps, outliers
from .consistency import NeesBlock, NeesResult, NeesStats, anees_bounds, nees, nees_errors
from .estimates import (
    EstimateTable,
    estimates_from_dataframe,
    estimates_to_dataframe,
    read_estimates_columns,
    read_estimates_parquet,
    write_estimates_parquet,
)
from .evaluation import EvalOptions, evaluate
from .metrics import (
    APE_RELATIONS,
    DeltaUnit,
    PoseRelation,
    RpeErrors,
    Statistic,
    ape,
    delta_pairs,
    rpe,
    statistics,
)
from .results import (
    EvalResult,
    flatten_metrics,
    metrics_to_json,
    nest_metrics,
    read_metrics_json,
    write_metrics_json,
)

__all__ = [
    "APE_RELATIONS",
    "AlignMethod",
    "Alignment",
    "Association",
    "AssociationRule",
    "Availability",
    "DeltaUnit",
    "EstimateTable",
    "EvalOptions",
    "EvalResult",
    "Jumps",
    "NeesBlock",
    "NeesResult",
    "NeesStats",
    "PoseRelation",
    "RpeErrors",
    "Statistic",
    "align",
    "anees_bounds",
    "ape",
    "associate",
    "availability",
    "delta_pairs",
    "estimates_from_dataframe",
    "estimates_to_dataframe",
    "evaluate",
    "flatten_metrics",
    "interpolate_trajectory",
    "jumps",
    "metrics_to_json",
    "nees",
    "nees_errors",
    "nest_metrics",
    "outliers",
    "read_estimates_columns",
    "read_estimates_parquet",
    "read_metrics_json",
    "rpe",
    "statistics",
    "umeyama",
    "write_estimates_parquet",
    "write_metrics_json",
]
