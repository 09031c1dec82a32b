"""NEES: a simulated consistent estimator lies inside the chi-square bounds at the stated rate."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from vico.datasets.errors import EvaluationError
from vico.datasets.types import Trajectory
from vico.reports import anees_bounds, nees, nees_errors


def _random_covariances(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random SPD 6x6 covariances with correlated blocks (cm and degree scales)."""
    scale = np.array([0.02, 0.03, 0.01, 0.01, 0.02, 0.015])
    A = rng.normal(size=(n, 6, 6)) * 0.4 + np.eye(6)
    S = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(6)
    return S * np.outer(scale, scale)


def _simulate(
    rng: np.random.Generator, truth: Trajectory, cov: np.ndarray, inflate: float = 1.0
) -> Trajectory:
    """Estimates whose error ``[p_true - p_est, log(R_est^T R_true)]`` is drawn from ``inflate * cov``."""
    n = len(truth)
    L = np.linalg.cholesky(inflate * cov)
    e = np.einsum("nij,nj->ni", L, rng.normal(size=(n, 6)))
    positions = truth.positions - e[:, :3]
    # R_true = R_est exp(delta)  =>  R_est = R_true exp(-delta)
    quats = (Rotation.from_quat(truth.quats_xyzw) * Rotation.from_rotvec(-e[:, 3:])).as_quat()
    return Trajectory(truth.stamps_ns, positions, quats)


def test_consistent_estimator_is_inside_the_bounds_at_the_stated_rate(
    tools: SimpleNamespace,
) -> None:
    rng = np.random.default_rng(2024)
    n = 4000
    truth = tools.random_trajectory(rng, n)
    cov = _random_covariances(rng, n)
    result = nees(truth, _simulate(rng, truth, cov), cov, confidence=0.95)
    assert result is not None
    sigma = np.sqrt(0.95 * 0.05 / n)
    for block in result.blocks():
        # ANEES ~ chi2(n dof) / n: mean dof, standard deviation sqrt(2 dof / n)
        assert block.anees == pytest.approx(
            block.block.dof, abs=4 * np.sqrt(2 * block.block.dof / n)
        )
        assert block.lower < block.block.dof < block.upper
        assert block.inside == pytest.approx(0.95, abs=4 * sigma), block.block
        assert block.n == n


def test_anees_falls_inside_its_bounds_in_95_percent_of_runs(tools: SimpleNamespace) -> None:
    rng = np.random.default_rng(7)
    runs, n = 300, 40
    truth = tools.random_trajectory(rng, n)
    inside = np.zeros((runs, 3), dtype=bool)
    for k in range(runs):
        cov = _random_covariances(rng, n)
        result = nees(truth, _simulate(rng, truth, cov), cov)
        assert result is not None
        inside[k] = [b.consistent for b in result.blocks()]
    rate = inside.mean(axis=0)
    sigma = np.sqrt(0.95 * 0.05 / runs)
    np.testing.assert_allclose(rate, 0.95, atol=4 * sigma)


@pytest.mark.parametrize(("inflate", "side"), [(4.0, "upper"), (0.25, "lower")])
def test_over_and_underconfident_estimators_leave_the_bounds(
    tools: SimpleNamespace, inflate: float, side: str
) -> None:
    rng = np.random.default_rng(3)
    truth = tools.random_trajectory(rng, 500)
    cov = _random_covariances(rng, 500)
    result = nees(truth, _simulate(rng, truth, cov, inflate), cov)
    assert result is not None
    for block in result.blocks():
        if side == "upper":
            assert block.anees > block.upper
        else:
            assert block.anees < block.lower


def test_nees_known_value_uses_the_right_perturbation() -> None:
    R_est = Rotation.from_euler("xyz", [0.3, -1.0, 0.7])
    delta = np.array([0.02, -0.01, 0.03])
    R_true = R_est * Rotation.from_rotvec(delta)  # body (right) perturbation
    stamps = np.array([0], dtype=np.int64)
    truth = Trajectory(stamps, np.array([[1.0, 2.0, 3.0]]), R_true.as_quat()[None])
    est = Trajectory(stamps, np.array([[1.1, 2.0, 2.8]]), R_est.as_quat()[None])
    sig = np.array([0.1, 0.2, 0.1, 0.01, 0.02, 0.03])
    cov = np.diag(sig**2)[None]
    np.testing.assert_allclose(nees_errors(truth, est)[0, 3:], delta, atol=1e-15)
    result = nees(truth, est, cov)
    assert result is not None
    e = np.array([-0.1, 0.0, 0.2, *delta])
    assert result.position.values[0] == pytest.approx(np.sum((e[:3] / sig[:3]) ** 2), rel=1e-12)
    assert result.orientation.values[0] == pytest.approx(np.sum((e[3:] / sig[3:]) ** 2), rel=1e-12)
    assert result.pose.values[0] == pytest.approx(np.sum((e / sig) ** 2), rel=1e-12)
    # a left perturbation of the same size gives another error (the convention matters)
    left = Rotation.from_rotvec(delta) * R_est
    assert not np.allclose((R_est.inv() * left).as_rotvec(), delta, atol=1e-4)


def test_bounds_are_chi_square_quantiles() -> None:
    lo, hi = anees_bounds(3, 100, 0.95)
    assert lo == pytest.approx(chi2.ppf(0.025, 300) / 100)
    assert hi == pytest.approx(chi2.ppf(0.975, 300) / 100)
    assert lo < 3.0 < hi


def test_epochs_without_covariance_are_skipped_and_bad_covariance_rejected(
    tools: SimpleNamespace,
) -> None:
    rng = np.random.default_rng(1)
    truth = tools.random_trajectory(rng, 10)
    cov = _random_covariances(rng, 10)
    cov[::2] = np.nan
    drawn = cov.copy()
    drawn[::2] = 1e-4 * np.eye(6)
    result = nees(truth, _simulate(rng, truth, drawn), cov)
    assert result is not None
    assert result.pose.n == 5
    assert np.isnan(result.pose.values[::2]).all() and np.isfinite(result.pose.values[1::2]).all()
    assert nees(truth, truth, np.full((10, 6, 6), np.nan)) is None
    bad = _random_covariances(rng, 10)
    bad[4, 0, 0] = -1.0
    with pytest.raises(EvaluationError, match="not positive definite"):
        nees(truth, truth, bad)
