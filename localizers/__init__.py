"""vico.localizers: the Localizer protocol, the registry, one module per localizer family."""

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
