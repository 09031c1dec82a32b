"""Summary statistics of error series."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vico.reports.metrics import median


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 10, 101, 1000])
def test_median_equals_numpy_bit_for_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    for values in (
        rng.normal(size=n),
        rng.exponential(size=n) * 1e-3,
        np.round(rng.normal(size=n)),
    ):
        assert median(values) == float(np.median(values))
    assert math.isnan(median(np.r_[rng.normal(size=n), np.nan]))
    assert math.isnan(median(np.array([])))
