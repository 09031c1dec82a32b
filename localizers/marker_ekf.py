"""The ``marker-ekf`` localizer: marker poses smoothed by an error-state EKF on SE(3) with a constant-velocity model.

:class:`MarkerFilterLocalizer` holds what both EKF localizers share: detection in regions
predicted by the filter, Mahalanobis gating of the marker poses, ``TRACKING`` /
``PREDICTED`` / ``LOST`` and re-initialization; :class:`MarkerEkfLocalizer` adds the
constant-velocity motion model.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.types import ImuSample, PoseEstimate, RGBDFrame, Status

from .aruco import Detection, predicted_regions
from .base import LocalizerContext, Need, ReportFrame
from .ekf import (
    CvState,
    ErrorStateFilter,
    cv_process_noise,
    cv_propagate,
    cv_transition,
    pose_residual,
)
from .marker import (
    MarkerConfig,
    MarkerFix,
    MarkerPoseSolver,
    corner_speed,
    corners_at,
    frame_rgb,
)

__all__ = ["FilterConfig", "MarkerEkfConfig", "MarkerEkfLocalizer", "MarkerFilterLocalizer"]

F64 = NDArray[np.float64]


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        msg = f"{name} must be a positive number, got {value}"
        raise LocalizerError(msg)


@dataclass(frozen=True)
class FilterConfig(MarkerConfig):
    """Gating, timeout and detection-region settings shared by the two EKF localizers."""

    variance_test: float = doc(
        "significance level of the test of each fix's reprojection residuals against the corner"
        " noise model (scales the fix's covariance by chi^2 / dof when it rejects); 0: off (the"
        " gate tests each fix against the prediction instead: with the test on, pose ANEES fell"
        " to 2.3 to 2.5 on fast-static and handheld)",
        default=0.0,
    )

    gate_probability: float = doc(
        "marker poses beyond this chi-square quantile (6 dof) of the Mahalanobis distance are rejected",
        default=0.999,
    )
    lost_after_s: float = doc(
        "report LOST after this long without a marker update [s]", default=0.5
    )
    lost_position_sigma_m: float = doc(
        "report LOST once the predicted position standard deviation (largest axis) exceeds this [m]",
        default=0.03,
    )
    init_fixes: int = doc(
        "start (or restart after LOST) on this many consecutive marker fixes that agree with each other",
        default=3,
    )
    reinit_after_rejections: int = doc(
        "re-initialize on this many consecutive rejected marker poses that agree with each other",
        default=15,
    )
    initial_velocity_sigma_m_s: float = doc(
        "velocity uncertainty at the first marker fix, per axis [m/s]", default=0.5
    )
    roi: bool = doc(
        "detect only in regions around the markers the filter predicts in view", default=True
    )
    roi_margin_px: float = doc(
        "margin of a predicted region beyond its marker's projected corners (plus 10 % of its side) [px]",
        default=12.0,
    )
    roi_sigmas: float = doc(
        "predicted regions also cover this many standard deviations of the pose prediction",
        default=3.0,
    )
    full_frame_every: int = doc(
        "detect on the whole image at least every this many frames", default=30
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (0 < self.gate_probability < 1):
            msg = f"gate_probability must be in (0, 1), got {self.gate_probability}"
            raise LocalizerError(msg)
        _positive("lost_after_s", self.lost_after_s)
        _positive("lost_position_sigma_m", self.lost_position_sigma_m)
        _positive("initial_velocity_sigma_m_s", self.initial_velocity_sigma_m_s)
        if self.init_fixes < 1:
            msg = f"init_fixes must be at least 1, got {self.init_fixes}"
            raise LocalizerError(msg)
        if self.reinit_after_rejections < 1:
            msg = f"reinit_after_rejections must be at least 1, got {self.reinit_after_rejections}"
            raise LocalizerError(msg)
        if not (math.isfinite(self.roi_margin_px) and self.roi_margin_px >= 0):
            msg = f"roi_margin_px must be non-negative, got {self.roi_margin_px}"
            raise LocalizerError(msg)
        if not (math.isfinite(self.roi_sigmas) and self.roi_sigmas >= 0):
            msg = f"roi_sigmas must be non-negative, got {self.roi_sigmas}"
            raise LocalizerError(msg)
        if self.full_frame_every < 1:
            msg = f"full_frame_every must be at least 1, got {self.full_frame_every}"
            raise LocalizerError(msg)


@dataclass(frozen=True)
class MarkerEkfConfig(FilterConfig):
    """``marker-ekf``: the constant-velocity model's process noise and initial rate uncertainty."""

    accel_psd: float = doc(
        "power spectral density of the white-noise linear acceleration [m^2/s^3]", default=0.1
    )
    angular_accel_psd: float = doc(
        "power spectral density of the white-noise angular acceleration [rad^2/s^3]", default=20.0
    )
    initial_rate_sigma_rad_s: float = doc(
        "angular-rate uncertainty at the first marker fix, per axis [rad/s]", default=1.0
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive("accel_psd", self.accel_psd)
        _positive("angular_accel_psd", self.angular_accel_psd)
        _positive("initial_rate_sigma_rad_s", self.initial_rate_sigma_rad_s)


#: Consecutive fixes agree when they differ by less than this motion (plus 1 cm / 1 deg) [m/s, rad/s].
AGREE_SPEED_M_S = 0.6
AGREE_RATE_RAD_S = 3.0


def fixes_agree(a: MarkerFix, b: MarkerFix, dt_s: float) -> bool:
    """Whether two marker fixes ``dt_s`` apart [s] are consistent with a hand-held camera's motion."""
    r = pose_residual(a.T_world_cam, b.T_world_cam)
    return bool(
        np.linalg.norm(r[:3]) <= 0.01 + AGREE_SPEED_M_S * dt_s
        and np.linalg.norm(r[3:]) <= 0.017 + AGREE_RATE_RAD_S * dt_s
    )


class MarkerFilterLocalizer(abc.ABC):
    """Marker measurements through an error-state filter; subclasses give the motion model.

    Subclasses implement the abstract hooks below (the model's reset, initialization,
    prediction, camera pose, update and velocity); ``_forget_inputs`` and ``_after_update``
    do nothing unless overridden.
    """

    config: FilterConfig
    reports_in: ClassVar[ReportFrame] = ReportFrame.WORLD

    def __init__(self, config: FilterConfig, context: LocalizerContext) -> None:
        from vico.datasets.chi2 import chi2_ppf

        if context.marker_map is None or context.intrinsics is None:
            msg = f"{context.source}: a marker localizer needs a marker map and camera intrinsics"
            raise LocalizerError(msg)
        self.config = config
        self.context = context
        self.solver = MarkerPoseSolver(config, context.marker_map, context.intrinsics)
        self.gate_d2 = chi2_ppf(config.gate_probability, 6)
        self.last_detections: list[Detection] = []
        self.last_regions: list[object] | None = None
        self.reset()

    # -- protocol
    def reset(self, initial: PoseEstimate | None = None) -> None:
        self.initialized = False
        self.last_fix_ns: int | None = None
        self.state_ns: int | None = None
        self._rejected: list[tuple[int, MarkerFix]] = []
        self._pending: list[tuple[int, MarkerFix]] = []
        self._frames_since_full = 0
        self._systematic: F64 | None = None  # of the last fix the filter took
        self._previous_corners: tuple[int, dict[tuple[str, int], F64]] | None = None
        self._forget_inputs()
        self._reset_model()
        if initial is not None and initial.status is not Status.LOST:
            self._initialize_pose(initial.T_world_cam, initial.covariance, initial.stamp_ns, None)
            self.last_fix_ns = initial.stamp_ns

    def update_imu(self, sample: ImuSample) -> None:  # noqa: B027 (overridden by the IMU filter)
        """Not used by the constant-velocity model."""

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        stamp = frame.stamp_ns
        rgb = frame_rgb(frame, self.context.source)
        self._check_timeout(stamp)
        regions = None
        if self.initialized:
            self._predict(stamp)
            if self.config.roi and self._frames_since_full + 1 < self.config.full_frame_every:
                T_pred, cov_pred = self._camera()
                regions = predicted_regions(
                    self.solver.marker_map,
                    self.solver.intrinsics,
                    T_pred,
                    cov_pred,
                    margin_px=self.config.roi_margin_px,
                    sigmas=self.config.roi_sigmas,
                )
        self._frames_since_full = 0 if regions is None else self._frames_since_full + 1
        self.last_regions = list(regions) if regions is not None else None
        detections = self.solver.detect(rgb, regions) if regions != [] else []
        self.last_detections = detections
        self.solver.extra_sigma_px = self._blur_sigma_px(detections, stamp)
        fix = self.solver.solve(detections) if detections else None
        return self.update_fix(stamp, fix)

    def update_fix(self, stamp_ns: int, fix: MarkerFix | None) -> PoseEstimate:
        """The filter step of a frame at ``stamp_ns`` whose markers gave ``fix`` (or none).

        :meth:`update_frame` detects and solves, then calls this; simulations call it directly
        with marker fixes of known noise.
        """
        self._check_timeout(stamp_ns)
        if self.initialized:
            self._predict(stamp_ns)
        tracked = False
        if fix is not None and self.initialized and fix.alternative is not None:
            # a single marker's two IPPE solutions: take the one the prediction supports
            fix = fix.nearest(self._camera()[0])
        if fix is not None:
            if not self.initialized:
                tracked = self._try_initialize(fix, stamp_ns, self._pending)
            elif self._update(fix):
                tracked = True
                self._rejected.clear()
            else:
                # consistent fixes the gate keeps rejecting: the filter has gone astray
                tracked = self._try_initialize(
                    fix, stamp_ns, self._rejected, self.config.reinit_after_rejections
                )
            if tracked:
                self.last_fix_ns = stamp_ns
        elif not self.initialized:
            self._pending.clear()
        if self.initialized:
            self._after_update(stamp_ns)
        if not self.initialized:
            return PoseEstimate.lost(stamp_ns)
        T, cov = self._camera()
        if tracked and fix is not None:
            self._systematic = fix.systematic
        if self._systematic is not None:
            # the fixes' shared error is not averaged away: it stays in what is reported
            cov = cov + self._systematic
        if not tracked and self._too_uncertain(cov):
            self.initialized = False
            self._reset_model()
            return PoseEstimate.lost(stamp_ns)
        status = Status.TRACKING if tracked else Status.PREDICTED
        return PoseEstimate(stamp_ns, T, cov, status, self._velocity())

    def _check_timeout(self, stamp_ns: int) -> None:
        """Drop the state after ``lost_after_s`` without a marker update (or a zero-velocity
        update of the IMU filter)."""
        if (
            self.initialized
            and self.last_fix_ns is not None
            and (stamp_ns - self.last_fix_ns) * 1e-9 > self.config.lost_after_s
        ):
            self.initialized = False
            self._reset_model()

    def _too_uncertain(self, covariance: F64) -> bool:
        """Whether the predicted position is too uncertain to report (``lost_position_sigma_m``)."""
        variance = float(np.linalg.eigvalsh(covariance[:3, :3]).max())
        return variance > self.config.lost_position_sigma_m**2

    def _blur_sigma_px(self, detections: list[Detection], stamp_ns: int) -> float:
        """Corner noise [px] from motion blur: the image speed over the exposure.

        The image speed [px/s] is the larger of what the filter predicts (``f |omega| + f |v|``
        for markers about 1 m away) and how fast the markers' corners moved since the
        previous frame (:func:`~vico.localizers.marker.corner_speed`).
        """
        c = self.config
        previous, self._previous_corners = self._previous_corners, corners_at(stamp_ns, detections)
        if c.exposure_s <= 0 or c.blur_sigma_fraction <= 0:
            return 0.0
        speed = 0.0
        if self.initialized:
            v, omega = self._velocity()
            f = max(self.solver.intrinsics.fx, self.solver.intrinsics.fy)
            speed = f * (float(np.linalg.norm(omega)) + float(np.linalg.norm(v)))
        speed = max(speed, corner_speed(previous, stamp_ns, detections))
        return c.blur_sigma_fraction * c.exposure_s * speed

    def _try_initialize(
        self,
        fix: MarkerFix,
        stamp_ns: int,
        chain: list[tuple[int, MarkerFix]],
        needed: int | None = None,
    ) -> bool:
        """Add ``fix`` to a chain of agreeing fixes; (re-)initialize from it once it is long enough."""
        if chain and not fixes_agree(chain[-1][1], fix, (stamp_ns - chain[-1][0]) * 1e-9):
            chain.clear()
        chain.append((stamp_ns, fix))
        if len(chain) < (needed or self.config.init_fixes):
            return False
        (t0, first), (t1, last) = chain[0], chain[-1]
        velocity = None
        if t1 > t0:
            r = pose_residual(first.T_world_cam, last.T_world_cam)
            velocity = r[:3] / ((t1 - t0) * 1e-9)
        self._reset_model()
        self._initialize_pose(last.T_world_cam, last.covariance, stamp_ns, velocity)
        return True

    def _initialize_pose(
        self,
        T_world_cam: F64,
        covariance: F64 | None,
        stamp_ns: int,
        velocity: F64 | None = None,
    ) -> None:
        cov = covariance if covariance is not None else np.diag([1e-4] * 3 + [1e-4] * 3)
        self._initialize(T_world_cam, cov, stamp_ns, velocity)
        self.initialized = True
        self.state_ns = stamp_ns
        self._rejected = []
        self._pending = []

    # -- hooks
    def _forget_inputs(self) -> None:  # noqa: B027 (optional hook)
        """Drop buffered sensor input (the IMU filter's last sample and rest window)."""

    @abc.abstractmethod
    def _reset_model(self) -> None:
        """Forget the filter state (before a new initialization)."""

    @abc.abstractmethod
    def _initialize(
        self, T_world_cam: F64, covariance: F64, stamp_ns: int, velocity: F64 | None
    ) -> None:
        """Start the filter at the camera pose (6x6 covariance) and, when known, the velocity."""

    @abc.abstractmethod
    def _predict(self, stamp_ns: int) -> None:
        """Propagate the state to ``stamp_ns`` (the frame time)."""

    @abc.abstractmethod
    def _camera(self) -> tuple[F64, F64]:
        """``(T_world_cam, covariance 6x6)`` of the current state."""

    @abc.abstractmethod
    def _update(self, fix: MarkerFix) -> bool:
        """Apply one marker fix if it passes the gate; whether it was accepted."""

    def _after_update(self, stamp_ns: int) -> None:  # noqa: B027 (optional hook)
        """Further updates at the frame time (the IMU filter's zero-velocity update)."""

    @abc.abstractmethod
    def _velocity(self) -> tuple[F64, F64]:
        """``(v_world, omega_world)`` of the current state [m/s, rad/s]."""


class MarkerEkfLocalizer(MarkerFilterLocalizer):
    """Error-state EKF with a constant-velocity model; marker poses (with their covariance) are its measurements."""

    name: ClassVar[str] = "marker-ekf"
    description: ClassVar[str] = (
        "fiducial markers + error-state EKF on SE(3), constant velocity, gated: the paper's ARToolKit + EKF"
    )
    Config: ClassVar[type[MarkerEkfConfig]] = MarkerEkfConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.RGB, Need.MARKER_MAP})
    config: MarkerEkfConfig

    def __init__(self, config: MarkerEkfConfig, context: LocalizerContext) -> None:
        super().__init__(config, context)

    def _reset_model(self) -> None:
        self.state: CvState | None = None
        self.filter: ErrorStateFilter | None = None

    def _initialize(
        self, T_world_cam: F64, covariance: F64, stamp_ns: int, velocity: F64 | None
    ) -> None:
        c = self.config
        P0 = np.zeros((12, 12))
        P0[:6, :6] = covariance
        P0[6:9, 6:9] = np.eye(3) * c.initial_velocity_sigma_m_s**2
        P0[9:, 9:] = np.eye(3) * c.initial_rate_sigma_rad_s**2
        self.state = CvState(
            T_world_cam[:3, 3].copy(), T_world_cam[:3, :3].copy(), np.zeros(3), np.zeros(3)
        )
        self.filter = ErrorStateFilter(12, P0)

    def _predict(self, stamp_ns: int) -> None:
        assert self.state is not None
        assert self.filter is not None
        assert self.state_ns is not None
        dt = (stamp_ns - self.state_ns) * 1e-9
        if dt <= 0:
            return
        F = cv_transition(self.state, dt)
        Q = cv_process_noise(dt, self.config.accel_psd, self.config.angular_accel_psd)
        self.filter.predict(F, Q)
        self.state = cv_propagate(self.state, dt)
        self.state_ns = stamp_ns

    def _camera(self) -> tuple[F64, F64]:
        assert self.state is not None
        assert self.filter is not None
        P = self.filter.P
        return self.state.pose(), 0.5 * (P[:6, :6] + P[:6, :6].T)

    def _update(self, fix: MarkerFix) -> bool:
        assert self.state is not None
        assert self.filter is not None
        H = np.zeros((6, 12))
        H[:, :6] = np.eye(6)
        r = pose_residual(self.state.pose(), fix.T_world_cam)
        result = self.filter.update(r, H, fix.white_covariance, self.gate_d2)
        if result.accepted:
            self.state = self.state.inject(result.dx)
        return result.accepted

    def _velocity(self) -> tuple[F64, F64]:
        assert self.state is not None
        return self.state.v.copy(), self.state.R @ self.state.omega
