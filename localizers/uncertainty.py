"""Pose uncertainty along an odometry chain: vico's pose error and its first-order composition.

vico's pose error (see :mod:`vico.reports.consistency`) is the mixed parametrization
``e = [dp, dtheta]`` of an estimate ``T_est`` of a true pose ``T_true``:

- ``dp = p_true - p_est`` [m], a position difference in the frame the pose is expressed in
  (the world, or the odometry frame);
- ``dtheta = log(R_est^T R_true)`` [rad], the right (body-frame) rotation perturbation,
  ``R_true = R_est exp(dtheta)``.

It is not the right perturbation of SE(3) (``T_true = T_est Exp(xi)``, whose translation part is
in the body frame and mixed with the rotation), so the textbook adjoint does not apply to it.
For ``T_world_cam = T_world_ref T_ref_cam``, with independent errors ``e_ref`` of
``T_world_ref`` and ``e_rel`` of ``T_ref_cam`` (the same parametrization, its position part in
the reference frame ``ref``), to first order

- ``R_true = R_wr exp(th_r) R_rc exp(th_rel) = R_wc exp(R_rc^T th_r + th_rel)``,
- ``p_true = p_wr + dp_r + R_wr exp(th_r) (t_rc + dp_rel)
  = p_wc + dp_r - R_wr [t_rc]x th_r + R_wr dp_rel``,

so ``e_cam = J_ref e_ref + J_rel e_rel`` with

``J_ref = [[I, -R_wr [t_rc]x], [0, R_rc^T]]`` (:func:`carry_jacobian`) and
``J_rel = [[R_wr, 0], [0, I]]`` (:func:`relative_jacobian`), and the covariance composes as
``Sigma_cam = J_ref Sigma_ref J_ref^T + J_rel Sigma_rel J_rel^T`` (:func:`compose_covariance`).

A registration against a reference (keyframe, map) held fixed in the world gives
``J_rel Sigma_rel J_rel^T`` directly: its covariance over ``[position in the world, body
rotation]`` of ``T_world_cam`` with the reference exact.

A registration's own covariance (:func:`cluster_robust_covariance`) is the cluster-robust
sandwich of its least-squares problem over tiles of the image (with the jackknife correction of
each tile's score for the leverage it has over the fit), never below the white-noise
``sigma^2 (J^T J)^-1`` in any direction: the residuals of neighbouring pixels are not
independent (a depth camera's block matching, its quantization steps along a slanted plane,
normals estimated from shared neighbours, a surface slid along itself), so the white-noise
covariance of thousands of points is much too small (on vico's synthetic logs the registration
errors of ``p2plane`` against its keyframe were 2.7 times its white-noise standard deviation).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vico.datasets.geometry import skew, so3_exp, so3_log

from .clouds import covariance_from_information

__all__ = [
    "CLUSTER_TILES",
    "MAX_LEVERAGE",
    "at_least",
    "carry_jacobian",
    "cluster_robust_covariance",
    "compose_covariance",
    "image_tiles",
    "perturb_pose",
    "pose_error",
    "registration_covariances",
    "relative_jacobian",
]

F64 = NDArray[np.float64]


def pose_error(T_est: F64, T_true: F64) -> F64:
    """vico's error ``[p_true - p_est, log(R_est^T R_true)]`` (6,) of ``T_est`` [m, rad]."""
    e = np.empty(6)
    e[:3] = T_true[:3, 3] - T_est[:3, 3]
    e[3:] = so3_log(T_est[:3, :3].T @ T_true[:3, :3])
    return e


def perturb_pose(T_est: F64, error: F64) -> F64:
    """The pose whose :func:`pose_error` from ``T_est`` is ``error`` ``[dp, dtheta]`` (exactly)."""
    e = np.asarray(error, dtype=np.float64)
    out = np.array(T_est, dtype=np.float64)
    out[:3, 3] = T_est[:3, 3] + e[:3]
    out[:3, :3] = T_est[:3, :3] @ so3_exp(e[3:])
    return out


