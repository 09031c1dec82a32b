"""``kiss-icp``: KISS-ICP (``kiss_icp.kiss_icp.KissICP``) on the depth clouds, tuned for indoor hand-held RGB-D.

The optical-frame cloud (z forward, x right, y down) is turned into KISS-ICP's sensor
convention (x forward, y left, z up) before ``register_frame`` and its poses are turned back, so
the output is ``T_world_cam`` of the camera optical frame. KISS-ICP reports no fit quality, so
vico checks each registration against the previous frame's registered points: the fraction of
points within KISS-ICP's own correspondence distance (3 sigma of its adaptive threshold) and
their RMSE decide ``TRACKING`` or ``LOST``, and the point-to-plane information of those matches
(normals from their neighbours) gives the covariance and rejects degenerate geometry (a plane
leaves in-plane motion unobserved, which point-to-point matching would hide).

KISS-ICP keeps its own map and constant-velocity model: a frame without enough valid depth is
not given to it (its state stays at the last frame), and a rejected frame is still part of its
map, as in KISS-ICP itself; vico only reports that frame ``LOST``. After ``max_lost_s`` without
an accepted frame the pose stays ``LOST`` until ``reset``. The default range is 0.3-3 m: depth
noise grows with the square of the range (over 1.5 cm beyond 3 m for a Kinect-like sensor), and
with depth to 5 m its point-to-point registration drifted about nine times faster on the
synthetic slow-static log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.types import PoseEstimate, RGBDFrame

from .base import LocalizerContext, Need, ReportFrame, check_config
from .clouds import (
    Motion,
    OdometryBase,
    OdometryFrame,
    ProjectorCache,
    covariance_from_information,
    require_intrinsics,
    rigid,
)
from .icp import point_to_plane_information

__all__ = [
    "R_OPTICAL_KISS",
    "KissIcpConfig",
    "KissIcpLocalizer",
    "kiss_config",
    "kiss_to_optical",
    "knn_normals",
    "optical_to_kiss",
    "smallest_eigenvectors",
]

F64 = NDArray[np.float64]

#: Rotation taking KISS-ICP sensor-frame vectors (x forward, y left, z up) to the optical frame
#: (x right, y down, z forward): ``p_optical = R_OPTICAL_KISS @ p_kiss``.
R_OPTICAL_KISS = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def optical_to_kiss(points_optical: F64) -> F64:
    """``(N, 3)`` optical-frame points in KISS-ICP's sensor frame (x forward, y left, z up)."""
    return np.ascontiguousarray(points_optical @ R_OPTICAL_KISS)


def kiss_to_optical(T_kiss0_kiss: F64) -> F64:
    """A KISS-ICP pose (sensor frame at its first scan to sensor frame now) as ``T_cam0_cam`` of the optical frame."""
    C = np.eye(4)
    C[:3, :3] = R_OPTICAL_KISS
    return C @ T_kiss0_kiss @ C.T


@dataclass(frozen=True)
class KissIcpConfig:
    """Settings of :class:`KissIcpLocalizer` and of the ``KISSConfig`` it builds."""

    cloud_width_px: int = doc(
        "depth is subsampled to about this many columns before KISS-ICP's voxel filter (stride 2 at 640x480)",
        default=320,
    )
    min_depth_m: float = doc("nearest depth used, also KISS-ICP's min_range [m]", default=0.3)
    max_depth_m: float = doc(
        "farthest depth used, also KISS-ICP's max_range (5 m drifts: far depth is noisy) [m]",
        default=3.0,
    )
    voxel_size_m: float = doc(
        "KISS-ICP mapping.voxel_size: map voxel; frames are filtered at 0.5x and registered at 1.5x [m]",
        default=0.04,
    )
    max_points_per_voxel: int = doc(
        "KISS-ICP mapping.max_points_per_voxel (20 for LiDAR; dense depth needs fewer)", default=5
    )
    initial_threshold_m: float = doc(
        "KISS-ICP adaptive_threshold.initial_threshold, scaled down from 2 m for hand-held motion [m]",
        default=0.1,
    )
    min_motion_m: float = doc(
        "KISS-ICP adaptive_threshold.min_motion_th: smaller model deviations do not update the threshold [m]",
        default=0.005,
    )
    max_iterations: int = doc("KISS-ICP registration.max_num_iterations", default=500)
    convergence: float = doc("KISS-ICP registration.convergence_criterion", default=1e-4)
    threads: int = doc(
        "KISS-ICP registration.max_num_threads (1: bit-identical results run to run; 0: automatic)",
        default=1,
    )
    max_lost_s: float = doc(
        "after this long without an accepted frame the pose is lost for good (until reset) [s]",
        default=0.25,
    )
    min_points: int = doc("fewest valid depth points a frame must have", default=500)
    min_fitness: float = doc(
        "smallest accepted fraction of registered points near the previous frame's", default=0.5
    )
    max_rmse_m: float = doc(
        "largest accepted RMSE of those point-to-point distances [m]", default=0.03
    )
    max_position_std_m: float = doc(
        "largest accepted position standard deviation (degenerate geometry) [m]", default=0.02
    )
    max_rotation_std_deg: float = doc(
        "largest accepted rotation standard deviation (degenerate geometry) [deg]", default=2.0
    )

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "cloud_width_px",
                "voxel_size_m",
                "max_points_per_voxel",
                "initial_threshold_m",
                "max_iterations",
                "convergence",
                "min_points",
                "max_lost_s",
                "max_rmse_m",
                "max_position_std_m",
                "max_rotation_std_deg",
            ),
            fractions=("min_fitness",),
            depth_range=True,
        )
        if self.min_motion_m < 0:
            msg = f"min_motion_m must be non-negative, got {self.min_motion_m}"
            raise LocalizerError(msg)
        if self.threads < 0:
            msg = f"threads must be 0 (automatic) or positive, got {self.threads}"
            raise LocalizerError(msg)


