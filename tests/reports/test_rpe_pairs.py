"""RPE pose pairs: seconds (the TUM tools' unit) against brute force, exact ties of the nearest rule, bad deltas."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from evo.core import sync
from hypothesis import example, given, settings
from hypothesis import strategies as st

from vico.datasets.errors import EvaluationError
from vico.datasets.types import Trajectory
from vico.reports import DeltaUnit, associate, delta_pairs


def _stamped(stamps_ns: np.ndarray) -> Trajectory:
    n = stamps_ns.size
    positions = np.zeros((n, 3))
    positions[:, 0] = np.arange(n)
    return Trajectory(stamps_ns, positions, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))


def test_seconds_on_uniform_stamps_equal_frames() -> None:
    traj = _stamped(np.arange(50, dtype=np.int64) * 100_000_000)  # 10 Hz
    for k in (1, 3, 7):
        for all_pairs in (False, True):
            by_time = delta_pairs(traj, k * 0.1, DeltaUnit.SECONDS, all_pairs=all_pairs)
            by_index = delta_pairs(traj, k, DeltaUnit.FRAMES, all_pairs=all_pairs)
            np.testing.assert_array_equal(by_time[0], by_index[0])
            np.testing.assert_array_equal(by_time[1], by_index[1])


@settings(max_examples=40, deadline=None)
@given(
    steps_ms=st.lists(st.integers(1, 60), min_size=2, max_size=60),
    delta_ms=st.integers(1, 300),
    tol=st.sampled_from([0.0, 0.1, 0.5]),
)
@example(steps_ms=[10, 10, 10], delta_ms=15, tol=0.5)  # t_0 + delta halfway between two poses
def test_seconds_pairs_equal_brute_force(steps_ms: list[int], delta_ms: int, tol: float) -> None:
    t = np.concatenate([[0], np.cumsum(steps_ms)]).astype(np.int64) * 1_000_000
    traj = _stamped(t)
    delta_ns = delta_ms * 1_000_000
    # consecutive: from pose 0, each pair ends at the first pose at least delta later
    expected = []
    k = 0
    while True:
        later = [j for j in range(k + 1, t.size) if t[j] - t[k] >= delta_ns]
        if not later:
            break
        expected.append((k, later[0]))
        k = later[0]
    # all pairs: for each i, the j > i nearest to t_i + delta (the first on ties), within tolerance
    expected_all = []
    for i in range(t.size - 1):
        d = np.abs(t[i + 1 :] - t[i] - delta_ns)
        j = int(np.argmin(d))
        if d[j] <= tol * delta_ns:
            expected_all.append((i, i + 1 + j))
    for all_pairs, want in ((False, expected), (True, expected_all)):
        if not want:
            with pytest.raises(EvaluationError, match="gives no pose pairs"):
                delta_pairs(traj, delta_ms * 1e-3, "s", all_pairs=all_pairs, rel_delta_tol=tol)
            continue
        i, j = delta_pairs(traj, delta_ms * 1e-3, "s", all_pairs=all_pairs, rel_delta_tol=tol)
        assert list(zip(i.tolist(), j.tolist(), strict=True)) == want


def test_nearest_rule_breaks_exact_ties_towards_the_earlier_stamp_like_evo(
    tools: SimpleNamespace,
) -> None:
    # estimate stamps exactly halfway between reference stamps (exact in binary and in ns)
    half = 500_000_000
    ref = _stamped(np.array([0, 2, 4, 6], dtype=np.int64) * half)
    est = _stamped(np.array([1, 5], dtype=np.int64) * half)
    ref_e, est_e = sync.associate_trajectories(tools.to_evo(ref), tools.to_evo(est), max_diff=0.6)
    assoc = associate(ref, est, t_max_diff_s=0.6)
    np.testing.assert_array_equal(assoc.reference.stamps_ns * 1e-9, ref_e.timestamps)
    assert assoc.ref_index.tolist() == [0, 2]
    # and with the estimate the longer side
    est_long = _stamped(np.array([0, 2, 4, 6, 8], dtype=np.int64) * half)
    ref_short = _stamped(np.array([1, 5], dtype=np.int64) * half)
    ref_e, est_e = sync.associate_trajectories(
        tools.to_evo(ref_short), tools.to_evo(est_long), max_diff=0.6
    )
    assoc = associate(ref_short, est_long, t_max_diff_s=0.6)
    np.testing.assert_array_equal(assoc.estimate.stamps_ns * 1e-9, est_e.timestamps)
    assert assoc.est_index.tolist() == [0, 2]


@pytest.mark.parametrize(
    ("delta", "unit", "pattern"),
    [
        (0.0, DeltaUnit.FRAMES, "positive"),
        (1.5, DeltaUnit.FRAMES, "whole number of frames"),
        (200.0, DeltaUnit.DEGREES, r"within \[0, 180\] deg"),
        (4.0, DeltaUnit.RADIANS, "within"),
        (100.0, DeltaUnit.FRAMES, "gives no pose pairs among 10"),
        (1.0, "weeks", "unknown delta unit 'weeks'"),
    ],
)
def test_bad_deltas(delta: float, unit: DeltaUnit, pattern: str) -> None:
    traj = _stamped(np.arange(10, dtype=np.int64))
    with pytest.raises(EvaluationError, match=pattern):
        delta_pairs(traj, delta, unit)


def test_rpe_needs_two_poses() -> None:
    with pytest.raises(EvaluationError, match="at least 2 matched poses"):
        delta_pairs(_stamped(np.array([0], dtype=np.int64)), 1, DeltaUnit.FRAMES)
