"""The ``marker-ekf-imu`` localizer: the error-state EKF driven by the IMU, marker updates and zero-velocity updates.

Gyro and accelerometer samples propagate the IMU state (with biases and gravity); marker poses
of the camera, moved through ``T_cam_imu``, correct it; while a detector on the IMU says the
camera is at rest, zero-velocity and zero-rate updates hold the estimate still, so that it
stays put when the camera stops with no marker in view (the paper's Fig. 5, red line).

Each zero-velocity update (ZUPT) uses one window of ``zupt_window_s`` of IMU samples and that
window is then spent: the next one needs a fresh, non-overlapping window, so no sample enters
the filter twice as if independent. Like a marker pose, a ZUPT is gated: beyond the
chi-square quantile (6 dof) at ``gate_probability`` of its innovation it is rejected, as when
the detector is fooled by a camera gliding at constant velocity without turning.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.geometry import invert_pose, so3_exp
from vico.datasets.types import ImuSample, PoseEstimate

from .base import LocalizerContext, Need
from .ekf import (
    ErrorStateFilter,
    GatedUpdate,
    ImuNoise,
    InertialState,
    camera_pose_jacobian,
    imu_process_noise,
    imu_propagate,
    imu_transition,
    pose_residual,
)
from .marker import MarkerFix
from .marker_ekf import FilterConfig, MarkerFilterLocalizer

__all__ = ["MarkerEkfImuConfig", "MarkerEkfImuLocalizer", "RestDetector", "zupt_rate_sigma"]

F64 = NDArray[np.float64]

#: dimension of the zero-velocity update: velocity (3) and angular rate (3)
ZUPT_DIM = 6


#: A cheap consumer MEMS IMU (BMI055 class, as in RealSense D435i / D455): the white-noise
#: densities of its datasheet (gyroscope 0.014 deg/s/sqrt(Hz), accelerometer 150 ug/sqrt(Hz)) and
#: typical bias random walks, in vico's (Kalibr's) continuous-time units.
IMU_NOISE_DEFAULTS: dict[str, float] = {
    "gyro_noise_density": 2.4e-4,
    "gyro_random_walk": 2.0e-5,
    "accel_noise_density": 1.5e-3,
    "accel_random_walk": 3.0e-4,
}


@dataclass(frozen=True)
class MarkerEkfImuConfig(FilterConfig):
    """``marker-ekf-imu``: IMU noise (defaults: a cheap BMI055-class MEMS part) and the zero-velocity detector."""

    lost_after_s: float = doc(
        "report LOST after this long without a marker or zero-velocity update [s]", default=2.0
    )
    lost_position_sigma_m: float = doc(
        "report LOST once the predicted position standard deviation (largest axis) exceeds this [m]",
        default=0.05,
    )
    gyro_noise_density: float | None = doc(
        "gyroscope white noise [rad/s/sqrt(Hz)] (unset: --imu-noise, else the log's, else 2.4e-4)",
        default=None,
    )
    gyro_random_walk: float | None = doc(
        "gyroscope bias random walk [rad/s^2/sqrt(Hz)] (unset: --imu-noise, else the log's, else 2.0e-5)",
        default=None,
    )
    gyro_bias_sigma_rad_s: float = doc(
        "gyroscope bias uncertainty at start, per axis [rad/s]", default=5.0e-3
    )
    accel_noise_density: float | None = doc(
        "accelerometer white noise [m/s^2/sqrt(Hz)] (unset: --imu-noise, else the log's, else 1.5e-3)",
        default=None,
    )
    accel_random_walk: float | None = doc(
        "accelerometer bias random walk [m/s^3/sqrt(Hz)] (unset: --imu-noise, else the log's, else 3.0e-4)",
        default=None,
    )
    accel_bias_sigma_m_s2: float = doc(
        "accelerometer bias uncertainty at start, per axis [m/s^2]", default=0.05
    )
    gravity_m_s2: float = doc("gravity, along world -z [m/s^2]", default=9.81)
    zupt: bool = doc(
        "apply zero-velocity updates while the IMU says the camera is at rest", default=True
    )
    zupt_window_s: float = doc(
        "length of the IMU window the rest detector looks at; each window feeds at most one zero-velocity update [s]",
        default=0.15,
    )
    zupt_gyro_std_rad_s: float = doc(
        "at rest: standard deviation of each gyroscope axis over the window below this [rad/s]",
        default=0.008,
    )
    zupt_accel_std_m_s2: float = doc(
        "at rest: standard deviation of each accelerometer axis over the window below this [m/s^2]",
        default=0.04,
    )
    zupt_max_rate_rad_s: float = doc(
        "at rest: mean bias-corrected angular rate of each axis over the window below this [rad/s]",
        default=0.03,
    )
    zupt_velocity_sigma_m_s: float = doc(
        "standard deviation of one window's zero-velocity pseudo-measurement, per axis: the velocity change "
        "the accelerometer threshold lets through over one window [m/s]",
        default=0.005,
    )
    max_imu_gap_s: float = doc(
        "an IMU gap longer than this is not integrated across (the filter waits for markers) [s]",
        default=0.1,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in IMU_NOISE_DEFAULTS:
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                msg = f"{name} must be a positive number, got {value}"
                raise LocalizerError(msg)
        for name in (
            "gyro_bias_sigma_rad_s",
            "accel_bias_sigma_m_s2",
            "gravity_m_s2",
            "zupt_window_s",
            "zupt_gyro_std_rad_s",
            "zupt_accel_std_m_s2",
            "zupt_max_rate_rad_s",
            "zupt_velocity_sigma_m_s",
            "max_imu_gap_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                msg = f"{name} must be a positive number, got {value}"
                raise LocalizerError(msg)

    def resolved(self, given: dict[str, float] | None) -> MarkerEkfImuConfig:
        """This config with every unset IMU noise value taken from ``given`` (``--imu-noise``
        or the log's metadata), else from :data:`IMU_NOISE_DEFAULTS`."""
        given = given or {}

        def value(name: str) -> float:
            own: float | None = getattr(self, name)
            return own if own is not None else given.get(name, IMU_NOISE_DEFAULTS[name])

        return dataclasses.replace(
            self,
            gyro_noise_density=value("gyro_noise_density"),
            gyro_random_walk=value("gyro_random_walk"),
            accel_noise_density=value("accel_noise_density"),
            accel_random_walk=value("accel_random_walk"),
        )

    @property
    def noise(self) -> ImuNoise:
        """The four noise values (of a :meth:`resolved` config)."""
        values = [getattr(self, name) for name in IMU_NOISE_DEFAULTS]
        if any(v is None for v in values):
            msg = "the IMU noise is not resolved (MarkerEkfImuConfig.resolved)"
            raise LocalizerError(msg)
        return ImuNoise(*values)


def zupt_rate_sigma(
    gyro_noise_density: float, gyro_std_rad_s: float, coverage_s: float, samples: int
) -> float:
    """Standard deviation [rad/s] of one window's zero-rate pseudo-measurement, per axis.

    The window's mean gyroscope reading carries the white noise of ``gyro_noise_density``
    [rad/s/sqrt(Hz)] averaged over its coverage ``T`` [s] (``density / sqrt(T)``) and whatever
    rotation the rest detector cannot tell from noise: a rate varying with a spread up to
    the threshold ``gyro_std_rad_s`` [rad/s] less the per-sample noise
    ``density / sqrt(T / samples)``, added in quadrature.
    """
    per_sample = gyro_noise_density**2 * samples / coverage_s
    hidden = max(gyro_std_rad_s**2 - per_sample, 0.0)
    return math.sqrt(gyro_noise_density**2 / coverage_s + hidden)


class RestDetector:
    """Says the IMU is at rest when, over the last ``window_s`` [s], the spread of each gyroscope
    and accelerometer axis and the mean bias-corrected rate are all below their thresholds.

    A window is complete once its samples cover ``window_s``: ``n`` samples ``span`` [ns] apart
    end to end cover ``span * n / (n - 1)`` (each sample stands for one sampling interval).
    :meth:`clear` spends the window: the detector then waits for a whole new one.
    """

    def __init__(
        self,
        window_s: float,
        gyro_std_rad_s: float,
        accel_std_m_s2: float,
        max_rate_rad_s: float,
    ) -> None:
        self.window_ns = int(window_s * 1e9)
        self.gyro_std = gyro_std_rad_s
        self.accel_std = accel_std_m_s2
        self.max_rate = max_rate_rad_s
        self.samples: deque[tuple[int, F64, F64]] = deque()

    def clear(self) -> None:
        self.samples.clear()

    def add(self, sample: ImuSample) -> None:
        self.samples.append((sample.stamp_ns, sample.gyro_rad_s, sample.accel_m_s2))
        while self.samples and self.samples[0][0] < sample.stamp_ns - self.window_ns:
            self.samples.popleft()

    def mean_gyro(self) -> F64:
        """Mean gyroscope reading over the window [rad/s] (IMU frame)."""
        return np.mean([g for _, g, _ in self.samples], axis=0)

    def coverage_s(self) -> float:
        """Time the window's samples stand for [s] (0 with fewer than two)."""
        n = len(self.samples)
        if n < 2:
            return 0.0
        return (self.samples[-1][0] - self.samples[0][0]) * 1e-9 * n / (n - 1)

    def complete(self) -> bool:
        """Whether the samples cover the whole window (to a thousandth of it)."""
        return len(self.samples) >= 4 and self.coverage_s() * 1e9 >= 0.999 * self.window_ns

    def at_rest(self, gyro_bias: F64) -> bool:
        """Whether a complete window says the IMU is still (``gyro_bias`` [rad/s], IMU frame)."""
        if not self.complete():
            return False
        gyro = np.array([g for _, g, _ in self.samples])
        accel = np.array([a for _, _, a in self.samples])
        if float(gyro.std(axis=0).max()) >= self.gyro_std:
            return False
        if float(accel.std(axis=0).max()) >= self.accel_std:
            return False
        return float(np.abs(gyro.mean(axis=0) - gyro_bias).max()) < self.max_rate


class MarkerEkfImuLocalizer(MarkerFilterLocalizer):
    """Error-state EKF with IMU propagation, marker-pose updates and zero-velocity updates."""

    name: ClassVar[str] = "marker-ekf-imu"
    description: ClassVar[str] = (
        "fiducial markers + error-state EKF with IMU propagation and zero-velocity updates: the paper's ARToolKit + EKF + IMU"
    )
    Config: ClassVar[type[MarkerEkfImuConfig]] = MarkerEkfImuConfig
    needs: ClassVar[frozenset[Need]] = frozenset(
        {Need.RGB, Need.MARKER_MAP, Need.IMU, Need.T_CAM_IMU}
    )
    config: MarkerEkfImuConfig

    def __init__(self, config: MarkerEkfImuConfig, context: LocalizerContext) -> None:
        if context.T_cam_imu is None:
            msg = f"{context.source}: marker-ekf-imu needs the camera-IMU extrinsics T_cam_imu"
            raise LocalizerError(msg)
        self.T_cam_imu = np.asarray(context.T_cam_imu, dtype=float)
        self.T_imu_cam = invert_pose(self.T_cam_imu)
        self.gravity = np.array([0.0, 0.0, -config.gravity_m_s2])
        config = config.resolved(context.imu_noise)
        self.noise = config.noise
        self.rest = RestDetector(
            config.zupt_window_s,
            config.zupt_gyro_std_rad_s,
            config.zupt_accel_std_m_s2,
            config.zupt_max_rate_rad_s,
        )
        self._Q_cache: dict[int, F64] = {}
        super().__init__(config, context)
        from vico.datasets.chi2 import chi2_ppf

        #: gate of the zero-velocity update: chi-square quantile of its 6 dof
        self.zupt_gate_d2 = chi2_ppf(config.gate_probability, ZUPT_DIM)

    def reset(self, initial: PoseEstimate | None = None) -> None:
        """Reset as every marker filter does; the zero-velocity update counters restart at 0."""
        #: zero-velocity updates applied / rejected by the gate since the last reset
        self.zupt_accepted = 0
        self.zupt_rejected = 0
        #: the last zero-velocity update tried (its NIS in ``d2``), None before the first
        self.last_zupt: GatedUpdate | None = None
        super().reset(initial)

    # -- model hooks
    def _reset_model(self) -> None:
        self.state: InertialState | None = None
        self.filter: ErrorStateFilter | None = None
        self.at_rest = False

    def _forget_inputs(self) -> None:
        self._last_imu: ImuSample | None = None
        self.rest.clear()

    def _initialize(
        self, T_world_cam: F64, covariance: F64, stamp_ns: int, velocity: F64 | None
    ) -> None:
        c = self.config
        T_world_imu = T_world_cam @ self.T_cam_imu
        R = T_world_imu[:3, :3]
        # the IMU pose error that maps onto the camera pose covariance
        H = camera_pose_jacobian(R, self.T_imu_cam)[:, :6]
        Hinv = np.linalg.inv(H)
        P0 = np.zeros((15, 15))
        P0[:6, :6] = Hinv @ covariance @ Hinv.T
        P0[6:9, 6:9] = np.eye(3) * c.initial_velocity_sigma_m_s**2
        P0[9:12, 9:12] = np.eye(3) * c.gyro_bias_sigma_rad_s**2
        P0[12:, 12:] = np.eye(3) * c.accel_bias_sigma_m_s2**2
        v = np.zeros(3) if velocity is None else np.asarray(velocity, dtype=float)
        self.state = InertialState(T_world_imu[:3, 3].copy(), R.copy(), v, np.zeros(3), np.zeros(3))
        self.filter = ErrorStateFilter(15, P0)

    def _process_noise(self, dt: float) -> F64:
        key = round(dt * 1e7)
        Q = self._Q_cache.get(key)
        if Q is None:
            Q = imu_process_noise(dt, self.noise)
            if len(self._Q_cache) < 64:
                self._Q_cache[key] = Q
        return Q

    def _propagate(self, stamp_ns: int, following: ImuSample | None = None) -> None:
        """Integrate the IMU from the state time to ``stamp_ns`` in one step.

        With ``following`` (the sample at ``stamp_ns``) the rate and specific force of the step
        are those interpolated linearly between the latest sample and it at the middle of the
        step (second order: a zero-order hold would lag half a sampling interval, 2.5 ms at
        200 Hz); without it (up to a frame time, before the next sample) the latest sample is held.
        """
        if self.state is None or self.filter is None or self.state_ns is None:
            return
        dt = (stamp_ns - self.state_ns) * 1e-9
        imu = self._last_imu
        if dt <= 0 or imu is None:
            return
        if dt > self.config.max_imu_gap_s or imu.stamp_ns < self.state_ns - int(
            self.config.max_imu_gap_s * 1e9
        ):
            self.state_ns = stamp_ns  # no IMU to integrate across: keep the state, grow nothing
            return
        gyro, accel = imu.gyro_rad_s, imu.accel_m_s2
        if following is not None and following.stamp_ns > imu.stamp_ns:
            mid_ns = 0.5 * (self.state_ns + stamp_ns)
            w = (mid_ns - imu.stamp_ns) / (following.stamp_ns - imu.stamp_ns)
            gyro = gyro + w * (following.gyro_rad_s - gyro)
            accel = accel + w * (following.accel_m_s2 - accel)
        half = so3_exp(0.5 * (gyro - self.state.b_g) * dt)
        E = half @ half
        F = imu_transition(self.state, gyro, accel, dt, E, half)
        self.filter.predict(F, self._process_noise(dt))
        self.state = imu_propagate(self.state, gyro, accel, dt, self.gravity, E, half)
        self.state_ns = stamp_ns

    def update_imu(self, sample: ImuSample) -> None:
        """Integrate up to this sample (between the previous one and it), then keep it."""
        if self.initialized:
            self._propagate(sample.stamp_ns, sample)
        self._last_imu = sample
        self.rest.add(sample)

    def _predict(self, stamp_ns: int) -> None:
        self._propagate(stamp_ns)

    def _camera(self) -> tuple[F64, F64]:
        assert self.state is not None
        assert self.filter is not None
        H = camera_pose_jacobian(self.state.R, self.T_imu_cam)
        cov = H @ self.filter.P @ H.T
        return self.state.pose() @ self.T_imu_cam, 0.5 * (cov + cov.T)

    def _update(self, fix: MarkerFix) -> bool:
        assert self.state is not None
        assert self.filter is not None
        H = camera_pose_jacobian(self.state.R, self.T_imu_cam)
        r = pose_residual(self.state.pose() @ self.T_imu_cam, fix.T_world_cam)
        result = self.filter.update(r, H, fix.white_covariance, self.gate_d2)
        if result.accepted:
            self.state = self.state.inject(result.dx)
        return result.accepted

    def _after_update(self, stamp_ns: int) -> None:
        """Zero-velocity and zero-rate update while a complete IMU window says the camera is at rest.

        The pseudo-measurement (6): the IMU velocity is zero (world frame, per-axis standard
        deviation ``zupt_velocity_sigma_m_s``) and the bias-corrected mean gyroscope reading of
        the window is zero (IMU frame, the mean of white noise of density ``gyro_noise_density``
        over the window's coverage ``T``: ``density / sqrt(T)`` per axis). It is gated at
        :attr:`zupt_gate_d2`; accepted or not, the window is spent.
        """
        assert self.state is not None
        assert self.filter is not None
        self.at_rest = self.config.zupt and self.rest.at_rest(self.state.b_g)
        if not self.at_rest:
            return
        H = np.zeros((ZUPT_DIM, 15))
        H[:3, 6:9] = np.eye(3)
        H[3:, 9:12] = np.eye(3)
        r = np.empty(ZUPT_DIM)
        r[:3] = -self.state.v
        r[3:] = self.rest.mean_gyro() - self.state.b_g
        sigma_rate = zupt_rate_sigma(
            self.noise.gyro_noise_density,
            self.config.zupt_gyro_std_rad_s,
            self.rest.coverage_s(),
            len(self.rest.samples),
        )
        R = np.diag([self.config.zupt_velocity_sigma_m_s**2] * 3 + [sigma_rate**2] * 3)
        result = self.filter.update(r, H, R, self.zupt_gate_d2)
        self.rest.clear()  # this window is spent: the next update needs a fresh one
        self.last_zupt = result
        if result.accepted:
            self.zupt_accepted += 1
            self.state = self.state.inject(result.dx)
            self.last_fix_ns = stamp_ns  # at rest the estimate holds: no timeout
        else:
            self.zupt_rejected += 1

    def _velocity(self) -> tuple[F64, F64]:
        assert self.state is not None
        gyro = self._last_imu.gyro_rad_s if self._last_imu is not None else self.state.b_g
        omega_world = self.state.R @ (gyro - self.state.b_g)
        lever = self.state.R @ self.T_imu_cam[:3, 3]
        return self.state.v + np.cross(omega_world, lever), omega_world
