"""Depth registration to colour against analytic answers (planes, a box before a wall), the
distortion model against ``cv2.projectPoints``, and the numba kernel against the NumPy
implementation it replaced (kept below as an independent reference)."""

from __future__ import annotations

import dataclasses
import functools
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.ndimage import binary_dilation, binary_erosion
from scipy.spatial.transform import Rotation

from vico.datasets.depth_registration import (
    DepthRegistration,
    _distortion_terms,
    _kernel,
    _project_distorted,
    register_depth,
)
from vico.datasets.errors import DataError
from vico.datasets.types import CameraIntrinsics

COLOR = CameraIntrinsics(640, 480, 610.0, 605.0, 321.3, 238.7)
DEPTH = CameraIntrinsics(320, 240, 290.0, 292.0, 158.2, 121.4)
Q = 1e-3  # depth quantization [m] (16-bit millimetres)


def _transform(rotvec_deg: tuple[float, float, float], t: tuple[float, float, float]):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def _pixel_rays(K: CameraIntrinsics) -> np.ndarray:
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(np.float64)
    return np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1)


def test_numpy_fancy_assignment_keeps_the_last_of_repeated_indices() -> None:
    buf = np.zeros(4, np.float32)
    buf[np.array([1, 2, 1, 1, 2])] = np.array([5.0, 6.0, 7.0, 8.0, 9.0], np.float32)
    assert buf.tolist() == [0.0, 8.0, 9.0, 0.0]


