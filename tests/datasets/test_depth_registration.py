"""Depth registration to colour against analytic answers (planes, a box before a wall)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.ndimage import binary_dilation, binary_erosion
from scipy.spatial.transform import Rotation

from vico.datasets.depth_registration import DepthRegistration, register_depth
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
