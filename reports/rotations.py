"""Batched unit-quaternion arithmetic ``(x, y, z, w)`` for the evaluation (numpy, no per-pose loops).

These complement :mod:`vico.datasets.geometry`, which converts single poses and stacks; here are
the products, rotations, angles and slerp that the metrics need over whole trajectories.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "quat_angle",
    "quat_conjugate",
    "quat_multiply",
    "quat_rotate",
    "quat_slerp",
    "quat_vector_norm",
    "quat_yaw",
]

F64 = NDArray[np.float64]


def quat_multiply(a: ArrayLike, b: ArrayLike) -> F64:
    """Hamilton products ``a ⊗ b`` of quaternions ``(..., 4)`` (the rotation ``R(a) R(b)``)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def quat_conjugate(q: ArrayLike) -> F64:
    """Conjugates (inverses of unit quaternions) ``(..., 4)``."""
    out = np.array(q, dtype=float, copy=True)
    out[..., :3] *= -1.0
    return out


def quat_rotate(q: ArrayLike, v: ArrayLike) -> F64:
    """``R(q) v`` for unit quaternions ``(..., 4)`` and vectors ``(..., 3)``."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_vector_norm(q: ArrayLike) -> F64:
    """``|(x, y, z)|`` of unit quaternions: ``sin(angle / 2)``."""
    q = np.asarray(q, dtype=float)
    return np.sqrt(np.einsum("...i,...i->...", q[..., :3], q[..., :3]))


def quat_angle(q: ArrayLike) -> F64:
    """Rotation angles in ``[0, pi]`` [rad] of unit quaternions ``(..., 4)`` (``2 atan2(|v|, |w|)``)."""
    q = np.asarray(q, dtype=float)
    return 2.0 * np.arctan2(quat_vector_norm(q), np.abs(q[..., 3]))


def quat_slerp(q0: ArrayLike, q1: ArrayLike, fraction: ArrayLike) -> F64:
    """Spherical linear interpolation along the shorter arc: ``q0 ⊗ (q0^-1 ⊗ q1)^fraction``.

    ``q0``, ``q1`` are unit quaternions ``(N, 4)``, ``fraction`` is ``(N,)`` (0 gives ``q0``,
    1 gives ``q1`` up to sign). Accurate for small angles (no division by ``sin`` of the angle).
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    f = np.asarray(fraction, dtype=float)
    rel = quat_multiply(quat_conjugate(q0), q1)
    rel[rel[..., 3] < 0] *= -1.0
    s = quat_vector_norm(rel)  # sin(theta / 2)
    half = np.arctan2(s, rel[..., 3])  # theta / 2 in [0, pi / 2]
    # sin(f theta / 2) / sin(theta / 2), with its limit f as theta -> 0
    small = s < 1e-12
    ratio = np.where(small, f, np.sin(f * half) / np.where(small, 1.0, s))
    step = np.empty_like(rel)
    step[..., :3] = rel[..., :3] * ratio[..., None]
    step[..., 3] = np.cos(f * half)
    out = quat_multiply(q0, step)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def quat_yaw(theta: ArrayLike) -> F64:
    """Quaternions ``(..., 4)`` of rotations by ``theta`` [rad] about the z axis."""
    theta = np.asarray(theta, dtype=float)
    out = np.zeros((*theta.shape, 4))
    out[..., 2] = np.sin(0.5 * theta)
    out[..., 3] = np.cos(0.5 * theta)
    return out
