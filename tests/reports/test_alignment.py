"""Alignment known answers: SE(3)/Sim(3) recover a random transform, posyaw a yaw + translation, origin the first pose."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from evo.core.geometry import umeyama_alignment
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vico.datasets.errors import EvaluationError
from vico.datasets.types import Trajectory
from vico.reports import Alignment, AlignMethod, PoseRelation, align, ape, umeyama


def _moved(trajectory: Trajectory, R: np.ndarray, t: np.ndarray, s: float = 1.0) -> Trajectory:
    """The poses seen from another world frame: ``p -> s R p + t``, ``R_body -> R R_body``."""
    positions = s * trajectory.positions @ R.T + t
    quats = (Rotation.from_matrix(R) * Rotation.from_quat(trajectory.quats_xyzw)).as_quat()
    return Trajectory(trajectory.stamps_ns, positions, quats)


def _inverse(R: np.ndarray, t: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray, float]:
    return R.T, -(R.T @ t) / s, 1.0 / s


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scaled=st.booleans())
def test_se3_and_sim3_recover_a_random_transform_exactly(
    tools: SimpleNamespace, seed: int, scaled: bool
) -> None:
    rng = np.random.default_rng(seed)
    reference = tools.random_trajectory(rng, 30)
    R = tools.random_rotation(rng)
    t = rng.normal(0.0, 3.0, 3)
    s = float(rng.uniform(0.2, 5.0)) if scaled else 1.0
    estimate = _moved(reference, *_inverse(R, t, s))
    method = AlignMethod.SIM3 if scaled else AlignMethod.SE3
    alignment = align(reference, estimate, method)
    np.testing.assert_allclose(alignment.rotation, R, atol=1e-10)
    np.testing.assert_allclose(alignment.translation, t, atol=1e-9)
    assert alignment.scale == pytest.approx(s, rel=1e-10)
    aligned = alignment.apply(estimate)
    assert ape(reference, aligned, PoseRelation.TRANS_PART).max() < 1e-9
    assert ape(reference, aligned, PoseRelation.ANGLE_RAD).max() < 1e-9
    np.testing.assert_allclose(alignment.matrix()[:3, :3], s * R, atol=1e-9)


def test_se3_does_not_fix_scale_but_sim3_does(tools: SimpleNamespace) -> None:
    rng = np.random.default_rng(5)
    reference = tools.random_trajectory(rng, 40)
    estimate = _moved(reference, np.eye(3), np.zeros(3), 0.5)
    assert ape(reference, align(reference, estimate, "se3").apply(estimate)).max() > 1e-2
    assert ape(reference, align(reference, estimate, "sim3").apply(estimate)).max() < 1e-12


@pytest.mark.parametrize("n", [None, 1, 2])
def test_posyaw_recovers_a_yaw_and_translation_offset_exactly(
    tools: SimpleNamespace, n: int | None
) -> None:
    rng = np.random.default_rng(11)
    reference = tools.random_trajectory(rng, 50)
    yaw = 2.3
    Rz = Rotation.from_euler("z", yaw).as_matrix()
    t = np.array([1.5, -0.7, 0.4])
    estimate = _moved(reference, *_inverse(Rz, t, 1.0))
    alignment = align(reference, estimate, AlignMethod.POSYAW, n)
    np.testing.assert_allclose(alignment.rotation, Rz, atol=1e-12)
    np.testing.assert_allclose(alignment.translation, t, atol=1e-12)
    assert alignment.n_poses == (50 if n is None else n)
    aligned = alignment.apply(estimate)
    assert ape(reference, aligned).max() < 1e-12
    assert ape(reference, aligned, PoseRelation.ANGLE_RAD).max() < 1e-12


def test_posyaw_keeps_roll_and_pitch_errors(tools: SimpleNamespace) -> None:
    rng = np.random.default_rng(12)
    reference = tools.random_trajectory(rng, 50)
    tilt = Rotation.from_euler("xz", [0.1, 0.8]).as_matrix()
    estimate = _moved(reference, tilt.T, np.zeros(3))
    posyaw = align(reference, estimate, AlignMethod.POSYAW)
    np.testing.assert_allclose(posyaw.rotation[2], [0.0, 0.0, 1.0], atol=1e-15)
    # 4-DoF: the 0.1 rad roll cannot be removed, unlike with se3
    assert ape(reference, posyaw.apply(estimate), PoseRelation.ANGLE_RAD).min() > 0.05
    se3 = align(reference, estimate, AlignMethod.SE3)
    assert ape(reference, se3.apply(estimate), PoseRelation.ANGLE_RAD).max() < 1e-9


def test_origin_maps_the_first_pose_onto_the_first_reference_pose(tools: SimpleNamespace) -> None:
    rng = np.random.default_rng(2)
    reference = tools.random_trajectory(rng, 20)
    estimate = tools.perturbed(
        rng, reference, rotation=tools.random_rotation(rng), translation=np.ones(3), drop=0.0
    )
    alignment = align(reference, estimate, AlignMethod.ORIGIN)
    aligned = alignment.apply(estimate)
    np.testing.assert_allclose(aligned.pose(0), reference.pose(0), atol=1e-12)
    assert alignment.n_poses == 1


def test_n_align_fits_only_the_first_poses(tools: SimpleNamespace) -> None:
    rng = np.random.default_rng(9)
    reference = tools.random_trajectory(rng, 30)
    R, t = tools.random_rotation(rng), rng.normal(size=3)
    exact = _moved(reference, *_inverse(R, t, 1.0))
    positions = np.array(exact.positions)
    positions[10:] += rng.normal(0.0, 0.5, (20, 3))  # the later poses drift away
    estimate = Trajectory(exact.stamps_ns, positions, exact.quats_xyzw)
    first = align(reference, estimate, AlignMethod.SE3, n=10)
    np.testing.assert_allclose(first.rotation, R, atol=1e-10)
    np.testing.assert_allclose(first.translation, t, atol=1e-10)
    everything = align(reference, estimate, AlignMethod.SE3)
    assert np.abs(everything.translation - t).max() > 1e-3


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 40), with_scale=st.booleans())
def test_umeyama_equals_evo(seed: int, n: int, with_scale: bool) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    y = rng.normal(size=(n, 3)) + 2.0 * x
    R, t, c = umeyama(x, y, with_scale)
    R_e, t_e, c_e = umeyama_alignment(x.T, y.T, with_scale)
    np.testing.assert_allclose(R, R_e, rtol=0, atol=1e-10)
    np.testing.assert_allclose(t, t_e, rtol=0, atol=1e-10)
    assert c == pytest.approx(c_e, rel=1e-10)


@pytest.mark.parametrize(
    ("method", "n_poses", "needed"),
    [(AlignMethod.SE3, 2, 3), (AlignMethod.SIM3, 2, 3), (AlignMethod.POSYAW, 0, 1)],
)
def test_too_few_poses_to_align(method: AlignMethod, n_poses: int, needed: int) -> None:
    stamps = np.arange(n_poses, dtype=np.int64)
    traj = Trajectory(stamps, np.zeros((n_poses, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (n_poses, 1)))
    with pytest.raises(
        EvaluationError,
        match=f"too few poses to align with {method.value}: it needs at least {needed}",
    ):
        align(traj, traj, method)


def test_posyaw_on_vertical_motion_is_degenerate() -> None:
    n = 5
    positions = np.zeros((n, 3))
    positions[:, 2] = np.arange(n)
    traj = Trajectory(
        np.arange(n, dtype=np.int64), positions, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    )
    with pytest.raises(EvaluationError, match="no horizontal extent"):
        align(traj, traj, AlignMethod.POSYAW)


def test_unknown_method_and_bad_n() -> None:
    traj = Trajectory(
        np.arange(3, dtype=np.int64), np.eye(3), np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    )
    with pytest.raises(EvaluationError, match="unknown alignment method 'affine'"):
        align(traj, traj, "affine")  # type: ignore[arg-type]
    with pytest.raises(EvaluationError, match="at least 1"):
        align(traj, traj, AlignMethod.SE3, n=0)


def test_covariance_follows_the_alignment() -> None:
    R = Rotation.from_euler("zyx", [0.4, -0.2, 1.1]).as_matrix()
    alignment = Alignment(AlignMethod.SIM3, R, np.zeros(3), 2.0, 3)
    cov = np.zeros((1, 6, 6))
    cov[0, :3, :3] = np.diag([1.0, 4.0, 9.0])
    cov[0, 3:, 3:] = np.diag([0.1, 0.2, 0.3])
    cov[0, :3, 3:] = cov[0, 3:, :3] = 0.05
    out = alignment.apply_covariance(cov)[0]
    np.testing.assert_allclose(out[:3, :3], 4.0 * R @ cov[0, :3, :3] @ R.T, atol=1e-12)
    np.testing.assert_allclose(out[3:, 3:], cov[0, 3:, 3:], atol=1e-15)
    np.testing.assert_allclose(out[:3, 3:], 2.0 * R @ cov[0, :3, 3:], atol=1e-12)
