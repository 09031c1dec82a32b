"""Depth images to optical-frame point clouds and normals, shared by the ICP-family and feature localizers.

Points are in the camera optical frame (z forward, x right, y down) [m]; invalid depth (NaN,
zero) and depth outside the range limits are dropped. Distorted intrinsics are undistorted once
per camera when the pixel rays are built.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.calibration import check_rigid
from vico.datasets.errors import DataError, LocalizerError
from vico.datasets.geometry import invert_pose, skew, so3_exp, so3_log
from vico.datasets.types import CameraIntrinsics, PoseEstimate, Status

from .base import LocalizerContext

__all__ = [
    "DepthProjector",
    "Motion",
    "OdometryFrame",
    "ProjectorCache",
    "check_intrinsics",
    "cloud_with_normals",
    "constant_velocity",
    "covariance_from_information",
    "normalized_rays",
    "open3d_threads",
    "require_intrinsics",
    "rigid",
    "rt_to_T",
    "stride_for_width",
]

F64 = NDArray[np.float64]

#: Distortion models OpenCV's ``undistortPoints`` understands (ROS names).
_PINHOLE_MODELS = frozenset({"plumb_bob", "rational_polynomial", "brown_conrady", ""})
_FISHEYE_MODELS = frozenset({"equidistant", "fisheye", "kannala_brandt"})
#: Widest field of view a pinhole camera can have and still be one [deg].
_MAX_FOV_DEG = 170.0


def check_intrinsics(intrinsics: CameraIntrinsics, source: str) -> CameraIntrinsics:
    """``intrinsics`` if a pinhole depth camera can have them, else a :class:`LocalizerError` naming ``source``.

    Rejected: a principal point outside the image, a field of view wider than 170 deg, an
    aspect ratio ``fx / fy`` beyond 1:4, distortion of a model OpenCV cannot undo.
    """
    K = intrinsics
    problem = None
    if not (0.0 <= K.cx < K.width and 0.0 <= K.cy < K.height):
        problem = (
            f"principal point ({K.cx:g}, {K.cy:g}) px lies outside the {K.width}x{K.height} image"
        )
    else:
        fov_x = math.degrees(2.0 * math.atan(0.5 * K.width / K.fx))
        fov_y = math.degrees(2.0 * math.atan(0.5 * K.height / K.fy))
        if max(fov_x, fov_y) > _MAX_FOV_DEG:
            problem = f"focal lengths fx = {K.fx:g}, fy = {K.fy:g} px give a {max(fov_x, fov_y):.0f} deg field of view"
        elif not 0.25 <= K.fx / K.fy <= 4.0:
            problem = (
                f"focal lengths fx = {K.fx:g}, fy = {K.fy:g} px differ by more than a factor 4"
            )
        elif any(K.distortion) and K.distortion_model not in _PINHOLE_MODELS | _FISHEYE_MODELS:
            problem = f"unsupported distortion model {K.distortion_model!r}"
    if problem is not None:
        msg = f"{source}: degenerate intrinsics: {problem}"
        raise LocalizerError(msg)
    return intrinsics


def require_intrinsics(context: LocalizerContext, name: str) -> CameraIntrinsics:
    """The log's camera intrinsics, checked by :func:`check_intrinsics`; a log without them is a :class:`LocalizerError`."""
    if context.intrinsics is None:
        msg = f"{context.source}: {name} needs the camera intrinsics (camera_info), and the log has none"
        raise LocalizerError(msg)
    return check_intrinsics(context.intrinsics, context.source)


def stride_for_width(image_width_px: int, cloud_width_px: int) -> int:
    """The pixel stride that subsamples an image ``image_width_px`` wide to about ``cloud_width_px`` columns."""
    return max(1, round(image_width_px / max(1, cloud_width_px)))


