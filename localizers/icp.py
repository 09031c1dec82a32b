"""``p2plane``: Open3D point-to-plane ICP of each depth frame against a local map of recent keyframes (the NICP role).

Each frame's depth is subsampled to about ``cloud_width_px`` columns, back-projected, thinned
evenly to ``max_points`` and registered by Open3D's ``registration_icp`` (point-to-plane, Tukey
kernel) to the merged clouds of the last ``keyframes`` keyframes (voxel-filtered, normals
fitted to each point's neighbours), starting from a constant-velocity prediction, coarse to
fine: the correspondence distance starts at ``coarse_factor`` times ``max_correspondence_m``
and halves each stage down to it (a hand-held camera turning at 1 rad/s moves a surface 2 m
away by 7 cm between two 30 Hz frames, more when frames are dropped). The fraction of frame
points with a match, the point-to-plane residuals against the depth noise of the sensor and
the conditioning of their point-to-plane information decide the frame (the shared gates of
:mod:`.odometry`, which judge the white-noise inverse of that information); the reported
covariance is its cluster-robust counterpart (:func:`point_to_plane_covariance`: neighbouring
residuals are not independent). The map lives in the odometry frame (the first camera frame);
:class:`~vico.localizers.clouds.OdometryFrame` reports in the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.geometry import so3_log
from vico.datasets.types import RGBDFrame

from .base import Need, check_config
from .clouds import (
    ProjectorCache,
    cloud_with_normals,
    open3d_threads,
    rigid,
)
from .depth_noise import DepthNoise, noise_ratio
from .odometry import Fit, Miss, OdometryLocalizer, RecoveryConfig, check_recovery_config
from .uncertainty import image_tiles, registration_covariances

__all__ = [
    "P2PlaneConfig",
    "P2PlaneLocalizer",
    "point_to_plane_covariance",
    "point_to_plane_fit",
    "point_to_plane_information",
    "point_to_plane_jacobian",
    "point_to_plane_residuals",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class P2PlaneConfig(RecoveryConfig):
    """Settings of :class:`P2PlaneLocalizer` (lengths in metres, angles in degrees)."""

    cloud_width_px: int = doc(
        "depth is subsampled to about this many columns (stride 4 at 640x480)", default=160
    )
    min_depth_m: float = doc("nearest depth used [m]", default=0.3)
    max_depth_m: float = doc("farthest depth used [m]", default=5.0)
    voxel_m: float = doc(
        "voxel of the frame cloud registered to the map (0: none, raw depth points) [m]",
        default=0.0,
    )
    max_points: int = doc(
        "at most this many frame points are registered (evenly thinned after the voxel filter)",
        default=2500,
    )
    map_voxel_m: float = doc("voxel of the merged keyframe map [m]", default=0.02)
    max_correspondence_m: float = doc(
        "largest point-to-point distance of an ICP correspondence at the finest stage [m]",
        default=0.05,
    )
    coarse_factor: float = doc(
        "the first ICP stage searches this many times farther (halving each stage; 1: one stage)",
        default=4.0,
    )
    normal_radius_m: float = doc(
        "radius of the neighbourhood a normal is fitted to [m]", default=0.08
    )
    tukey_k_m: float = doc("Tukey kernel width of the point-to-plane residual [m]", default=0.03)
    max_iterations: int = doc("ICP iterations at the finest stage", default=15)
    keyframes: int = doc("keyframes in the local map", default=5)
    keyframe_distance_m: float = doc("camera travel that makes a new keyframe [m]", default=0.10)
    keyframe_angle_deg: float = doc("camera rotation that makes a new keyframe [deg]", default=10.0)
    keyframe_fitness: float = doc("a fitness below this makes a new keyframe", default=0.85)
    min_points: int = doc("fewest valid depth points a frame must have", default=500)
    min_fitness: float = doc("smallest accepted fraction of frame points with a match", default=0.5)
    min_inliers: int = doc("fewest accepted correspondences", default=200)
    threads: int = doc(
        "Open3D CPU threads (1: bit-identical results run to run; 0: Open3D's choice)", default=1
    )

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "cloud_width_px",
                "max_points",
                "map_voxel_m",
                "max_correspondence_m",
                "tukey_k_m",
                "normal_radius_m",
                "max_iterations",
                "keyframes",
                "keyframe_distance_m",
                "keyframe_angle_deg",
                "min_points",
                "min_inliers",
            ),
            fractions=("min_fitness", "keyframe_fitness"),
            depth_range=True,
        )
        check_recovery_config(self)
        if not self.coarse_factor >= 1.0:
            msg = f"coarse_factor must be at least 1, got {self.coarse_factor}"
            raise LocalizerError(msg)
        if not self.voxel_m >= 0:
            msg = f"voxel_m must be 0 (no voxel filter) or positive, got {self.voxel_m}"
            raise LocalizerError(msg)
        if self.threads < 0:
            msg = f"threads must be 0 (Open3D's choice) or positive, got {self.threads}"
            raise LocalizerError(msg)

    def stages(self, widen: float) -> list[float]:
        """Correspondence distances of the ICP stages, coarse to fine [m]."""
        fine = self.max_correspondence_m * widen
        out = [fine]
        while out[-1] * 2.0 <= fine * self.coarse_factor * (1 + 1e-9):
            out.append(out[-1] * 2.0)
        return out[::-1]


@dataclass(slots=True)
class _Keyframe:
    points_world: F64
    normals_world: F64
    T_world_cam: F64


def point_to_plane_information(
    source_cam: F64, target_world: F64, normals_world: F64, T_world_cam: F64
) -> tuple[F64, float]:
    """Gauss-Newton information of point-to-plane residuals over vico's ``[position, body rotation]``.

    Residual ``r_i = n_i . (R p_i + t - q_i)`` for frame points ``p_i`` (camera frame) matched
    to map points ``q_i`` with normals ``n_i`` (world frame). With ``t' = t + dp`` and
    ``R' = R exp(dtheta)``, ``dr/ddp = n_i`` and ``dr/ddtheta = p_i x (R^T n_i)``. Returns
    ``J^T J / sigma^2`` with ``sigma^2`` the residual variance, and ``sigma`` [m].
    """
    J, r = point_to_plane_jacobian(source_cam, target_world, normals_world, T_world_cam)
    sigma = _residual_sigma(r)
    return (J.T @ J) / (sigma * sigma), sigma


def _residual_sigma(r: F64) -> float:
    """The residuals' standard deviation [m] over ``N - 6`` degrees of freedom (at least 1e-6)."""
    return math.sqrt(max(float(r @ r) / max(1, r.shape[0] - 6), 1e-12))


