"""Covariance composition along an odometry chain: Jacobians, a sampled reference, the template."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vico.datasets.geometry import so3_exp
from vico.datasets.types import CameraIntrinsics, PoseEstimate, RGBDFrame
from vico.localizers.base import LocalizerContext, Need
from vico.localizers.odometry import Fit, Miss, OdometryLocalizer, RecoveryConfig
from vico.localizers.uncertainty import (
    carry_jacobian,
    compose_covariance,
    perturb_pose,
    pose_error,
    relative_jacobian,
)


def _pose(rng: np.random.Generator, angle_rad: float, travel_m: float) -> np.ndarray:
    T = np.eye(4)
    axis = rng.normal(size=3)
    T[:3, :3] = so3_exp(angle_rad * axis / np.linalg.norm(axis))
    T[:3, 3] = rng.normal(size=3) * travel_m
    return T


def _spd(rng: np.random.Generator, pos_std: float, rot_std: float) -> np.ndarray:
    """A random covariance over [position, rotation] with correlated blocks."""
    A = rng.normal(size=(6, 6)) * np.array([pos_std] * 3 + [rot_std] * 3)[:, None]
    return A @ A.T / 6.0 + np.diag([pos_std**2] * 3 + [rot_std**2] * 3) * 0.2


def test_pose_error_and_perturb_are_inverse() -> None:
    rng = np.random.default_rng(1)
    T = _pose(rng, 1.0, 2.0)
    e = np.array([0.1, -0.2, 0.3, 0.2, -0.1, 0.05])
    np.testing.assert_allclose(pose_error(T, perturb_pose(T, e)), e, atol=1e-12)
    # the position part is world-frame, the rotation part body-frame
    T2 = perturb_pose(T, e)
    np.testing.assert_allclose(T2[:3, 3] - T[:3, 3], e[:3], atol=1e-15)
    np.testing.assert_allclose(T2[:3, :3], T[:3, :3] @ so3_exp(e[3:]), atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_carry_jacobian_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T_ref = _pose(rng, 2.0, 1.5)
    T_rel = _pose(rng, 0.8, 0.7)
    T_cam = T_ref @ T_rel
    J = carry_jacobian(T_ref, T_cam)
    h = 1e-6
    numeric = np.empty((6, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        plus = pose_error(T_cam, perturb_pose(T_ref, e) @ T_rel)
        minus = pose_error(T_cam, perturb_pose(T_ref, -e) @ T_rel)
        numeric[:, k] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(J, numeric, atol=1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_relative_jacobian_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    T_ref = _pose(rng, 2.0, 1.5)
    T_rel = _pose(rng, 0.8, 0.7)
    T_cam = T_ref @ T_rel
    J = relative_jacobian(T_ref)
    h = 1e-6
    numeric = np.empty((6, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        plus = pose_error(T_cam, T_ref @ perturb_pose(T_rel, e))
        minus = pose_error(T_cam, T_ref @ perturb_pose(T_rel, -e))
        numeric[:, k] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(J, numeric, atol=1e-7)


def test_composition_matches_sampled_chain() -> None:
    """A chain of 8 links (rotations 5-40 deg, 0.3 m steps), each with its own correlated
    covariance: 20,000 exact compositions of sampled links against the propagated covariance."""
    rng = np.random.default_rng(7)
    n_links, n_samples = 8, 20_000
    links = [_pose(rng, math.radians(a), 0.3) for a in np.linspace(5.0, 40.0, n_links)]
    link_covs = [_spd(rng, 0.004, math.radians(0.4)) for _ in range(n_links)]
    # the propagated covariance: the link's own (in its reference frame) moved to the world,
    # the previous pose's carried
    T = np.eye(4)
    cov = np.zeros((6, 6))
    for link, link_cov in zip(links, link_covs, strict=True):
        A = relative_jacobian(T)
        T_next = T @ link
        cov = compose_covariance(T, cov, T_next, A @ link_cov @ A.T)
        T = T_next
    # the sampled reference: each link perturbed by its error (its own parametrization)
    R_true = np.broadcast_to(np.eye(3), (n_samples, 3, 3))
    p_true = np.zeros((n_samples, 3))
    first = []
    for link, link_cov in zip(links, link_covs, strict=True):
        e = rng.normal(size=(n_samples, 6)) @ np.linalg.cholesky(link_cov).T
        first.append(e[0])
        p_true = p_true + np.einsum("nij,nj->ni", R_true, link[:3, 3] + e[:, :3])
        R_true = R_true @ link[:3, :3] @ Rotation.from_rotvec(e[:, 3:]).as_matrix()
    errors = np.empty((n_samples, 6))
    errors[:, :3] = p_true - T[:3, 3]
    errors[:, 3:] = Rotation.from_matrix(T[:3, :3].T @ R_true).as_rotvec()
    # the first sample again through the scalar functions: the same composition
    T_first = np.eye(4)
    for link, e in zip(links, first, strict=True):
        T_first = T_first @ perturb_pose(link, e)
    np.testing.assert_allclose(pose_error(T, T_first), errors[0], atol=1e-12)
    sample = np.cov(errors.T)
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    assert np.abs(sample - cov).max() / scale.max() < 0.03
    assert (np.abs(sample - cov) / scale).max() < 0.05
    nees = np.einsum("ij,ij->i", errors, np.linalg.solve(cov, errors.T).T)
    assert abs(nees.mean() - 6.0) < 0.15
    # the carried part matters: ignoring it (the last link alone) is far too small
    assert np.trace(cov) > 5 * np.trace(link_covs[-1])


# -- the template: a fake registration with a known covariance per step


@dataclass(frozen=True)
class _FakeConfig(RecoveryConfig):
    min_fitness: float = 0.5
    keyframe_every: int = 1
    max_position_std_m: float = 1.0
    max_rotation_std_deg: float = 90.0


_STEP = np.eye(4)
_STEP[:3, :3] = so3_exp([0.0, math.radians(3.0), math.radians(1.0)])
_STEP[:3, 3] = (0.02, 0.0, 0.01)
_STEP_COV_REL = np.diag([1e-6, 2e-6, 3e-6, 1e-6, 4e-6, 2e-6])  # in the reference frame


class _FakeOdometry(OdometryLocalizer[int]):
    """Each frame moves by ``_STEP`` from the last; its registration reports ``_STEP_COV_REL``
    (moved to the odometry frame) against the keyframe, which is every ``keyframe_every``-th frame."""

    name: ClassVar[str] = "fake"
    description: ClassVar[str] = "test"
    Config: ClassVar[type[Any]] = _FakeConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.DEPTH})
    step: ClassVar[np.ndarray] = _STEP
    step_cov: ClassVar[np.ndarray] = _STEP_COV_REL

    def reset_reference(self) -> None:
        self._index = 0
        self._key = np.eye(4)
        self._key_index = 0

    def prepare(self, frame: RGBDFrame) -> int | Miss:
        return int(frame.stamp_ns // 10**8)

    def start(self, prepared: int) -> None:
        self._key = np.eye(4)

    def register(self, prepared: int, guess: np.ndarray, widen: float, variant: int = 0) -> Fit:
        T = np.linalg.matrix_power(self.step, prepared)
        A = relative_jacobian(self._key)
        return Fit(T, A @ self.step_cov @ A.T * (prepared - self._key_index), 1.0)

    def commit(self, prepared: int, fit: Fit) -> bool:
        if prepared % self.config.keyframe_every == 0:
            self._key = fit.T_odom_cam.copy()
            self._key_index = prepared
            return True
        return False


def _context() -> LocalizerContext:
    K = CameraIntrinsics(160, 120, 100.0, 100.0, 80.0, 60.0)
    return LocalizerContext(intrinsics=K)


def _frame(i: int) -> RGBDFrame:
    K = _context().intrinsics
    assert K is not None
    return RGBDFrame(i * 10**8, None, np.ones((120, 160), np.float32), K)


def _expected(n: int, keyframe_every: int) -> np.ndarray:
    """The covariance of frame ``n`` composed link by link from the keyframes."""
    T_key, cov_key, key_index = np.eye(4), np.zeros((6, 6)), 0
    cov = cov_key
    for i in range(1, n + 1):
        T = np.linalg.matrix_power(_STEP, i)
        A = relative_jacobian(T_key)
        cov = compose_covariance(T_key, cov_key, T, A @ _STEP_COV_REL @ A.T * (i - key_index))
        if i % keyframe_every == 0:
            T_key, cov_key, key_index = T, cov, i
    return cov


@pytest.mark.parametrize("keyframe_every", [1, 4])
def test_template_composes_along_the_chain(keyframe_every: int) -> None:
    loc = _FakeOdometry(_FakeConfig(keyframe_every=keyframe_every), _context())
    loc.reset()
    estimates = [loc.update_frame(_frame(i)) for i in range(13)]
    assert estimates[0].covariance is None  # the first pose is the odometry frame, exactly
    traces = [float(np.trace(e.covariance)) for e in estimates[1:]]
    assert all(b > a for a, b in itertools.pairwise(traces))
    np.testing.assert_allclose(estimates[12].covariance, _expected(12, keyframe_every), rtol=1e-12)
    # one link with its rotation carried: far more than 12 steps of position noise alone
    assert traces[-1] > 12 * np.trace(_STEP_COV_REL)
    # the shared gates judge the registration, not the accumulated covariance
    assert loc.last_check is not None and loc.last_check.accepted


class _StraightOdometry(_FakeOdometry):
    """Steps of 5 cm along x without rotation."""

    step: ClassVar[np.ndarray] = np.diag([1.0, 1.0, 1.0, 1.0])
    step_cov: ClassVar[np.ndarray] = np.diag([4e-6] * 3 + [1e-6] * 3)


_StraightOdometry.step = _StraightOdometry.step.copy()
_StraightOdometry.step[0, 3] = 0.05


def test_template_known_value_on_a_straight_line() -> None:
    """N steps of d along x, each with position variance sp^2 and rotation variance sr^2 per
    axis: var_x = N sp^2, var_y = var_z = N sp^2 + sr^2 d^2 sum_j j^2 (the rotation error of
    step k turns the camera at the end of that step, so it swings the remaining j = N - k
    steps; j = 0 .. N-1), var_rot = N sr^2, cov(y, rot_z) = sr^2 d sum_j j."""
    loc = _StraightOdometry(_FakeConfig(), _context())
    loc.reset()
    n, d, sp2, sr2 = 10, 0.05, 4e-6, 1e-6
    estimates = [loc.update_frame(_frame(i)) for i in range(n + 1)]
    cov = estimates[n].covariance
    assert cov is not None
    j = np.arange(n)
    expected = np.diag([n * sp2] * 3 + [n * sr2] * 3)
    lateral = n * sp2 + sr2 * d**2 * float((j**2).sum())
    expected[1, 1] = expected[2, 2] = lateral
    expected[1, 5] = expected[5, 1] = sr2 * d * float(j.sum())
    expected[2, 4] = expected[4, 2] = -sr2 * d * float(j.sum())
    np.testing.assert_allclose(cov, expected, rtol=1e-12, atol=1e-20)


def test_template_carries_the_initial_pose_in_the_world() -> None:
    """From a world-frame initial pose with zero covariance the world covariance is the odometry
    one rotated into the world (position block) and unchanged in rotation."""
    T0 = np.eye(4)
    T0[:3, :3] = so3_exp([0.3, -0.2, 1.0])
    T0[:3, 3] = (1.0, 2.0, 0.5)
    loc = _FakeOdometry(_FakeConfig(), _context())
    loc.reset(PoseEstimate(0, T0, np.zeros((6, 6))))
    estimates = [loc.update_frame(_frame(i)) for i in range(6)]
    A = relative_jacobian(T0)
    expected = A @ _expected(5, 1) @ A.T
    np.testing.assert_allclose(estimates[5].covariance, expected, rtol=1e-10, atol=1e-18)


# -- each registration's information: its Jacobian against finite differences of its residuals


def _numeric_jacobian(residuals: Any, T: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """``d r / d e`` of a residual function of the pose, ``e`` vico's error of ``T``."""
    columns = []
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        columns.append((residuals(perturb_pose(T, e)) - residuals(perturb_pose(T, -e))) / (2 * h))
    return np.stack(columns, axis=1)