def normalized_rays(intrinsics: CameraIntrinsics, uv: ArrayLike) -> F64:
    """``(N, 2)`` normalized image coordinates ``(x/z, y/z)`` of the pixels ``uv`` ``(N, 2)`` [px], undistorted."""
    K = intrinsics
    pixels = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if not any(K.distortion):
        return np.column_stack([(pixels[:, 0] - K.cx) / K.fx, (pixels[:, 1] - K.cy) / K.fy])
    import cv2

    src = pixels.reshape(-1, 1, 2)
    if K.distortion_model in _FISHEYE_MODELS:
        d = np.zeros(4)
        d[: min(4, len(K.distortion))] = K.distortion[:4]
        out = cv2.fisheye.undistortPoints(src, K.K, d)
    else:
        out = cv2.undistortPoints(src, K.K, np.asarray(K.distortion, dtype=np.float64))
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


class DepthProjector:
    """Back-projects the depth images of one camera on a pixel grid subsampled by ``stride``.

    The grid holds pixels ``(u, v) = (j * stride, i * stride)``; their undistorted rays are
    computed once. Depth is the z coordinate in the optical frame [m].
    """

    def __init__(self, intrinsics: CameraIntrinsics, stride: int = 1) -> None:
        if stride < 1:
            msg = f"pixel stride must be at least 1, got {stride}"
            raise LocalizerError(msg)
        self.intrinsics = intrinsics
        self.stride = int(stride)
        v, u = np.mgrid[0 : intrinsics.height : stride, 0 : intrinsics.width : stride]
        self.shape = u.shape
        rays = normalized_rays(intrinsics, np.column_stack([u.ravel(), v.ravel()]))
        self._rx = rays[:, 0].reshape(self.shape)
        self._ry = rays[:, 1].reshape(self.shape)

    def subsample(self, depth_m: NDArray[np.float32]) -> NDArray[np.float32]:
        """The depth image on the grid (plain subsampling: no averaging across depth edges)."""
        if depth_m.shape != (self.intrinsics.height, self.intrinsics.width):
            msg = f"depth image {depth_m.shape} does not match the intrinsics {self.intrinsics.height}x{self.intrinsics.width}"
            raise LocalizerError(msg)
        s = self.stride
        return depth_m[::s, ::s] if s > 1 else depth_m

    def organized(
        self, depth_m: NDArray[np.float32], min_depth_m: float, max_depth_m: float
    ) -> F64:
        """``(h, w, 3)`` optical-frame points on the grid [m], NaN where depth is invalid or out of range."""
        z = self.subsample(depth_m).astype(np.float64)
        with np.errstate(invalid="ignore"):
            z[~((z >= min_depth_m) & (z <= max_depth_m))] = np.nan
        return np.stack([self._rx * z, self._ry * z, z], axis=-1)

    def points(self, depth_m: NDArray[np.float32], min_depth_m: float, max_depth_m: float) -> F64:
        """``(N, 3)`` optical-frame points [m] of the valid grid pixels with depth in ``[min, max]``, row-major."""
        z = self.subsample(depth_m)
        with np.errstate(invalid="ignore"):
            valid = (z >= min_depth_m) & (z <= max_depth_m)
        zv = z[valid].astype(np.float64)
        return np.column_stack([self._rx[valid] * zv, self._ry[valid] * zv, zv])


class ProjectorCache:
    """One :class:`DepthProjector` per camera, its grid stride chosen for ``cloud_width_px`` columns."""

    def __init__(self, cloud_width_px: int) -> None:
        self.cloud_width_px = cloud_width_px
        self._projectors: dict[CameraIntrinsics, DepthProjector] = {}

    def get(self, intrinsics: CameraIntrinsics) -> DepthProjector:
        projector = self._projectors.get(intrinsics)
        if projector is None:
            projector = DepthProjector(
                intrinsics, stride_for_width(intrinsics.width, self.cloud_width_px)
            )
            self._projectors[intrinsics] = projector
        return projector