def point_to_plane_jacobian(
    source_cam: F64, target_world: F64, normals_world: F64, T_world_cam: F64
) -> tuple[F64, F64]:
    """The Jacobian ``J`` (N, 6) over vico's ``[position, body rotation]`` and the residuals
    ``r`` (N,) [m] of point-to-plane matches (see :func:`point_to_plane_information`)."""
    r = point_to_plane_residuals(source_cam, target_world, normals_world, T_world_cam)
    # rows: [n_i, p_i x (R^T n_i)]
    J = np.hstack([normals_world, np.cross(source_cam, normals_world @ T_world_cam[:3, :3])])
    return J, r


def point_to_plane_covariance(
    source_cam: F64, target_world: F64, normals_world: F64, T_world_cam: F64
) -> F64 | None:
    """Covariance of a point-to-plane registration over vico's ``[position, body rotation]``:
    the cluster-robust sandwich of its residuals over 8 x 8 tiles of the frame points' image
    (:func:`~vico.localizers.uncertainty.registration_covariances`), ``None`` when singular."""
    J, r = point_to_plane_jacobian(source_cam, target_world, normals_world, T_world_cam)
    both = _covariances(source_cam, J, r)
    return None if both is None else both[1]


def _covariances(source_cam: F64, J: F64, r: F64) -> tuple[F64, F64] | None:
    """White and robust covariance, the frame points clustered in image tiles."""
    z = source_cam[:, 2]  # valid depths: z > 0
    tiles = image_tiles(source_cam[:, 0] / z, source_cam[:, 1] / z)
    return registration_covariances(J, r, tiles, min_variance=1e-12)


