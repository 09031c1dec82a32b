"""Error-state EKF core on SE(3): the Kalman equations for the error covariance, the nominal state on the manifold.

Two motion models share it: a constant-velocity model of the camera (``marker-ekf``) and IMU
propagation with gyro and accelerometer biases and gravity (``marker-ekf-imu``). The error
state is ``[dp (world) [m], dtheta (body, right: R = R_hat exp(dtheta)) [rad], ...]``; after
each update the error is injected into the nominal state and reset to zero, its covariance
moved by the reset Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vico.datasets.geometry import skew, so3_exp, so3_log, so3_right_jacobian

__all__ = [
    "CvState",
    "ErrorStateFilter",
    "GatedUpdate",
    "ImuNoise",
    "InertialState",
    "camera_pose_jacobian",
    "cv_process_noise",
    "cv_propagate",
    "cv_transition",
    "imu_camera_pose",
    "imu_process_noise",
    "imu_propagate",
    "imu_transition",
    "pose_residual",
    "reset_jacobian",
]

F64 = NDArray[np.float64]

P_, TH, V_, W_, BG, BA = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 9),
    slice(9, 12),
    slice(9, 12),
    slice(12, 15),
)


# ----------------------------------------------------------------------------- residuals


def pose_residual(T_pred: F64, T_meas: F64) -> F64:
    """``[p_meas - p_pred, log(R_pred^T R_meas)]`` (6,): a measured pose minus a predicted one.

    Positions in the world frame [m], the rotation as a right (body) perturbation [rad], as in
    vico's covariance convention.
    """
    r = np.empty(6)
    r[:3] = T_meas[:3, 3] - T_pred[:3, 3]
    r[3:] = so3_log(T_pred[:3, :3].T @ T_meas[:3, :3])
    return r


def reset_jacobian(dx: F64) -> F64:
    """Jacobian of the error reset after injecting ``dx``: identity but ``I - [dtheta/2]_x`` on the rotation."""
    G = np.eye(dx.shape[0])
    G[TH, TH] -= 0.5 * skew(dx[TH])
    return G


# ----------------------------------------------------------------------------- filter


@dataclass(frozen=True, slots=True)
class GatedUpdate:
    """What a gated update did: ``accepted``, the squared Mahalanobis distance ``d2`` of the residual."""

    accepted: bool
    d2: float
    dx: F64


class ErrorStateFilter:
    """The error-state covariance algebra: filterpy's ``KalmanFilter`` equations, in NumPy.

    ``predict(F, Q)`` moves the covariance (``P <- F P F^T + Q``); ``update(r, H, R, gate_d2)``
    applies a residual ``r`` unless its squared Mahalanobis distance ``r^T S^-1 r`` exceeds
    ``gate_d2``, with the Joseph-form covariance update, and returns the error to inject. The
    error state is zero between updates, so the residual is the innovation. The operations are
    filterpy's, in its order (``tests/localizers/test_ekf.py`` compares the two); importing
    filterpy would cost a replay about a second (``filterpy.kalman`` imports ``scipy.stats``).
    """

    def __init__(self, dim: int, P0: F64) -> None:
        self.dim = dim
        self.P = np.array(P0, dtype=float)
        self._I = np.eye(dim)

    def predict(self, F: F64, Q: F64) -> None:
        """``P <- F P F^T + Q`` (the error state stays zero)."""
        self.P = F @ self.P @ F.T + Q

    def update(self, residual: F64, H: F64, R: F64, gate_d2: float = np.inf) -> GatedUpdate:
        """Kalman update with the residual ``z - h(x_hat)``; rejected (state unchanged) beyond the gate."""
        m = residual.shape[0]
        y = np.asarray(residual, dtype=float).reshape(m, 1)  # z - H x, with x = 0
        P = self.P
        PHT = P @ H.T
        S = H @ PHT + R
        try:
            SI = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            return GatedUpdate(False, float("inf"), np.zeros(self.dim))
        d2 = float((y.T @ SI @ y)[0, 0])
        if not np.isfinite(d2) or d2 > gate_d2:
            return GatedUpdate(False, d2, np.zeros(self.dim))
        K = PHT @ SI
        dx = (K @ y).reshape(-1)
        I_KH = self._I - K @ H
        P = I_KH @ P @ I_KH.T + K @ R @ K.T
        G = reset_jacobian(dx)
        self.P = G @ P @ G.T
        return GatedUpdate(True, d2, dx)


# ----------------------------------------------------------------------------- constant velocity


@dataclass(frozen=True, slots=True, eq=False)
class CvState:
    """Constant-velocity camera state: position [m] and velocity [m/s] in the world, ``R_world_cam``, body rate [rad/s].

    Error state (12): ``[dp, dtheta, dv, domega]``.
    """

    p: F64
    R: F64
    v: F64
    omega: F64  # body frame: dR/dt = R [omega]_x

    def pose(self) -> F64:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.p
        return T

    def inject(self, dx: F64) -> CvState:
        return CvState(
            self.p + dx[P_], self.R @ so3_exp(dx[TH]), self.v + dx[V_], self.omega + dx[W_]
        )


def cv_propagate(state: CvState, dt: float) -> CvState:
    """``p + v dt``, ``R exp(omega dt)``, constant ``v`` and ``omega``."""
    return CvState(
        state.p + state.v * dt, state.R @ so3_exp(state.omega * dt), state.v, state.omega
    )


def cv_transition(state: CvState, dt: float) -> F64:
    """Error-state transition (12x12) of :func:`cv_propagate` over ``dt`` [s].

    ``dp' = dp + dv dt``, ``dtheta' = exp(omega dt)^T dtheta + J_r(omega dt) dt domega``.
    """
    F = np.eye(12)
    F[P_, V_] = np.eye(3) * dt
    phi = state.omega * dt
    F[TH, TH] = so3_exp(phi).T
    F[TH, W_] = so3_right_jacobian(phi) * dt
    return F


def cv_process_noise(dt: float, accel_psd: float, angular_accel_psd: float) -> F64:
    """Process noise (12x12) of white linear [m^2/s^3] and angular [rad^2/s^3] acceleration over ``dt``.

    Each pair (position, velocity) and (rotation, body rate) gets the continuous white-noise
    block ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` per axis (filterpy's
    ``Q_continuous_white_noise(dim=2)``; the tests compare the two).
    """
    Q = np.zeros((12, 12))
    eye = np.eye(3)
    for (a, b), q in (((P_, V_), accel_psd), ((TH, W_), angular_accel_psd)):
        Q[a, a] = eye * (dt**3 / 3.0 * q)
        Q[a, b] = eye * (dt**2 / 2.0 * q)
        Q[b, a] = eye * (dt**2 / 2.0 * q)
        Q[b, b] = eye * (dt * q)
    return Q


# ----------------------------------------------------------------------------- IMU


@dataclass(frozen=True, slots=True, eq=False)
class InertialState:
    """IMU state: position [m] and velocity [m/s] of the IMU in the world, ``R_world_imu``, gyro [rad/s] and accel [m/s^2] biases.

    Error state (15): ``[dp, dtheta, dv, db_g, db_a]``.
    """

    p: F64
    R: F64
    v: F64
    b_g: F64
    b_a: F64

    def pose(self) -> F64:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.p
        return T

    def inject(self, dx: F64) -> InertialState:
        return InertialState(
            self.p + dx[P_],
            self.R @ so3_exp(dx[TH]),
            self.v + dx[V_],
            self.b_g + dx[BG],
            self.b_a + dx[BA],
        )


@dataclass(frozen=True, slots=True)
class ImuNoise:
    """Continuous-time IMU noise: white-noise densities and bias random walks (Kalibr's names and units)."""

    gyro_noise_density: float  # [rad/s/sqrt(Hz)]
    gyro_random_walk: float  # [rad/s^2/sqrt(Hz)]
    accel_noise_density: float  # [m/s^2/sqrt(Hz)]
    accel_random_walk: float  # [m/s^3/sqrt(Hz)]


_I3 = np.eye(3)


def imu_propagate(
    state: InertialState,
    gyro: F64,
    accel: F64,
    dt: float,
    gravity: F64,
    exp_phi: F64 | None = None,
    exp_half: F64 | None = None,
) -> InertialState:
    """One IMU step of ``dt`` [s] with the rate ``gyro`` [rad/s] and specific force ``accel`` [m/s^2] held over it.

    ``a_w = R exp(phi / 2) (accel - b_a) + g`` with ``phi = (gyro - b_g) dt``: the specific
    force is rotated by the mid-step attitude (rotated by the attitude at the start of the step,
    a turn at ``w`` rad/s tilts gravity by ``w dt / 2`` in every step, a velocity error growing
    by ``w dt g / 2``: 49 mm/s^2 at 2 rad/s and 200 Hz); ``p + v dt + a_w dt^2 / 2``,
    ``v + a_w dt``, ``R exp(phi)``; the biases are constant. ``exp_phi`` and ``exp_half`` are
    ``exp(phi)`` and ``exp(phi / 2)`` when the caller has them already.
    """
    phi = (gyro - state.b_g) * dt
    half = so3_exp(0.5 * phi) if exp_half is None else exp_half
    a_w = state.R @ (half @ (accel - state.b_a)) + gravity
    E = half @ half if exp_phi is None else exp_phi
    return InertialState(
        state.p + state.v * dt + 0.5 * dt * dt * a_w,
        state.R @ E,
        state.v + a_w * dt,
        state.b_g,
        state.b_a,
    )


def imu_transition(
    state: InertialState,
    gyro: F64,
    accel: F64,
    dt: float,
    exp_phi: F64 | None = None,
    exp_half: F64 | None = None,
) -> F64:
    """Error-state transition (15x15) of :func:`imu_propagate`, its exact Jacobian at the nominal state.

    With ``f = accel - b_a``, ``E_h = exp(phi / 2)``: ``d a_w / d dtheta = -R [E_h f]x``,
    ``d a_w / d b_a = -R E_h`` and ``d a_w / d b_g = R E_h [f]x J_r(phi / 2) dt / 2``.
    """
    F = np.eye(15)
    R = state.R
    phi = (gyro - state.b_g) * dt
    f = accel - state.b_a
    half = so3_exp(0.5 * phi) if exp_half is None else exp_half
    K = skew(phi)
    if float(phi @ phi) < 2.5e-3:  # |phi| < 0.05 rad (10 rad/s at 200 Hz): the series of both
        # Jacobians, to |phi|^3 / 24 < 6e-6 of them (the filter itself is first order)
        K2 = K @ K
        J_full = _I3 - 0.5 * K + K2 / 6.0
        J_half = _I3 - 0.25 * K + K2 / 24.0
    else:
        J_full, J_half = so3_right_jacobian(phi), so3_right_jacobian(0.5 * phi)
    RH = R @ half
    RA = R @ skew(half @ f)
    RG = RH @ skew(f) @ J_half * (0.5 * dt)
    F[P_, TH] = -0.5 * dt * dt * RA
    F[P_, V_] = _I3 * dt
    F[P_, BG] = 0.5 * dt * dt * RG
    F[P_, BA] = -0.5 * dt * dt * RH
    F[TH, TH] = (half @ half if exp_phi is None else exp_phi).T
    F[TH, BG] = -J_full * dt
    F[V_, TH] = -dt * RA
    F[V_, BG] = dt * RG
    F[V_, BA] = -dt * RH
    return F


def imu_process_noise(dt: float, noise: ImuNoise) -> F64:
    """Process noise (15x15) of one IMU step: sensor white noise held over ``dt`` and the bias random walks."""
    Q = np.zeros((15, 15))
    qa = noise.accel_noise_density**2
    eye = np.eye(3)
    Q[P_, P_] = 0.25 * qa * dt**3 * eye
    Q[P_, V_] = Q[V_, P_] = 0.5 * qa * dt**2 * eye
    Q[V_, V_] = qa * dt * eye
    Q[TH, TH] = noise.gyro_noise_density**2 * dt * eye
    Q[BG, BG] = noise.gyro_random_walk**2 * dt * eye
    Q[BA, BA] = noise.accel_random_walk**2 * dt * eye
    return Q


def imu_camera_pose(state: InertialState, T_imu_cam: F64) -> F64:
    """``T_world_cam = T_world_imu T_imu_cam``."""
    return state.pose() @ T_imu_cam


def camera_pose_jacobian(R_world_imu: F64, T_imu_cam: F64) -> F64:
    """Jacobian (6x15) of the camera pose error ``[dp_cam, dtheta_cam]`` with respect to the IMU error state.

    With ``p_cam = p + R t`` and ``R_cam = R R_ic`` (``t``, ``R_ic`` from ``T_imu_cam``):
    ``dp_cam = dp - R [t]_x dtheta`` and ``dtheta_cam = R_ic^T dtheta``.
    """
    H = np.zeros((6, 15))
    H[:3, P_] = np.eye(3)
    H[:3, TH] = -R_world_imu @ skew(T_imu_cam[:3, 3])
    H[3:, TH] = T_imu_cam[:3, :3].T
    return H
