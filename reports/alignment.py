"""Alignment of an estimated trajectory to the reference: Umeyama SE(3)/Sim(3), origin, 4-DoF position+yaw, none.

An :class:`Alignment` is the similarity ``x -> s R x + t`` that maps the estimate's world frame
into the reference's; it applies to the estimate before APE and RPE (as in evo).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vico.datasets.errors import EvaluationError
from vico.datasets.geometry import quat_multiply, quat_to_rotmat, rotmat_to_quat
from vico.datasets.types import Trajectory

from .choices import choice

__all__ = ["AlignMethod", "Alignment", "align", "umeyama"]

F64 = NDArray[np.float64]


class AlignMethod(enum.StrEnum):
    """Which transformation of the estimate is fitted to the reference."""

    SE3 = "se3"  # rotation + translation, Umeyama on positions (evo --align)
    SIM3 = "sim3"  # rotation + translation + scale, Umeyama (evo --align --correct_scale)
    ORIGIN = "origin"  # first estimate pose onto the first reference pose (evo --align_origin)
    POSYAW = "posyaw"  # translation + yaw about the reference z axis (gravity), 4-DoF
    NONE = "none"


#: The fewest poses each method needs.
MIN_POSES: dict[AlignMethod, int] = {
    AlignMethod.SE3: 3,
    AlignMethod.SIM3: 3,
    AlignMethod.ORIGIN: 1,
    AlignMethod.POSYAW: 1,
    AlignMethod.NONE: 0,
}


@dataclass(frozen=True, eq=False)
class Alignment:
    """The similarity ``p -> scale * rotation @ p + translation`` applied to the estimate.

    ``rotation`` is 3x3, ``translation`` [m] is in the reference world frame, ``n_poses`` is how
    many matched poses were used to fit it.
    """

    method: AlignMethod
    rotation: F64
    translation: F64
    scale: float
    n_poses: int

    @classmethod
    def identity(cls, n_poses: int = 0) -> Alignment:
        return cls(AlignMethod.NONE, np.eye(3), np.zeros(3), 1.0, n_poses)

    def matrix(self) -> F64:
        """The 4x4 Sim(3) matrix ``[[s R, t], [0, 1]]``."""
        S = np.eye(4)
        S[:3, :3] = self.scale * self.rotation
        S[:3, 3] = self.translation
        return S

    def apply(self, trajectory: Trajectory) -> Trajectory:
        """``T -> (s R p + t, R R_T)`` for every pose (positions scaled, as evo does for Sim(3))."""
        if self.method is AlignMethod.NONE:
            return trajectory
        positions = self.scale * trajectory.positions @ self.rotation.T + self.translation
        q = rotmat_to_quat(self.rotation)
        quats = quat_multiply(q, trajectory.quats_xyzw)
        return Trajectory(trajectory.stamps_ns, positions, quats)

    def apply_covariance(self, covariance: F64) -> F64:
        """Covariances ``(N, 6, 6)`` over ``[position, right rotation perturbation]`` after :meth:`apply`.

        The position block turns with ``s R``; the body rotation perturbation
        ``R_true = R_est exp(delta)`` is unchanged by a left rotation of both, so
        ``Sigma' = J Sigma J^T`` with ``J = diag(s R, I)``.
        """
        J = np.eye(6)
        J[:3, :3] = self.scale * self.rotation
        return np.einsum("ij,njk,lk->nil", J, covariance, J)

    def to_dict(self) -> dict[str, object]:
        return {
            "method": self.method.value,
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
            "scale": float(self.scale),
            "n_poses": int(self.n_poses),
        }


def umeyama(x: F64, y: F64, with_scale: bool = False) -> tuple[F64, F64, float]:
    """Least-squares ``(R, t, c)`` minimizing ``sum |y_i - (c R x_i + t)|^2`` for points ``(N, 3)``.

    Umeyama (IEEE PAMI 1991), exactly as evo's ``geometry.umeyama_alignment``; ``c = 1``
    without scale. Raises :class:`EvaluationError` when the covariance has rank below 2
    (collinear or coincident points).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n, m = x.shape
    mean_x = x.mean(axis=0)
    mean_y = y.mean(axis=0)
    xc = x - mean_x
    yc = y - mean_y
    sigma_x = float(np.einsum("ij,ij->", xc, xc)) / n
    cov_xy = (yc.T @ xc) / n
    u, d, vh = np.linalg.svd(cov_xy)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        msg = f"cannot align: the {n} matched positions are collinear or coincide (degenerate covariance)"
        raise EvaluationError(msg)
    S = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(vh) < 0.0:
        S[m - 1, m - 1] = -1.0
    R = u @ S @ vh
    c = float(np.trace(np.diag(d) @ S) / sigma_x) if with_scale else 1.0
    t = mean_y - c * (R @ mean_x)
    return R, t, c