def point_to_plane_residuals(
    source_cam: F64, target_world: F64, normals_world: F64, T_world_cam: F64
) -> F64:
    """``r_i = n_i . (R p_i + t - q_i)`` [m] of frame points ``p_i`` matched to ``q_i``, ``n_i``."""
    R = T_world_cam[:3, :3]
    t = T_world_cam[:3, 3]
    return np.einsum("ij,ij->i", normals_world, source_cam @ R.T + t - target_world)


def point_to_plane_fit(
    source_cam: F64,
    target_world: F64,
    normals_world: F64,
    T_world_cam: F64,
    fitness: float,
    noise: DepthNoise,
    *,
    target_depth_m: F64 | None = None,
    bias: bool = False,
    **details: Any,
) -> Fit:
    """The :class:`Fit` of a point-to-plane registration from its correspondences.

    ``covariance`` is the white-noise inverse of :func:`point_to_plane_information` (the
    geometry the gates judge), ``error`` the reported :func:`point_to_plane_covariance`. The
    residuals are judged against the depth noise of the frame points' depth and
    ``target_depth_m`` (default: the frame points' depth again, the same surface seen from
    nearby viewpoints). With ``bias`` the pose is another objective's answer, not this one's
    optimum: the Gauss-Newton step ``d`` to that optimum is a bias, and ``error`` is the
    mean-squared error ``covariance + d d^T``.
    """
    J, r = point_to_plane_jacobian(source_cam, target_world, normals_world, T_world_cam)
    z = source_cam[:, 2]
    ratio = noise_ratio(r, z, z if target_depth_m is None else target_depth_m, noise)
    details = {**details, "inlier_rmse_m": _residual_sigma(r), "inliers": int(r.shape[0])}
    both = _covariances(source_cam, J, r)
    if both is None:
        return Fit(T_world_cam, None, fitness, ratio, details)
    white, error = both
    if bias:
        d = np.linalg.solve(J.T @ J, -(J.T @ r))
        error = error + np.outer(d, d)
    return Fit(T_world_cam, white, fitness, ratio, details, error)


@dataclass(slots=True)
class _Frame:
    organized: F64  # (h, w, 3) optical-frame points on the grid, NaN invalid
    source: Any  # open3d.geometry.PointCloud of the thinned frame points
    points: int


