"""A third-party-style localizer for the registry tests: it reports a fixed pose, shifted per frame."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.types import ImuSample, PoseEstimate, RGBDFrame, Status
from vico.localizers.base import LocalizerContext, Need, ReportFrame


@dataclass(frozen=True)
class ConstantConfig:
    step_m: float = doc("x step per frame [m]", default=0.01)
    label: str = doc("a name", default="c")

    def __post_init__(self) -> None:
        if self.step_m < 0:
            msg = f"step_m must be non-negative, got {self.step_m}"
            raise LocalizerError(msg)


class ConstantLocalizer:
    name: ClassVar[str] = "constant"
    description: ClassVar[str] = "moves along x by step_m per frame"
    Config: ClassVar[type[ConstantConfig]] = ConstantConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.RGB, Need.MARKER_MAP})
    reports_in: ClassVar[ReportFrame] = ReportFrame.WORLD

    def __init__(self, config: ConstantConfig, context: LocalizerContext) -> None:
        self.config = config
        self.context = context
        self.reset()

    def reset(self, initial: PoseEstimate | None = None) -> None:
        self.n = 0
        self.imu = 0

    def update_imu(self, sample: ImuSample) -> None:
        self.imu += 1

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        T = np.eye(4)
        T[0, 3] = self.n * self.config.step_m
        self.n += 1
        return PoseEstimate(frame.stamp_ns, T, None, Status.TRACKING)