def _yaw_matrix(theta: float) -> F64:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _posyaw(reference: Trajectory, estimate: Trajectory) -> tuple[F64, F64]:
    n = len(estimate)
    if n == 1:
        # One pose: the yaw of R_ref R_est^T and the position of that pose.
        M = quat_to_rotmat(reference.quats_xyzw[0]) @ quat_to_rotmat(estimate.quats_xyzw[0]).T
        theta = float(np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1]))
    else:
        x = estimate.positions - estimate.positions.mean(axis=0)
        y = reference.positions - reference.positions.mean(axis=0)
        sin_part = float(np.sum(x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0]))
        cos_part = float(np.sum(x[:, 0] * y[:, 0] + x[:, 1] * y[:, 1]))
        spread = float(np.sqrt(np.sum(x[:, :2] ** 2) * np.sum(y[:, :2] ** 2)))
        if spread == 0.0 or np.hypot(sin_part, cos_part) <= 1e-12 * spread:
            msg = f"cannot align posyaw: the {n} matched positions have no horizontal extent (yaw is undetermined)"
            raise EvaluationError(msg)
        theta = float(np.arctan2(sin_part, cos_part))
    R = _yaw_matrix(theta)
    mean_x = estimate.positions.mean(axis=0) if n > 1 else estimate.positions[0]
    mean_y = reference.positions.mean(axis=0) if n > 1 else reference.positions[0]
    return R, mean_y - R @ mean_x


def align(
    reference: Trajectory,
    estimate: Trajectory,
    method: AlignMethod = AlignMethod.SE3,
    n: int | None = None,
) -> Alignment:
    """Fit the alignment of the matched ``estimate`` to the matched ``reference``.

    ``reference[k]`` and ``estimate[k]`` are the same instant (see :func:`associate`); ``n``
    uses only the first ``n`` pairs (all when ``None`` or larger than the count). ``posyaw``
    rotates about the reference z axis, taken as the gravity direction; with one pose it
    aligns that pose's position and yaw. Raises :class:`EvaluationError` for too few or
    degenerate poses.
    """
    method = choice(AlignMethod, method, "alignment method")
    if len(reference) != len(estimate):
        msg = f"cannot align: {len(reference)} reference poses but {len(estimate)} estimate poses (associate them first)"
        raise EvaluationError(msg)
    if n is not None and n < 1:
        msg = f"the number of poses to align must be at least 1, got {n}"
        raise EvaluationError(msg)
    count = len(estimate) if n is None else min(n, len(estimate))
    need = MIN_POSES[method]
    if count < need:
        msg = f"too few poses to align with {method.value}: it needs at least {need}, got {count} matched"
        raise EvaluationError(msg)
    if method is AlignMethod.NONE:
        return Alignment.identity(0)
    ref = reference[:count]
    est = estimate[:count]
    scale = 1.0
    if method in (AlignMethod.SE3, AlignMethod.SIM3):
        R, t, scale = umeyama(est.positions, ref.positions, method is AlignMethod.SIM3)
    elif method is AlignMethod.ORIGIN:
        R = quat_to_rotmat(ref.quats_xyzw[0]) @ quat_to_rotmat(est.quats_xyzw[0]).T
        t = ref.positions[0] - R @ est.positions[0]
        count = 1
    else:
        R, t = _posyaw(ref, est)
    return Alignment(method, R, t, float(scale), count)
