"""``p2plane``: Open3D point-to-plane ICP of each depth frame against a local map of recent keyframes (the NICP role).

Each frame's depth is subsampled to about ``cloud_width_px`` columns, back-projected, thinned
evenly to ``max_points`` and registered by Open3D's ``registration_icp`` (point-to-plane, Tukey
kernel) to the merged clouds of the last ``keyframes`` keyframes (voxel-filtered, normals
fitted to each point's neighbours), starting from a constant-velocity prediction. The fitness,
the inlier count, the point-to-plane RMSE of the inliers and the conditioning of their
point-to-plane information matrix decide ``TRACKING`` or ``LOST``; the covariance is the inverse
of that information matrix (residual variance included). The map lives in the odometry frame
(the first camera frame); :class:`~vico.localizers.clouds.OdometryFrame` reports in the world.

After a ``LOST`` frame the map is kept and frozen: the next frames are registered from the last
accepted pose with zero velocity (and twice the correspondence distance) until one is accepted;
after ``max_lost_s`` without an accepted frame the camera may be anywhere, and the pose stays
``LOST`` until ``reset``.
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
from vico.datasets.types import PoseEstimate, RGBDFrame

from .base import LocalizerContext, Need, ReportFrame, check_config
from .clouds import (
    Motion,
    OdometryBase,
    OdometryFrame,
    ProjectorCache,
    cloud_with_normals,
    covariance_from_information,
    open3d_threads,
    require_intrinsics,
    rigid,
)

__all__ = ["P2PlaneConfig", "P2PlaneLocalizer", "Registration", "point_to_plane_information"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class P2PlaneConfig:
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
        "largest point-to-point distance of an ICP correspondence [m]", default=0.05
    )
    normal_radius_m: float = doc(
        "radius of the neighbourhood a normal is fitted to [m]", default=0.08
    )
    tukey_k_m: float = doc("Tukey kernel width of the point-to-plane residual [m]", default=0.03)
    max_iterations: int = doc("ICP iterations per frame", default=15)
    keyframes: int = doc("keyframes in the local map", default=5)
    keyframe_distance_m: float = doc("camera travel that makes a new keyframe [m]", default=0.10)
    keyframe_angle_deg: float = doc("camera rotation that makes a new keyframe [deg]", default=10.0)
    keyframe_fitness: float = doc("a fitness below this makes a new keyframe", default=0.85)
    max_lost_s: float = doc(
        "after this long without an accepted frame the pose is lost for good (until reset) [s]",
        default=0.25,
    )
    min_points: int = doc("fewest valid depth points a frame must have", default=500)
    min_fitness: float = doc("smallest accepted fraction of frame points with a match", default=0.5)
    max_rmse_m: float = doc("largest accepted point-to-plane RMSE of the inliers [m]", default=0.02)
    min_inliers: int = doc("fewest accepted correspondences", default=200)
    max_position_std_m: float = doc(
        "largest accepted position standard deviation (degenerate geometry) [m]", default=0.02
    )
    max_rotation_std_deg: float = doc(
        "largest accepted rotation standard deviation (degenerate geometry) [deg]", default=2.0
    )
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
                "max_lost_s",
                "max_rmse_m",
                "min_inliers",
                "max_position_std_m",
                "max_rotation_std_deg",
            ),
            fractions=("min_fitness", "keyframe_fitness"),
            depth_range=True,
        )
        if not self.voxel_m >= 0:
            msg = f"voxel_m must be 0 (no voxel filter) or positive, got {self.voxel_m}"
            raise LocalizerError(msg)
        if self.threads < 0:
            msg = f"threads must be 0 (Open3D's choice) or positive, got {self.threads}"
            raise LocalizerError(msg)


@dataclass(frozen=True, slots=True)
class Registration:
    """What the last frame's registration measured."""

    accepted: bool
    reason: str  # why it was rejected ("" when accepted)
    points: int = 0  # frame points after voxel filtering
    fitness: float = 0.0
    inlier_rmse_m: float = math.nan  # point-to-plane residual RMSE of the correspondences
    inliers: int = 0
    keyframes: int = 0
    new_keyframe: bool = False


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
    R = T_world_cam[:3, :3]
    t = T_world_cam[:3, 3]
    r = np.einsum("ij,ij->i", normals_world, source_cam @ R.T + t - target_world)
    m = normals_world @ R  # rows: R^T n_i
    J = np.hstack([normals_world, np.cross(source_cam, m)])
    dof = max(1, r.shape[0] - 6)
    sigma2 = float(r @ r) / dof
    sigma2 = max(sigma2, 1e-12)
    return (J.T @ J) / sigma2, math.sqrt(sigma2)


