"""vico's association, alignment, APE and RPE give evo's numbers on random trajectories (evo as a library)."""

from __future__ import annotations

import copy
import math
from types import SimpleNamespace

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync
from evo.core.filters import FilterException
from evo.core.units import Unit
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from vico.datasets.errors import EvaluationError
from vico.datasets.types import Trajectory
from vico.reports import (
    AlignMethod,
    DeltaUnit,
    PoseRelation,
    align,
    ape,
    associate,
    rpe,
    statistics,
)

EVO_RELATIONS = {
    PoseRelation.TRANS_PART: evo_metrics.PoseRelation.translation_part,
    PoseRelation.ROT_PART: evo_metrics.PoseRelation.rotation_part,
    PoseRelation.FULL: evo_metrics.PoseRelation.full_transformation,
    PoseRelation.ANGLE_DEG: evo_metrics.PoseRelation.rotation_angle_deg,
    PoseRelation.ANGLE_RAD: evo_metrics.PoseRelation.rotation_angle_rad,
    PoseRelation.POINT_DISTANCE: evo_metrics.PoseRelation.point_distance,
    PoseRelation.POINT_DISTANCE_ERROR_RATIO: evo_metrics.PoseRelation.point_distance_error_ratio,
}
EVO_UNITS = {
    DeltaUnit.FRAMES: Unit.frames,
    DeltaUnit.METERS: Unit.meters,
    DeltaUnit.DEGREES: Unit.degrees,
    DeltaUnit.RADIANS: Unit.radians,
}
TOL_S = 0.01
SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _clear_of_boundaries(ref: Trajectory, est: Trajectory) -> bool:
    """No stamp difference within 1 us of the tolerance or of a tie (float seconds vs ns)."""
    r = ref.stamps_ns.astype(np.float64)
    e = est.stamps_ns.astype(np.float64)
    d = np.abs(e[:, None] - r[None, :]) * 1e-9
    if (np.abs(d - TOL_S) < 1e-6).any():
        return False
    rows_clear = True
    if d.shape[1] >= 2:  # each estimate stamp has a unique nearest reference stamp
        two = np.sort(d, axis=1)[:, :2]
        rows_clear = bool((np.abs(two[:, 1] - two[:, 0]) > 1e-6).all())
    cols_clear = True
    if d.shape[0] >= 2:  # and each reference stamp a unique nearest estimate stamp
        d2 = np.sort(d, axis=0)[:2, :]
        cols_clear = bool((np.abs(d2[1] - d2[0]) > 1e-6).all())
    return rows_clear and cols_clear


def _pair(tools: SimpleNamespace, seed: int, n: int) -> tuple[Trajectory, Trajectory]:
    rng = np.random.default_rng(seed)
    ref = tools.random_trajectory(rng, n)
    est = tools.perturbed(
        rng,
        ref,
        rotation=tools.random_rotation(rng),
        translation=rng.normal(0.0, 2.0, 3),
        scale=float(rng.uniform(0.5, 2.0)),
    )
    return ref, est


def _evo_aligned(ref_e, est_e, method: AlignMethod, n_align: int | None):  # type: ignore[no-untyped-def]
    est_e = copy.deepcopy(est_e)
    n = -1 if n_align is None else n_align
    if method is AlignMethod.SE3:
        est_e.align(ref_e, correct_scale=False, n=n)
    elif method is AlignMethod.SIM3:
        est_e.align(ref_e, correct_scale=True, n=n)
    elif method is AlignMethod.ORIGIN:
        est_e.align_origin(ref_e)
    return est_e


