"""vico.localizers: the Localizer protocol, the registry, one module per localizer family."""

from vico.datasets import open3d_import

from .base import Localizer, LocalizerContext, Need, ReportFrame
from .registry import (
    BUILTIN,
    ENTRY_POINT_GROUP,
    LocalizerInfo,
    available,
    build_localizer,
    describe,
    localizer_class,
)

open3d_import.install()  # Open3D without its plotly viewer (loaded if ever called)

__all__ = [
    "BUILTIN",
    "ENTRY_POINT_GROUP",
    "Localizer",
    "LocalizerContext",
    "LocalizerInfo",
    "Need",
    "ReportFrame",
    "available",
    "build_localizer",
    "describe",
    "localizer_class",
]
