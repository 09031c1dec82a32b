"""Rolling-shutter correction of image measurements: each image row is read at its own time.

A rolling-shutter camera exposes and reads its rows one after the other over the *readout
time* ``t_r`` (first row to last). Row ``v`` of an image of ``H`` rows is therefore seen
``tau(v) = t_r (v - H/2) / H`` seconds after the middle row, and the frame's pose is the
camera's pose when its middle row was read. A camera turning at the body-frame rate
``omega`` [rad/s] has turned by ``exp(omega tau)`` between the middle row and row ``v``, so a
bearing ``b`` measured in row ``v`` is the bearing ``exp(omega tau) b`` in the middle row's
camera frame; a point at depth is rotated the same way. The camera's travel within a frame, a
millimetre or two at hand-held speeds, is left out: the rotation-only model that Duchamp et al.
(VISAPP 2015, "A rolling shutter compliant method for localisation and reconstruction") find a
good compromise between the full rolling-shutter model and the global-shutter one.

At 1 rad/s and ``t_r`` = 28 ms the top and bottom rows of a 640 x 480 Kinect image are 14 ms
away from the middle and shifted by about +-7 px against a global-shutter image: more than a
PnP RANSAC threshold of 3 px, and a bias of every pose and every map point made from it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.calibration import KINECT_READOUT_S
from vico.datasets.types import CameraIntrinsics

from .clouds import normalized_rays

__all__ = ["KINECT_READOUT_S", "deskew_bearings", "deskew_pixels", "deskew_points", "row_offsets_s"]

F64 = NDArray[np.float64]


def row_offsets_s(v_px: ArrayLike, height: int, readout_s: float) -> F64:
    """Seconds from the middle row's reading to the reading of rows ``v_px`` (negative above it)."""
    v = np.asarray(v_px, dtype=np.float64)
    return readout_s * (v - 0.5 * height) / float(height)


def deskew_bearings(bearings: ArrayLike, tau_s: ArrayLike, omega: ArrayLike) -> F64:
    """Vectors ``bearings`` ``(N, 3)`` seen ``tau_s`` ``(N,)`` after the middle row, in the middle
    row's camera frame: rotated by ``exp(omega tau)`` (Rodrigues), ``omega`` the body-frame
    angular velocity [rad/s]."""
    b = np.asarray(bearings, dtype=np.float64).reshape(-1, 3)
    theta = np.asarray(tau_s, dtype=np.float64).reshape(-1, 1) * np.asarray(omega, dtype=np.float64)
    angle = np.linalg.norm(theta, axis=1, keepdims=True)
    if not np.any(angle):
        return b.copy()
    axis = theta / np.where(angle > 0, angle, 1.0)
    c, s = np.cos(angle), np.sin(angle)
    return b * c + np.cross(axis, b) * s + axis * (axis * b).sum(axis=1, keepdims=True) * (1.0 - c)


def deskew_pixels(K: CameraIntrinsics, uv: ArrayLike, readout_s: float, omega: ArrayLike) -> F64:
    """Pixels ``uv`` ``(N, 2)`` of a rolling-shutter image as an undistorted pinhole camera
    (``K.fx``, ``K.fy``, ``K.cx``, ``K.cy``, no distortion) at the middle row's pose would
    see them: lens distortion removed, then each turned by the camera's rotation since the
    middle row."""
    pixels = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    rays = normalized_rays(K, pixels)
    b = np.column_stack([rays, np.ones(rays.shape[0])])
    b = deskew_bearings(b, row_offsets_s(pixels[:, 1], K.height, readout_s), omega)
    return np.column_stack([K.fx * b[:, 0] / b[:, 2] + K.cx, K.fy * b[:, 1] / b[:, 2] + K.cy])


def deskew_points(
    K: CameraIntrinsics, uv: ArrayLike, points_cam: ArrayLike, readout_s: float, omega: ArrayLike
) -> F64:
    """Camera-frame points ``points_cam`` ``(N, 3)`` measured at pixels ``uv`` ``(N, 2)`` of a
    rolling-shutter image, in the middle row's camera frame."""
    pixels = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    return deskew_bearings(points_cam, row_offsets_s(pixels[:, 1], K.height, readout_s), omega)
