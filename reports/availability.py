"""Localizer-specific statistics: availability by status, gaps, jumps between consecutive estimates, outliers.

Availability and gaps need the status of every estimate, so they take the estimate stamps and
statuses (an :class:`~vico.reports.estimates.EstimateTable`); jumps and outliers take matched
trajectories and APE errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vico.datasets.errors import EvaluationError
from vico.datasets.geometry import quat_angle, quat_conjugate, quat_multiply
from vico.datasets.types import Status, Trajectory

from .association import seconds_to_ns

__all__ = ["Availability", "Jumps", "availability", "jumps", "outliers"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Availability:
    """Fractions of the reference time span covered by ``TRACKING``, ``PREDICTED`` and neither.

    ``lost`` counts ``LOST`` estimates and time no estimate covers; ``gaps`` are the maximal
    intervals ``(start_ns, end_ns)`` (reference clock) without a usable pose, i.e. ``LOST`` or
    uncovered. ``hold_ns`` is the longest time an estimate stands for after its stamp.
    """

    tracking: float
    predicted: float
    lost: float
    gaps: I64
    span_ns: tuple[int, int]
    hold_ns: int

    @property
    def n_gaps(self) -> int:
        return int(self.gaps.shape[0])

    @property
    def max_gap_s(self) -> float:
        if self.n_gaps == 0:
            return 0.0
        return float((self.gaps[:, 1] - self.gaps[:, 0]).max()) * 1e-9

    @property
    def gap_lengths_s(self) -> F64:
        return (self.gaps[:, 1] - self.gaps[:, 0]).astype(np.float64) * 1e-9


def availability(
    reference_span_ns: tuple[int, int],
    stamps_ns: I64,
    status: NDArray[np.str_],
    *,
    t_offset_s: float = 0.0,
    hold_s: float | None = None,
) -> Availability:
    """Availability of an estimate stream over the reference span ``[start_ns, end_ns]``.

    Estimate ``k`` (stamp ``t_k + t_offset`` in the reference clock) stands for
    ``[t_k, min(t_{k+1}, t_k + hold))`` with its status; ``hold_s`` [s] defaults to twice the
    median step between estimates, so that a stream that stops is not counted as still
    tracking. Time covered by no estimate counts as lost.
    """
    start, end = int(reference_span_ns[0]), int(reference_span_ns[1])
    if end <= start:
        msg = "availability needs a reference that spans some time (at least 2 poses with distinct stamps)"
        raise EvaluationError(msg)
    stamps = np.asarray(stamps_ns, dtype=np.int64) + seconds_to_ns(t_offset_s)
    status = np.asarray(status)
    n = stamps.shape[0]
    if hold_s is None:
        hold_ns = int(2 * np.median(np.diff(stamps))) if n > 1 else 0
    else:
        if not hold_s >= 0:
            msg = f"the availability hold must be a non-negative number of seconds, got {hold_s}"
            raise EvaluationError(msg)
        hold_ns = seconds_to_ns(hold_s)
    if n == 0:
        gaps = np.array([[start, end]], dtype=np.int64)
        return Availability(0.0, 0.0, 1.0, gaps, (start, end), hold_ns)
    nxt = np.concatenate([stamps[1:], [np.iinfo(np.int64).max]])
    seg_a = np.clip(stamps, start, end)
    seg_b = np.clip(np.minimum(nxt, stamps + hold_ns), start, end)
    length = (seg_b - seg_a).astype(np.float64)
    span = float(end - start)
    tracking = float(length[status == Status.TRACKING.value].sum()) / span
    predicted = float(length[status == Status.PREDICTED.value].sum()) / span
    lost = max(0.0, 1.0 - tracking - predicted)

    # Gaps: the span minus the union of the usable segments (TRACKING or PREDICTED).
    usable = (status != Status.LOST.value) & (seg_b > seg_a)
    ua, ub = seg_a[usable], seg_b[usable]
    if ua.size == 0:
        gaps = np.array([[start, end]], dtype=np.int64)
    else:
        # the segments are sorted and disjoint; merge those that touch
        breaks = np.flatnonzero(ua[1:] > ub[:-1])
        run_start = np.concatenate([[ua[0]], ua[breaks + 1]])
        run_end = np.concatenate([ub[breaks], [ub[-1]]])
        gap_start = np.concatenate([[start], run_end])
        gap_end = np.concatenate([run_start, [end]])
        keep = gap_end > gap_start
        gaps = np.stack([gap_start[keep], gap_end[keep]], axis=1).astype(np.int64)
    return Availability(tracking, predicted, lost, gaps.reshape(-1, 2), (start, end), hold_ns)


@dataclass(frozen=True, eq=False)
class Jumps:
    """Step errors between consecutive matched estimates ``k-1 -> k`` (``k = 1..N-1``).

    ``step_m[k-1] = |(p_k - p_{k-1}) - (q_k - q_{k-1})|`` [m] in the world frame and
    ``step_deg[k-1]`` the angle [deg] of ``(Q_{k-1}^-1 Q_k)^-1 (P_{k-1}^-1 P_k)``: how far the
    estimate's step differs from the true step.
    """

    step_m: F64
    step_deg: F64

    @property
    def max_m(self) -> float:
        return float(self.step_m.max()) if self.step_m.size else 0.0

    @property
    def max_deg(self) -> float:
        return float(self.step_deg.max()) if self.step_deg.size else 0.0


def jumps(reference: Trajectory, estimate: Trajectory) -> Jumps:
    """Differences between each estimated step and the true step over matched poses.

    Consecutive means consecutive in the matched sequence, so the step across a ``LOST``
    stretch (a re-localization) is included and compared with the true motion over it.
    """
    if len(reference) != len(estimate):
        msg = f"{len(reference)} reference poses but {len(estimate)} estimate poses (associate them first)"
        raise EvaluationError(msg)
    if len(estimate) < 2:
        return Jumps(np.zeros(0), np.zeros(0))
    dp = np.diff(estimate.positions, axis=0)
    dq = np.diff(reference.positions, axis=0)
    step_m = np.linalg.norm(dp - dq, axis=1)
    qe, qr = estimate.quats_xyzw, reference.quats_xyzw
    rel_e = quat_multiply(quat_conjugate(qe[:-1]), qe[1:])
    rel_r = quat_multiply(quat_conjugate(qr[:-1]), qr[1:])
    step_deg = np.rad2deg(quat_angle(quat_multiply(quat_conjugate(rel_r), rel_e)))
    return Jumps(step_m, step_deg)


def outliers(
    errors_m: F64,
    threshold_m: float,
    angles_deg: F64 | None = None,
    threshold_deg: float | None = None,
) -> NDArray[np.bool_]:
    """Epochs whose position error exceeds ``threshold_m`` [m] (or angle error ``threshold_deg`` [deg])."""
    mask = np.asarray(errors_m) > threshold_m
    if threshold_deg is not None:
        if angles_deg is None:
            msg = "an angle outlier threshold needs the angle errors"
            raise EvaluationError(msg)
        mask |= np.asarray(angles_deg) > threshold_deg
    return np.asarray(mask)
