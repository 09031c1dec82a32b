"""``kiss-icp``: KISS-ICP (``kiss_icp.kiss_icp.KissICP``) on the depth clouds, tuned for indoor hand-held RGB-D.

The optical-frame cloud (z forward, x right, y down) is turned into KISS-ICP's sensor
convention (x forward, y left, z up) before ``register_frame`` and its poses are turned back, so
the output is ``T_world_cam`` of the camera optical frame. KISS-ICP reports no fit quality, so
vico checks each registration against the last accepted frame's points: the fraction of
points within KISS-ICP's own correspondence distance (3 sigma of its adaptive threshold) and
their point-to-plane residuals against the depth noise decide the frame, and the point-to-plane
information of those matches (normals from their neighbours) rejects degenerate geometry (a
plane leaves in-plane motion unobserved, which point-to-point matching would hide). The same
point-to-plane matches give the covariance. KISS-ICP minimizes point-to-point distances to the
sampled surface of its map; the Hessian of that objective, with each nearest point sliding
along the surface as the pose moves, is the point-to-plane one (Censi, "An accurate
closed-form estimate of ICP's covariance", ICRA 2007), taken cluster-robust
(:func:`~vico.localizers.icp.point_to_plane_covariance`). KISS-ICP's points also stick to the
map's samples, so its pose is not that objective's optimum: the Gauss-Newton step ``d`` from it
to the point-to-plane optimum is a bias, and the covariance is the mean-squared error
``Sigma + d d^T``. Pose ANEES on the synthetic slow-static / fast-static logs: point-to-point
``J^T J`` of fixed pairs (an identity block per point, as if every point fixed all three
translations) 2,243 / 8,430; point-to-plane white noise 128 / -; cluster-robust 20 / 70; with
the bias 5.6 / 16.

KISS-ICP's pipeline is run in two halves around the shared gates of :mod:`.odometry`: its
preprocessing, voxel filters and registration to its local map, then (accepted frames only)
its threshold, map and motion updates, so a rejected frame never enters its map. The guess is
vico's constant-velocity prediction (KISS-ICP's own at a constant frame rate, scaled by the
time elapsed when frames are dropped). The default range is 0.3-3 m: depth
noise grows with the square of the range (over 1.5 cm beyond 3 m for a Kinect-like sensor), and
with depth to 5 m its point-to-point registration drifted about nine times faster on the
synthetic slow-static log.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.types import RGBDFrame

from .base import LocalizerContext, Need, check_config
from .clouds import ProjectorCache, rigid
from .icp import point_to_plane_fit
from .odometry import Fit, Miss, OdometryLocalizer, RecoveryConfig, check_recovery_config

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
class KissIcpConfig(RecoveryConfig):
    """Settings of :class:`KissIcpLocalizer` and of the ``KISSConfig`` it builds."""

    cloud_width_px: int = doc(
        "depth is subsampled to about this many columns before KISS-ICP's voxel filter (stride 3 at 640x480)",
        default=213,
    )
    min_depth_m: float = doc("nearest depth used, also KISS-ICP's min_range [m]", default=0.3)
    max_depth_m: float = doc(
        "farthest depth used, also KISS-ICP's max_range (5 m drifts: far depth is noisy) [m]",
        default=3.0,
    )
    voxel_size_m: float = doc(
        "KISS-ICP mapping.voxel_size: map voxel; frames are filtered at 0.5x and registered at 1.5x [m]",
        default=0.025,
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
    min_points: int = doc("fewest valid depth points a frame must have", default=500)
    min_fitness: float = doc(
        "smallest accepted fraction of registered points near the previous frame's", default=0.5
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
            ),
            fractions=("min_fitness",),
            depth_range=True,
        )
        check_recovery_config(self)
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
    """The last accepted frame's points (odometry frame, KISS-ICP's 0.5-voxel filter), their
    k-d tree, normals and depth in that frame's camera."""

    points: F64
    tree: Any
    normals: F64
    depth_m: F64


@dataclass(slots=True)
class _Frame:
    frame_kiss: F64  # KISS-ICP's 0.5-voxel cloud of the frame (its map update), sensor frame
    source_kiss: F64  # its 1.5-voxel cloud (registered)


_NO_STAMPS = np.zeros(0)
_REFERENCE_STRIDE = 3  # no per-point stamps: no deskew


def _pose_kiss(T_odom_cam: F64) -> F64:
    """``T_odom_cam`` of the optical frame as a KISS-ICP pose (the inverse of :func:`kiss_to_optical`)."""
    C = np.eye(4)
    C[:3, :3] = R_OPTICAL_KISS
    return C.T @ T_odom_cam @ C