@pytest.mark.parametrize(
    "method", [AlignMethod.NONE, AlignMethod.SE3, AlignMethod.SIM3, AlignMethod.ORIGIN]
)
@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(12, 50),
    n_align=st.sampled_from([None, 6]),
    frames=st.integers(1, 4),
    meters_fraction=st.floats(0.05, 0.3),
    degrees=st.floats(3.0, 40.0),
)
def test_ape_and_rpe_equal_evo(
    tools: SimpleNamespace,
    method: AlignMethod,
    seed: int,
    n: int,
    n_align: int | None,
    frames: int,
    meters_fraction: float,
    degrees: float,
) -> None:
    ref, est = _pair(tools, seed, n)
    assume(_clear_of_boundaries(ref, est))
    ref_e, est_e = sync.associate_trajectories(tools.to_evo(ref), tools.to_evo(est), max_diff=TOL_S)
    assoc = associate(ref, est, t_max_diff_s=TOL_S)
    np.testing.assert_array_equal(assoc.reference.positions, ref_e.positions_xyz)
    np.testing.assert_array_equal(assoc.estimate.positions, est_e.positions_xyz)

    est_e = _evo_aligned(ref_e, est_e, method, n_align)
    alignment = align(assoc.reference, assoc.estimate, method, n_align)
    aligned = alignment.apply(assoc.estimate)
    np.testing.assert_allclose(aligned.positions, est_e.positions_xyz, rtol=0, atol=1e-9)

    for relation, evo_relation in EVO_RELATIONS.items():
        if relation is PoseRelation.POINT_DISTANCE_ERROR_RATIO:
            continue
        metric = evo_metrics.APE(evo_relation)
        metric.process_data((ref_e, est_e))
        tools.stats_close(
            statistics(ape(assoc.reference, aligned, relation)), metric.get_all_statistics()
        )

    path = aligned.path_length_m
    deltas = {
        DeltaUnit.FRAMES: float(frames),
        DeltaUnit.METERS: max(meters_fraction * path, 1e-3),
        DeltaUnit.DEGREES: degrees,
        DeltaUnit.RADIANS: math.radians(degrees),
    }
    for unit, delta in deltas.items():
        for all_pairs in (False, True):
            for relation, evo_relation in EVO_RELATIONS.items():
                metric = evo_metrics.RPE(evo_relation, delta, EVO_UNITS[unit], 0.1, all_pairs)
                try:
                    metric.process_data((ref_e, est_e))
                except FilterException:
                    with pytest.raises(EvaluationError, match="no pose pairs"):
                        rpe(
                            assoc.reference,
                            aligned,
                            relation,
                            delta=delta,
                            delta_unit=unit,
                            all_pairs=all_pairs,
                        )
                    continue
                ours = rpe(
                    assoc.reference,
                    aligned,
                    relation,
                    delta=delta,
                    delta_unit=unit,
                    all_pairs=all_pairs,
                )
                if metric.error.size == 0:
                    assert ours.errors.size == 0
                    continue
                assert ours.errors.size == metric.error.size, (unit, all_pairs, relation)
                np.testing.assert_array_equal(ours.j, metric.delta_ids)
                tools.stats_close(statistics(ours.errors), metric.get_all_statistics())


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(6, 40), offset_ms=st.integers(-30, 30))
def test_association_equals_evo_with_offset_and_either_side_longer(
    tools: SimpleNamespace, seed: int, n: int, offset_ms: int
) -> None:
    rng = np.random.default_rng(seed)
    ref = tools.random_trajectory(rng, n)
    est = tools.perturbed(rng, ref, drop=0.0)
    offset_s = offset_ms * 1e-3
    est = Trajectory(est.stamps_ns - offset_ms * 1_000_000, est.positions, est.quats_xyzw)
    # drop poses from one side or the other, so that evo starts from either trajectory
    if seed % 2:
        est = est[rng.random(len(est)) > 0.3]
    else:
        ref = ref[rng.random(len(ref)) > 0.3]
    assume(len(est) > 0 and len(ref) > 0)
    shifted = Trajectory(est.stamps_ns + offset_ms * 1_000_000, est.positions, est.quats_xyzw)
    assume(_clear_of_boundaries(ref, shifted))
    try:
        ref_e, est_e = sync.associate_trajectories(
            tools.to_evo(ref), tools.to_evo(est), max_diff=TOL_S, offset_2=offset_s
        )
    except sync.SyncException:
        with pytest.raises(EvaluationError, match="found no matching stamps"):
            associate(ref, est, t_max_diff_s=TOL_S, t_offset_s=offset_s)
        return
    assoc = associate(ref, est, t_max_diff_s=TOL_S, t_offset_s=offset_s)
    np.testing.assert_array_equal(assoc.reference.stamps_ns * 1e-9, ref_e.timestamps)
    np.testing.assert_array_equal(assoc.estimate.positions, est_e.positions_xyz)
    np.testing.assert_array_equal(assoc.reference.positions, ref_e.positions_xyz)


def test_umeyama_rejects_collinear_positions_like_evo(tools: SimpleNamespace) -> None:
    from evo.core.geometry import GeometryException, umeyama_alignment

    line = np.outer(np.linspace(0.0, 1.0, 10), [1.0, 2.0, 3.0])
    n = len(line)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    stamps = np.arange(n, dtype=np.int64) * 10**8
    traj = Trajectory(stamps, line, quats)
    with pytest.raises(GeometryException):
        umeyama_alignment(line.T, line.T + 1.0)
    with pytest.raises(EvaluationError, match="collinear"):
        align(traj, Trajectory(stamps, line + 1.0, quats), AlignMethod.SE3)