def cloud_with_normals(
    points: F64, voxel_m: float, normal_radius_m: float, max_nn: int = 30
) -> tuple[F64, F64]:
    """Voxel-filtered points ``(M, 3)`` and unit normals ``(M, 3)`` fitted to their neighbours, facing the origin.

    ``points`` are in a camera frame [m]; each normal is the smallest principal axis of the
    points within ``normal_radius_m`` (at most ``max_nn``, Open3D's hybrid search), turned
    towards the camera centre. Points whose neighbourhood gives no normal are dropped.
    """
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if voxel_m > 0:
        cloud = cloud.voxel_down_sample(voxel_m)
    if len(cloud.points) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(normal_radius_m, max_nn))
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    out_points = np.asarray(cloud.points).copy()
    normals = np.asarray(cloud.normals).copy()
    ok = np.isfinite(normals).all(axis=1) & (np.linalg.norm(normals, axis=1) > 0.5)
    return out_points[ok], normals[ok]


def rigid(T: ArrayLike) -> F64:
    """``T`` with its rotation part projected back onto SO(3) (products of ICP steps drift off it)."""
    out = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(out[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1.0
        R = U @ Vt
    out[:3, :3] = R
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


@dataclass(slots=True)
class Motion:
    """The last two accepted poses of an odometry, for a constant-velocity prediction."""

    last: F64 | None = None
    delta: F64 | None = None  # T_prev^-1 T_last: the body-frame motion of the last step
    last_stamp_ns: int = 0
    step_ns: int = 0

    def accept(self, T_world_cam: F64, stamp_ns: int) -> None:
        if self.last is not None:
            self.delta = invert_pose(self.last) @ T_world_cam
            self.step_ns = stamp_ns - self.last_stamp_ns
        self.last = T_world_cam.copy()
        self.last_stamp_ns = stamp_ns

    def predict(self, stamp_ns: int) -> F64:
        """``T_world_cam`` at ``stamp_ns`` if the last body-frame velocity holds (the last pose if unknown)."""
        assert self.last is not None
        return constant_velocity(self.last, self.delta, self.step_ns, stamp_ns - self.last_stamp_ns)

    def unobserved_s(self, stamp_ns: int) -> float:
        """Seconds from the last accepted pose to ``stamp_ns`` (0 before the first)."""
        return 0.0 if self.last is None else (stamp_ns - self.last_stamp_ns) * 1e-9

    def body_rate(self) -> F64 | None:
        """The angular velocity [rad/s] in the camera (body) frame over the last step, or ``None``."""
        if self.last is None or self.delta is None or self.step_ns <= 0:
            return None
        return so3_log(self.delta[:3, :3]) / (self.step_ns * 1e-9)

    def velocity(self) -> tuple[F64, F64] | None:
        """``(v [m/s], omega [rad/s])`` in the world frame over the last step, or ``None``."""
        if self.last is None or self.delta is None or self.step_ns <= 0:
            return None
        dt = self.step_ns * 1e-9
        T_prev = self.last @ invert_pose(self.delta)
        v = (self.last[:3, 3] - T_prev[:3, 3]) / dt
        omega = T_prev[:3, :3] @ so3_log(self.delta[:3, :3]) / dt
        return v, omega


def rt_to_T(rvec: ArrayLike, tvec: ArrayLike) -> F64:
    """``T_cam_x`` of OpenCV's rotation vector and translation (``solvePnP``'s pose of ``x``)."""
    import cv2

    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))[0]
    T[:3, 3] = np.asarray(tvec, dtype=float).reshape(3)
    return T


def constant_velocity(T_world_last: F64, delta: F64 | None, step_ns: int, elapsed_ns: int) -> F64:
    """``T_world_last`` moved on by the body-frame step ``delta`` (taken over ``step_ns``) scaled to ``elapsed_ns``."""
    if delta is None or step_ns <= 0:
        return T_world_last.copy()
    scale = elapsed_ns / step_ns
    if abs(scale - 1.0) < 1e-9:
        return T_world_last @ delta
    step = np.eye(4)
    step[:3, :3] = so3_exp(scale * so3_log(delta[:3, :3]))
    step[:3, 3] = scale * delta[:3, 3]
    return T_world_last @ step


