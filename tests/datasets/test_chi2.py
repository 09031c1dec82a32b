"""Chi-square quantiles without scipy.stats: scipy's values, in both tails, for the degrees of
freedom vico's gates and NEES bounds use (6 per epoch, n x 6 for ANEES)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from vico.datasets.chi2 import chi2_cdf, chi2_ppf
from vico.datasets.geometry import quat_to_rotvec


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 10, 30, 600, 6000, 60_000, 600_000])
def test_quantiles_equal_scipys(dof: int) -> None:
    for q in (1e-9, 1e-4, 0.001, 0.025, 0.05, 0.3, 0.5, 0.9, 0.95, 0.975, 0.99, 0.999):
        expected = chi2.ppf(q, dof)
        assert chi2_ppf(q, dof) == pytest.approx(expected, rel=1e-10)
        assert chi2_cdf(expected, dof) == pytest.approx(q, rel=1e-8)


def test_edges_and_bad_arguments() -> None:
    assert chi2_ppf(0.0, 6) == 0.0 and chi2_ppf(1.0, 6) == np.inf
    assert chi2_cdf(0.0, 3) == 0.0 and chi2_cdf(-1.0, 3) == 0.0
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="in \\[0, 1\\]"):
            chi2_ppf(bad, 6)
    with pytest.raises(ValueError, match="degrees of freedom"):
        chi2_ppf(0.5, 0)


def test_rotation_vectors_equal_scipys() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(2)
    q = rng.normal(size=(500, 4))
    q[:50, :3] *= 1e-5  # near identity: the series branch
    q[50:60, 3] = 1e-9  # near pi
    expected = Rotation.from_quat(q).as_rotvec()
    np.testing.assert_allclose(quat_to_rotvec(q), expected, rtol=1e-12, atol=1e-15)
    assert quat_to_rotvec(np.array([0.0, 0.0, 0.0, 1.0])).shape == (3,)