def kiss_config(config: KissIcpConfig) -> Any:
    """The ``kiss_icp.config.KISSConfig`` of ``config``: no deskew, ranges and voxel set explicitly."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.config.config import (
        AdaptiveThresholdConfig,
        DataConfig,
        MappingConfig,
        RegistrationConfig,
    )

    return KISSConfig(
        data=DataConfig(max_range=config.max_depth_m, min_range=config.min_depth_m, deskew=False),
        mapping=MappingConfig(
            voxel_size=config.voxel_size_m, max_points_per_voxel=config.max_points_per_voxel
        ),
        registration=RegistrationConfig(
            max_num_iterations=config.max_iterations,
            convergence_criterion=config.convergence,
            max_num_threads=config.threads,
        ),
        adaptive_threshold=AdaptiveThresholdConfig(
            initial_threshold=config.initial_threshold_m, min_motion_th=config.min_motion_m
        ),
    )


@dataclass(frozen=True, slots=True)
class Check:
    """vico's check of the last frame's KISS-ICP registration."""

    accepted: bool
    reason: str
    points: int = 0  # KISS-ICP's registered (source) points
    fitness: float = 0.0
    rmse_m: float = math.nan
    sigma_m: float = math.nan  # KISS-ICP's adaptive threshold


def smallest_eigenvectors(S: F64) -> F64:
    """Unit eigenvectors ``(N, 3)`` of the smallest eigenvalues of symmetric 3x3 matrices ``S`` ``(N, 3, 3)``.

    Closed form (the trigonometric solution of the characteristic cubic), then the largest cross
    product of two rows of ``S - lambda I``: several times faster than ``numpy.linalg.eigh`` on
    many small matrices. Isotropic matrices (no preferred direction) give ``(0, 0, 1)``.
    """
    q = np.trace(S, axis1=1, axis2=2) / 3.0
    p1 = S[:, 0, 1] ** 2 + S[:, 0, 2] ** 2 + S[:, 1, 2] ** 2
    p2 = (S[:, 0, 0] - q) ** 2 + (S[:, 1, 1] - q) ** 2 + (S[:, 2, 2] - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    safe = np.where(p > 0, p, 1.0)
    B = (S - q[:, None, None] * np.eye(3)) / safe[:, None, None]
    r = np.clip(np.linalg.det(B) / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    smallest = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    M = S - smallest[:, None, None] * np.eye(3)
    candidates = np.stack(
        [
            np.cross(M[:, 0], M[:, 1]),
            np.cross(M[:, 0], M[:, 2]),
            np.cross(M[:, 1], M[:, 2]),
        ],
        axis=1,
    )
    norms = np.linalg.norm(candidates, axis=2)
    best = np.argmax(norms, axis=1)
    rows = np.arange(S.shape[0])
    v = candidates[rows, best]
    length = norms[rows, best]
    out = np.zeros_like(v)
    out[:, 2] = 1.0
    ok = length > 1e-300
    out[ok] = v[ok] / length[ok, None]
    return out


def knn_normals(points: F64, tree: Any, k: int = 8) -> F64:
    """Unit normals ``(N, 3)`` of ``points`` (world frame): the smallest principal axis of each point's ``k`` nearest neighbours in ``tree``.

    Their sign is arbitrary (the point-to-plane information does not depend on it).
    """
    k = min(k, points.shape[0])
    _, index = tree.query(points, k=k)
    neighbours = points[index.reshape(points.shape[0], k)]
    centred = neighbours - neighbours.mean(axis=1, keepdims=True)
    return smallest_eigenvectors(np.matmul(centred.transpose(0, 2, 1), centred))


@dataclass(slots=True)
class _Reference:
    """The previous frame's registered points (world frame), their k-d tree and normals."""

    points: F64
    tree: Any
    normals: F64