def covariance_from_information(information: F64) -> F64 | None:
    """The inverse of a 6x6 information matrix, symmetrized; ``None`` when it is singular (a degenerate scene)."""
    info = 0.5 * (information + information.T)
    if not np.isfinite(info).all():
        return None
    eigenvalues = np.linalg.eigvalsh(info)
    if eigenvalues[0] <= 1e-12 * max(float(eigenvalues[-1]), 1e-300):
        return None
    cov = np.linalg.inv(info)
    return 0.5 * (cov + cov.T)


@contextlib.contextmanager
def open3d_threads(threads: int) -> Iterator[None]:
    """Let Open3D use at most ``threads`` CPU threads inside the block, then restore its previous limit.

    One thread makes Open3D's parallel reductions sum in a fixed order, so results are
    bit-identical from run to run; ``0`` leaves Open3D's own choice.
    """
    if threads <= 0:
        yield
        return
    import open3d as o3d

    previous = int(o3d.utility.get_max_threads())
    o3d.utility.set_max_threads(int(threads))
    try:
        yield
    finally:
        o3d.utility.set_max_threads(previous)


@dataclass(frozen=True, slots=True, eq=False)
class OdometryFrame:
    """Where an odometry's own frame (its first camera frame) lies in the world.

    Odometry localizers track in their first camera frame; :meth:`estimate` reports a pose
    ``T_odom_cam`` as ``T_world_cam = T_world_odom T_odom_cam``: in the world frame when
    ``reset`` got an initial pose, in the odometry frame (``T_world_odom = I``) otherwise. Its
    covariance adds the initial pose's uncertainty, carried along the odometry.
    """

    T_world_odom: F64
    covariance: F64 | None = None  # of the initial pose, vico's parametrization
    in_world: bool = False

    @classmethod
    def from_initial(cls, initial: PoseEstimate | None) -> OdometryFrame:
        if initial is None:
            return cls(np.eye(4))
        try:
            T = check_rigid(initial.T_world_cam, "the initial pose")
        except DataError as exc:
            raise LocalizerError(str(exc)) from None
        cov = None if initial.covariance is None else np.asarray(initial.covariance, np.float64)
        if cov is not None and (cov.shape != (6, 6) or not np.isfinite(cov).all()):
            msg = "the initial pose's covariance is not a finite 6x6 matrix"
            raise LocalizerError(msg)
        return cls(T.copy(), cov, True)

    def estimate(
        self,
        stamp_ns: int,
        T_odom_cam: F64,
        covariance: F64 | None,
        velocity: tuple[F64, F64] | None = None,
        status: Status = Status.TRACKING,
    ) -> PoseEstimate:
        """The estimate (``TRACKING`` unless ``status`` says otherwise) of ``T_odom_cam`` (covariance and velocity in the odometry frame) in the report frame.

        With ``T = T0 T_od``: a position error ``dp_od`` becomes ``R0 dp_od`` and the body
        rotation error is unchanged; the initial pose's errors ``(dp0, dtheta0)`` add
        ``dp = dp0 - R0 [t_od]x dtheta0`` and ``dtheta = R_od^T dtheta0``.
        """
        T0 = self.T_world_odom
        R0 = T0[:3, :3]
        T = T0 @ T_odom_cam
        cov = None
        if covariance is not None:
            A = np.eye(6)
            A[:3, :3] = R0
            cov = A @ covariance @ A.T
        if self.covariance is not None:
            J = np.zeros((6, 6))
            J[:3, :3] = np.eye(3)
            J[:3, 3:] = -R0 @ skew(T_odom_cam[:3, 3])
            J[3:, 3:] = T_odom_cam[:3, :3].T
            carried = J @ self.covariance @ J.T
            cov = carried if cov is None else cov + carried
        if cov is not None:
            cov = 0.5 * (cov + cov.T)
        if velocity is not None:
            velocity = (R0 @ velocity[0], R0 @ velocity[1])
        return PoseEstimate(stamp_ns, T, cov, status, velocity)
