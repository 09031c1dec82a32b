"""Depth registration to the colour camera, as librealsense's ``rs2::align`` does it.

``register_depth(depth_m, depth_K, color_K, T_color_depth)`` (or, to reuse the precomputed
rays over a stream, ``DepthRegistration(depth_K, color_K, T_color_depth)(depth_m)``) returns
a float32 ``(color.height, color.width)`` image of depths in metres along the colour
camera's optical axis, NaN where no depth lands.

What is done, per depth pixel ``(u, v)`` with a valid (finite, positive) depth ``z``:

1. Back-projection with the depth intrinsics. The unit-depth ray of every pixel centre and of
   its two opposite corners ``(u - 0.5, v - 0.5)`` and ``(u + 0.5, v + 0.5)`` is computed once
   per intrinsics (with ``cv2.undistortPoints`` when the depth intrinsics carry distortion,
   by the pinhole formula otherwise), so a frame only scales precomputed rays by ``z``.
2. The rigid transform ``T_color_depth``. Its rotation, and the colour camera matrix when the
   colour camera has no distortion, are folded into the precomputed rays:
   ``K_c (R z r + t) = z (K_c R r) + K_c t``, so a frame costs a multiply-add per coordinate
   and one division per projected coordinate.
3. Projection with the colour intrinsics: pinhole, or, when the colour intrinsics carry
   distortion, OpenCV's model as ``cv2.projectPoints`` evaluates it (4, 5, 8, 12 or 14
   coefficients: radial ``k1, k2, k3``, tangential ``p1, p2``, rational ``k4, k5, k6``, thin
   prism ``s1..s4`` and the tilted sensor ``tau_x, tau_y``), in float64 with the same
   formula and order of operations, so it returns the same pixel coordinates.
4. Splatting with a z-buffer. librealsense's ``align_z_to_other`` projects the two opposite
   corners of each depth pixel into the other image, rounds them to ``(x0, y0)`` and
   ``(x1, y1)``, fills that rectangle inclusively and keeps the smaller depth where two depth
   pixels land on the same colour pixel; that is what leaves no holes when the colour camera
   has a finer resolution than depth. Here the projected footprint rectangle
   ``[xa, xb) x [ya, yb)`` of the two corners covers the colour pixels whose *centres* lie
   inside it (``ceil(xa) <= x < ceil(xb)``, the rasterisation rule): at equal resolution a
   depth pixel then covers one colour pixel (librealsense's inclusive rounding covers about
   2x2 and dilates foreground edges by a pixel), at 2x the colour resolution 2x2, and the
   footprints of a smooth surface tile the image without overlaps. Neighbouring depth
   pixels hold different (quantized) depths, so their projected corners do not quite meet;
   the footprint is widened by ``margin`` (default 0.1 colour pixel) on every side so that
   these slivers leave no holes (librealsense's inclusive rounding amounts to a margin of
   0.5). A footprint that covers no centre along an axis (colour coarser than depth, or a
   sliver) falls back, along that axis, to the nearest colour pixel of the footprint's
   middle, so every depth pixel lands somewhere. Footprints are clamped to
   ``max_footprint`` pixels a side (default 4; a pixel's footprint only grows that large for
   a colour camera over 4x finer than depth, or a surface a few cm in front of it).

   Each colour pixel keeps the smallest depth that lands on it. The minimum does not depend
   on the order in which the depth pixels are visited, so the result is deterministic.

The value written is the depth of the 3-D point in the colour frame (its ``z`` after the
transform), which is what the colour camera sees. librealsense writes the depth camera's
raw ``z`` unchanged; the two agree for its rigs (a baseline along x and a rotation of a
fraction of a degree), and differ by ``t_z`` plus the rotation's tilt for others.

Implementation. Everything that does not depend on the depth values (rays, their rotation,
the colour camera matrix, the margin where it folds into the rays) is computed in the
constructor, in float32; the distortion coefficients are kept in float64. A frame is one pass
over the depth pixels in a single-threaded numba kernel (``@numba.njit(cache=True,
nogil=True)``), a chunk of 1024 pixels at a time: scale the chunk's rays by ``z`` and project
its corners, compute its footprints (both in branch-free loops the compiler vectorizes; the
distortion model in a scalar loop), then rasterise the footprints into the output image with
the minimum. numba is imported when the first :class:`DepthRegistration` is built (not when
this module is imported), and the kernel compiled, or loaded from numba's on-disk cache, on
the first call (seconds to compile, a fraction of a second to load). The kernel does the
float32 arithmetic of the vectorized NumPy implementation it replaced, in the same order, and
the float64 arithmetic of ``cv2.projectPoints`` for the distortion model, so it returns the
same images (``tests/datasets/test_depth_registration.py`` keeps that implementation as a
reference to compare with). It writes only to the image it returns: one
:class:`DepthRegistration` may serve several threads at once, the kernel releasing the GIL.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import DataError
from .types import CameraIntrinsics

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

__all__ = ["DepthRegistration", "register_depth"]

#: Lengths of a distortion vector that OpenCV accepts.
_OPENCV_DISTORTION_SIZES = (4, 5, 8, 12, 14)
#: Rows of ``DepthRegistration._rays``, a column per depth pixel: the homogeneous colour
#: coordinates (or colour-frame point) per metre of depth of the two corners (``x, y, z``
#: each), and the centre's colour-frame ``z``.
_RAY_ROWS = 7
#: Depth pixels the kernel projects, then rasterises, at a time (its scratch stays in cache).
_CHUNK = 1024


def _has_distortion(intrinsics: CameraIntrinsics) -> bool:
    return bool(intrinsics.distortion) and any(intrinsics.distortion)


def _check_distortion(intrinsics: CameraIntrinsics, camera: str) -> None:
    n = len(intrinsics.distortion)
    if _has_distortion(intrinsics) and n not in _OPENCV_DISTORTION_SIZES:
        msg = (
            f"{camera} distortion has {n} coefficients; OpenCV's model takes "
            f"{', '.join(map(str, _OPENCV_DISTORTION_SIZES))}"
        )
        raise DataError(msg)


def _unit_rays(intrinsics: CameraIntrinsics, du: float, dv: float) -> F64:
    """``(2, h*w)`` normalized image coordinates of the points ``(u + du, v + dv)``."""
    h, w = intrinsics.height, intrinsics.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    u = u.ravel() + du
    v = v.ravel() + dv
    if _has_distortion(intrinsics):
        pts = np.stack([u, v], axis=1).reshape(-1, 1, 2)
        undistorted = cv2.undistortPoints(
            pts, intrinsics.K, intrinsics.distortion_coefficients
        ).reshape(-1, 2)
        return np.ascontiguousarray(undistorted.T)
    return np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy])


def _tilt_matrix(tau_x: float, tau_y: float) -> F64:
    """OpenCV's tilted-sensor projection matrix (``computeTiltProjectionMatrix``)."""
    cx, sx, cy, sy = math.cos(tau_x), math.sin(tau_x), math.cos(tau_y), math.sin(tau_y)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
    rot_y = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    rot_xy = rot_y @ rot_x
    proj_z = np.array(
        [
            [rot_xy[2, 2], 0.0, -rot_xy[0, 2]],
            [0.0, rot_xy[2, 2], -rot_xy[1, 2]],
            [0.0, 0.0, 1.0],
        ]
    )
    return proj_z @ rot_xy