class KissIcpLocalizer(OdometryBase):
    """KISS-ICP odometry on the depth clouds, reported in the camera optical frame."""

    name: ClassVar[str] = "kiss-icp"
    description: ClassVar[str] = (
        "KISS-ICP point-to-point odometry on the depth clouds (no deskew, indoor ranges and voxel)"
    )
    Config: ClassVar[type[KissIcpConfig]] = KissIcpConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.DEPTH})
    reports_in: ClassVar[ReportFrame] = ReportFrame.ODOMETRY

    def __init__(self, config: KissIcpConfig, context: LocalizerContext) -> None:
        self.config = config
        self.context = context
        require_intrinsics(context, self.name)
        self._kiss_config = kiss_config(config)
        self._projectors = ProjectorCache(config.cloud_width_px)
        self.reset()

    def reset(self, initial: PoseEstimate | None = None) -> None:
        from kiss_icp.kiss_icp import KissICP

        self.odometry_frame = OdometryFrame.from_initial(initial)
        self.kiss = KissICP(self._kiss_config)
        self._previous: _Reference | None = None
        self._motion = Motion()
        self._no_stamps = np.zeros(0)
        self.last_check: Check | None = None

    def points(self, frame: RGBDFrame) -> F64:
        """The frame's optical-frame cloud [m] as given to KISS-ICP (before its frame change)."""
        if frame.depth_m is None:
            return np.zeros((0, 3))
        return self._projectors.get(frame.intrinsics).points(
            frame.depth_m, self.config.min_depth_m, self.config.max_depth_m
        )

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        cfg = self.config
        gone = self._motion.lost_for_good(frame.stamp_ns, cfg.max_lost_s)
        if gone is not None:
            return self._lost(frame.stamp_ns, Check(False, gone))
        if frame.depth_m is None:
            return self._lost(frame.stamp_ns, Check(False, "no depth image"))
        points = self.points(frame)
        if points.shape[0] < cfg.min_points:
            return self._lost(frame.stamp_ns, Check(False, f"{points.shape[0]} valid depth points"))
        first = self._previous is None
        sigma = float(self.kiss.adaptive_threshold.get_threshold())
        _, source_kiss = self.kiss.register_frame(optical_to_kiss(points), self._no_stamps)
        T = rigid(kiss_to_optical(self.kiss.last_pose))  # T_odom_cam
        source = np.asarray(source_kiss) @ R_OPTICAL_KISS.T  # optical frame
        R, t = T[:3, :3], T[:3, 3]
        world = source @ R.T + t
        from scipy.spatial import cKDTree

        tree = cKDTree(world)
        previous, self._previous = self._previous, _Reference(world, tree, knn_normals(world, tree))
        if first:
            T = np.eye(4)  # KISS-ICP's first pose is the identity: the odometry frame, exactly
            self._motion.accept(T, frame.stamp_ns)
            self.last_check = Check(True, "", source.shape[0], 1.0, 0.0, sigma)
            return self.odometry_frame.estimate(frame.stamp_ns, T, None)
        assert previous is not None
        return self._checked(frame.stamp_ns, T, source, world, previous, sigma)

    def _checked(
        self, stamp_ns: int, T: F64, source: F64, world: F64, previous: _Reference, sigma: float
    ) -> PoseEstimate:
        cfg = self.config
        max_distance = 3.0 * sigma  # KISS-ICP's correspondence distance
        distance, index = previous.tree.query(world, distance_upper_bound=max_distance)
        inlier = np.isfinite(distance)
        n_in = int(inlier.sum())
        fitness = n_in / max(1, world.shape[0])
        rmse = float(np.sqrt(np.mean(distance[inlier] ** 2))) if n_in else math.inf
        values = {"points": int(world.shape[0]), "fitness": fitness, "rmse_m": rmse}
        if fitness < cfg.min_fitness or n_in < 6:
            return self._lost(
                stamp_ns, Check(False, f"fitness {fitness:.2f}", sigma_m=sigma, **values)
            )
        if rmse > cfg.max_rmse_m:
            return self._lost(
                stamp_ns, Check(False, f"RMSE {rmse * 1e3:.1f} mm", sigma_m=sigma, **values)
            )
        matched = index[inlier]
        information, _ = point_to_plane_information(
            source[inlier], previous.points[matched], previous.normals[matched], T
        )
        cov = covariance_from_information(information)
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if cov is not None else None
        if (
            cov is None
            or std is None
            or std[:3].max() > cfg.max_position_std_m
            or math.degrees(std[3:].max()) > cfg.max_rotation_std_deg
        ):
            return self._lost(
                stamp_ns, Check(False, "degenerate geometry", sigma_m=sigma, **values)
            )
        self._motion.accept(T, stamp_ns)
        self.last_check = Check(True, "", sigma_m=sigma, **values)
        return self.odometry_frame.estimate(stamp_ns, T, cov, self._motion.velocity())

    def _lost(self, stamp_ns: int, check: Check) -> PoseEstimate:
        self.last_check = check
        self._motion.forget_velocity()
        return PoseEstimate.lost(stamp_ns)
