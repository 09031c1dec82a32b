"""The odometry skeleton: the steps every odometry localizer shares, filled in by each family.

In the spirit of KISS-ICP's single pipeline loop, :class:`OdometryLocalizer.update_frame` is
the one loop of ``p2plane``, ``rgbd-odometry``, ``kiss-icp`` and ``orb-vo``:

1. ``prepare(frame)``: the family's view of the frame (a cloud, a pyramid, features), or a
   :class:`Miss` saying why the frame has nothing to register (no depth, too few points).
2. The first usable frame starts the odometry (its camera frame is the odometry frame) and
   ``start`` builds the family's reference (keyframe, map) from it.
3. ``register(prepared, guess, widen)`` aligns the frame to the reference from a guess: the
   constant-velocity prediction; after a rejected frame (``widen``) with a wider search, and
   if that fails once more from the last accepted pose (zero velocity).
4. The shared gates: enough of the frame matched (``min_fitness``), residuals that the depth
   noise of real sensors explains (``max_noise_ratio``, see :mod:`.depth_noise`), and a
   well-conditioned covariance (``max_position_std_m``, ``max_rotation_std_deg``).
5. An accepted frame moves the motion model and may change the reference (``commit``): only
   accepted frames ever enter a keyframe or a map.
6. The reported covariance is the registration's composed onto the reference's own
   (:func:`~vico.localizers.uncertainty.compose_covariance`): the reference (keyframe) carries
   the covariance its frame had when it became the reference, so a pose's covariance holds
   everything accumulated since the first frame (whose pose is the odometry frame, exactly),
   and grows with the drift of the chain of keyframes.

A rejected frame is not the end. For up to ``max_predict_s`` after the last accepted frame
the pose is ``PREDICTED`` by the constant-velocity model (its covariance growing with the
time unobserved), then ``LOST``; every later frame is registered again, and the first one that
passes the gates returns to ``TRACKING``.
"""

from __future__ import annotations

import contextlib
import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.types import ImuSample, PoseEstimate, RGBDFrame, Status

from .base import LocalizerContext, Need, ReportFrame
from .clouds import Motion, OdometryFrame, require_intrinsics
from .depth_noise import DEPTH_NOISE, DepthNoise, depth_noise
from .uncertainty import compose_covariance

__all__ = [
    "PREDICTION_NOISE",
    "Check",
    "Fit",
    "Miss",
    "OdometryLocalizer",
    "RecoveryConfig",
    "check_recovery_config",
]

F64 = NDArray[np.float64]
P = TypeVar("P")

#: Accepted frames whose residual spread sets what "fits as well as tracking did" means.
_RECENT = 30
_MIN_RECENT = 5

#: Random-walk noise of the camera velocity while no frame is accepted: hand-held motion
#: changes its speed by about 0.5 m/s and 1 rad/s within a second.
PREDICTION_NOISE = (0.5, 1.0)  # (m/s per s, rad/s per s)


@dataclass(frozen=True)
class RecoveryConfig:
    """The settings every odometry localizer shares (gates and recovery); each family's config
    inherits them."""

    depth_sensor: str = doc(
        f"depth noise model the gates are derived from: {', '.join(DEPTH_NOISE)}",
        default="kinect-v1",
    )
    max_noise_ratio: float = doc(
        "largest accepted robust residual spread over what the depth noise explains (accepted "
        "frames of real Kinect v1 logs spread about 1x for ICP, 2x for the photometric term)",
        default=8.0,
    )
    max_predict_s: float = doc(
        "after this long without an accepted frame the pose is LOST instead of PREDICTED [s]",
        default=0.5,
    )
    recovery_noise_factor: float = doc(
        "while recovering, residuals may spread at most this many times more than the median of "
        "the last accepted frames (a registration after a gap must fit as well as tracking did)",
        default=2.0,
    )
    recovery_widen: float = doc(
        "after a rejected frame the search (correspondence distance) is this many times wider",
        default=2.0,
    )
    max_position_std_m: float = doc(
        "largest accepted position standard deviation (degenerate geometry) [m]", default=0.02
    )
    max_rotation_std_deg: float = doc(
        "largest accepted rotation standard deviation (degenerate geometry) [deg]", default=2.0
    )


