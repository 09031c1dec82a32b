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
3. Projection with the colour intrinsics: pinhole, or ``cv2.projectPoints`` (same distortion
   semantics) when the colour intrinsics carry distortion.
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
   0.5). A footprint that
   covers no centre (colour coarser than depth, or a sliver) falls back to the nearest colour
   pixel of the footprint's middle, so every depth pixel lands somewhere. Footprints are
   clamped to ``max_footprint`` pixels a side (default 4; a pixel's footprint only grows
   that large for a colour camera over 4x finer than depth, or a surface a few cm in front
   of it).

   The z-buffer is vectorized without sorting: every footprint pixel is written with
   fancy assignment (NumPy keeps one of the repeated writes), then the entries whose depth
   is smaller than what their pixel holds are written again, until none is; values only
   decrease, so this ends with the minimum depth in each pixel after as many rounds as
   surfaces overlap on one pixel (two or three), and it does not rely on which of the
   repeated writes wins.

The value written is the depth of the 3-D point in the colour frame (its ``z`` after the
transform), which is what the colour camera sees. librealsense writes the depth camera's
raw ``z`` unchanged; the two agree for its rigs (a baseline along x and a rotation of a
fraction of a degree), and differ by ``t_z`` plus the rotation's tilt for others.

Everything that does not depend on the depth values (rays, their rotation, the colour camera
matrix, the buffers) is computed in the constructor, in float32.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import DataError
from .types import CameraIntrinsics

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

__all__ = ["DepthRegistration", "register_depth"]


def _has_distortion(intrinsics: CameraIntrinsics) -> bool:
    return bool(intrinsics.distortion) and any(intrinsics.distortion)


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


