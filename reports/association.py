"""Association of estimate and reference stamps: evo's nearest rule, the TUM tools' greedy rule, interpolation.

All rules work on integer nanoseconds with ``searchsorted`` over whole trajectories; the
estimate's clock is shifted by ``t_offset`` (``t_ref = t_est + t_offset``) for matching only.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vico.datasets.errors import EvaluationError
from vico.datasets.geometry import quat_slerp
from vico.datasets.types import Trajectory

from .choices import choice

__all__ = [
    "Association",
    "AssociationRule",
    "associate",
    "interpolate_trajectory",
    "seconds_to_ns",
]

_NS = 1_000_000_000
_BIG = np.iinfo(np.int64).max


class AssociationRule(enum.StrEnum):
    """How estimate stamps are paired with reference stamps."""

    #: evo's ``sync.associate_trajectories``: each stamp of the shorter trajectory takes the
    #: nearest stamp of the longer one within ``t_max_diff`` (ties to the earlier stamp).
    NEAREST = "nearest"
    #: The TUM RGB-D tools' ``associate.py``: one-to-one, pairs with the smallest time
    #: difference first, differences strictly below ``t_max_diff``.
    GREEDY = "greedy"
    #: The reference interpolated at each estimate stamp (linear position, slerp rotation),
    #: only between reference poses at most ``max_gap`` apart.
    INTERPOLATE = "interpolate"


def seconds_to_ns(seconds: float) -> int:
    """Integer nanoseconds nearest to ``seconds``."""
    return round(float(seconds) * _NS)


@dataclass(frozen=True, eq=False)
class Association:
    """Matched poses: ``reference[k]`` is the truth for ``estimate[k]``.

    ``est_index`` indexes the estimate trajectory that was associated; ``ref_index`` the
    reference (for :attr:`AssociationRule.INTERPOLATE`, the reference pose at or just before
    the estimate stamp). Both index arrays are strictly increasing.
    """

    reference: Trajectory
    estimate: Trajectory
    ref_index: NDArray[np.intp]
    est_index: NDArray[np.intp]
    rule: AssociationRule
    t_max_diff_s: float
    t_offset_s: float

    def __len__(self) -> int:
        return len(self.estimate)


def _no_match(reference: Trajectory, estimate: Trajectory, what: str) -> EvaluationError:
    def span(t: Trajectory) -> str:
        if len(t) == 0:
            return "no poses"
        return f"{t.timestamps_s[0]:.9g}..{t.timestamps_s[-1]:.9g} s"

    msg = f"found no matching stamps between the reference ({span(reference)}) and the estimate ({span(estimate)}) {what}"
    return EvaluationError(msg)


def _nearest_indices(
    stamps_1: NDArray[np.int64], stamps_2: NDArray[np.int64], tol_ns: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """evo's ``matching_time_indices`` on sorted integer stamps: for each stamp of 1, the nearest of 2."""
    n2 = stamps_2.shape[0]
    pos = np.searchsorted(stamps_2, stamps_1, side="right")
    upper = np.minimum(pos, n2 - 1)
    lower = pos - 1
    diff_ub = stamps_2[upper] - stamps_1
    diff_lb = np.where(lower >= 0, stamps_1 - stamps_2[np.maximum(lower, 0)], _BIG)
    inside = (stamps_1 >= stamps_2[0] - tol_ns) & (stamps_1 <= stamps_2[-1] + tol_ns)
    take_upper = inside & (diff_ub <= tol_ns) & (diff_ub < diff_lb)
    take_lower = inside & ~take_upper & (diff_lb <= tol_ns) & (diff_lb <= diff_ub)
    idx_1 = np.flatnonzero(take_upper | take_lower)
    idx_2 = np.where(take_upper, upper, lower)[idx_1]
    return idx_1, idx_2.astype(np.intp)