def _scene(seed: int, n: int = 200) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    T = _pose(rng, 0.7, 1.0)
    p = rng.uniform([-1.0, -0.8, 0.5], [1.0, 0.8, 3.0], size=(n, 3))  # camera frame
    q = p @ T[:3, :3].T + T[:3, 3] + rng.normal(scale=0.01, size=(n, 3))  # world
    return T, p, q


def test_point_to_plane_information_finite_differences() -> None:
    from vico.localizers.icp import point_to_plane_information

    T, p, q = _scene(4)
    rng = np.random.default_rng(5)
    n = rng.normal(size=q.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)

    def residuals(T_: np.ndarray) -> np.ndarray:
        return np.einsum("ij,ij->i", n, p @ T_[:3, :3].T + T_[:3, 3] - q)

    J = _numeric_jacobian(residuals, T)
    information, sigma = point_to_plane_information(p, q, n, T)
    np.testing.assert_allclose(information * sigma**2, J.T @ J, rtol=1e-6, atol=1e-6)


def test_reprojection_information_finite_differences() -> None:
    from vico.localizers.orb_vo import reprojection_information

    T, p, _ = _scene(6)
    X = p @ T[:3, :3].T + T[:3, 3]  # world points in front of the camera
    K = CameraIntrinsics(320, 240, 250.0, 260.0, 160.0, 120.0)

    def residuals(T_: np.ndarray) -> np.ndarray:
        Xc = (X - T_[:3, 3]) @ T_[:3, :3]
        return np.column_stack(
            [K.fx * Xc[:, 0] / Xc[:, 2] + K.cx, K.fy * Xc[:, 1] / Xc[:, 2] + K.cy]
        ).ravel()

    J = _numeric_jacobian(residuals, T)
    px = np.random.default_rng(7).normal(scale=0.8, size=(X.shape[0], 2))
    information, sigma = reprojection_information(X, T, K, px)
    np.testing.assert_allclose(sigma**2, float((px**2).sum()) / (px.size - 6), rtol=1e-12)
    np.testing.assert_allclose(information * sigma**2, J.T @ J, rtol=1e-5)
