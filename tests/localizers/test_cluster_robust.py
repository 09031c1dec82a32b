"""The cluster-robust covariance of a registration (``vico.localizers.uncertainty``): against
Monte-Carlo samples of least-squares estimates with tile-correlated and with independent
noise, and the properties of its floor (``at_least``)."""

from __future__ import annotations

import numpy as np
import pytest

from vico.localizers.icp import point_to_plane_covariance, point_to_plane_jacobian
from vico.localizers.uncertainty import (
    CLUSTER_TILES,
    at_least,
    cluster_robust_covariance,
    image_tiles,
    registration_covariances,
)


def _plane_patches(rng: np.random.Generator, n: int = 1200) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points on a few tilted planes in front of the camera, with their normals."""
    x = rng.uniform(-0.5, 0.5, n)
    y = rng.uniform(-0.4, 0.4, n)
    which = (x > 0).astype(int) + 2 * (y > 0).astype(int)
    normals = np.array([[0.3, 0.1, -1.0], [-0.4, 0.2, -1.0], [0.1, -0.5, -1.0], [0.0, 0.4, -1.0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    z = 1.5 + 0.6 * x * (which % 2) - 0.4 * y * (which // 2)
    points = np.column_stack([x * z, y * z, z])
    return points, normals[which]


def _trials(correlated: bool, trials: int = 400) -> tuple[np.ndarray, list, list]:
    """Least-squares pose offsets of noisy point-to-plane problems, with their robust and white
    covariances. Noise: white 2 mm per point, plus (correlated) 2 mm per 8 x 8 image tile."""
    rng = np.random.default_rng(7)
    points, normals = _plane_patches(rng)
    T = np.eye(4)
    J, _ = point_to_plane_jacobian(points, points, normals, T)
    tiles = image_tiles(points[:, 0] / points[:, 2], points[:, 1] / points[:, 2])
    estimates, robust, white = [], [], []
    for _ in range(trials):
        noise = rng.normal(0.0, 0.002, points.shape[0])
        if correlated:
            noise += rng.normal(0.0, 0.002, CLUSTER_TILES**2)[tiles]
        x, *_ = np.linalg.lstsq(J, noise, rcond=None)
        r = noise - J @ x
        estimates.append(x)
        cov = cluster_robust_covariance(J, r, tiles)
        assert cov is not None
        robust.append(cov)
        white.append(float(r @ r) / (r.size - 6) * np.linalg.inv(J.T @ J))
    return np.array(estimates), robust, white


def _nees(estimates: np.ndarray, covariances: list) -> float:
    return float(
        np.mean([x @ np.linalg.solve(c, x) for x, c in zip(estimates, covariances, strict=True)])
    )


def test_tile_correlated_noise_is_covered_where_white_noise_is_not() -> None:
    estimates, robust, white = _trials(correlated=True)
    sample = np.cov(estimates.T)
    # the white-noise covariance is many times too small; the robust one matches the samples
    # (its NEES sits a little above 6: an estimate from 64 clusters is noisy, and the inverse of
    # a noisy covariance inflates the NEES, by 63/57 for Hotelling's T^2 alone; the white one is
    # ~66, and without the jackknife correction of the scores the robust one was 8.4)
    assert _nees(estimates, white) > 30.0
    assert 4.5 < _nees(estimates, robust) < 7.8
    ratio = np.trace(np.mean(robust, axis=0)) / np.trace(sample)
    assert 0.75 < ratio < 1.35, ratio


def test_independent_noise_keeps_the_white_covariance() -> None:
    estimates, robust, white = _trials(correlated=False)
    assert 5.3 < _nees(estimates, white) < 6.7
    # never below the white covariance, and only a little above it (the sandwich's own noise)
    mean_robust, mean_white = np.mean(robust, axis=0), np.mean(white, axis=0)
    assert np.linalg.eigvalsh(np.mean(robust, axis=0) - mean_white)[0] > -1e-15
    assert np.trace(mean_robust) / np.trace(mean_white) < 1.6
    assert 4.0 < _nees(estimates, robust) < 6.7


def test_jackknife_scores_match_the_direct_formula() -> None:
    """CR3's scores ``J_c^T (I - J_c H^-1 J_c^T)^-1 r_c``, formed with the m_c x m_c inverse,
    against the 6 x 6 push-through form of ``registration_covariances``; clusters of unequal
    size and leverage (some rows weigh 5x)."""
    rng = np.random.default_rng(1)
    J = rng.normal(size=(300, 6))
    J[:40] *= 5.0
    r = rng.normal(size=300)
    clusters = rng.integers(0, 20, 300)
    both = registration_covariances(J, r, clusters)
    assert both is not None
    white, robust = both
    Hi = np.linalg.inv(J.T @ J)
    B = np.zeros((6, 6))
    for c in np.unique(clusters):
        Jc, rc = J[clusters == c], r[clusters == c]
        u = Jc.T @ np.linalg.solve(np.eye(rc.size) - Jc @ Hi @ Jc.T, rc)
        B += np.outer(u, u)
    np.testing.assert_allclose(robust, at_least(white, Hi @ B @ Hi), rtol=1e-10, atol=1e-18)
    # the plain scores J_c^T r_c give a smaller sandwich
    g = np.array([J[clusters == c].T @ r[clusters == c] for c in np.unique(clusters)])
    assert np.trace(Hi @ B @ Hi) > 1.05 * np.trace(Hi @ g.T @ g @ Hi)


def test_at_least_is_the_smallest_cover_of_both() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        A = rng.normal(size=(6, 6))
        B = rng.normal(size=(6, 6))
        A, B = A @ A.T + 0.1 * np.eye(6), B @ B.T + 0.1 * np.eye(6)
        C = at_least(A, B)
        np.testing.assert_allclose(C, C.T)
        assert np.linalg.eigvalsh(C - A)[0] > -1e-9
        assert np.linalg.eigvalsh(C - B)[0] > -1e-9
        np.testing.assert_allclose(at_least(A, 2.0 * A), 2.0 * A, rtol=1e-9)
        np.testing.assert_allclose(at_least(2.0 * A, A), 2.0 * A, rtol=1e-9)


def test_image_tiles_cover_the_extent_on_a_grid() -> None:
    u, v = np.meshgrid(np.arange(160.0), np.arange(120.0))
    ids = image_tiles(u.ravel(), v.ravel())
    counts = np.bincount(ids, minlength=CLUSTER_TILES**2)
    assert counts.size == 64 and counts.min() >= 200 and counts.max() <= 400
    assert set(image_tiles(np.ones(5), np.arange(5.0)) // CLUSTER_TILES) == {0}


def test_point_to_plane_covariance_is_none_on_a_single_plane() -> None:
    rng = np.random.default_rng(2)
    p = np.column_stack([rng.uniform(-1, 1, 300), rng.uniform(-1, 1, 300), np.full(300, 2.0)])
    n = np.tile([0.0, 0.0, -1.0], (300, 1))
    q = p + n * rng.normal(0.0, 0.001, (300, 1))
    assert point_to_plane_covariance(p, q, n, np.eye(4)) is None


@pytest.mark.parametrize("seed", [0, 1])
def test_point_to_plane_jacobian_finite_differences(seed: int) -> None:
    from vico.datasets.geometry import so3_exp
    from vico.localizers.icp import point_to_plane_residuals

    rng = np.random.default_rng(seed)
    p, n = _plane_patches(rng, 50)
    T = np.eye(4)
    T[:3, :3] = so3_exp(rng.normal(0, 0.3, 3))
    T[:3, 3] = rng.normal(0, 0.5, 3)
    q = p @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.01, p.shape)
    nw = n @ T[:3, :3].T
    J, r = point_to_plane_jacobian(p, q, nw, T)
    np.testing.assert_allclose(r, point_to_plane_residuals(p, q, nw, T))
    h = 1e-6
    for k in range(6):
        Tk = T.copy()
        if k < 3:
            Tk[k, 3] += h
        else:
            e = np.zeros(3)
            e[k - 3] = h
            Tk[:3, :3] = T[:3, :3] @ so3_exp(e)
        _, rk = point_to_plane_jacobian(p, q, nw, Tk)
        np.testing.assert_allclose((rk - r) / h, J[:, k], atol=1e-5)