class KissIcpLocalizer(OdometryLocalizer[_Frame]):
    """KISS-ICP odometry on the depth clouds, reported in the camera optical frame.

    KISS-ICP's own pipeline (``KissICP.register_frame``: voxelize, align to the local map,
    then update the adaptive threshold, the map and the motion) is run in two halves around
    vico's gates: a frame enters KISS-ICP's map and moves its threshold only once accepted.
    """

    name: ClassVar[str] = "kiss-icp"
    description: ClassVar[str] = (
        "KISS-ICP point-to-point odometry on the depth clouds (no deskew, indoor ranges and voxel)"
    )
    Config: ClassVar[type[KissIcpConfig]] = KissIcpConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.DEPTH})
    config: KissIcpConfig

    def __init__(self, config: KissIcpConfig, context: LocalizerContext) -> None:
        self._kiss_config = kiss_config(config)
        self._projectors = ProjectorCache(config.cloud_width_px)
        super().__init__(config, context)

    def reset_reference(self) -> None:
        from kiss_icp.kiss_icp import KissICP

        self.kiss = KissICP(self._kiss_config)
        self._reference: _Reference | None = None

    def points(self, frame: RGBDFrame) -> F64:
        """The frame's optical-frame cloud [m] as given to KISS-ICP (before its frame change)."""
        if frame.depth_m is None:
            return np.zeros((0, 3))
        return self._projectors.get(frame.intrinsics).points(
            frame.depth_m, self.config.min_depth_m, self.config.max_depth_m
        )

    def prepare(self, frame: RGBDFrame) -> _Frame | Miss:
        if frame.depth_m is None:
            return Miss("no depth image")
        points = self.points(frame)
        if points.shape[0] < self.config.min_points:
            return Miss(f"{points.shape[0]} valid depth points", {"points": points.shape[0]})
        # KISS-ICP's own preprocessing (its range crop on the point norm), then its two voxel filters
        cloud = self.kiss.preprocessor.preprocess(optical_to_kiss(points), _NO_STAMPS, np.eye(4))
        source_kiss, frame_kiss = self.kiss.voxelize(cloud)
        return _Frame(np.asarray(frame_kiss), np.asarray(source_kiss))

    def _set_reference(self, prepared: _Frame, T_odom_cam: F64) -> None:
        from scipy.spatial import cKDTree

        # every third point of KISS-ICP's 0.5-voxel cloud: a plane every ~1.5 voxels is enough
        # for the point-to-plane check, and the normals cost a third
        cam = prepared.frame_kiss[::_REFERENCE_STRIDE] @ R_OPTICAL_KISS.T  # optical frame
        world = cam @ T_odom_cam[:3, :3].T + T_odom_cam[:3, 3]
        tree = cKDTree(world)
        self._reference = _Reference(world, tree, knn_normals(world, tree), cam[:, 2].copy())

    def start(self, prepared: _Frame) -> None:
        self.kiss.local_map.update(prepared.frame_kiss, np.eye(4))
        self.kiss.last_pose = np.eye(4)
        self.kiss.last_delta = np.eye(4)
        self._set_reference(prepared, np.eye(4))

    def register(self, prepared: _Frame, guess: F64, widen: float, variant: int = 0) -> Fit | Miss:
        kiss = self.kiss
        sigma = float(kiss.adaptive_threshold.get_threshold()) * widen
        guess_kiss = _pose_kiss(guess)
        pose_kiss = kiss.registration.align_points_to_map(
            points=prepared.source_kiss,
            voxel_map=kiss.local_map,
            initial_guess=guess_kiss,
            max_correspondance_distance=3.0 * sigma,
            kernel=sigma,
        )
        T = rigid(kiss_to_optical(pose_kiss))
        source = prepared.source_kiss @ R_OPTICAL_KISS.T  # optical frame
        reference = self._reference
        assert reference is not None
        world = source @ T[:3, :3].T + T[:3, 3]
        distance, index = reference.tree.query(world, distance_upper_bound=3.0 * sigma)
        inlier = np.isfinite(distance)
        n_in = int(inlier.sum())
        details: dict[str, Any] = {
            "points": int(world.shape[0]),
            "sigma_m": sigma,
            "pose_kiss": pose_kiss,
            "guess_kiss": guess_kiss,
        }
        if n_in < 6:
            return Miss(f"{n_in} points near the last accepted frame", details)
        matched = index[inlier]
        # point-to-plane sees what point-to-point hides (motion along a plane), and its
        # covariance is that of KISS-ICP's point-to-point objective on a sampled surface; but
        # KISS-ICP's pose is not the point-to-plane optimum of these matches (its points stick to
        # the map's samples): the step to that optimum is a bias of the reported pose (``bias``)
        return point_to_plane_fit(
            source[inlier],
            reference.points[matched],
            reference.normals[matched],
            T,
            n_in / max(1, world.shape[0]),
            self.noise,
            target_depth_m=reference.depth_m[matched],
            bias=True,
            **details,
        )

    def commit(self, prepared: _Frame, fit: Fit) -> bool:
        # the second half of KissICP.register_frame, for accepted frames only
        kiss = self.kiss
        pose_kiss = fit.details["pose_kiss"]
        kiss.adaptive_threshold.update_model_deviation(
            np.linalg.inv(fit.details["guess_kiss"]) @ pose_kiss
        )
        kiss.local_map.update(prepared.frame_kiss, pose_kiss)
        kiss.last_delta = np.linalg.inv(kiss.last_pose) @ pose_kiss
        kiss.last_pose = pose_kiss
        self._set_reference(prepared, fit.T_odom_cam)
        return True
