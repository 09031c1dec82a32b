"""Association rules: TUM greedy rule against a port of ``associate.py``, interpolation, gaps, errors."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest
from evo.core import sync
from evo.core.sync_method import SyncMethod
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vico.datasets.errors import EvaluationError
from vico.datasets.types import Trajectory
from vico.reports import AssociationRule, associate, interpolate_trajectory


def tum_associate(
    first: list[int], second: list[int], offset: int, max_difference: int
) -> list[tuple[int, int]]:
    """The TUM RGB-D benchmark's ``associate.py`` rule, verbatim apart from integer stamps."""
    first_keys = list(first)
    second_keys = list(second)
    potential_matches = [
        (abs(a - (b + offset)), a, b)
        for a in first_keys
        for b in second_keys
        if abs(a - (b + offset)) < max_difference
    ]
    potential_matches.sort()
    matches = []
    for _diff, a, b in potential_matches:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    matches.sort()
    return matches


def _identity_poses(stamps: np.ndarray) -> Trajectory:
    n = stamps.size
    return Trajectory(stamps, np.zeros((n, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    ref_steps=st.lists(st.integers(1, 40), min_size=1, max_size=40),
    est_steps=st.lists(st.integers(1, 40), min_size=1, max_size=40),
    start=st.integers(-30, 30),
    offset=st.integers(-10, 10),
    tol=st.integers(1, 25),
)
def test_greedy_rule_equals_tum_associate(
    ref_steps: list[int], est_steps: list[int], start: int, offset: int, tol: int
) -> None:
    # stamps in milliseconds on a coarse grid, so that equal differences (ties) occur often
    ms = 1_000_000
    ref = np.cumsum(ref_steps).astype(np.int64) * ms
    est = (np.cumsum(est_steps).astype(np.int64) + start) * ms
    expected = tum_associate(ref.tolist(), est.tolist(), offset * ms, tol * ms)
    index = {int(s): i for i, s in enumerate(est)}
    crossing = any(b2 <= b1 for (_, b1), (_, b2) in itertools.pairwise(expected))
    ref_t, est_t = _identity_poses(ref), _identity_poses(est)
    kwargs = {
        "rule": AssociationRule.GREEDY,
        "t_max_diff_s": tol * 1e-3,
        "t_offset_s": offset * 1e-3,
    }
    if not expected:
        with pytest.raises(EvaluationError, match="found no matching stamps"):
            associate(ref_t, est_t, **kwargs)  # type: ignore[arg-type]
        return
    if crossing:
        with pytest.raises(EvaluationError, match="crosses"):
            associate(ref_t, est_t, **kwargs)  # type: ignore[arg-type]
        return
    assoc = associate(ref_t, est_t, **kwargs)  # type: ignore[arg-type]
    got = list(zip(ref[assoc.ref_index].tolist(), est[assoc.est_index].tolist(), strict=True))
    assert got == expected
    assert [index[b] for _, b in expected] == assoc.est_index.tolist()


def test_greedy_is_one_to_one_where_nearest_is_not() -> None:
    # reference at 0, 10, 20 ms; estimate at 9 and 11 ms: both are nearest to 10 ms
    ms = 1_000_000
    ref = _identity_poses(np.array([0, 10, 20], dtype=np.int64) * ms)
    est = _identity_poses(np.array([9, 11], dtype=np.int64) * ms)
    greedy = associate(ref, est, rule=AssociationRule.GREEDY, t_max_diff_s=0.0105)
    assert greedy.ref_index.tolist() == [1, 2] and greedy.est_index.tolist() == [0, 1]
    # evo would pair both estimate poses with reference 10 ms; vico keeps the closer one
    nearest = associate(ref, est, rule=AssociationRule.NEAREST, t_max_diff_s=0.0105)
    assert nearest.ref_index.tolist() == [1] and nearest.est_index.tolist() == [0]


def _constant_velocity(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position ``p0 + v t`` and rotation ``R0 exp(omega t)`` (constant body rate)."""
    p0 = np.array([0.3, -1.0, 2.0])
    v = np.array([0.5, 0.2, -0.1])
    R0 = Rotation.from_rotvec([0.2, -0.4, 1.0])
    omega = np.array([0.3, -0.8, 0.5])
    positions = p0 + t_s[:, None] * v
    quats = (R0 * Rotation.from_rotvec(t_s[:, None] * omega)).as_quat()
    return positions, quats


def test_interpolation_of_a_constant_velocity_reference_is_exact() -> None:
    t_ref = np.arange(0.0, 5.0, 0.1)
    p, q = _constant_velocity(t_ref)
    reference = Trajectory(np.round(t_ref * 1e9).astype(np.int64), p, q)
    rng = np.random.default_rng(7)
    t_est = np.sort(rng.uniform(0.0, 4.9, 200))
    stamps = np.round(t_est * 1e9).astype(np.int64)
    p_true, q_true = _constant_velocity(stamps * 1e-9)
    estimate = Trajectory(stamps, p_true + 1.0, q_true)
    assoc = associate(reference, estimate, rule=AssociationRule.INTERPOLATE, max_gap_s=0.11)
    assert len(assoc) == 200
    np.testing.assert_allclose(assoc.reference.positions, p_true, rtol=0, atol=1e-12)
    angle = (
        Rotation.from_quat(assoc.reference.quats_xyzw).inv() * Rotation.from_quat(q_true)
    ).magnitude()
    assert angle.max() < 1e-12
    np.testing.assert_array_equal(assoc.reference.stamps_ns, stamps)


def test_interpolation_equals_evo_interpolation_on_a_denser_reference(
    tools: SimpleNamespace,
) -> None:
    rng = np.random.default_rng(3)
    reference = tools.random_trajectory(rng, 400, step_s=(0.004, 0.008))
    stamps = np.unique(rng.integers(reference.stamps_ns[1], reference.stamps_ns[-2], 60))
    assert stamps.size == 60
    estimate = Trajectory(
        stamps, rng.normal(size=(60, 3)), Rotation.random(60, random_state=1).as_quat()
    )
    ref_e, _ = sync.associate_trajectories(
        tools.to_evo(reference),
        tools.to_evo(estimate),
        sync_method=SyncMethod.interpolation,
        max_diff=0.01,
    )
    assoc = associate(reference, estimate, rule=AssociationRule.INTERPOLATE, max_gap_s=None)
    assert len(assoc) == 60
    np.testing.assert_allclose(assoc.reference.positions, ref_e.positions_xyz, atol=1e-12)
    ours = Rotation.from_quat(assoc.reference.quats_xyzw)
    theirs = Rotation.from_quat(np.roll(ref_e.orientations_quat_wxyz, -1, axis=1))
    assert (ours.inv() * theirs).magnitude().max() < 1e-9


def test_interpolation_skips_long_gaps_but_keeps_exact_stamps() -> None:
    s = 1_000_000_000
    reference = _identity_poses(np.array([0, 1, 2, 5, 6], dtype=np.int64) * s // 10)
    # 0.15 s: inside a 0.1 s gap; 0.35 s: inside the 0.3 s gap; 0.5 s: exactly a pose; 0.7 s: after
    stamps = np.array([150, 350, 500, 700], dtype=np.int64) * 1_000_000
    traj, kept, left = interpolate_trajectory(reference, stamps, max_gap_ns=s // 10)
    assert kept.tolist() == [0, 2]
    assert left.tolist() == [1, 3]
    np.testing.assert_array_equal(traj.stamps_ns, stamps[[0, 2]])
    with pytest.raises(EvaluationError, match="reference gaps of at most 0.05 s"):
        associate(
            reference,
            _identity_poses(stamps[[0, 1, 3]]),
            rule=AssociationRule.INTERPOLATE,
            max_gap_s=0.05,
        )


def test_offset_is_added_to_the_estimate_stamps() -> None:
    ms = 1_000_000
    reference = _identity_poses(np.array([1000, 1100, 1200], dtype=np.int64) * ms)
    estimate = _identity_poses(np.array([0, 100, 200], dtype=np.int64) * ms)
    for rule in (AssociationRule.NEAREST, AssociationRule.GREEDY, AssociationRule.INTERPOLATE):
        assoc = associate(reference, estimate, rule=rule, t_offset_s=1.0)
        assert assoc.est_index.tolist() == [0, 1, 2], rule
        np.testing.assert_array_equal(assoc.reference.stamps_ns, reference.stamps_ns)


def test_no_match_names_both_time_ranges_and_the_tolerance() -> None:
    reference = _identity_poses(np.array([0, 10**9], dtype=np.int64))
    estimate = _identity_poses(np.array([5 * 10**9, 6 * 10**9], dtype=np.int64))
    with pytest.raises(EvaluationError) as info:
        associate(reference, estimate, t_max_diff_s=0.02, t_offset_s=0.5)
    text = str(info.value)
    assert "0..1 s" in text and "5..6 s" in text
    assert "t_max_diff 0.02 s" in text and "t_offset 0.5 s" in text
    assert "\n" not in text


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"t_max_diff_s": -1.0}, "t_max_diff"),
        ({"t_offset_s": float("nan")}, "t_offset"),
        ({"max_gap_s": -0.1}, "max_gap"),
    ],
)
def test_bad_association_parameters(kwargs: dict, pattern: str) -> None:
    t = _identity_poses(np.array([0, 1], dtype=np.int64))
    with pytest.raises(EvaluationError, match=pattern):
        associate(t, t, **kwargs)
    with pytest.raises(
        EvaluationError,
        match="unknown association rule 'closest' \\(valid: nearest, greedy, interpolate\\)",
    ):
        associate(t, t, rule="closest")  # type: ignore[arg-type]