def check_recovery_config(config: RecoveryConfig) -> None:
    """A :class:`LocalizerError` naming the first shared setting out of range."""
    depth_noise(config.depth_sensor)
    for name in (
        "max_noise_ratio",
        "recovery_noise_factor",
        "max_predict_s",
        "max_position_std_m",
        "max_rotation_std_deg",
    ):
        value = getattr(config, name)
        if not (value > 0 and math.isfinite(value)):
            msg = f"{name} must be positive, got {value}"
            raise LocalizerError(msg)
    if not config.recovery_widen >= 1.0:
        msg = f"recovery_widen must be at least 1, got {config.recovery_widen}"
        raise LocalizerError(msg)


@dataclass(frozen=True, slots=True)
class Fit:
    """A registration's result: the pose, its covariance and how well the frame fits.

    ``covariance`` is over vico's ``[position in the odometry frame, body rotation]`` of
    ``T_odom_cam`` with the reference (keyframe, map) held exact, m^2 and rad^2 (``None``:
    singular, a degenerate scene); ``fitness`` the fraction of the frame matched;
    ``noise_ratio`` the robust residual spread over the depth noise (NaN when the family's
    residuals are not depths, e.g. reprojection errors, which it judges itself).

    ``covariance`` is the white-noise one of the registration's objective (``sigma^2 (J^T J)^-1``):
    it describes the geometry, and the degeneracy gate judges it. ``error`` (default:
    ``covariance``) is the covariance of the pose's error that is reported and composed: the
    cluster-robust one, with any known bias of the pose added (its mean-squared error).
    """

    T_odom_cam: F64
    covariance: F64 | None
    fitness: float
    noise_ratio: float = math.nan
    details: Mapping[str, Any] = field(default_factory=dict)
    error: F64 | None = None

    @property
    def error_covariance(self) -> F64 | None:
        """The reported covariance: ``error``, else ``covariance``."""
        return self.covariance if self.error is None else self.error


@dataclass(frozen=True, slots=True)
class Miss:
    """Why a frame gave no pose, and what was measured on the way."""

    reason: str
    details: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Check:
    """What the skeleton decided about the last frame, and the family's measurements.

    ``status`` is that frame's estimate status; ``attempts`` the registrations tried (0: the
    frame had nothing to register); ``recovered`` marks the first accepted frame after rejected
    ones. ``details`` holds the family's own values (points, inliers, residuals, ...).
    """

    accepted: bool
    reason: str
    status: Status
    fitness: float = math.nan
    noise_ratio: float = math.nan
    attempts: int = 0
    recovered: bool = False
    new_keyframe: bool = False
    details: Mapping[str, Any] = field(default_factory=dict)


