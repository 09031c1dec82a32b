"""``rgbd-odometry``: Open3D's tensor multi-scale RGB-D odometry of each frame against the current keyframe.

Each frame is downsampled to about ``image_width_px`` columns (colour by area, depth by
edge-aware 2x2 block means) and registered to the keyframe with
``open3d.t.pipelines.odometry.rgbd_odometry_multi_scale`` (point-to-plane or hybrid, as
configured), from a constant-velocity prediction. vico then checks the result geometrically
on the keyframe's vertex and normal maps (projective association, as the odometry itself):
the fraction of frame pixels with a match, their point-to-plane RMSE and the conditioning of
the point-to-plane information decide ``TRACKING`` or ``LOST``, and that information gives the
covariance. A frame that moved far enough from its keyframe, or matched too little of it,
becomes the next keyframe.

After a ``LOST`` frame the keyframe is kept and the next frames are registered to it from the
last accepted pose with zero velocity, until one is accepted; after ``max_lost_s`` without an
accepted frame the pose stays ``LOST`` until ``reset``. Colour is decoded for every method (the
class declares what the default, hybrid, needs); the point-to-plane method ignores it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.geometry import invert_pose, so3_log
from vico.datasets.types import CameraIntrinsics, PoseEstimate, RGBDFrame

from .base import LocalizerContext, Need, ReportFrame, check_config
from .clouds import (
    Motion,
    OdometryBase,
    OdometryFrame,
    covariance_from_information,
    open3d_threads,
    require_intrinsics,
    rigid,
    stride_for_width,
)
from .icp import point_to_plane_information

__all__ = [
    "RgbdOdometryConfig",
    "RgbdOdometryLocalizer",
    "downsample_depth",
    "projective_matches",
]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

_METHODS = {"point-to-plane": "PointToPlane", "hybrid": "Hybrid", "intensity": "Intensity"}


@dataclass(frozen=True)
class RgbdOdometryConfig:
    """Settings of :class:`RgbdOdometryLocalizer` (lengths in metres, angles in degrees)."""

    method: Literal["point-to-plane", "hybrid", "intensity"] = doc(
        "Open3D odometry loss: point-to-plane (depth), hybrid (depth and intensity), intensity",
        default="hybrid",
    )
    image_width_px: int = doc(
        "images are downsampled to about this many columns (by 2 at 640x480)", default=320
    )
    iterations: tuple[int, ...] = doc(
        "Gauss-Newton iterations per pyramid level, coarse to fine", default=(5, 10)
    )
    min_level_width_px: int = doc(
        "pyramid levels narrower than this are skipped (their iterations dropped)", default=160
    )
    min_depth_m: float = doc("nearest depth used [m]", default=0.3)
    max_depth_m: float = doc("farthest depth used [m]", default=5.0)
    depth_outlier_m: float = doc(
        "Open3D depth_outlier_trunc: larger depth differences are not matched [m]", default=0.07
    )
    depth_huber_m: float = doc("Open3D depth_huber_delta [m]", default=0.05)
    intensity_huber: float = doc("Open3D intensity_huber_delta (intensity in [0, 1])", default=0.1)
    keyframe_distance_m: float = doc("camera travel that makes a new keyframe [m]", default=0.10)
    keyframe_angle_deg: float = doc("camera rotation that makes a new keyframe [deg]", default=10.0)
    keyframe_fitness: float = doc("a fitness below this makes a new keyframe", default=0.7)
    max_lost_s: float = doc(
        "after this long without an accepted frame the pose is lost for good (until reset) [s]",
        default=0.25,
    )
    min_points: int = doc("fewest valid depth pixels a frame must have (downsampled)", default=500)
    min_fitness: float = doc(
        "smallest accepted fraction of valid frame pixels matched in the keyframe", default=0.4
    )
    max_rmse_m: float = doc("largest accepted point-to-plane RMSE of the matches [m]", default=0.02)
    max_position_std_m: float = doc(
        "largest accepted position standard deviation (degenerate geometry) [m]", default=0.02
    )
    max_rotation_std_deg: float = doc(
        "largest accepted rotation standard deviation (degenerate geometry) [deg]", default=2.0
    )
    check_stride: int = doc("every n-th pixel (per axis) enters vico's check", default=4)
    threads: int = doc(
        "Open3D CPU threads (1: bit-identical results run to run; 0: Open3D's choice)", default=1
    )

    def __post_init__(self) -> None:
        if self.method not in _METHODS:
            msg = f"method must be one of {', '.join(_METHODS)}, got {self.method!r}"
            raise LocalizerError(msg)
        if not self.iterations or any(int(n) < 1 for n in self.iterations):
            msg = (
                f"iterations must list at least one positive count per level, got {self.iterations}"
            )
            raise LocalizerError(msg)
        check_config(
            self,
            positive=(
                "image_width_px",
                "min_level_width_px",
                "depth_outlier_m",
                "depth_huber_m",
                "intensity_huber",
                "keyframe_distance_m",
                "keyframe_angle_deg",
                "min_points",
                "max_lost_s",
                "max_rmse_m",
                "max_position_std_m",
                "max_rotation_std_deg",
                "check_stride",
            ),
            fractions=("min_fitness", "keyframe_fitness"),
            depth_range=True,
        )
        if self.threads < 0:
            msg = f"threads must be 0 (Open3D's choice) or positive, got {self.threads}"
            raise LocalizerError(msg)


def downsample_depth(depth_m: F32, factor: int, max_jump_m: float) -> F32:
    """Depth ``(H, W)`` averaged over ``factor x factor`` blocks; a block with an invalid pixel or a
    depth spread above ``max_jump_m`` (an edge) is invalid (NaN). Block ``(i, j)`` is centred on
    pixel ``(factor i + (factor - 1) / 2, factor j + (factor - 1) / 2)``."""
    if factor == 1:
        return depth_m
    h, w = depth_m.shape[0] // factor, depth_m.shape[1] // factor
    parts = [
        depth_m[i : h * factor : factor, j : w * factor : factor]
        for i in range(factor)
        for j in range(factor)
    ]
    lo, hi = parts[0].copy(), parts[0].copy()
    total = parts[0].astype(np.float32, copy=True)
    for part in parts[1:]:
        np.minimum(lo, part, out=lo)  # NaN propagates: a block with a hole is invalid
        np.maximum(hi, part, out=hi)
        total += part
    total *= np.float32(1.0 / len(parts))
    with np.errstate(invalid="ignore"):
        total[~(hi - lo <= max_jump_m)] = np.nan
    return total


def projective_matches(
    source_points: F64,
    T_target_source: F64,
    target_vertex: F64,
    target_normal: F64,
    K: CameraIntrinsics,
    max_distance_m: float,
) -> tuple[NDArray[np.intp], F64, F64]:
    """Match source points (source camera frame) to the target's vertex map by projection.

    Each point is moved into the target camera with ``T_target_source``, projected to the
    nearest pixel of the target's ``(h, w, 3)`` vertex and normal maps (target camera frame)
    and kept when that pixel is valid and within ``max_distance_m``. Returns the indices of the
    kept source points and their target vertices and normals.
    """
    R, t = T_target_source[:3, :3], T_target_source[:3, 3]
    q = source_points @ R.T + t
    z = q[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.rint(K.fx * q[:, 0] / z + K.cx)
        v = np.rint(K.fy * q[:, 1] / z + K.cy)
    h, w = target_vertex.shape[:2]
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    idx = np.flatnonzero(inside)
    ui = u[idx].astype(np.intp)
    vi = v[idx].astype(np.intp)
    tv = target_vertex[vi, ui]
    tn = target_normal[vi, ui]
    d = q[idx] - tv
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(tn[:, 0]) & (np.einsum("ij,ij->i", d, d) <= max_distance_m**2)
    return idx[ok], tv[ok], tn[ok]


@dataclass(frozen=True, slots=True)
class Check:
    """vico's geometric check of the last frame's odometry."""

    accepted: bool
    reason: str
    points: int = 0
    fitness: float = 0.0
    rmse_m: float = math.nan
    open3d_fitness: float = math.nan
    new_keyframe: bool = False


@dataclass(slots=True)
class _Keyframe:
    image: Any  # open3d.t.geometry.RGBDImage
    T_world_cam: F64
    vertex: F64  # (h, w, 3) camera frame, NaN invalid
    normal: F64  # (h, w, 3) camera frame, NaN invalid


class _Camera:
    """The downsampled camera of one intrinsics: its scaled intrinsics and pixel rays."""

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        width_px: int,
        iterations: tuple[int, ...],
        min_width_px: int,
    ) -> None:
        self.factor = stride_for_width(intrinsics.width, width_px)
        w, h = intrinsics.width // self.factor, intrinsics.height // self.factor
        levels = len(iterations)
        while levels > 1 and w / 2 ** (levels - 1) < min_width_px:
            levels -= 1
        self.iterations = tuple(int(n) for n in iterations[-levels:])
        self.distorted = any(intrinsics.distortion)
        self.full = intrinsics
        self.K = intrinsics.scaled(w, h) if self.factor > 1 else intrinsics
        if self.distorted:
            # undistort once: remap tables onto the distortion-free camera with the same K
            import cv2

            size = (intrinsics.width, intrinsics.height)
            if intrinsics.distortion_model in ("equidistant", "fisheye", "kannala_brandt"):
                d = np.zeros(4)
                d[: min(4, len(intrinsics.distortion))] = intrinsics.distortion[:4]
                maps = cv2.fisheye.initUndistortRectifyMap(
                    intrinsics.K, d, np.eye(3), intrinsics.K, size, cv2.CV_32FC1
                )
            else:
                maps = cv2.initUndistortRectifyMap(
                    intrinsics.K,
                    np.asarray(intrinsics.distortion, dtype=np.float64),
                    None,
                    intrinsics.K,
                    size,
                    cv2.CV_32FC1,
                )
            self.map_x, self.map_y = maps
        Kd = self.K
        v, u = np.mgrid[0 : Kd.height, 0 : Kd.width]
        self.rx = (u - Kd.cx) / Kd.fx
        self.ry = (v - Kd.cy) / Kd.fy

    def images(self, frame: RGBDFrame, max_jump_m: float) -> tuple[NDArray[np.uint8] | None, F32]:
        import cv2

        assert frame.depth_m is not None
        depth: F32 = frame.depth_m
        rgb: NDArray[np.uint8] | None = frame.rgb
        if self.distorted:
            depth = np.asarray(
                cv2.remap(depth, self.map_x, self.map_y, cv2.INTER_NEAREST, borderValue=np.nan),
                dtype=np.float32,
            )
            if rgb is not None:
                rgb = np.asarray(
                    cv2.remap(rgb, self.map_x, self.map_y, cv2.INTER_LINEAR), dtype=np.uint8
                )
        depth = downsample_depth(depth, self.factor, max_jump_m)
        if rgb is not None and self.factor > 1:
            rgb = np.asarray(
                cv2.resize(rgb, (self.K.width, self.K.height), interpolation=cv2.INTER_AREA),
                dtype=np.uint8,
            )
        return rgb, np.ascontiguousarray(depth[: self.K.height, : self.K.width])

    def vertex(self, depth: F32) -> F64:
        z = depth.astype(np.float64)
        return np.stack([self.rx * z, self.ry * z, z], axis=-1)


def _tensor(array: NDArray[Any]) -> Any:
    """An Open3D CPU tensor holding a copy of ``array`` (its dtype kept)."""
    import open3d as o3d

    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(array)).clone()


def _normal_map(vertex: F64, max_jump_ratio: float = 0.05) -> F64:
    """Unit normals of a vertex map ``(h, w, 3)``, facing the camera, NaN where undefined.

    The vertices are first averaged over 5x5 valid neighbours (depth noise would tilt normals
    of single pixels), then crossed along rows and columns two pixels apart; a pixel whose
    neighbours jump in depth by more than ``max_jump_ratio`` of its own gets no normal.
    """
    import cv2

    valid = np.isfinite(vertex[..., 2])
    weight = cv2.boxFilter(valid.astype(np.float32), -1, (5, 5), normalize=False)
    filled = np.where(valid[..., None], vertex, 0.0).astype(np.float32)
    smooth = cv2.boxFilter(filled, -1, (5, 5), normalize=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = (smooth / weight[..., None]).astype(np.float64)
    smooth[~valid | (weight < 10)] = np.nan
    out = np.full(vertex.shape, np.nan)
    du = smooth[2:-2, 4:] - smooth[2:-2, :-4]
    dv = smooth[4:, 2:-2] - smooth[:-4, 2:-2]
    c = smooth[2:-2, 2:-2]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        limit = 4.0 * max_jump_ratio * c[..., 2]
        bad = ~((np.abs(du[..., 2]) < limit) & (np.abs(dv[..., 2]) < limit))
        flip = np.einsum("ijk,ijk->ij", n, c) > 0
    n[flip] *= -1.0
    n[bad] = np.nan
    out[2:-2, 2:-2] = n
    return out


class RgbdOdometryLocalizer(OdometryBase):
    """Keyframe-based RGB-D odometry with Open3D's tensor multi-scale odometry."""

    name: ClassVar[str] = "rgbd-odometry"
    description: ClassVar[str] = (
        "Open3D tensor multi-scale RGB-D odometry (point-to-plane or hybrid) against keyframes"
    )
    Config: ClassVar[type[RgbdOdometryConfig]] = RgbdOdometryConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.DEPTH, Need.RGB})
    reports_in: ClassVar[ReportFrame] = ReportFrame.ODOMETRY

    def __init__(self, config: RgbdOdometryConfig, context: LocalizerContext) -> None:
        self.config = config
        self.context = context
        require_intrinsics(context, self.name)
        self._cameras: dict[CameraIntrinsics, _Camera] = {}
        self.reset()

    def reset(self, initial: PoseEstimate | None = None) -> None:
        self.odometry_frame = OdometryFrame.from_initial(initial)
        self._keyframe: _Keyframe | None = None
        self._motion = Motion()
        self.last_check: Check | None = None

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        with open3d_threads(self.config.threads):
            return self._update(frame)

    def _camera(self, intrinsics: CameraIntrinsics) -> _Camera:
        camera = self._cameras.get(intrinsics)
        if camera is None:
            camera = _Camera(
                intrinsics,
                self.config.image_width_px,
                self.config.iterations,
                self.config.min_level_width_px,
            )
            self._cameras[intrinsics] = camera
        return camera

    def _lost(self, stamp_ns: int, check: Check) -> PoseEstimate:
        self.last_check = check
        self._motion.forget_velocity()
        return PoseEstimate.lost(stamp_ns)

    def _rgbd(self, rgb: NDArray[np.uint8] | None, depth: F32) -> Any:
        import open3d as o3d

        d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
        if rgb is None:
            color = np.zeros((*depth.shape, 3), np.float32)
        else:
            color = np.ascontiguousarray(rgb, dtype=np.float32) * np.float32(1.0 / 255.0)
        return o3d.t.geometry.RGBDImage(
            o3d.t.geometry.Image(_tensor(color)),
            o3d.t.geometry.Image(_tensor(d)),
        )

    def _update(self, frame: RGBDFrame) -> PoseEstimate:
        import open3d as o3d

        cfg = self.config
        gone = self._motion.lost_for_good(frame.stamp_ns, cfg.max_lost_s)
        if gone is not None:
            return self._lost(frame.stamp_ns, Check(False, gone))
        if frame.depth_m is None:
            return self._lost(frame.stamp_ns, Check(False, "no depth image"))
        if cfg.method != "point-to-plane" and frame.rgb is None:
            return self._lost(frame.stamp_ns, Check(False, "no colour image"))
        camera = self._camera(frame.intrinsics)
        rgb, depth = camera.images(frame, cfg.depth_outlier_m)
        with np.errstate(invalid="ignore"):
            depth[~((depth >= cfg.min_depth_m) & (depth <= cfg.max_depth_m))] = np.nan
        valid = np.isfinite(depth)
        n_valid = int(valid.sum())
        if n_valid < cfg.min_points:
            return self._lost(frame.stamp_ns, Check(False, f"{n_valid} valid depth pixels"))
        vertex = camera.vertex(depth)
        image = self._rgbd(rgb, depth)
        kf = self._keyframe
        if kf is None:
            T = np.eye(4)  # the odometry frame is the first camera frame
            self._keyframe = _Keyframe(image, T.copy(), vertex, _normal_map(vertex))
            self._motion.accept(T, frame.stamp_ns)
            self.last_check = Check(True, "", n_valid, 1.0, 0.0, new_keyframe=True)
            return self.odometry_frame.estimate(frame.stamp_ns, T, None)

        odo = o3d.t.pipelines.odometry
        guess = invert_pose(kf.T_world_cam) @ self._motion.predict(frame.stamp_ns)
        try:
            result = odo.rgbd_odometry_multi_scale(
                image,
                kf.image,
                _tensor(camera.K.K),
                _tensor(guess),
                1.0,
                float(cfg.max_depth_m),
                [odo.OdometryConvergenceCriteria(int(n)) for n in camera.iterations],
                getattr(odo.Method, _METHODS[cfg.method]),
                odo.OdometryLossParams(cfg.depth_outlier_m, cfg.depth_huber_m, cfg.intensity_huber),
            )
        except RuntimeError as exc:
            # Open3D gives up on a singular system: "Singular 6x6 linear system detected"
            reason = "Open3D odometry failed" + (
                " (singular system)" if "Singular" in str(exc) else ""
            )
            return self._lost(frame.stamp_ns, Check(False, reason))
        T_kf_cam = rigid(result.transformation.numpy())
        T = rigid(kf.T_world_cam @ T_kf_cam)

        s = cfg.check_stride
        sub = vertex[::s, ::s].reshape(-1, 3)
        points = sub[np.isfinite(sub[:, 2])]
        idx, tv, tn = projective_matches(
            points, T_kf_cam, kf.vertex, kf.normal, camera.K, cfg.depth_outlier_m
        )
        fitness = idx.size / max(1, points.shape[0])
        values: dict[str, Any] = {
            "points": int(points.shape[0]),
            "fitness": fitness,
            "open3d_fitness": float(result.fitness),
        }
        if idx.size < 12 or fitness < cfg.min_fitness:
            return self._lost(frame.stamp_ns, Check(False, f"fitness {fitness:.2f}", **values))
        # information in the keyframe frame, then moved to the world: q_world = T_world_kf q
        Rk, tk = kf.T_world_cam[:3, :3], kf.T_world_cam[:3, 3]
        information, sigma = point_to_plane_information(points[idx], tv @ Rk.T + tk, tn @ Rk.T, T)
        values["rmse_m"] = sigma
        if sigma > cfg.max_rmse_m:
            return self._lost(
                frame.stamp_ns,
                Check(False, f"point-to-plane RMSE {sigma * 1e3:.1f} mm", **values),
            )
        cov = covariance_from_information(information)
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if cov is not None else None
        if (
            cov is None
            or std is None
            or std[:3].max() > cfg.max_position_std_m
            or math.degrees(std[3:].max()) > cfg.max_rotation_std_deg
        ):
            return self._lost(frame.stamp_ns, Check(False, "degenerate geometry", **values))

        self._motion.accept(T, frame.stamp_ns)
        new_kf = (
            float(np.linalg.norm(T_kf_cam[:3, 3])) > cfg.keyframe_distance_m
            or math.degrees(float(np.linalg.norm(so3_log(T_kf_cam[:3, :3]))))
            > cfg.keyframe_angle_deg
            or fitness < cfg.keyframe_fitness
        )
        if new_kf:
            self._keyframe = _Keyframe(image, T.copy(), vertex, _normal_map(vertex))
        self.last_check = Check(True, "", new_keyframe=new_kf, **values)
        return self.odometry_frame.estimate(frame.stamp_ns, T, cov, self._motion.velocity())