def carry_jacobian(T_world_ref: F64, T_world_cam: F64) -> F64:
    """``d e_cam / d e_ref`` (6x6) with the relative pose ``T_ref_cam`` held fixed.

    ``e_ref`` and ``e_cam`` are vico's errors (position in the world, body rotation) of
    ``T_world_ref`` and ``T_world_cam``: ``[[I, -R_wr [t_rc]x], [0, R_rc^T]]``, where
    ``R_wr [t_rc]x = [p_cam - p_ref]x R_wr``.
    """
    R_wr = T_world_ref[:3, :3]
    R_rc = R_wr.T @ T_world_cam[:3, :3]
    J = np.eye(6)
    J[:3, 3:] = -skew(T_world_cam[:3, 3] - T_world_ref[:3, 3]) @ R_wr
    J[3:, 3:] = R_rc.T
    return J


def relative_jacobian(T_world_ref: F64) -> F64:
    """``d e_cam / d e_rel`` (6x6): the error of ``T_ref_cam`` (position in the reference frame,
    body rotation) as the error of ``T_world_cam = T_world_ref T_ref_cam``: ``diag(R_wr, I)``."""
    J = np.eye(6)
    J[:3, :3] = T_world_ref[:3, :3]
    return J


def compose_covariance(
    T_world_ref: F64, covariance_ref: F64, T_world_cam: F64, covariance_registration: F64
) -> F64:
    """The covariance (6x6, ``[position in the world, body rotation]``, m^2 and rad^2) of
    ``T_world_cam`` registered against a reference at ``T_world_ref``.

    ``covariance_ref`` is the reference's own (accumulated) covariance and
    ``covariance_registration`` the registration's with the reference exact (both in vico's
    parametrization, world-frame position); they are taken as independent:
    ``J Sigma_ref J^T + Sigma_registration`` with ``J`` = :func:`carry_jacobian`. Symmetrized.
    """
    J = carry_jacobian(T_world_ref, T_world_cam)
    out = J @ covariance_ref @ J.T + covariance_registration
    return 0.5 * (out + out.T)


#: Clusters per image side of :func:`image_tiles`: 8 x 8 = 64 clusters, enough for a stable
#: 6 x 6 cluster-robust estimate (it needs some tens of clusters) and coarse enough that a
#: tile holds the spatially correlated part of a depth or feature error.
CLUSTER_TILES = 8

#: The largest leverage a cluster may have over a direction of the pose in the jackknife
#: correction of :func:`registration_covariances` (its score is scaled by at most 1 / (1 - it)).
MAX_LEVERAGE = 0.9


