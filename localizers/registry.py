"""The localizer registry: one table line per built-in localizer, plus the ``vico.localizers`` entry points.

Entries are ``"module:Class"`` strings, so a localizer's heavy dependencies (OpenCV, Open3D,
KISS-ICP) are imported only when it is used. A third-party package adds localizers with an
entry point in the group ``vico.localizers`` whose value is ``"package.module:Class"``.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

from vico.datasets.config import FieldInfo, build_config, config_fields
from vico.datasets.errors import LocalizerError

from .base import Localizer, LocalizerContext, Need, ReportFrame

__all__ = [
    "BUILTIN",
    "ENTRY_POINT_GROUP",
    "LocalizerInfo",
    "available",
    "build_localizer",
    "describe",
    "localizer_class",
]

ENTRY_POINT_GROUP = "vico.localizers"

#: name -> "module:Class" of every localizer shipped with vico.
BUILTIN: dict[str, str] = {
    "marker": "vico.localizers.marker:MarkerLocalizer",
    "marker-ekf": "vico.localizers.marker_ekf:MarkerEkfLocalizer",
    "marker-ekf-imu": "vico.localizers.marker_ekf_imu:MarkerEkfImuLocalizer",
    "kiss-icp": "vico.localizers.kiss:KissIcpLocalizer",
    "p2plane": "vico.localizers.icp:P2PlaneLocalizer",
    "rgbd-odometry": "vico.localizers.rgbd_odometry:RgbdOdometryLocalizer",
    "orb-vo": "vico.localizers.orb_vo:OrbVoLocalizer",
}


@dataclass(frozen=True, slots=True)
class LocalizerInfo:
    """What ``vico localizers`` lists about one localizer."""

    name: str
    description: str
    needs: tuple[str, ...]
    reports_in: str
    fields: tuple[FieldInfo, ...]
    source: str  # "vico" or the entry point's distribution


def _entry_points() -> dict[str, tuple[str, str]]:
    found: dict[str, tuple[str, str]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = ep.dist.name if ep.dist is not None else "entry point"
        found[ep.name] = (ep.value, dist)
    return found


def available() -> dict[str, tuple[str, str]]:
    """name -> (``"module:Class"``, source) of every localizer; built-ins win a name clash."""
    table = {name: (target, "vico") for name, target in BUILTIN.items()}
    for name, (target, dist) in _entry_points().items():
        table.setdefault(name, (target, dist))
    return dict(sorted(table.items()))


def localizer_class(name: str) -> type[Localizer]:
    """The class registered as ``name``; an unknown name lists the valid ones."""
    table = available()
    if name not in table:
        msg = f"unknown localizer {name!r}; valid: {', '.join(table) or 'none'}"
        raise LocalizerError(msg)
    target, source = table[name]
    module_name, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        msg = f"localizer {name!r} ({target}, from {source}) cannot be loaded: {exc}"
        raise LocalizerError(msg) from None
    for attribute in (
        "name",
        "description",
        "Config",
        "needs",
        "reports_in",
        "reset",
        "update_imu",
        "update_frame",
    ):
        if not hasattr(cls, attribute):
            msg = f"localizer {name!r} ({target}) lacks {attribute!r} of the Localizer protocol"
            raise LocalizerError(msg)
    return cls


def build_localizer(
    name: str,
    config: Mapping[str, Any] | None = None,
    context: LocalizerContext | None = None,
) -> Localizer:
    """A ready localizer: its config built and validated, the log checked for what it needs.

    Unknown config fields name the valid ones; a missing stream, marker map or ``T_cam_imu``
    names the log. Raises :class:`LocalizerError`.
    """
    cls = localizer_class(name)
    ctx = context or LocalizerContext()
    cfg = build_config(
        cls.Config, config or {}, error=LocalizerError, source=f"localizer {name!r} config"
    )
    ctx.check(name, frozenset(cls.needs))
    return cls(cfg, ctx)  # type: ignore[call-arg]


def describe(name: str) -> LocalizerInfo:
    cls = localizer_class(name)
    source = available()[name][1]
    needs = tuple(sorted(Need(n).value for n in cls.needs))
    return LocalizerInfo(
        name=name,
        description=str(cls.description),
        needs=needs,
        reports_in=ReportFrame(cls.reports_in).value,
        fields=tuple(config_fields(cls.Config)),
        source=source,
    )