class DepthRegistration:
    """Registration of depth images of one depth camera to one colour camera.

    ``DepthRegistration(depth_K, color_K, T_color_depth)(depth_m)``: see the module docstring.
    The instance holds preallocated buffers: it is not safe to call from several threads.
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
        n = depth_K.width * depth_K.height
        self._n = n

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
        h0 = m0.reshape(3, 1)
        if not self._color_distorted:
            # Fold the margin into the homogeneous rays: (x - m z) / z = x / z - m.
            corner_a[:2] -= self.margin * corner_a[2]
            corner_b[:2] += self.margin * corner_b[2]
            h0a = h0.copy()
            h0a[:2] -= self.margin * h0[2]
            h0b = h0.copy()
            h0b[:2] += self.margin * h0[2]
            self._margin_folded = True
        else:
            h0a = h0b = h0
            self._margin_folded = False
        self._Aa = corner_a.astype(np.float32)
        self._Ab = corner_b.astype(np.float32)
        self._Az = centre[2].astype(np.float32)
        self._h0a = h0a.astype(np.float32)
        self._h0b = h0b.astype(np.float32)
        self._hz = np.float32(m0[2])
        cw, ch = color_K.width, color_K.height
        self._dump = cw * ch  # index of a spare buffer cell that takes what lands nowhere
        # Per-frame buffers.
        self._Ha = np.empty((3, n), np.float32)
        self._Hb = np.empty((3, n), np.float32)
        self._zc = np.empty(n, np.float32)
        self._c0 = np.empty((2, n), np.float32)
        self._c1 = np.empty((2, n), np.float32)
        self._nxy = np.empty((2, n), np.float32)
        self._basef = np.empty(n, np.float32)
        self._base = np.empty(n, np.intp)
        self._ok = np.empty(n, np.bool_)
        self._tmp = np.empty(n, np.bool_)
        self._zbuf = np.empty(cw * ch + 1, np.float32)

    def _project(self, P: F32, out: F32) -> F32:
        """Colour pixel coordinates ``(2, n)`` of colour-frame points ``P`` (3, n)."""
        if not self._color_distorted:
            return np.divide(P[:2], P[2], out=out)
        K = self.color_K
        with np.errstate(invalid="ignore", divide="ignore"):
            pts = np.ascontiguousarray(P.T, dtype=np.float64)
            # cv2 projects points behind the camera too; they are masked out by the caller.
            pts[~np.isfinite(pts).all(axis=1)] = (0.0, 0.0, 1.0)
            pix, _ = cv2.projectPoints(
                pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K.K, K.distortion_coefficients
            )
        out[...] = pix.reshape(-1, 2).T
        return out

    def __call__(self, depth_m: NDArray[np.floating]) -> F32:
        dK = self.depth_K
        if depth_m.shape != (dK.height, dK.width):
            msg = (
                f"depth image is {depth_m.shape}, the depth intrinsics say {(dK.height, dK.width)}"
            )
            raise DataError(msg)
        z = np.ascontiguousarray(depth_m, dtype=np.float32).reshape(-1)
        Ha, Hb, c0, c1, nxy, ok, tmp = (
            self._Ha,
            self._Hb,
            self._c0,
            self._c1,
            self._nxy,
            self._ok,
            self._tmp,
        )
        cw, ch = self.color_K.width, self.color_K.height
        with np.errstate(invalid="ignore", divide="ignore"):
            np.multiply(self._Aa, z, out=Ha)
            Ha += self._h0a
            np.multiply(self._Ab, z, out=Hb)
            Hb += self._h0b
            zc = np.multiply(self._Az, z, out=self._zc)
            zc += self._hz
            # c0 = ceil(xa - margin), c1 = ceil(xb + margin), per axis.
            self._project(Ha, c0)
            self._project(Hb, c1)
            if not self._margin_folded:
                c0 -= self.margin
                c1 += self.margin
            np.ceil(c0, out=c0)
            np.ceil(c1, out=c1)
            # Footprints that cover no pixel centre: the nearest pixel of their middle.
            empty = np.flatnonzero(np.less_equal(c1, c0).ravel())
            if empty.size:
                pa = self._project(Ha, np.empty((2, self._n), np.float32)).ravel()[empty]
                pb = self._project(Hb, np.empty((2, self._n), np.float32)).ravel()[empty]
                mid = np.rint(0.5 * (pa + pb))
                c0.ravel()[empty] = mid
                c1.ravel()[empty] = mid + 1.0
            # Clamp the footprint, then clip it to the image (NaN stays NaN).
            np.add(c0, self.max_footprint, out=nxy)
            np.minimum(c1, nxy, out=c1)
            np.maximum(c0, 0.0, out=c0)
            np.minimum(c0[0], cw, out=c0[0])
            np.minimum(c0[1], ch, out=c0[1])
            np.maximum(c1, 0.0, out=c1)
            np.minimum(c1[0], cw, out=c1[0])
            np.minimum(c1[1], ch, out=c1[1])
            np.subtract(c1, c0, out=nxy)
            nx, ny = nxy[0], nxy[1]
            np.greater(z, 0.0, out=ok)
            ok &= np.greater(Ha[2], 0.0, out=tmp)
            ok &= np.greater(Hb[2], 0.0, out=tmp)
            ok &= np.greater(nx, 0.0, out=tmp)
            ok &= np.greater(ny, 0.0, out=tmp)
            basef = np.multiply(c0[1], cw, out=self._basef)
            basef += c0[0]
            np.logical_not(ok, out=tmp)
            np.copyto(basef, self._dump, where=tmp)
            np.copyto(zc, np.nan, where=tmp)
        base = self._base
        np.copyto(base, basef, casting="unsafe")
        zbuf = self._zbuf
        zbuf.fill(np.inf)
        # The first entry of every footprint, then the others.
        zbuf[base] = zc
        _settle(zbuf, base, zc)
        np.greater(nx, 1.0, out=ok)
        ok |= np.greater(ny, 1.0, out=tmp)
        big = np.flatnonzero(ok)
        if big.size:
            bnx, bny, bbase, bz = nx[big], ny[big], base[big], zc[big]
            for dy in range(int(bny.max())):
                for dx in range(int(bnx.max())):
                    if dx == 0 and dy == 0:
                        continue
                    sel = np.flatnonzero((bnx > dx) & (bny > dy))
                    idx = bbase[sel]
                    idx += dy * cw + dx
                    zs = bz[sel]
                    lower = zs < zbuf[idx]
                    _settle(zbuf, idx[lower], zs[lower], written=False)
        out = zbuf[: self._dump].reshape(ch, cw).copy()
        np.copyto(out, np.nan, where=np.isinf(out))
        return out


def _settle(zbuf: F32, idx: NDArray[np.intp], z: F32, *, written: bool = True) -> None:
    """Make ``zbuf[idx]`` the minimum of its entries ``z`` (all smaller than what it held).

    ``written``: the entries were already written once (one of each repeated index won).
    """
    if not written:
        zbuf[idx] = z
    while idx.size:
        lower = z < zbuf[idx]
        if not lower.any():
            return
        idx = idx[lower]
        z = z[lower]
        zbuf[idx] = z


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