Floats = tuple[float, ...]


def _distortion_terms(intrinsics: CameraIntrinsics) -> tuple[Floats, Floats, bool, Floats]:
    """What :func:`_project_distorted` takes after the point: coefficients, tilt, camera.

    The 14 OpenCV coefficients (zero-padded), the tilt matrix (row-major), whether it is not
    the identity, and ``fx, fy, cx, cy``. Tuples: numba passes them by value.
    """
    k = [0.0] * 14
    if _has_distortion(intrinsics):
        k[: len(intrinsics.distortion)] = intrinsics.distortion
    tilted = k[12] != 0.0 or k[13] != 0.0
    tilt = _tilt_matrix(k[12], k[13]) if tilted else np.eye(3)
    camera = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    return tuple(k), tuple(tilt.ravel().tolist()), tilted, camera


def _project_distorted(
    X: float, Y: float, Z: float, k: Floats, tilt: Floats, tilted: bool, camera: Floats
) -> tuple[float, float]:
    """Pixel of the camera-frame point ``(X, Y, Z)`` through OpenCV's distortion model.

    ``k``: the 14 coefficients ``k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tau_x tau_y``; ``tilt``:
    the tilt matrix of ``tau_x, tau_y``, row-major (used when ``tilted``); ``camera``:
    ``fx fy cx cy``; see :func:`_distortion_terms`.
    The formula and the order of operations of ``cv2.projectPoints`` (no rotation or
    translation), so the result is the same to the last bit without a tilt. Plain Python, and
    compiled into the registration kernel.
    """
    iz = 1.0 / Z if Z != 0.0 else 1.0
    x = X * iz
    y = Y * iz
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    a1 = 2.0 * x * y
    a2 = r2 + 2.0 * x * x
    a3 = r2 + 2.0 * y * y
    cdist = 1.0 + k[0] * r2 + k[1] * r4 + k[4] * r6
    icdist2 = 1.0 / (1.0 + k[5] * r2 + k[6] * r4 + k[7] * r6)
    xd = x * cdist * icdist2 + k[2] * a1 + k[3] * a2 + k[8] * r2 + k[9] * r4
    yd = y * cdist * icdist2 + k[2] * a3 + k[3] * a1 + k[10] * r2 + k[11] * r4
    if tilted:
        tx = tilt[0] * xd + tilt[1] * yd + tilt[2]
        ty = tilt[3] * xd + tilt[4] * yd + tilt[5]
        tz = tilt[6] * xd + tilt[7] * yd + tilt[8]
        inv = 1.0 / tz if tz != 0.0 else 1.0
        xd = inv * tx
        yd = inv * ty
    return xd * camera[0] + camera[2], yd * camera[1] + camera[3]