def image_tiles(x: F64, y: F64, tiles: int = CLUSTER_TILES) -> NDArray[np.int64]:
    """Cluster ids of points at image coordinates ``(x, y)`` (pixels or normalized), on a
    ``tiles x tiles`` grid over their extent."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if x.size == 0:
        return np.zeros(0, np.int64)

    def bins(v: F64) -> NDArray[np.int64]:
        span = float(v.max() - v.min())
        if span <= 0.0:
            return np.zeros(v.shape, np.int64)
        return np.minimum(((v - v.min()) / span * tiles).astype(np.int64), tiles - 1)

    return bins(x) * tiles + bins(y)


def at_least(floor: F64, covariance: F64) -> F64:
    """The smallest covariance at least ``floor`` and at least ``covariance`` along the
    generalized eigenvectors of the pair: ``L V max(Lambda, 1) V^T L^T`` with ``floor = L L^T``
    and ``L^-1 covariance L^-T = V Lambda V^T``."""
    L = np.linalg.cholesky(floor)
    Li = np.linalg.inv(L)
    lam, V = np.linalg.eigh(Li @ covariance @ Li.T)
    A = L @ V
    out = (A * np.maximum(lam, 1.0)) @ A.T
    return 0.5 * (out + out.T)


def registration_covariances(
    J: F64, r: F64, clusters: NDArray[np.int64], min_variance: float = 1e-24
) -> tuple[F64, F64] | None:
    """The white-noise and the cluster-robust covariance of a least-squares estimate from its
    residuals ``r`` (m,), their Jacobian ``J`` (m, 6) and a cluster id per residual; ``None``
    when ``J^T J`` is singular (:func:`~vico.localizers.clouds.covariance_from_information`).

    White noise: ``sigma^2 H^-1`` with ``H = J^T J`` and ``sigma^2 = r^T r / (m - 6)`` (at
    least ``min_variance``). Cluster-robust: the sandwich ``H^-1 (sum_c u_c u_c^T) H^-1`` over
    the ``C`` clusters, with each cluster's score ``u_c = J_c^T (I - J_c H^-1 J_c^T)^-1 r_c``
    (Bell and McAffrey's CR3, the jackknife form of Liang and Zeger's estimator), which holds
    whatever correlation the residuals have inside a cluster. The plain scores ``J_c^T r_c``
    are those of residuals the fit has already pulled toward its own errors, most where a
    cluster has leverage over the pose (a few tiles of features hold the rotation), so they
    under-state the variance; the correction undoes that, and costs a 6 x 6 solve per cluster
    by the push-through identity ``J_c^T (I - J_c H^-1 J_c^T)^-1 = (I - A_c H^-1)^-1 J_c^T``
    with ``A_c = J_c^T J_c``. A cluster's leverage is capped at ``MAX_LEVERAGE`` (a cluster that
    alone fixes a direction has no jackknife). The result is raised to at least the white-noise
    one in every direction (:func:`at_least`), since with some tens of clusters the sandwich is
    itself a noisy estimate.
    """
    J = np.asarray(J, float)
    r = np.asarray(r, float)
    m = r.shape[0]
    H = J.T @ J
    Hi = covariance_from_information(H)
    if Hi is None:
        return None
    white = max(float(r @ r) / max(1, m - 6), min_variance) * Hi
    clusters = np.asarray(clusters, np.int64)
    size = int(clusters.max()) + 1 if m else 0
    used = np.bincount(clusters, minlength=size) > 0
    n_clusters = int(used.sum())
    if n_clusters < 2:
        return white, white
    Jr = J * r[:, None]
    g = np.column_stack([np.bincount(clusters, Jr[:, k], size) for k in range(6)])[used]
    iu = np.triu_indices(6)
    A = np.zeros((n_clusters, 6, 6))
    A[:, iu[0], iu[1]] = np.column_stack(
        [np.bincount(clusters, J[:, a] * J[:, b], size)[used] for a, b in zip(*iu, strict=True)]
    )
    A = A + np.triu(A, 1).transpose(0, 2, 1)
    # (I - A_c H^-1)^-1 = L (I - P_c)^-1 L^-1 with H = L L^T and P_c = L^-1 A_c L^-T, whose
    # eigenvalues (the cluster's leverages) lie in [0, 1]
    try:
        L = np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return white, white
    Li = np.linalg.inv(L)
    lev, V = np.linalg.eigh(Li @ A @ Li.T)
    shrink = 1.0 / (1.0 - np.clip(lev, 0.0, MAX_LEVERAGE))
    # u_c = L V diag(shrink) V^T L^-1 g_c
    w = np.einsum("cji,cj->ci", V, g @ Li.T) * shrink
    u = np.einsum("cij,cj->ci", V, w) @ L.T
    B = u.T @ u
    return white, at_least(white, Hi @ B @ Hi)


def cluster_robust_covariance(J: F64, r: F64, clusters: NDArray[np.int64]) -> F64 | None:
    """The cluster-robust covariance of :func:`registration_covariances` (``None``: singular)."""
    both = registration_covariances(J, r, clusters)
    return None if both is None else both[1]