def test_identity_extrinsics_and_equal_intrinsics_return_the_input() -> None:
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.3, 5.0, (COLOR.height, COLOR.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = np.nan
    out = register_depth(depth, COLOR, COLOR, np.eye(4))
    assert out.dtype == np.float32
    assert out.shape == depth.shape
    np.testing.assert_array_equal(np.isnan(out), np.isnan(depth))
    np.testing.assert_array_equal(out[~np.isnan(out)], depth[~np.isnan(depth)])


@pytest.mark.parametrize("baseline", [0.05, -0.05])
def test_plane_matches_its_analytic_depth_and_footprint_in_the_colour_camera(
    baseline: float,
) -> None:
    T = _transform((0.8, -1.2, 0.5), (baseline, 0.004, -0.002))
    R, t = T[:3, :3], T[:3, 3]
    # The plane n . X = d in the colour frame, tilted, 1.5 m away.
    n = np.array([0.25, -0.15, 1.0])
    n /= np.linalg.norm(n)
    d = 1.5
    # In the depth frame X_c = R X_d + t: (R^T n) . X_d = d - n . t.
    n_d, d_d = R.T @ n, d - n @ t
    rays_d = _pixel_rays(DEPTH)
    depth = d_d / (rays_d @ n_d)
    depth = (np.round(depth / Q) * Q).astype(np.float32)

    out = DepthRegistration(DEPTH, COLOR, T)(depth)

    rays_c = _pixel_rays(COLOR)
    z_c = d / (rays_c @ n)
    # Where the colour pixel's ray meets the plane, seen from the depth camera.
    X_c = rays_c * z_c[..., None]
    X_d = (X_c - t) @ R
    u_d = DEPTH.fx * X_d[..., 0] / X_d[..., 2] + DEPTH.cx
    v_d = DEPTH.fy * X_d[..., 1] / X_d[..., 2] + DEPTH.cy
    inside = (u_d >= -0.5) & (u_d < DEPTH.width - 0.5) & (v_d >= -0.5) & (v_d < DEPTH.height - 0.5)
    assert 0.3 < inside.mean() < 1.0  # the depth view covers part of the colour view only

    covered = ~np.isnan(out)
    border = binary_dilation(inside, np.ones((3, 3))) & ~binary_erosion(inside, np.ones((3, 3)))
    assert not np.any((covered ^ inside) & ~border)
    assert covered[inside & ~border].all()  # no holes: depth is 2x coarser than colour

    # The registered value is the depth of the depth pixel's point, which lies within half a
    # footprint (about 2.1 colour pixels a side, plus the 0.1 px margin) of the colour pixel's
    # centre in x and in y: quantization plus the plane's change of depth over that distance.
    # (Writing the depth camera's z instead of the colour camera's would be ~1 cm off.)
    gy, gx = np.gradient(z_c)
    slope = float(np.max(np.hypot(gx, gy)[covered]))
    reach = (0.5 * 2.2 + 0.1) * np.sqrt(2.0)
    err = np.abs(out[covered] - z_c[covered])
    assert err.max() <= Q / 2 + slope * reach + 1e-5
    assert np.median(err) < Q / 2


@pytest.mark.parametrize("baseline", [0.05, -0.05])
def test_the_nearer_surface_wins_where_a_box_hides_the_wall(baseline: float) -> None:
    T = _transform((0.0, 0.3, 0.0), (baseline, 0.0, 0.0))
    wall, near = 2.0, 0.5
    depth = np.full((DEPTH.height, DEPTH.width), wall, np.float32)
    box = (slice(80, 160), slice(120, 200))
    depth[box] = near
    wall_only = DepthRegistration(DEPTH, COLOR, T)(np.full_like(depth, wall))
    out = DepthRegistration(DEPTH, COLOR, T)(depth)

    # The box's corners in the colour image, analytically.
    R, t = T[:3, :3], T[:3, 3]
    corners = np.array([[119.5, 79.5], [199.5, 79.5], [119.5, 159.5], [199.5, 159.5]])
    rays = np.column_stack(
        [(corners[:, 0] - DEPTH.cx) / DEPTH.fx, (corners[:, 1] - DEPTH.cy) / DEPTH.fy, [1.0] * 4]
    )
    P = rays * near @ R.T + t
    x = COLOR.fx * P[:, 0] / P[:, 2] + COLOR.cx
    y = COLOR.fy * P[:, 1] / P[:, 2] + COLOR.cy
    inner = (slice(int(y.min()) + 2, int(y.max()) - 1), slice(int(x.min()) + 2, int(x.max()) - 1))
    # The box moves 45 px against the wall: the wall lands on much of the box's pixels ...
    hidden = ~np.isnan(wall_only[inner])
    assert hidden.mean() > 0.3
    # ... and loses there, everywhere.
    np.testing.assert_allclose(out[inner], near * R[2, 2], atol=2e-3)
    # Beside the box, the wall.
    assert np.nanmin(out[:, : int(x.min()) - 60]) > 1.9


def _single_pixel_reference(depth_K, color_K, T, u, v, z):
    xy = cv2.undistortPoints(
        np.array([[[u, v]]], np.float64), depth_K.K, depth_K.distortion_coefficients
    ).reshape(2)
    P = T[:3, :3] @ (z * np.array([xy[0], xy[1], 1.0])) + T[:3, 3]
    pix, _ = cv2.projectPoints(
        P.reshape(1, 1, 3), np.zeros(3), np.zeros(3), color_K.K, color_K.distortion_coefficients
    )
    return pix.reshape(2), P[2]


@pytest.mark.parametrize("color_distortion", [(), (-0.05, 0.02, 0.0005, -0.0003, 0.0)])
def test_a_pixel_through_depth_distortion_lands_where_undistort_points_says(
    color_distortion: tuple[float, ...],
) -> None:
    depth_K = CameraIntrinsics(
        640, 480, 385.0, 386.0, 318.0, 242.0, "plumb_bob", (0.12, -0.25, 0.001, -0.002, 0.08)
    )
    color_K = CameraIntrinsics(640, 480, 385.0, 386.0, 322.0, 239.0, "plumb_bob", color_distortion)
    T = _transform((0.5, -0.7, 0.3), (0.05, 0.002, -0.001))
    reg = DepthRegistration(depth_K, color_K, T)
    for u, v, z in [(37, 29, 1.3), (600, 450, 0.7), (320, 240, 2.2), (15, 440, 3.1)]:
        depth = np.full((480, 640), np.nan, np.float32)
        depth[v, u] = z
        out = reg(depth)
        (xc, yc), zc = _single_pixel_reference(depth_K, color_K, T, u, v, z)
        ys, xs = np.nonzero(~np.isnan(out))
        assert 1 <= len(xs) <= 4
        assert np.all(np.abs(xs - xc) < 1.5)
        assert np.all(np.abs(ys - yc) < 1.5)
        assert (round(yc), round(xc)) in set(zip(ys.tolist(), xs.tolist(), strict=True))
        np.testing.assert_allclose(out[ys, xs], zc, rtol=1e-5)


def test_the_class_and_the_function_agree_and_the_class_can_be_reused() -> None:
    T = _transform((1.0, 0.0, 0.0), (0.05, 0.0, 0.0))
    reg = DepthRegistration(DEPTH, COLOR, T)
    rng = np.random.default_rng(2)
    for _ in range(2):
        depth = rng.uniform(0.4, 3.0, (DEPTH.height, DEPTH.width)).astype(np.float32)
        np.testing.assert_array_equal(reg(depth), register_depth(depth, DEPTH, COLOR, T))


def test_nothing_lands_behind_or_outside_the_colour_camera() -> None:
    T = _transform((0.0, 0.0, 0.0), (0.0, 0.0, -3.0))  # colour camera 3 m ahead of depth
    depth = np.full((DEPTH.height, DEPTH.width), 1.0, np.float32)
    assert np.isnan(register_depth(depth, DEPTH, COLOR, T)).all()
    T = _transform((0.0, 0.0, 0.0), (5.0, 0.0, 0.0))  # far to the side
    assert np.isnan(register_depth(depth, DEPTH, COLOR, T)).all()


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(DataError):
        register_depth(np.zeros((10, 10), np.float32), DEPTH, COLOR, np.eye(4))
    with pytest.raises(DataError):
        DepthRegistration(DEPTH, COLOR, np.eye(3))


def test_a_distortion_vector_opencv_does_not_take_is_refused() -> None:
    bad = CameraIntrinsics(640, 480, 610.0, 605.0, 321.3, 238.7, "plumb_bob", (0.1, 0.01, 0.001))
    with pytest.raises(DataError, match="colour distortion has 3 coefficients"):
        DepthRegistration(DEPTH, bad, np.eye(4))
    bad_depth = dataclasses.replace(DEPTH, distortion=(0.1,) * 6)
    with pytest.raises(DataError, match="depth distortion has 6 coefficients"):
        DepthRegistration(bad_depth, COLOR, np.eye(4))


# ----------------------------------------------------------------------------- distortion model

PLUMB_BOB = (-0.05, 0.02, 0.0005, -0.0003, 0.004)
RATIONAL = (0.3, -0.1, 0.0008, -0.0004, 0.02, 0.35, -0.05, 0.03)
THIN_PRISM = (*PLUMB_BOB, 0.0, 0.0, 0.0, 0.001, -0.0005, 0.0008, 0.0002)
TILTED = (*THIN_PRISM, 0.01, -0.008)
DEPTH_DISTORTION = (0.12, -0.25, 0.001, -0.002, 0.08)


@functools.cache
def _jitted_projection():
    import numba

    _kernel()  # registers _project_distorted for compiled code

    @numba.njit(error_model="numpy")
    def project_all(P, k, tilt, tilted, camera):
        out = np.empty((P.shape[0], 2))
        for i in range(P.shape[0]):
            x, y = _project_distorted(P[i, 0], P[i, 1], P[i, 2], k, tilt, tilted, camera)
            out[i, 0] = x
            out[i, 1] = y
        return out

    return project_all


@pytest.mark.parametrize(
    "distortion", [PLUMB_BOB[:4], PLUMB_BOB, RATIONAL, THIN_PRISM, TILTED], ids=len
)
def test_the_kernel_distortion_model_is_cv2_project_points(distortion: tuple[float, ...]) -> None:
    K = CameraIntrinsics(640, 480, 610.0, 605.0, 321.3, 238.7, "plumb_bob", distortion)
    rng = np.random.default_rng(len(distortion))
    z = rng.uniform(0.2, 5.0, 3000)
    P = np.column_stack([rng.uniform(-1.2, 1.2, z.size) * z, rng.uniform(-0.9, 0.9, z.size) * z, z])
    expected, _ = cv2.projectPoints(
        P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K.K, K.distortion_coefficients
    )
    expected = expected.reshape(-1, 2)
    k, tilt, tilted, camera = _distortion_terms(K)
    assert tilted == (len(distortion) == 14)
    pure = np.array([_project_distorted(*p, k, tilt, tilted, camera) for p in P])
    compiled = _jitted_projection()(P, k, tilt, tilted, camera)
    # The same formula in the same order of operations: the same doubles.
    np.testing.assert_array_equal(pure, expected)
    np.testing.assert_array_equal(compiled, expected)
    # ... and the distortion is not a no-op here.
    pinhole = P[:, :2] / P[:, 2:] * [K.fx, K.fy] + [K.cx, K.cy]
    assert np.abs(expected - pinhole).max() > 5.0


# ----------------------------------------------------------------------------- kernel vs NumPy

RS_DEPTH = CameraIntrinsics(640, 480, 385.0, 385.0, 319.5, 239.5)
RS_COLOR = CameraIntrinsics(640, 480, 610.0, 610.0, 321.0, 241.0)


def _distorted(K: CameraIntrinsics, distortion: tuple[float, ...]) -> CameraIntrinsics:
    return dataclasses.replace(K, distortion_model="plumb_bob", distortion=distortion)


CASES = {
    "colour-2x-finer": (DEPTH, COLOR, {}),
    "realsense-1.6x-finer": (RS_DEPTH, RS_COLOR, {}),
    "equal": (RS_DEPTH, CameraIntrinsics(640, 480, 386.0, 385.5, 321.7, 238.9), {}),
    "colour-2x-coarser": (RS_DEPTH, CameraIntrinsics(320, 240, 190.0, 191.0, 160.3, 119.2), {}),
    "colour-4.2x-finer-clamped": (CameraIntrinsics(160, 120, 145.0, 146.0, 79.1, 60.3), COLOR, {}),
    "footprint-2-margin-0.4": (DEPTH, COLOR, {"max_footprint": 2, "margin": 0.4}),
    "no-margin": (RS_DEPTH, RS_COLOR, {"margin": 0.0}),
    "distorted-colour": (RS_DEPTH, _distorted(RS_COLOR, PLUMB_BOB), {}),
    "distorted-depth": (_distorted(RS_DEPTH, DEPTH_DISTORTION), RS_COLOR, {}),
    "both-distorted-rational": (
        _distorted(DEPTH, DEPTH_DISTORTION),
        _distorted(COLOR, RATIONAL),
        {"margin": 0.2},
    ),
    "tilted-sensor": (RS_DEPTH, _distorted(COLOR, TILTED), {}),
}


def _scene(K: CameraIntrinsics, rng: np.random.Generator) -> np.ndarray:
    """Integer-millimetre depth [m]: a tilted wall, boxes before it, holes, noise."""
    h, w = K.height, K.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    a, b = rng.uniform(-0.6, 0.6, 2)
    depth = rng.uniform(1.2, 3.5) / np.clip(
        1.0 + a * (u - K.cx) / K.fx + b * (v - K.cy) / K.fy, 0.3, None
    )
    for _ in range(rng.integers(1, 4)):
        bw, bh = int(rng.integers(w // 10, w // 3)), int(rng.integers(h // 10, h // 3))
        x0, y0 = int(rng.integers(0, w - bw)), int(rng.integers(0, h - bh))
        box = (slice(y0, y0 + bh), slice(x0, x0 + bw))
        depth[box] = rng.uniform(0.35, 1.0) + 0.05 * (u[box] - x0) / bw
    cx, cy, r = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(0.03, 0.1) * h
    depth[(u - cx) ** 2 + (v - cy) ** 2 < r**2] = np.nan
    x0, y0 = int(rng.integers(0, w - w // 8)), int(rng.integers(0, h - h // 8))
    depth[y0 : y0 + h // 8, x0 : x0 + w // 8] = 0.0
    depth += rng.normal(0.0, 0.002, depth.shape)
    depth[rng.random(depth.shape) < 0.03] = np.nan
    return (np.round(depth * 1000.0) / 1000.0).astype(np.float32)


def _random_transform(rng: np.random.Generator) -> np.ndarray:
    rotvec = rng.uniform(-1.5, 1.5, 3)
    t = (rng.choice([-1.0, 1.0]) * rng.uniform(0.01, 0.06), *rng.uniform(-0.005, 0.005, 2))
    return _transform(tuple(rotvec), t)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("case", list(CASES))
def test_the_kernel_matches_the_numpy_implementation(case: str, seed: int) -> None:
    depth_K, color_K, options = CASES[case]
    rng = np.random.default_rng([seed, len(case)])
    T = _random_transform(rng)
    depth = _scene(depth_K, rng)
    expected = _NumpyReference(depth_K, color_K, T, **options)(depth)
    # float64 input is registered as its float32 rounding, by both.
    got = DepthRegistration(depth_K, color_K, T, **options)(
        depth.astype(np.float64) if seed else depth
    )
    assert got.dtype == np.float32
    assert got.shape == (color_K.height, color_K.width)
    assert np.isfinite(expected).mean() > 0.2  # the scene lands on the colour image
    same = (got == expected) | (np.isnan(got) & np.isnan(expected))
    assert same.mean() >= 0.999, f"{(~same).sum()} of {same.size} pixels differ"
    finite = np.isfinite(got) & np.isfinite(expected)
    assert np.abs(got[finite] - expected[finite]).max() <= 1e-5


@pytest.mark.parametrize("baseline", [0.05, -0.05])
def test_the_kernel_keeps_the_nearest_depth_where_several_land(baseline: float) -> None:
    # A near and a far depth pixel of one row that land on the same colour pixels: with the
    # colour camera to the right (+x) the near one comes first in the depth image's order,
    # to the left it comes second. Either way the near one wins where they overlap.
    T = _transform((0.0, 0.0, 0.0), (baseline, 0.0, 0.0))
    reg = DepthRegistration(RS_DEPTH, RS_COLOR, T)
    near, far, u_far, v = 0.5, 2.0, 300, 240
    scale = RS_COLOR.fx / RS_DEPTH.fx
    # A point at depth z lands fx_c * t_x / z colour pixels off its pinhole position.
    x_far = scale * (u_far - RS_DEPTH.cx) + RS_COLOR.fx * baseline / far
    u_near = round(RS_DEPTH.cx + (x_far - RS_COLOR.fx * baseline / near) / scale)
    assert (u_near < u_far) == (baseline > 0)

    def alone(u: int, z: float) -> np.ndarray:
        depth = np.full((RS_DEPTH.height, RS_DEPTH.width), np.nan, np.float32)
        depth[v, u] = z
        return reg(depth)

    near_alone, far_alone = alone(u_near, near), alone(u_far, far)
    assert (np.isfinite(near_alone) & np.isfinite(far_alone)).any()
    depth = np.full((RS_DEPTH.height, RS_DEPTH.width), np.nan, np.float32)
    depth[v, u_near], depth[v, u_far] = near, far
    out = reg(depth)
    np.testing.assert_array_equal(out, np.where(np.isnan(near_alone), far_alone, near_alone))
    np.testing.assert_array_equal(out, _NumpyReference(RS_DEPTH, RS_COLOR, T)(depth))


def test_one_registration_serves_several_threads_at_once() -> None:
    rng = np.random.default_rng(7)
    reg = DepthRegistration(RS_DEPTH, RS_COLOR, _random_transform(rng))
    frames = [_scene(RS_DEPTH, rng) for _ in range(4)]
    serial = [reg(f) for f in frames]
    with ThreadPoolExecutor(4) as pool:
        threaded = list(pool.map(reg, frames * 4))
    for i, out in enumerate(threaded):
        np.testing.assert_array_equal(out, serial[i % 4])


def test_numba_is_imported_when_a_registration_is_built_not_before() -> None:
    code = textwrap.dedent(
        """
        import sys

        import numpy as np

        import vico.datasets
        from vico.datasets.depth_registration import DepthRegistration
        from vico.datasets.types import CameraIntrinsics

        assert "numba" not in sys.modules, "numba imported with vico.datasets"
        K = CameraIntrinsics(8, 6, 5.0, 5.0, 3.5, 2.5)
        out = DepthRegistration(K, K, np.eye(4))(np.full((6, 8), 1.25, np.float32))
        assert "numba" in sys.modules
        assert (out == np.float32(1.25)).all()
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr


# ----------------------------------------------------------------------------- reference
# The NumPy implementation of vico.datasets.depth_registration before the numba kernel
# (commit 4e55b6a), copied verbatim apart from the names, as an independent reference.

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]


def _ref_has_distortion(intrinsics: CameraIntrinsics) -> bool:
    return bool(intrinsics.distortion) and any(intrinsics.distortion)


def _ref_unit_rays(intrinsics: CameraIntrinsics, du: float, dv: float) -> F64:
    """``(2, h*w)`` normalized image coordinates of the points ``(u + du, v + dv)``."""
    h, w = intrinsics.height, intrinsics.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    u = u.ravel() + du
    v = v.ravel() + dv
    if _ref_has_distortion(intrinsics):
        pts = np.stack([u, v], axis=1).reshape(-1, 1, 2)
        undistorted = cv2.undistortPoints(
            pts, intrinsics.K, intrinsics.distortion_coefficients
        ).reshape(-1, 2)
        return np.ascontiguousarray(undistorted.T)
    return np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy])


class _NumpyReference:
    """The vectorized NumPy implementation ``DepthRegistration`` had before its numba kernel.

    Kept verbatim (renamed) as an independent reference: NumPy fancy assignment, z-buffer
    rounds until no entry is smaller than its pixel, ``cv2.projectPoints`` for a distorted
    colour camera.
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
        self._color_distorted = _ref_has_distortion(color_K)
        R, t = T[:3, :3], T[:3, 3]
        # Rays go straight to homogeneous colour pixels when the colour camera is a pinhole.
        M = R if self._color_distorted else color_K.K @ R
        m0 = t if self._color_distorted else color_K.K @ t
        n = depth_K.width * depth_K.height
        self._n = n

        def lift(xy: F64) -> F64:
            return M @ np.vstack([xy, np.ones((1, xy.shape[1]))])

        centre = lift(_ref_unit_rays(depth_K, 0.0, 0.0))
        if _ref_has_distortion(depth_K):
            corner_a = lift(_ref_unit_rays(depth_K, -0.5, -0.5))
            corner_b = lift(_ref_unit_rays(depth_K, 0.5, 0.5))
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
        _ref_settle(zbuf, base, zc)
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
                    _ref_settle(zbuf, idx[lower], zs[lower], written=False)
        out = zbuf[: self._dump].reshape(ch, cw).copy()
        np.copyto(out, np.nan, where=np.isinf(out))
        return out


def _ref_settle(zbuf: F32, idx: NDArray[np.intp], z: F32, *, written: bool = True) -> None:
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