class OdometryLocalizer(ABC, Generic[P]):
    """An odometry localizer in the shared skeleton; a family implements ``prepare``,
    ``start``, ``register`` and ``commit`` (and may override ``reset_reference`` and
    ``threads``).

    Subclasses set ``Config`` to a dataclass inheriting :class:`RecoveryConfig` with a
    ``min_fitness`` field.
    """

    reports_in: ClassVar[ReportFrame] = ReportFrame.ODOMETRY
    needs: ClassVar[frozenset[Need]]
    config: Any

    def __init__(self, config: Any, context: LocalizerContext) -> None:
        self.config = config
        self.context = context
        require_intrinsics(context, self.name)  # type: ignore[attr-defined]
        self.noise: DepthNoise = depth_noise(config.depth_sensor)
        self.reset()

    # -- what a family fills in
    @abstractmethod
    def prepare(self, frame: RGBDFrame) -> P | Miss:
        """The frame ready for registration, or why it cannot be registered."""

    @abstractmethod
    def start(self, prepared: P) -> None:
        """Build the reference from the first usable frame (at ``T_odom_cam = I``)."""

    #: How many registration variants ``register`` offers (0 first; the others are tried, at
    #: the same search width, when it is rejected).
    variants: ClassVar[int] = 1

    @abstractmethod
    def register(self, prepared: P, guess: F64, widen: float, variant: int = 0) -> Fit | Miss:
        """Align ``prepared`` to the reference from ``guess`` (``T_odom_cam``); ``widen`` >= 1
        scales the search (correspondence distance) while recovering; ``variant`` picks one of
        the family's ``variants`` registrations."""

    @abstractmethod
    def commit(self, prepared: P, fit: Fit) -> bool:
        """Take an accepted frame into the reference; returns whether it became a keyframe."""

    def reset_reference(self) -> None:
        """Forget the reference (keyframes, maps); called by ``reset``."""

    def moves_reference(self, fit: Fit, new_keyframe: bool) -> bool:
        """Whether the accepted frame of ``fit`` becomes the reference the next registrations'
        covariances are composed onto (default: when ``commit`` made it a keyframe)."""
        return new_keyframe

    @contextlib.contextmanager
    def threads(self) -> Iterator[None]:
        """The thread settings the family's library runs under during one frame."""
        yield

    # -- the Localizer protocol
    @property
    def in_world(self) -> bool:
        """Whether the poses are in the world frame (``reset`` got an initial pose)."""
        return self.odometry_frame.in_world

    def update_imu(self, sample: ImuSample) -> None:
        """IMU samples are not used."""

    def reset(self, initial: PoseEstimate | None = None) -> None:
        self.odometry_frame = OdometryFrame.from_initial(initial)
        self._motion = Motion()
        self._started = False
        self._misses = 0
        self._last_covariance: F64 | None = None
        # the covariance chain: the reference's pose and accumulated covariance (odometry frame)
        self._reference_pose = np.eye(4)
        self._reference_covariance = np.zeros((6, 6))
        self._recent_ratios: deque[float] = deque(maxlen=_RECENT)
        self.last_check: Check | None = None
        self.reset_reference()

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        with self.threads():
            return self._update(frame)

    # -- the skeleton
    def _update(self, frame: RGBDFrame) -> PoseEstimate:
        stamp = frame.stamp_ns
        prepared = self.prepare(frame)
        if isinstance(prepared, Miss):
            return self._miss(stamp, prepared, 0)
        if not self._started:
            self.start(prepared)
            self._started = True
            T = np.eye(4)  # the odometry frame is the first camera frame
            self._motion.accept(T, stamp)
            self.last_check = Check(
                True, "", Status.TRACKING, 1.0, 0.0, new_keyframe=True, details={}
            )
            return self.odometry_frame.estimate(stamp, T, None)

        recovering = self._misses > 0
        cfg = self.config
        predicted = self._predicted(stamp)
        # tracking: the prediction, then (rejected) the wider search at once; recovering: the
        # wider search from the prediction, then from the last accepted pose
        # (a family's other registration variants are tried before the search widens)
        plans = [] if recovering else [(predicted, 1.0, v) for v in range(self.variants)]
        plans.append((predicted, cfg.recovery_widen, 0))
        if self._motion.delta is not None:
            plans.append((self._motion.last.copy(), cfg.recovery_widen, 0))  # type: ignore[union-attr]
        result: Fit | Miss = Miss("no registration")
        attempts = 0
        for guess, widen, variant in plans:
            attempts += 1
            result = self.register(prepared, guess, widen, variant)
            if isinstance(result, Fit):
                result = self._gate(result, widen > 1.0)
            if isinstance(result, Fit):
                break
        if isinstance(result, Miss):
            return self._miss(stamp, result, attempts)

        T = result.T_odom_cam
        registration = result.error_covariance
        assert registration is not None  # the gate rejects a singular registration
        covariance = compose_covariance(
            self._reference_pose, self._reference_covariance, T, registration
        )
        self._motion.accept(T, stamp)
        new_kf = self.commit(prepared, result)
        if self.moves_reference(result, new_kf):
            self._reference_pose = T.copy()
            self._reference_covariance = covariance
        self._misses = 0
        self._last_covariance = covariance
        if math.isfinite(result.noise_ratio):
            self._recent_ratios.append(result.noise_ratio)
        self.last_check = Check(
            True,
            "",
            Status.TRACKING,
            result.fitness,
            result.noise_ratio,
            attempts,
            recovering,
            new_kf,
            result.details,
        )
        return self.odometry_frame.estimate(stamp, T, covariance, self._motion.velocity())

    def _predicted(self, stamp_ns: int) -> F64:
        """The constant-velocity pose at ``stamp_ns``, extrapolated at most ``max_predict_s``."""
        motion = self._motion
        assert motion.last is not None
        horizon = round(self.config.max_predict_s * 1e9)
        return motion.predict(min(stamp_ns, motion.last_stamp_ns + horizon))

    def _gate(self, fit: Fit, recovering: bool) -> Fit | Miss:
        cfg = self.config
        details = {**fit.details, "fitness": fit.fitness, "noise_ratio": fit.noise_ratio}
        if not fit.fitness >= cfg.min_fitness:
            return Miss(f"fitness {fit.fitness:.2f}", details)
        if fit.noise_ratio > cfg.max_noise_ratio:
            return Miss(
                f"residuals {fit.noise_ratio:.1f} times the depth noise of a {self.noise.name}",
                details,
            )
        if recovering and len(self._recent_ratios) >= _MIN_RECENT:
            typical = float(np.median(self._recent_ratios))
            if fit.noise_ratio > cfg.recovery_noise_factor * typical:
                return Miss(
                    f"recovering: residuals {fit.noise_ratio:.1f} times the depth noise, "
                    f"tracking gave {typical:.1f}",
                    details,
                )
        cov = fit.covariance
        if cov is None:
            return Miss("degenerate geometry (singular information)", details)
        if self.degenerate(cov):
            return Miss("degenerate geometry", details)
        return fit

    def degenerate(self, covariance: F64) -> bool:
        """Whether a registration's covariance exceeds the configured position or rotation
        standard deviation (``max_position_std_m``, ``max_rotation_std_deg``)."""
        cfg = self.config
        std = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
        return bool(
            std[:3].max() > cfg.max_position_std_m
            or math.degrees(std[3:].max()) > cfg.max_rotation_std_deg
        )

    def _miss(self, stamp_ns: int, miss: Miss, attempts: int) -> PoseEstimate:
        if self._started:
            self._misses += 1
        motion = self._motion
        unobserved = motion.unobserved_s(stamp_ns)
        if motion.last is None or unobserved > self.config.max_predict_s:
            self.last_check = Check(
                False, miss.reason, Status.LOST, attempts=attempts, details=miss.details
            )
            return PoseEstimate.lost(stamp_ns)
        T = motion.predict(stamp_ns)
        cov = self._prediction_covariance(unobserved)
        self.last_check = Check(
            False, miss.reason, Status.PREDICTED, attempts=attempts, details=miss.details
        )
        return self.odometry_frame.estimate(
            stamp_ns, T, cov, motion.velocity(), status=Status.PREDICTED
        )

    def _prediction_covariance(self, unobserved_s: float) -> F64 | None:
        """The last accepted covariance grown by the velocity random walk over ``unobserved_s``."""
        if self._last_covariance is None:
            return None
        sv, sw = PREDICTION_NOISE
        # a velocity random walk of density s integrates to a position variance s^2 t^3 / 3
        grow = unobserved_s**3 / 3.0
        add = np.diag([sv * sv * grow] * 3 + [sw * sw * grow] * 3)
        return self._last_covariance + add
