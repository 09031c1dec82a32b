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
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vico.datasets.geometry import skew, so3_exp, so3_log

__all__ = [
    "carry_jacobian",
    "compose_covariance",
    "perturb_pose",
    "pose_error",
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
