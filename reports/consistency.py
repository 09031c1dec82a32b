"""Filter consistency: NEES of position, orientation and full pose, ANEES with two-sided chi-square bounds.

The error of an estimate is ``e = [p_true - p_est, log(R_est^T R_true)]`` (position [m] in the
world frame, then the right (body) rotation perturbation [rad], ``R_true = R_est exp(delta)``),
matching the covariance convention of :class:`vico.datasets.types.PoseEstimate`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vico.datasets.chi2 import chi2_ppf
from vico.datasets.errors import EvaluationError
from vico.datasets.geometry import quat_conjugate, quat_multiply, quat_to_rotvec
from vico.datasets.types import Trajectory

__all__ = ["NeesBlock", "NeesResult", "NeesStats", "anees_bounds", "nees", "nees_errors"]

F64 = NDArray[np.float64]


class NeesBlock(enum.StrEnum):
    """Which part of the state the NEES covers."""

    POSITION = "position"  # 3 dof
    ORIENTATION = "orientation"  # 3 dof
    POSE = "pose"  # 6 dof

    @property
    def indices(self) -> slice:
        return {"position": slice(0, 3), "orientation": slice(3, 6), "pose": slice(0, 6)}[
            self.value
        ]

    @property
    def dof(self) -> int:
        return 6 if self is NeesBlock.POSE else 3


def nees_errors(reference: Trajectory, estimate: Trajectory) -> F64:
    """Errors ``(N, 6)``: ``[p_true - p_est, log(R_est^T R_true)]`` of matched poses."""
    if len(reference) != len(estimate):
        msg = f"{len(reference)} reference poses but {len(estimate)} estimate poses (associate them first)"
        raise EvaluationError(msg)
    q = quat_multiply(quat_conjugate(estimate.quats_xyzw), reference.quats_xyzw)
    e = np.empty((len(estimate), 6))
    e[:, :3] = reference.positions - estimate.positions
    e[:, 3:] = quat_to_rotvec(q) if len(estimate) else np.zeros((0, 3))
    return e


def anees_bounds(dof: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided ``confidence`` bounds of ANEES ``= mean of n NEES`` of ``dof`` each: ``chi2(n dof) / n``."""
    alpha = 1.0 - confidence
    k = n * dof
    return chi2_ppf(alpha / 2, k) / n, chi2_ppf(1 - alpha / 2, k) / n


@dataclass(frozen=True, eq=False)
class NeesStats:
    """NEES of one block: ``values`` per epoch (NaN without covariance), their mean ``anees``,
    its two-sided chi-square bounds ``lower``/``upper``, and ``inside``, the fraction of
    epochs whose NEES lies within the per-epoch bounds ``chi2(dof)`` at the same confidence."""

    block: NeesBlock
    values: F64
    anees: float
    lower: float
    upper: float
    inside: float
    n: int

    @property
    def consistent(self) -> bool:
        return self.lower <= self.anees <= self.upper


@dataclass(frozen=True, eq=False)
class NeesResult:
    position: NeesStats
    orientation: NeesStats
    pose: NeesStats
    confidence: float

    def blocks(self) -> tuple[NeesStats, ...]:
        return (self.position, self.orientation, self.pose)


def nees(
    reference: Trajectory,
    estimate: Trajectory,
    covariance: F64,
    confidence: float = 0.95,
) -> NeesResult | None:
    """NEES ``e^T Sigma^-1 e`` per epoch for the position, orientation and pose blocks.

    ``covariance`` is ``(N, 6, 6)`` over ``[position xyz, rotation xyz]`` (rotation as a right
    perturbation), NaN for epochs without one; those epochs are skipped. Marginal blocks of
    ``Sigma`` are used for position and orientation. ANEES is the mean NEES (ideal value: the
    block's dof); ``N`` times it is chi-square with ``N dof`` degrees of freedom for a
    consistent estimator. Returns ``None`` when no epoch has a covariance. Raises
    :class:`EvaluationError` for a covariance that is not positive definite.
    """
    if not 0.0 < confidence < 1.0:
        msg = f"the NEES confidence must be in (0, 1), got {confidence}"
        raise EvaluationError(msg)
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (len(estimate), 6, 6):
        msg = f"covariances have shape {cov.shape}, expected ({len(estimate)}, 6, 6)"
        raise EvaluationError(msg)
    have = np.isfinite(cov).all(axis=(1, 2))
    rows = np.flatnonzero(have)
    if rows.size == 0:
        return None
    e = nees_errors(reference[rows], estimate[rows])
    stats = []
    for block in NeesBlock:
        s = block.indices
        C = cov[rows][:, s, s]
        try:
            L = np.linalg.cholesky(C)
        except np.linalg.LinAlgError:
            eig = np.linalg.eigvalsh(C).min(axis=1)
            k = int(np.argmin(eig))
            msg = (
                f"the {block.value} covariance of the estimate at {estimate.stamps_ns[rows[k]] * 1e-9:.9f} s "
                f"is not positive definite (smallest eigenvalue {eig[k]:.3g})"
            )
            raise EvaluationError(msg) from None
        z = np.linalg.solve(L, e[:, s][..., None])[..., 0]
        values = np.full(len(estimate), np.nan)
        values[rows] = np.einsum("ij,ij->i", z, z)
        v = values[rows]
        lower, upper = anees_bounds(block.dof, rows.size, confidence)
        alpha = 1.0 - confidence
        lo1 = chi2_ppf(alpha / 2, block.dof)
        hi1 = chi2_ppf(1 - alpha / 2, block.dof)
        inside = float(np.mean((v >= lo1) & (v <= hi1)))
        anees = float(np.mean(v))
        if not math.isfinite(anees):
            msg = f"the {block.value} NEES is not finite"
            raise EvaluationError(msg)
        stats.append(NeesStats(block, values, anees, lower, upper, inside, int(rows.size)))
    return NeesResult(stats[0], stats[1], stats[2], confidence)