def _keep_closest_per_target(
    idx_1: NDArray[np.intp], idx_2: NDArray[np.intp], diff: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """Among pairs sharing a target ``idx_2`` (non-decreasing), keep the one with the smallest |diff| (earliest on ties)."""
    if idx_2.size < 2:
        return np.ones(idx_2.size, dtype=bool)
    order = np.lexsort((idx_1, np.abs(diff), idx_2))
    first = np.ones(order.size, dtype=bool)
    first[1:] = idx_2[order][1:] != idx_2[order][:-1]
    keep = np.zeros(idx_2.size, dtype=bool)
    keep[order[first]] = True
    return keep


def _associate_nearest(
    reference: Trajectory, estimate: Trajectory, tol_ns: int, offset_ns: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    ref = reference.stamps_ns
    est = estimate.stamps_ns
    # evo starts from the trajectory with fewer poses so that none of its poses are lost
    # (the estimate is the shorter one when both have the same length).
    if len(estimate) > len(reference):
        i_ref, i_est = _nearest_indices(ref, est + offset_ns, tol_ns)
        diff = est[i_est] + offset_ns - ref[i_ref]
        keep = _keep_closest_per_target(i_ref, i_est, diff)
    else:
        i_est, i_ref = _nearest_indices(est + offset_ns, ref, tol_ns)
        diff = est[i_est] + offset_ns - ref[i_ref]
        keep = _keep_closest_per_target(i_est, i_ref, diff)
    return i_ref[keep], i_est[keep]


def _associate_greedy(
    reference: Trajectory, estimate: Trajectory, tol_ns: int, offset_ns: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """TUM ``associate.py``: candidates with ``|t_ref - (t_est + offset)| < tol``, smallest first."""
    a = reference.stamps_ns
    b = estimate.stamps_ns + offset_ns
    lo = np.searchsorted(b, a - tol_ns, side="right")
    hi = np.searchsorted(b, a + tol_ns, side="left")
    counts = hi - lo
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    cand_a = np.repeat(np.arange(a.size), counts)
    starts = np.repeat(lo - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    cand_b = starts + np.arange(total)
    diff = np.abs(a[cand_a] - b[cand_b])
    # TUM sorts (difference, t_ref, t_est); the stamps are sorted, so indices order the same.
    order = np.lexsort((cand_b, cand_a, diff))
    cand_a = cand_a[order]
    cand_b = cand_b[order]
    # Greedy matching in this strict order equals repeatedly accepting the pairs that come
    # first for both their reference and their estimate stamp among those still open.
    used_a = np.zeros(a.size, dtype=bool)
    used_b = np.zeros(b.size, dtype=bool)
    alive = np.ones(total, dtype=bool)
    accepted: list[NDArray[np.intp]] = []
    while alive.any():
        idx = np.flatnonzero(alive)
        ca, cb = cand_a[idx], cand_b[idx]
        _, first_a = np.unique(ca, return_index=True)
        _, first_b = np.unique(cb, return_index=True)
        best_a = np.zeros(idx.size, dtype=bool)
        best_a[first_a] = True
        best_b = np.zeros(idx.size, dtype=bool)
        best_b[first_b] = True
        win = idx[best_a & best_b]
        accepted.append(win)
        used_a[cand_a[win]] = True
        used_b[cand_b[win]] = True
        alive &= ~(used_a[cand_a] | used_b[cand_b])
    won = np.concatenate(accepted)
    i_ref = cand_a[won]
    i_est = cand_b[won]
    order = np.argsort(i_ref, kind="stable")
    i_ref, i_est = i_ref[order], i_est[order]
    if i_est.size > 1 and (np.diff(i_est) <= 0).any():
        k = int(np.flatnonzero(np.diff(i_est) <= 0)[0])
        msg = (
            f"the greedy association crosses: reference {reference.timestamps_s[i_ref[k]]:.9g} s takes estimate "
            f"{estimate.timestamps_s[i_est[k]]:.9g} s but reference {reference.timestamps_s[i_ref[k + 1]]:.9g} s takes the earlier "
            f"estimate {estimate.timestamps_s[i_est[k + 1]]:.9g} s; t_max_diff {tol_ns * 1e-9:g} s is too large for these stamps"
        )
        raise EvaluationError(msg)
    return i_ref.astype(np.intp), i_est.astype(np.intp)


def interpolate_trajectory(
    trajectory: Trajectory, stamps_ns: NDArray[np.int64], max_gap_ns: int | None = None
) -> tuple[Trajectory, NDArray[np.intp], NDArray[np.intp]]:
    """``trajectory`` at the sorted ``stamps_ns``: linear positions, slerp rotations.

    A stamp equal to a pose stamp takes that pose; otherwise it must lie strictly between two
    poses at most ``max_gap_ns`` apart (no bound when ``None``) and is dropped if not.
    Returns the interpolated trajectory, the indices of the kept stamps and, for each, the
    index of the pose at or just before it.
    """
    s = np.asarray(stamps_ns, dtype=np.int64)
    t = trajectory.stamps_ns
    n = t.shape[0]
    if n == 0 or s.size == 0:
        return Trajectory.empty(), np.zeros(0, np.intp), np.zeros(0, np.intp)
    left = np.searchsorted(t, s, side="right") - 1
    right = left + 1
    valid_left = left >= 0
    exact = valid_left & (t[np.maximum(left, 0)] == s)
    inside = valid_left & (right < n)
    gap = np.where(inside, t[np.minimum(right, n - 1)] - t[np.maximum(left, 0)], _BIG)
    between = inside & ~exact
    if max_gap_ns is not None:
        between &= gap <= max_gap_ns
    keep = np.flatnonzero(exact | between)
    l_idx = left[keep]
    r_idx = np.minimum(right[keep], n - 1)
    span = (t[r_idx] - t[l_idx]).astype(np.float64)
    frac = np.where(exact[keep], 0.0, (s[keep] - t[l_idx]) / np.where(span > 0, span, 1.0))
    p0 = trajectory.positions[l_idx]
    p1 = trajectory.positions[r_idx]
    positions = p0 + frac[:, None] * (p1 - p0)
    quats = quat_slerp(trajectory.quats_xyzw[l_idx], trajectory.quats_xyzw[r_idx], frac)
    exact_rows = exact[keep]
    quats[exact_rows] = trajectory.quats_xyzw[l_idx[exact_rows]]
    positions[exact_rows] = trajectory.positions[l_idx[exact_rows]]
    return Trajectory(s[keep], positions, quats), keep.astype(np.intp), l_idx.astype(np.intp)


def associate(
    reference: Trajectory,
    estimate: Trajectory,
    *,
    rule: AssociationRule = AssociationRule.NEAREST,
    t_max_diff_s: float = 0.01,
    t_offset_s: float = 0.0,
    max_gap_s: float | None = 0.1,
) -> Association:
    """Pair the poses of ``estimate`` with those of ``reference``.

    ``t_max_diff_s`` [s] bounds the stamp difference (nearest, greedy); ``t_offset_s`` [s] is
    added to the estimate stamps for matching (``t_ref = t_est + t_offset``); ``max_gap_s``
    [s] is the longest reference gap that is interpolated across (interpolate; ``None``: any).

    The nearest rule is evo's, with one difference: where evo would pair two poses of the
    shorter trajectory with the same pose of the longer one (possible only where the shorter is
    locally denser than twice ``t_max_diff``), only the closer pair is kept, so that every pose
    is used once. Raises :class:`EvaluationError` when nothing matches.
    """
    rule = choice(AssociationRule, rule, "association rule")
    if not (math.isfinite(t_max_diff_s) and t_max_diff_s >= 0):
        msg = f"t_max_diff must be a non-negative number of seconds, got {t_max_diff_s}"
        raise EvaluationError(msg)
    if not math.isfinite(t_offset_s):
        msg = f"t_offset must be a finite number of seconds, got {t_offset_s}"
        raise EvaluationError(msg)
    if max_gap_s is not None and not (math.isfinite(max_gap_s) and max_gap_s >= 0):
        msg = f"max_gap must be a non-negative number of seconds, got {max_gap_s}"
        raise EvaluationError(msg)
    tol_ns = seconds_to_ns(t_max_diff_s)
    offset_ns = seconds_to_ns(t_offset_s)
    empty = np.zeros(0, np.intp)
    if len(reference) == 0 or len(estimate) == 0:
        i_ref, i_est = empty, empty
        matched_ref = Trajectory.empty()
    elif rule is AssociationRule.INTERPOLATE:
        max_gap_ns = None if max_gap_s is None else seconds_to_ns(max_gap_s)
        matched_ref, i_est, i_ref = interpolate_trajectory(
            reference, estimate.stamps_ns + offset_ns, max_gap_ns
        )
    else:
        if rule is AssociationRule.NEAREST:
            i_ref, i_est = _associate_nearest(reference, estimate, tol_ns, offset_ns)
        else:
            i_ref, i_est = _associate_greedy(reference, estimate, tol_ns, offset_ns)
        matched_ref = reference[i_ref]
    if i_est.size == 0:
        if rule is AssociationRule.INTERPOLATE:
            what = f"with the estimate stamps inside reference gaps of at most {max_gap_s} s and t_offset {t_offset_s:g} s"
        else:
            what = f"with t_max_diff {t_max_diff_s:g} s and t_offset {t_offset_s:g} s"
        raise _no_match(reference, estimate, what)
    return Association(
        reference=matched_ref,
        estimate=estimate[i_est],
        ref_index=i_ref,
        est_index=i_est,
        rule=rule,
        t_max_diff_s=float(t_max_diff_s),
        t_offset_s=float(t_offset_s),
    )