def _register_frame(
    z: F32,
    rays: F32,
    offsets: F32,
    distorted: bool,
    k: Floats,
    tilt: Floats,
    tilted: bool,
    camera: Floats,
    max_footprint: int,
    out: F32,
) -> None:
    """Register the depth image ``z`` (flat, metres) into ``out`` (colour ``(h, w)``).

    ``rays``: ``(7, n)``, see ``_RAY_ROWS``; ``offsets``: what the translation adds to the
    same seven values, then the margin still to apply to projected coordinates (0 where it
    is folded into the rays); ``distorted``: the colour camera has distortion (``k``,
    ``tilt``, ``tilted``, ``camera`` as :func:`_project_distorted` takes them), and the rays
    are then colour-frame points rather than homogeneous pixels.

    One pass over the depth pixels, ``_CHUNK`` at a time: project the chunk's corners (a
    branch-free loop the compiler vectorizes for a pinhole colour camera, a scalar loop
    through the distortion model otherwise; NaN marks an invalid pixel), compute its
    footprints (branch-free, vectorized; an invalid one is left empty), then rasterise them,
    each colour pixel keeping the smallest depth. Every step is the float32 arithmetic of
    the NumPy implementation this kernel replaced, in the same order. Compiled by numba,
    see :func:`_kernel`.
    """
    ch, cw = out.shape
    image = out.reshape(-1)
    image[:] = np.nan
    n = z.shape[0]
    inf = np.float32(np.inf)
    nan = np.float32(np.nan)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    half = np.float32(0.5)
    fcw = np.float32(cw)
    fch = np.float32(ch)
    fmax = np.float32(max_footprint)
    oax, oay, oaz = offsets[0], offsets[1], offsets[2]
    obx, oby, obz = offsets[3], offsets[4], offsets[5]
    ozc, margin = offsets[6], offsets[7]
    size = min(n, _CHUNK)
    pax_ = np.empty(size, np.float32)
    pay_ = np.empty(size, np.float32)
    pbx_ = np.empty(size, np.float32)
    pby_ = np.empty(size, np.float32)
    zc_ = np.empty(size, np.float32)
    x0_ = np.empty(size, np.int32)
    x1_ = np.empty(size, np.int32)
    y0_ = np.empty(size, np.int32)
    y1_ = np.empty(size, np.int32)
    for start in range(0, n, size):
        m = min(size, n - start)
        zs = z[start : start + m]
        rax = rays[0, start : start + m]
        ray = rays[1, start : start + m]
        raz = rays[2, start : start + m]
        rbx = rays[3, start : start + m]
        rby = rays[4, start : start + m]
        rbz = rays[5, start : start + m]
        rzc = rays[6, start : start + m]
        # The two corners, projected.
        if distorted:
            for j in range(m):
                zi = zs[j]
                ax = rax[j] * zi + oax
                ay = ray[j] * zi + oay
                az = raz[j] * zi + oaz
                bx = rbx[j] * zi + obx
                by = rby[j] * zi + oby
                bz = rbz[j] * zi + obz
                if (
                    zi > zero
                    and zi < inf
                    and az > zero
                    and bz > zero
                    and az < inf
                    and bz < inf
                    and abs(ax) < inf
                    and abs(ay) < inf
                    and abs(bx) < inf
                    and abs(by) < inf
                ):
                    pa = _project_distorted(
                        np.float64(ax), np.float64(ay), np.float64(az), k, tilt, tilted, camera
                    )
                    pb = _project_distorted(
                        np.float64(bx), np.float64(by), np.float64(bz), k, tilt, tilted, camera
                    )
                    pax_[j] = np.float32(pa[0])
                    pay_[j] = np.float32(pa[1])
                    pbx_[j] = np.float32(pb[0])
                    pby_[j] = np.float32(pb[1])
                else:
                    pax_[j] = nan
                    pay_[j] = nan
                    pbx_[j] = nan
                    pby_[j] = nan
        else:
            for j in range(m):
                zi = zs[j]
                az = raz[j] * zi + oaz
                bz = rbz[j] * zi + obz
                ok = (zi > zero) & (zi < inf) & (az > zero) & (bz > zero)
                pax = (rax[j] * zi + oax) / az
                pay = (ray[j] * zi + oay) / az
                pbx = (rbx[j] * zi + obx) / bz
                pby = (rby[j] * zi + oby) / bz
                pax_[j] = pax if ok else nan
                pay_[j] = pay if ok else nan
                pbx_[j] = pbx if ok else nan
                pby_[j] = pby if ok else nan
        # The footprints: first and one-past-last colour pixel along each axis.
        for j in range(m):
            pax = pax_[j]
            pay = pay_[j]
            pbx = pbx_[j]
            pby = pby_[j]
            x0 = np.ceil(pax - margin)
            x1 = np.ceil(pbx + margin)
            y0 = np.ceil(pay - margin)
            y1 = np.ceil(pby + margin)
            # Covering no pixel centre along an axis: the nearest pixel of the middle.
            mx = np.rint(half * (pax + pbx))
            my = np.rint(half * (pay + pby))
            empty_x = x1 <= x0
            empty_y = y1 <= y0
            x0 = mx if empty_x else x0
            x1 = mx + one if empty_x else x1
            y0 = my if empty_y else y0
            y1 = my + one if empty_y else y1
            ok = (x0 == x0) & (x1 == x1) & (y0 == y0) & (y1 == y1)  # not NaN
            # Clamp the footprint, then clip it to the image.
            x1 = min(x1, x0 + fmax)
            y1 = min(y1, y0 + fmax)
            x0 = min(max(x0, zero), fcw)
            x1 = min(max(x1, zero), fcw)
            y0 = min(max(y0, zero), fch)
            y1 = min(max(y1, zero), fch)
            zc = rzc[j] * zs[j] + ozc
            ok = ok & (x1 > x0) & (y1 > y0) & (abs(zc) < inf)
            x0_[j] = np.int32(x0) if ok else 0
            x1_[j] = np.int32(x1) if ok else 0
            y0_[j] = np.int32(y0) if ok else 0
            y1_[j] = np.int32(y1) if ok else 0
            zc_[j] = zc
        # The z-buffer: NaN (nothing yet) or a larger depth gives way.
        for j in range(m):
            zc = zc_[j]
            for y in range(y0_[j], y1_[j]):
                row = y * cw
                for x in range(x0_[j], x1_[j]):
                    held = image[row + x]
                    image[row + x] = held if held <= zc else zc