class P2PlaneLocalizer(OdometryLocalizer[_Frame]):
    """Point-to-plane ICP odometry against a local keyframe map (Open3D)."""

    name: ClassVar[str] = "p2plane"
    description: ClassVar[str] = (
        "Open3D point-to-plane ICP, frame to a local map of recent keyframes (the NICP role)"
    )
    Config: ClassVar[type[P2PlaneConfig]] = P2PlaneConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.DEPTH})
    config: P2PlaneConfig

    def __init__(self, config: P2PlaneConfig, context: Any) -> None:
        self._projectors = ProjectorCache(config.cloud_width_px)
        super().__init__(config, context)

    def reset_reference(self) -> None:
        self._keyframes: list[_Keyframe] = []
        self._map: Any = None  # open3d.geometry.PointCloud with normals, odometry frame

    def threads(self) -> Any:
        return open3d_threads(self.config.threads)

    def prepare(self, frame: RGBDFrame) -> _Frame | Miss:
        import open3d as o3d

        cfg = self.config
        if frame.depth_m is None:
            return Miss("no depth image")
        organized = self._projectors.get(frame.intrinsics).organized(
            frame.depth_m, cfg.min_depth_m, cfg.max_depth_m
        )
        valid = np.isfinite(organized[..., 2])
        n_valid = int(valid.sum())
        if n_valid < cfg.min_points:
            return Miss(f"{n_valid} valid depth points", {"points": n_valid})
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(organized[valid]))
        if cfg.voxel_m > 0:
            source = source.voxel_down_sample(cfg.voxel_m)
        n_source = len(source.points)
        if n_source > cfg.max_points:
            step = n_source / cfg.max_points
            source = source.select_by_index(
                np.floor(np.arange(cfg.max_points) * step).astype(np.int64).tolist()
            )
            n_source = len(source.points)
        return _Frame(organized, source, n_source)

    def start(self, prepared: _Frame) -> None:
        self._insert_keyframe(prepared.organized, np.eye(4))

    def register(self, prepared: _Frame, guess: F64, widen: float, variant: int = 0) -> Fit | Miss:
        import open3d as o3d

        cfg = self.config
        reg = o3d.pipelines.registration
        T = guess
        stages = cfg.stages(widen)
        result = None
        for i, distance in enumerate(stages):
            last = i == len(stages) - 1
            # the kernel widens with the search, or the coarse stages could not pull
            k = cfg.tukey_k_m * distance / stages[-1]
            estimation = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=k))
            result = reg.registration_icp(
                prepared.source,
                self._map,
                distance,
                T,
                estimation,
                reg.ICPConvergenceCriteria(
                    relative_fitness=1e-6,
                    relative_rmse=1e-6,
                    max_iteration=cfg.max_iterations if last else max(5, cfg.max_iterations // 2),
                ),
            )
            T = result.transformation
        assert result is not None
        T = rigid(T)
        corr = np.asarray(result.correspondence_set, dtype=np.int64).reshape(-1, 2)
        details: dict[str, Any] = {"points": prepared.points, "inliers": int(corr.shape[0])}
        if corr.shape[0] < cfg.min_inliers:
            return Miss(f"{corr.shape[0]} correspondences", details)
        src = np.asarray(prepared.source.points)[corr[:, 0]]
        tgt = np.asarray(self._map.points)[corr[:, 1]]
        nrm = np.asarray(self._map.normals)[corr[:, 1]]
        return point_to_plane_fit(
            src, tgt, nrm, T, float(result.fitness), self.noise, points=prepared.points
        )

    def commit(self, prepared: _Frame, fit: Fit) -> bool:
        cfg = self.config
        T = fit.T_odom_cam
        rel = np.linalg.solve(self._keyframes[-1].T_world_cam, T)
        new_kf = (
            float(np.linalg.norm(rel[:3, 3])) > cfg.keyframe_distance_m
            or math.degrees(float(np.linalg.norm(so3_log(rel[:3, :3])))) > cfg.keyframe_angle_deg
            or fit.fitness < cfg.keyframe_fitness
        )
        if new_kf:
            self._insert_keyframe(prepared.organized, T)
        return new_kf

    def _insert_keyframe(self, organized: F64, T_world_cam: F64) -> None:
        import open3d as o3d

        cfg = self.config
        R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
        points, normals = cloud_with_normals(
            organized[np.isfinite(organized[..., 2])], cfg.map_voxel_m, cfg.normal_radius_m
        )
        self._keyframes.append(_Keyframe(points @ R.T + t, normals @ R.T, T_world_cam.copy()))
        del self._keyframes[: -cfg.keyframes]
        cloud = o3d.geometry.PointCloud(
            o3d.utility.Vector3dVector(np.vstack([k.points_world for k in self._keyframes]))
        )
        cloud.normals = o3d.utility.Vector3dVector(
            np.vstack([k.normals_world for k in self._keyframes])
        )
        cloud = cloud.voxel_down_sample(cfg.map_voxel_m)
        norms = np.linalg.norm(np.asarray(cloud.normals), axis=1)
        keep = norms > 0.5  # normals of different keyframes that disagree: no reliable plane
        cloud = cloud.select_by_index(np.flatnonzero(keep).tolist())
        cloud.normalize_normals()
        self._map = cloud
