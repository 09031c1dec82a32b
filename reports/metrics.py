"""APE and RPE with evo's pose relations and statistics, vectorised over whole trajectories.

Definitions follow evo (``evo.core.metrics``): the APE error pose is ``E_k = P_k^-1 Q_k`` and
the RPE error pose ``E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``, with ``P`` the estimate and ``Q``
the reference; relations reduce ``E`` to a number, statistics reduce the numbers.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.errors import EvaluationError
from vico.datasets.geometry import (
    quat_angle,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_vector_norm,
)
from vico.datasets.types import Trajectory

from .association import seconds_to_ns
from .choices import choice

__all__ = [
    "APE_RELATIONS",
    "DeltaUnit",
    "PoseRelation",
    "RpeErrors",
    "Statistic",
    "ape",
    "ape_errors",
    "delta_pairs",
    "rpe",
    "rpe_errors",
    "statistics",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.intp]
_SQRT8 = 2.0 * math.sqrt(2.0)


class PoseRelation(enum.StrEnum):
    """What part of an error pose ``E`` is measured (evo's ``PoseRelation``)."""

    TRANS_PART = "trans_part"  # |t(E)| [m]
    ROT_PART = "rot_part"  # |R(E) - I|_F, unit-less
    FULL = "full"  # |E - I|_F over the 4x4 matrix, unit-less
    ANGLE_DEG = "angle_deg"  # rotation angle of R(E) [deg]
    ANGLE_RAD = "angle_rad"  # rotation angle of R(E) [rad]
    POINT_DISTANCE = "point_distance"  # APE: as trans_part; RPE: | |dq| - |dp| | [m]
    POINT_DISTANCE_ERROR_RATIO = (
        "point_distance_error_ratio"  # RPE only: 100 | |dq| - |dp| | / |dq| [%]
    )

    @property
    def unit(self) -> str:
        return _RELATION_UNITS[self]


_RELATION_UNITS = {
    PoseRelation.TRANS_PART: "m",
    PoseRelation.ROT_PART: "",
    PoseRelation.FULL: "",
    PoseRelation.ANGLE_DEG: "deg",
    PoseRelation.ANGLE_RAD: "rad",
    PoseRelation.POINT_DISTANCE: "m",
    PoseRelation.POINT_DISTANCE_ERROR_RATIO: "%",
}

#: The relations APE supports (evo has no APE point-distance error ratio).
APE_RELATIONS: tuple[PoseRelation, ...] = tuple(
    r for r in PoseRelation if r is not PoseRelation.POINT_DISTANCE_ERROR_RATIO
)


class Statistic(enum.StrEnum):
    """Reductions of an error array (evo's ``StatisticsType``)."""

    RMSE = "rmse"  # sqrt(mean(e^2))
    MEAN = "mean"
    MEDIAN = "median"
    STD = "std"  # population standard deviation
    MIN = "min"
    MAX = "max"
    SSE = "sse"  # sum(e^2)


class DeltaUnit(enum.StrEnum):
    """Unit of the RPE delta between the poses of a pair."""

    FRAMES = "f"  # poses (indices)
    METERS = "m"  # travelled path length
    SECONDS = "s"  # time (the TUM tools' unit; not in evo)
    DEGREES = "deg"  # accumulated rotation angle
    RADIANS = "rad"


def median(values: ArrayLike) -> float:
    """``np.median`` of a 1-D series, bit for bit (NaN if it holds one), without the
    ``numpy.ma`` import ``np.median`` makes on its first call (20 to 40 ms)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    n = v.size
    if n == 0 or np.isnan(v).any():
        return math.nan
    half = n // 2
    if n % 2:
        return float(np.partition(v, half)[half])
    part = np.partition(v, (half - 1, half))
    return float((part[half - 1] + part[half]) / 2.0)


def statistics(errors: F64) -> dict[Statistic, float]:
    """Every :class:`Statistic` of ``errors`` as evo computes it; raises for an empty array."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        msg = "no errors to summarize (empty error array)"
        raise EvaluationError(msg)
    squared = e * e
    return {
        Statistic.RMSE: math.sqrt(float(np.mean(squared))),
        Statistic.MEAN: float(np.mean(e)),
        Statistic.MEDIAN: median(e),
        Statistic.STD: float(np.std(e)),
        Statistic.MIN: float(np.min(e)),
        Statistic.MAX: float(np.max(e)),
        Statistic.SSE: float(np.sum(squared)),
    }


def _check_pair(reference: Trajectory, estimate: Trajectory) -> None:
    if len(reference) != len(estimate):
        msg = f"{len(reference)} reference poses but {len(estimate)} estimate poses (associate them first)"
        raise EvaluationError(msg)
    if len(reference) == 0:
        msg = "no matched poses to evaluate"
        raise EvaluationError(msg)


def _relation_errors(q_E: F64, t_E: F64 | None, relation: PoseRelation) -> F64:
    """Errors of the error poses ``E = (q_E, t_E)`` for the rotation-dependent relations."""
    if relation is PoseRelation.TRANS_PART:
        assert t_E is not None
        return np.sqrt(np.einsum("ij,ij->i", t_E, t_E))
    if relation is PoseRelation.ROT_PART:
        # |R - I|_F^2 = 2 (3 - tr R) = 8 sin^2(theta / 2) = 8 |v|^2
        return _SQRT8 * quat_vector_norm(q_E)
    if relation is PoseRelation.FULL:
        assert t_E is not None
        rot_sq = 8.0 * np.einsum("ij,ij->i", q_E[:, :3], q_E[:, :3])
        return np.sqrt(rot_sq + np.einsum("ij,ij->i", t_E, t_E))
    if relation is PoseRelation.ANGLE_RAD:
        return quat_angle(q_E)
    if relation is PoseRelation.ANGLE_DEG:
        return np.rad2deg(quat_angle(q_E))
    msg = f"relation {relation.value} is not a function of the error pose"
    raise EvaluationError(msg)


def _normalized(q: F64) -> F64:
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def ape_errors(
    reference: Trajectory, estimate: Trajectory, relations: Sequence[PoseRelation]
) -> dict[PoseRelation, F64]:
    """:func:`ape` for several relations at once, sharing the error poses."""
    chosen = [choice(PoseRelation, r, "pose relation") for r in relations]
    _check_pair(reference, estimate)
    if PoseRelation.POINT_DISTANCE_ERROR_RATIO in chosen:
        msg = "APE has no point_distance_error_ratio relation (it is an RPE relation)"
        raise EvaluationError(msg)
    out: dict[PoseRelation, F64] = {}
    if {PoseRelation.TRANS_PART, PoseRelation.POINT_DISTANCE} & set(chosen):
        d = estimate.positions - reference.positions
        distance = np.sqrt(np.einsum("ij,ij->i", d, d))
    rotational = [
        r for r in chosen if r not in (PoseRelation.TRANS_PART, PoseRelation.POINT_DISTANCE)
    ]
    if rotational:
        q_est_inv = quat_conjugate(estimate.quats_xyzw)
        q_E = _normalized(quat_multiply(q_est_inv, reference.quats_xyzw))
        t_E = None
        if PoseRelation.FULL in rotational:
            t_E = quat_rotate(q_est_inv, reference.positions - estimate.positions)
    for r in chosen:
        if r in (PoseRelation.TRANS_PART, PoseRelation.POINT_DISTANCE):
            out[r] = distance
        else:
            out[r] = _relation_errors(q_E, t_E, r)
    return out


def ape(
    reference: Trajectory, estimate: Trajectory, relation: PoseRelation = PoseRelation.TRANS_PART
) -> F64:
    """Absolute pose errors ``(N,)`` of matched poses (``reference[k]`` is the truth of ``estimate[k]``).

    ``E_k = P_k^-1 Q_k`` (estimate ``P``, reference ``Q``, both ``T_world_body``); see
    :class:`PoseRelation` for the reductions and their units. ``trans_part`` and
    ``point_distance`` are ``|p_est - p_ref|`` in the world frame, as in evo.
    """
    relation = choice(PoseRelation, relation, "pose relation")
    return ape_errors(reference, estimate, [relation])[relation]


# ----------------------------------------------------------------------------- RPE pairs


def _chain(next_index: I64, n: int) -> tuple[I64, I64]:
    """Consecutive pairs ``0 -> next[0] -> next[next[0]] ...`` while the index is below ``n``."""
    nxt = next_index.tolist()
    ids = [0]
    k = 0
    while True:
        j = nxt[k]
        if j >= n:
            break
        ids.append(j)
        k = j
    a = np.asarray(ids, dtype=np.intp)
    return a[:-1], a[1:]


def _consecutive_by_measure(
    measure: F64 | NDArray[np.int64], delta: float | int
) -> tuple[I64, I64]:
    """Pairs from 0 on, each ending at the first pose whose accumulated measure reaches ``delta``."""
    n = measure.shape[0]
    nxt = np.searchsorted(measure, measure + delta, side="left")
    nxt = np.maximum(nxt, np.arange(1, n + 1))
    return _chain(nxt.astype(np.intp), n)


def _all_pairs_nearest(
    measure: F64 | NDArray[np.int64], delta: float | int, tol: float
) -> tuple[I64, I64]:
    """For each ``i``, the ``j > i`` whose measure is nearest ``measure[i] + delta`` (first on ties), within ``tol``."""
    n = measure.shape[0]
    if n < 2:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    i = np.arange(n - 1)
    target = measure[:-1] + delta
    upper = np.searchsorted(measure, target, side="left")
    upper = np.clip(np.maximum(upper, i + 1), 0, n - 1)
    lower = np.maximum(upper - 1, i + 1)
    # the first index holding the lower candidate's value (argmin takes the first of equals)
    lower = np.maximum(np.searchsorted(measure, measure[lower], side="left"), i + 1)
    d_up = np.abs((measure[upper] - measure[:-1]) - delta)
    d_lo = np.abs((measure[lower] - measure[:-1]) - delta)
    j = np.where(d_lo <= d_up, lower, upper)
    d = np.minimum(d_lo, d_up)
    keep = d <= tol
    return i[keep].astype(np.intp), j[keep].astype(np.intp)


def _consecutive_angles(trajectory: Trajectory) -> F64:
    q = trajectory.quats_xyzw
    return quat_angle(_normalized(quat_multiply(quat_conjugate(q[:-1]), q[1:])))


def _all_pairs_by_angle(trajectory: Trajectory, lower: float, upper: float) -> tuple[I64, I64]:
    """Every pair ``i < j`` whose direct relative rotation angle is within ``[lower, upper]`` [rad]."""
    q = trajectory.quats_xyzw
    n = q.shape[0]
    block = max(1, 2_000_000 // max(n, 1))
    out_i: list[I64] = []
    out_j: list[I64] = []
    for start in range(0, n - 1, block):
        rows = np.arange(start, min(start + block, n - 1))
        rel = quat_multiply(quat_conjugate(q[rows])[:, None, :], q[None, :, :])
        angle = quat_angle(rel)
        mask = (angle >= lower) & (angle <= upper)
        mask &= np.arange(n)[None, :] > rows[:, None]
        ii, jj = np.nonzero(mask)
        out_i.append(rows[ii])
        out_j.append(jj.astype(np.intp))
    if not out_i:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    return np.concatenate(out_i), np.concatenate(out_j)


def delta_pairs(
    trajectory: Trajectory,
    delta: float,
    unit: DeltaUnit = DeltaUnit.FRAMES,
    *,
    all_pairs: bool = False,
    rel_delta_tol: float = 0.1,
) -> tuple[I64, I64]:
    """Index pairs ``(i, j)`` of poses ``delta`` apart (evo's ``id_pairs_from_delta``, plus seconds).

    Consecutive mode starts at pose 0 and ends each pair where the travelled measure (poses,
    path length [m], time [s], accumulated rotation angle) first reaches ``delta``; the next
    pair starts there. All-pairs mode takes, for every ``i``: ``j = i + delta`` (frames); the
    ``j`` whose measure is nearest ``delta`` within ``rel_delta_tol * delta`` (metres,
    seconds); every ``j`` whose direct rotation angle from ``i`` is within
    ``delta (1 +- rel_delta_tol)`` (degrees, radians).
    """
    unit = choice(DeltaUnit, unit, "delta unit")
    n = len(trajectory)
    if not (math.isfinite(delta) and delta > 0):
        msg = f"the RPE delta must be a positive number, got {delta}"
        raise EvaluationError(msg)
    if n < 2:
        msg = f"RPE needs at least 2 matched poses, got {n}"
        raise EvaluationError(msg)
    tol = delta * rel_delta_tol
    if unit is DeltaUnit.FRAMES:
        if not float(delta).is_integer():
            msg = f"the RPE delta must be a whole number of frames, got {delta}"
            raise EvaluationError(msg)
        d = int(delta)
        if all_pairs:
            i = np.arange(max(n - d, 0), dtype=np.intp)
            pairs = (i, i + d)
        else:
            ids = np.arange(0, n, d, dtype=np.intp)
            pairs = (ids[:-1], ids[1:])
    elif unit is DeltaUnit.METERS:
        steps = np.linalg.norm(np.diff(trajectory.positions, axis=0), axis=1)
        distances = np.concatenate([[0.0], np.cumsum(steps)])
        if all_pairs:
            pairs = _all_pairs_nearest(distances, delta, tol)
        else:
            pairs = _consecutive_by_measure(distances, delta)
    elif unit is DeltaUnit.SECONDS:
        stamps = trajectory.stamps_ns - trajectory.stamps_ns[0]
        delta_ns = seconds_to_ns(delta)
        if all_pairs:
            pairs = _all_pairs_nearest(stamps, delta_ns, seconds_to_ns(tol))
        else:
            pairs = _consecutive_by_measure(stamps, delta_ns)
    else:
        bound = 180.0 if unit is DeltaUnit.DEGREES else math.pi
        if delta > bound:
            msg = f"the RPE delta angle must be within [0, {bound:g}] {unit.value}, got {delta}"
            raise EvaluationError(msg)
        delta_rad = math.radians(delta) if unit is DeltaUnit.DEGREES else delta
        tol_rad = math.radians(tol) if unit is DeltaUnit.DEGREES else tol
        if all_pairs:
            pairs = _all_pairs_by_angle(trajectory, delta_rad - tol_rad, delta_rad + tol_rad)
        else:
            accumulated = np.concatenate([[0.0], np.cumsum(_consecutive_angles(trajectory))])
            pairs = _consecutive_by_measure(accumulated, delta_rad)
    i, j = pairs
    if i.size == 0:
        msg = f"RPE delta = {delta:g} ({unit.value}) gives no pose pairs among {n} matched poses; try a smaller delta"
        raise EvaluationError(msg)
    return i.astype(np.intp), j.astype(np.intp)


@dataclass(frozen=True, eq=False)
class RpeErrors:
    """Relative pose errors ``errors[k]`` of the pose pairs ``(i[k], j[k])``.

    ``kept`` marks which of the candidate pairs have an error (all but, for the error ratio,
    those without reference motion).
    """

    i: I64
    j: I64
    errors: F64
    relation: PoseRelation
    kept: NDArray[np.bool_]


def rpe_errors(
    reference: Trajectory,
    estimate: Trajectory,
    relations: Sequence[PoseRelation],
    pairs: tuple[I64, I64],
) -> dict[PoseRelation, RpeErrors]:
    """:func:`rpe` for several relations over the given pairs, sharing the error poses."""
    chosen = [choice(PoseRelation, r, "pose relation") for r in relations]
    _check_pair(reference, estimate)
    i, j = pairs
    out: dict[PoseRelation, RpeErrors] = {}
    distance_based = (PoseRelation.POINT_DISTANCE, PoseRelation.POINT_DISTANCE_ERROR_RATIO)
    if set(distance_based) & set(chosen):
        dq = reference.positions[j] - reference.positions[i]
        dp = estimate.positions[j] - estimate.positions[i]
        ref_d = np.sqrt(np.einsum("ij,ij->i", dq, dq))
        err = np.abs(ref_d - np.sqrt(np.einsum("ij,ij->i", dp, dp)))
        if PoseRelation.POINT_DISTANCE in chosen:
            out[PoseRelation.POINT_DISTANCE] = RpeErrors(
                i, j, err, PoseRelation.POINT_DISTANCE, np.ones(i.size, dtype=bool)
            )
        if PoseRelation.POINT_DISTANCE_ERROR_RATIO in chosen:
            kept = ref_d != 0
            ratio = err[kept] / ref_d[kept] * 100.0
            out[PoseRelation.POINT_DISTANCE_ERROR_RATIO] = RpeErrors(
                i[kept], j[kept], ratio, PoseRelation.POINT_DISTANCE_ERROR_RATIO, kept
            )
    pose_based = [r for r in chosen if r not in distance_based]
    if pose_based:
        qQi_inv = quat_conjugate(reference.quats_xyzw[i])
        qPi_inv = quat_conjugate(estimate.quats_xyzw[i])
        q_Qrel = quat_multiply(qQi_inv, reference.quats_xyzw[j])
        q_Prel = quat_multiply(qPi_inv, estimate.quats_xyzw[j])
        q_Qrel_inv = quat_conjugate(q_Qrel)
        q_E = _normalized(quat_multiply(q_Qrel_inv, q_Prel))
        t_E = None
        if {PoseRelation.TRANS_PART, PoseRelation.FULL} & set(pose_based):
            t_Qrel = quat_rotate(qQi_inv, reference.positions[j] - reference.positions[i])
            t_Prel = quat_rotate(qPi_inv, estimate.positions[j] - estimate.positions[i])
            t_E = quat_rotate(q_Qrel_inv, t_Prel - t_Qrel)
        everything = np.ones(i.size, dtype=bool)
        for r in pose_based:
            out[r] = RpeErrors(i, j, _relation_errors(q_E, t_E, r), r, everything)
    return {r: out[r] for r in chosen}


def rpe(
    reference: Trajectory,
    estimate: Trajectory,
    relation: PoseRelation = PoseRelation.TRANS_PART,
    *,
    delta: float = 1.0,
    delta_unit: DeltaUnit = DeltaUnit.FRAMES,
    all_pairs: bool = False,
    rel_delta_tol: float = 0.1,
    pairs_from_reference: bool = False,
    pairs: tuple[I64, I64] | None = None,
) -> RpeErrors:
    """Relative pose errors of matched poses: ``E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``.

    ``Q`` is the reference, ``P`` the estimate (``T_world_body``). Pairs come from
    :func:`delta_pairs` on the estimate (on the reference with ``pairs_from_reference``), as in
    evo, unless given. ``point_distance`` is ``| |q_j - q_i| - |p_j - p_i| |`` [m];
    ``point_distance_error_ratio`` divides it by ``|q_j - q_i|`` [%] and skips pairs where that
    is zero.
    """
    relation = choice(PoseRelation, relation, "pose relation")
    _check_pair(reference, estimate)
    if pairs is None:
        source = reference if pairs_from_reference else estimate
        pairs = delta_pairs(
            source, delta, delta_unit, all_pairs=all_pairs, rel_delta_tol=rel_delta_tol
        )
    return rpe_errors(reference, estimate, [relation], pairs)[relation]