_Kernel = Callable[[F32, F32, F32, bool, Floats, Floats, bool, Floats, int, F32], None]


@functools.cache
def _kernel() -> _Kernel:
    """:func:`_register_frame` for numba (imported here), compiled on its first call."""
    import numba
    from numba.extending import register_jitable

    # IEEE semantics (inf, not ZeroDivisionError) for divisions, in the helper and the kernel.
    register_jitable(error_model="numpy")(_project_distorted)
    compiled: Any = numba.njit(cache=True, nogil=True, error_model="numpy")(_register_frame)
    return compiled


class DepthRegistration:
    """Registration of depth images of one depth camera to one colour camera.

    ``DepthRegistration(depth_K, color_K, T_color_depth)(depth_m)``: see the module docstring.
    An instance holds only read-only precomputed data and every call writes a new image, so
    it may be called from several threads at once; the kernel releases the GIL.
    """

    def __init__(
        self,
        depth_K: CameraIntrinsics,
        color_K: CameraIntrinsics,
        T_color_depth: F64,
        *,
        max_footprint: int = 4,
        margin: float = 0.1,
    ) -> None:
        T = np.asarray(T_color_depth, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            msg = f"T_color_depth must be a finite 4x4 transform, got shape {T.shape}"
            raise DataError(msg)
        if max_footprint < 1:
            msg = f"max_footprint must be at least 1, got {max_footprint}"
            raise DataError(msg)
        _check_distortion(depth_K, "depth")
        _check_distortion(color_K, "colour")
        self.depth_K = depth_K
        self.color_K = color_K
        self.T_color_depth = T
        self.max_footprint = int(max_footprint)
        self.margin = float(margin)
        self._color_distorted = _has_distortion(color_K)
        R, t = T[:3, :3], T[:3, 3]
        # Rays go straight to homogeneous colour pixels when the colour camera is a pinhole.
        M = R if self._color_distorted else color_K.K @ R
        m0 = t if self._color_distorted else color_K.K @ t

        def lift(xy: F64) -> F64:
            return M @ np.vstack([xy, np.ones((1, xy.shape[1]))])

        centre = lift(_unit_rays(depth_K, 0.0, 0.0))
        if _has_distortion(depth_K):
            corner_a = lift(_unit_rays(depth_K, -0.5, -0.5))
            corner_b = lift(_unit_rays(depth_K, 0.5, 0.5))
        else:
            # Pinhole: the corner rays are the centre ray minus / plus a constant.
            half = 0.5 * M @ np.array([1.0 / depth_K.fx, 1.0 / depth_K.fy, 0.0])
            corner_a = centre - half[:, None]
            corner_b = centre + half[:, None]
        h0a = m0.copy()
        h0b = m0.copy()
        if not self._color_distorted:
            # Fold the margin into the homogeneous rays: (x - m z) / z = x / z - m.
            corner_a[:2] -= self.margin * corner_a[2]
            corner_b[:2] += self.margin * corner_b[2]
            h0a[:2] -= self.margin * m0[2]
            h0b[:2] += self.margin * m0[2]
            margin_left = 0.0
        else:
            margin_left = self.margin
        n = depth_K.width * depth_K.height
        rays = np.empty((_RAY_ROWS, n), np.float32)
        rays[0:3] = corner_a
        rays[3:6] = corner_b
        rays[6] = centre[2]
        self._rays = rays
        self._offsets = np.array([*h0a, *h0b, m0[2], margin_left], np.float32)
        self._k, self._tilt, self._tilted, self._camera = _distortion_terms(color_K)
        _kernel()  # imports numba; the kernel compiles (or loads from cache) on the first call

    def __call__(self, depth_m: NDArray[np.floating]) -> F32:
        dK = self.depth_K
        if depth_m.shape != (dK.height, dK.width):
            msg = (
                f"depth image is {depth_m.shape}, the depth intrinsics say {(dK.height, dK.width)}"
            )
            raise DataError(msg)
        z = np.ascontiguousarray(depth_m, dtype=np.float32).reshape(-1)
        out = np.empty((self.color_K.height, self.color_K.width), np.float32)
        _kernel()(
            z,
            self._rays,
            self._offsets,
            self._color_distorted,
            self._k,
            self._tilt,
            self._tilted,
            self._camera,
            self.max_footprint,
            out,
        )
        return out


def register_depth(
    depth_m: NDArray[np.floating],
    depth_K: CameraIntrinsics,
    color_K: CameraIntrinsics,
    T_color_depth: F64,
) -> F32:
    """Depth image ``depth_m`` [m] registered to the colour camera (NaN where none lands).

    One-off: build a :class:`DepthRegistration` to register a stream with the same cameras.
    """
    return DepthRegistration(depth_K, color_K, T_color_depth)(depth_m)