class P2PlaneLocalizer(OdometryBase):
    """Point-to-plane ICP odometry against a local keyframe map (Open3D)."""

    name: ClassVar[str] = "p2plane"
    description: ClassVar[str] = (
        "Open3D point-to-plane ICP, frame to a local map of recent keyframes (the NICP role)"
    )
    Config: ClassVar[type[P2PlaneConfig]] = P2PlaneConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.DEPTH})
    reports_in: ClassVar[ReportFrame] = ReportFrame.ODOMETRY

    def __init__(self, config: P2PlaneConfig, context: LocalizerContext) -> None:
        self.config = config
        self.context = context
        require_intrinsics(context, self.name)
        self._projectors = ProjectorCache(config.cloud_width_px)
        self.reset()

    # -- Localizer protocol
    def reset(self, initial: PoseEstimate | None = None) -> None:
        self.odometry_frame = OdometryFrame.from_initial(initial)
        self._keyframes: list[_Keyframe] = []
        self._map: Any = None  # open3d.geometry.PointCloud with normals, odometry frame
        self._motion = Motion()
        self._lost_since_accept = False
        self.last_registration: Registration | None = None

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        with open3d_threads(self.config.threads):
            return self._update(frame)

    # -- internals
    def _reject(self, stamp_ns: int, reason: str, **values: Any) -> PoseEstimate:
        self.last_registration = Registration(
            False, reason, keyframes=len(self._keyframes), **values
        )
        self._motion.forget_velocity()
        self._lost_since_accept = True
        return PoseEstimate.lost(stamp_ns)

    def _update(self, frame: RGBDFrame) -> PoseEstimate:
        import open3d as o3d

        cfg = self.config
        gone = self._motion.lost_for_good(frame.stamp_ns, cfg.max_lost_s)
        if gone is not None:
            return self._reject(frame.stamp_ns, gone)
        if frame.depth_m is None:
            return self._reject(frame.stamp_ns, "no depth image")
        organized = self._projectors.get(frame.intrinsics).organized(
            frame.depth_m, cfg.min_depth_m, cfg.max_depth_m
        )
        valid = np.isfinite(organized[..., 2])
        if int(valid.sum()) < cfg.min_points:
            return self._reject(frame.stamp_ns, f"{int(valid.sum())} valid depth points")
        if self._map is None:
            T = np.eye(4)  # the odometry frame is the first camera frame
            self._insert_keyframe(organized, T)
            self._motion.accept(T, frame.stamp_ns)
            self.last_registration = Registration(
                True, "", int(valid.sum()), 1.0, 0.0, 0, len(self._keyframes), True
            )
            return self.odometry_frame.estimate(frame.stamp_ns, T, None)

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
        guess = self._motion.predict(frame.stamp_ns)
        max_corr = cfg.max_correspondence_m * (2.0 if self._lost_since_accept else 1.0)
        reg = o3d.pipelines.registration
        result = reg.registration_icp(
            source,
            self._map,
            max_corr,
            guess,
            reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=cfg.tukey_k_m)),
            reg.ICPConvergenceCriteria(
                relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=cfg.max_iterations
            ),
        )
        T = rigid(result.transformation)
        corr = np.asarray(result.correspondence_set, dtype=np.int64).reshape(-1, 2)
        values: dict[str, Any] = {
            "points": n_source,
            "fitness": float(result.fitness),
            "inliers": int(corr.shape[0]),
        }
        if corr.shape[0] < cfg.min_inliers:
            return self._reject(frame.stamp_ns, f"{corr.shape[0]} correspondences", **values)
        if result.fitness < cfg.min_fitness:
            return self._reject(frame.stamp_ns, f"fitness {result.fitness:.2f}", **values)
        src = np.asarray(source.points)[corr[:, 0]]
        tgt = np.asarray(self._map.points)[corr[:, 1]]
        nrm = np.asarray(self._map.normals)[corr[:, 1]]
        information, sigma = point_to_plane_information(src, tgt, nrm, T)
        values["inlier_rmse_m"] = sigma
        if sigma > cfg.max_rmse_m:
            return self._reject(
                frame.stamp_ns, f"point-to-plane RMSE {sigma * 1e3:.1f} mm", **values
            )
        cov = covariance_from_information(information)
        if cov is None:
            return self._reject(frame.stamp_ns, "degenerate geometry", **values)
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        if std[:3].max() > cfg.max_position_std_m or math.degrees(std[3:].max()) > (
            cfg.max_rotation_std_deg
        ):
            return self._reject(frame.stamp_ns, "degenerate geometry", **values)

        self._motion.accept(T, frame.stamp_ns)
        self._lost_since_accept = False
        last_kf = self._keyframes[-1].T_world_cam
        rel = np.linalg.solve(last_kf, T)
        new_kf = (
            float(np.linalg.norm(rel[:3, 3])) > cfg.keyframe_distance_m
            or math.degrees(float(np.linalg.norm(so3_log(rel[:3, :3])))) > cfg.keyframe_angle_deg
            or result.fitness < cfg.keyframe_fitness
        )
        if new_kf:
            self._insert_keyframe(organized, T)
        self.last_registration = Registration(
            True, "", keyframes=len(self._keyframes), new_keyframe=new_kf, **values
        )
        return self.odometry_frame.estimate(frame.stamp_ns, T, cov, self._motion.velocity())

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
