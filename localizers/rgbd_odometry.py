"""``rgbd-odometry``: Open3D's tensor multi-scale RGB-D odometry of each frame against the current keyframe.

Each frame is downsampled to about ``image_width_px`` columns (colour by area, depth by
edge-aware 2x2 block means) and registered to the keyframe, coarse to fine, from a
constant-velocity prediction: the hybrid (photometric + geometric) loss by :func:`hybrid_odometry`
(Open3D's per-step kernel ``compute_odometry_result_hybrid`` on vico's own image pyramids, so the
result is the same in every process), the point-to-plane loss by Open3D's
``rgbd_odometry_multi_scale``. vico then checks the result geometrically on the keyframe's
vertex and normal maps (projective association, as the odometry itself): the fraction of frame
pixels with a match, their point-to-plane residuals against the depth noise of both
measurements and the conditioning of the point-to-plane information decide the frame (the
shared gates, on its white-noise inverse), and the cluster-robust covariance of those
residuals (:func:`~vico.localizers.icp.point_to_plane_covariance`) is reported: the
photometric term is not in it. Its Hessian was tried (the photometric residuals of the same
points, over their MAD spread, stacked with the geometric ones in one cluster-robust
covariance): pose ANEES 41.7 / 31.8 on the synthetic slow-static / fast-static logs and 587 /
1,920 on the real TUM fr1_rpy / fr1_xyz subsets, against 5.3 / 3.8 and 58 / 16 for the
geometric term alone. Image residuals are far from independent and brightness constancy does
not hold to their noise, so the information they claim is not there. A frame that moved far
enough from its keyframe, or matched too little of it, becomes the next keyframe.

Frames and recovery follow the shared skeleton (:mod:`.odometry`): a rejected frame is
``PREDICTED``, and while recovering the frame is registered with the geometric
(point-to-plane) loss first and a wider outlier limit, then refined with the configured loss
(the photometric term's basin is narrow: hybrid alone converged 5 cm off after a 0.7 s gap on
a synthetic log, point-to-plane first within 0.3 mm). Colour is decoded for every method (the
class declares what the default, hybrid, needs); the point-to-plane method ignores it.
The pyramid has up to four levels (320, 160, 80 and 40 columns at 640x480), of which each frame
uses the three finest and as many coarser ones as its last step's image motion asks for
(``level_motion_px``): a hand-held camera turning at 2 rad/s moves the image by about 35 px per
30 Hz frame at 320 columns, 100 px when two frames in three are dropped. With two levels fr1_rpy
was lost after its first frame, with three every third frame of it was 60 % tracked, with four
always 100 % but the slow synthetic log drifted 2 cm instead of 3 mm; chosen per frame, both hold.

Rolling shutters (``readout_ms`` and ``depth_readout_ms``; by default what the log says, see
:meth:`~vico.datasets.logs.Log.colour_readout` and :meth:`~vico.datasets.logs.Log.depth_readout`:
28 ms for both cameras of the Kinect v1 / Xtion of TUM freiburg folders, 0 for vico's renders).
A Kinect v1 reads the rows of its colour and of its infrared (depth) image one after the other,
so while the camera moves each row sees the scene from another pose, and a registration that
takes the image for one pose is biased by the motion. The registration of each frame gives its
motion since the last accepted pose (angular velocity ``omega``, velocity ``v``); the frame is
then prepared again with every row moved to the middle row's pose (:class:`Skew`: the colour
resampled along ``b - tau omega x b``, the depth points moved by ``tau (omega x p + v)`` and
drawn again) and registered from the first result. A keyframe is made from the de-skewed frame;
the first frame, whose motion is not known when it becomes a keyframe, is de-skewed with the
next frame's. On the real fr1_xyz subset this removed the error all of vico's depth localizers
shared during its fastest turn: rgbd-odometry's ATE fell from 1.06 to 0.76 cm (every frame);
with the ground truth's motion instead of the estimated one (an oracle) it was 0.60 cm.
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
from vico.datasets.types import CameraIntrinsics, RGBDFrame

from .base import LocalizerContext, Need, check_config
from .clouds import open3d_threads, rigid, stride_for_width
from .icp import point_to_plane_fit
from .odometry import Fit, Miss, OdometryLocalizer, RecoveryConfig, check_recovery_config
from .rolling_shutter import row_offsets_s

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
class RgbdOdometryConfig(RecoveryConfig):
    """Settings of :class:`RgbdOdometryLocalizer` (lengths in metres, angles in degrees)."""

    method: Literal["point-to-plane", "hybrid", "intensity"] = doc(
        "Open3D odometry loss: point-to-plane (depth), hybrid (depth and intensity), intensity",
        default="hybrid",
    )
    image_width_px: int = doc(
        "images are downsampled to about this many columns (by 2 at 640x480)", default=320
    )
    iterations: tuple[int, ...] = doc(
        "Gauss-Newton iterations per pyramid level, coarse to fine", default=(10, 10, 10, 10)
    )
    min_level_width_px: int = doc(
        "pyramid levels narrower than this are skipped (their iterations dropped)", default=40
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
    min_points: int = doc("fewest valid depth pixels a frame must have (downsampled)", default=500)
    min_fitness: float = doc(
        "smallest accepted fraction of valid frame pixels matched in the keyframe", default=0.4
    )
    min_levels: int = doc(
        "pyramid levels always used (finest first); coarser ones only for fast motion", default=3
    )
    level_motion_px: float = doc(
        "a coarser level is added while the last step moved the image more than this many "
        "pixels at the coarsest level in use (all levels while recovering) [px]",
        default=4.0,
    )
    check_stride: int = doc("every n-th pixel (per axis) enters vico's check", default=4)
    threads: int = doc(
        "Open3D CPU threads (1: bit-identical results run to run; 0: Open3D's choice)", default=1
    )
    readout_ms: float = doc(
        "rolling-shutter readout time of the colour camera, first row to last [ms]; 0: a global"
        " shutter; negative: what the log says (28 for the Kinect / Xtion of TUM freiburg folders,"
        " 0 for vico's renders and for logs that do not say)",
        default=-1.0,
    )
    depth_readout_ms: float = doc(
        "rolling-shutter readout time of the depth camera, first row to last [ms]; 0: a global"
        " shutter; negative: what the log says (28 for the structured light of the TUM freiburg"
        " folders' Kinect / Xtion, 0 for vico's renders and for logs that do not say)",
        default=-1.0,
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
                "check_stride",
                "min_levels",
                "level_motion_px",
            ),
            fractions=("min_fitness", "keyframe_fitness"),
            depth_range=True,
        )
        check_recovery_config(self)
        for name in ("readout_ms", "depth_readout_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value <= 1000.0):
                msg = f"{name} must be at most 1000, or negative for the log's, got {value}"
                raise LocalizerError(msg)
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


@dataclass(slots=True)
class _Level:
    """One pyramid level of a frame, as Open3D's hybrid odometry kernel takes it."""

    K: Any  # (3, 3) float64 tensor
    depth: Any  # (h, w, 1) float32 tensor, NaN invalid
    intensity: Any  # (h, w, 1) float32 tensor in [0, 1]
    vertex: Any  # (h, w, 3) float32 tensor
    depth_dx: Any = None  # Sobel gradients (keyframes only)
    depth_dy: Any = None
    intensity_dx: Any = None
    intensity_dy: Any = None


@dataclass(slots=True)
class _Pyramid:
    levels: list[_Level]  # coarse to fine


#: Mean and spread every frame's intensity is brought to before the photometric term.
_INTENSITY_MEAN, _INTENSITY_STD = 0.5, 0.2


def _normalized_intensity(grey: F32, valid: NDArray[np.bool_]) -> F32:
    """``grey`` moved by one gain and offset to mean 0.5 and standard deviation 0.2 over the
    pixels with depth: real cameras change exposure and white balance as they move (the Kinect
    v1 of the TUM recordings does), which brightness constancy would take for motion. Measured
    on the real fr1 subsets: ATE 2.45 -> 1.75 cm (every 2nd frame of fr1_xyz), 9.10 -> 3.39 cm
    (every 3rd)."""
    values = grey[valid] if valid.any() else grey.ravel()
    mean, std = float(values.mean()), float(values.std())
    gain = np.float32(_INTENSITY_STD / max(std, 1e-3))
    return ((grey - np.float32(mean)) * gain + np.float32(_INTENSITY_MEAN)).astype(np.float32)


_GAUSS5 = (0.375, 0.25, 0.0625)  # the 5-tap binomial kernel [1 4 6 4 1] / 16, by |offset|


def pyrdown_depth(depth_m: F32, max_diff_m: float) -> F32:
    """Depth halved as Open3D's ``PyrDownDepth`` (after ICPCUDA's ``pyrdown``): output pixel
    ``(y, x)`` is the 5x5 binomial mean around input ``(2y, 2x)`` of the valid depths within
    ``max_diff_m`` of that centre pixel; NaN where the centre is invalid or nothing is close."""
    h, w = depth_m.shape[0] // 2, depth_m.shape[1] // 2
    padded = np.pad(depth_m.astype(np.float32), 2, constant_values=np.nan)
    centre = padded[2 : 2 + 2 * h : 2, 2 : 2 + 2 * w : 2]
    total = np.zeros((h, w), np.float32)
    weight = np.zeros((h, w), np.float32)
    for dy in range(-2, 3):
        for dx in range(-2, 3):
            v = padded[2 + dy : 2 + dy + 2 * h : 2, 2 + dx : 2 + dx + 2 * w : 2]
            with np.errstate(invalid="ignore"):
                ok = np.abs(v - centre) < max_diff_m
            wk = np.float32(_GAUSS5[abs(dy)] * _GAUSS5[abs(dx)])
            total += np.where(ok, wk * v, np.float32(0.0))
            weight += np.where(ok, wk, np.float32(0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = total / weight
    out[weight == 0] = np.nan
    return out.astype(np.float32)


def _pyramid(
    grey: F32, depth: F32, K: CameraIntrinsics, n_levels: int, outlier_m: float, gradients: bool
) -> _Pyramid:
    """The image pyramid of Open3D's ``RGBDOdometryMultiScaleHybrid``, built the same way but
    with OpenCV for the intensity and the gradients.

    Depth is halved by :func:`pyrdown_depth` (Open3D's ``PyrDownDepth``, which its Python API
    does not expose) and back-projected by Open3D's ``CreateVertexMap``, as in Open3D. Open3D's ``PyrDown`` and ``FilterSobel`` of the
    intensity are replaced by ``cv2.pyrDown`` (the same 5x5 binomial kernel) and ``cv2.Sobel``
    (3x3, replicated border): Open3D's own give results that change in the last digits from
    call to call for the same input, and the odometry amplified that to 0.2 mm between two
    runs of the same log.
    """
    import cv2
    import open3d as o3d

    d_img = o3d.t.geometry.Image(_tensor(depth[..., None]))
    i_img = np.ascontiguousarray(grey, dtype=np.float32)
    Km = K.K.copy()
    levels: list[_Level] = []
    for i in range(n_levels):
        Kt = _tensor(Km)
        vertex = d_img.create_vertex_map(Kt, float("nan"))
        level = _Level(Kt, d_img.as_tensor().clone(), _tensor(i_img[..., None]), vertex.as_tensor())
        if gradients:
            d = d_img.as_tensor().numpy()[..., 0]
            for name, image in (("depth", d), ("intensity", i_img)):
                dx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
                dy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
                setattr(level, f"{name}_dx", _tensor(dx[..., None]))
                setattr(level, f"{name}_dy", _tensor(dy[..., None]))
        levels.append(level)
        if i != n_levels - 1:
            d_img = o3d.t.geometry.Image(
                _tensor(
                    pyrdown_depth(d_img.as_tensor().numpy()[..., 0], 2.0 * outlier_m)[..., None]
                )
            )
            i_img = np.asarray(cv2.pyrDown(i_img), dtype=np.float32)
            Km = Km / 2.0
            Km[2, 2] = 1.0
    return _Pyramid(levels[::-1])


def hybrid_odometry(
    source: _Pyramid,
    target: _Pyramid,
    guess: F64,
    iterations: tuple[int, ...],
    depth_outlier_m: float,
    depth_huber_m: float,
    intensity_huber: float,
) -> tuple[F64, float]:
    """``(T_target_source, fitness)``: Open3D's multi-scale hybrid (photometric + geometric)
    Gauss-Newton loop over the levels of two pyramids, coarse to fine, with Open3D's per-step
    kernel ``compute_odometry_result_hybrid`` and its convergence rule (relative changes of the
    fitness and the inlier RMSE below 1e-6)."""
    import open3d as o3d

    odo = o3d.t.pipelines.odometry
    T = _tensor(np.asarray(guess, dtype=np.float64))
    rmse, fitness = 0.0, 1.0
    for src, tgt, n in zip(source.levels, target.levels, iterations, strict=True):
        for _ in range(n):
            step = odo.compute_odometry_result_hybrid(
                src.depth,
                tgt.depth,
                src.intensity,
                tgt.intensity,
                tgt.depth_dx,
                tgt.depth_dy,
                tgt.intensity_dx,
                tgt.intensity_dy,
                src.vertex,
                src.K,
                T,
                depth_outlier_m,
                depth_huber_m,
                intensity_huber,
            )
            T = step.transformation.matmul(T)
            converged = (
                abs(fitness - step.fitness) / fitness < 1e-6
                and rmse > 0
                and abs(rmse - step.inlier_rmse) / rmse < 1e-6
            )
            if converged:
                break
            rmse, fitness = float(step.inlier_rmse), float(step.fitness)
    return T.numpy(), fitness


@dataclass(slots=True)
class _Keyframe:
    frame: _Frame  # the frame it was made from
    pyramid: _Pyramid  # with gradients (the target of the hybrid odometry)
    T_world_cam: F64
    vertex: F64  # (h, w, 3) camera frame, NaN invalid
    normal: F64  # (h, w, 3) camera frame, NaN invalid
    skewed: bool = False  # its rows as a rolling shutter read them (its rates were not known)


@dataclass(frozen=True, slots=True)
class Skew:
    """How a frame's rows moved while they were read: the camera's body-frame angular velocity
    ``omega`` [rad/s] and velocity ``v`` [m/s], and the readout times (first row to last) of the
    colour and the depth camera [s] (0: a global shutter)."""

    omega: F64
    v: F64
    colour_readout_s: float
    depth_readout_s: float


def _fill_cracks(depth: F32, max_jump_m: float) -> F32:
    """``depth`` with each invalid pixel between two valid neighbours (above and below, or left
    and right) that agree within ``max_jump_m`` set to their mean."""
    out = depth.copy()
    for axis in (0, 1):
        a = np.roll(depth, 1, axis=axis)
        b = np.roll(depth, -1, axis=axis)
        with np.errstate(invalid="ignore"):
            crack = np.isnan(out) & (np.abs(a - b) <= max_jump_m)
        if axis == 0:
            crack[0] = crack[-1] = False
        else:
            crack[:, 0] = crack[:, -1] = False
        out[crack] = 0.5 * (a[crack] + b[crack])
    return out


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
        self._bearings: NDArray[np.float32] | None = None  # full-size undistorted rays
        Kd = self.K
        v, u = np.mgrid[0 : Kd.height, 0 : Kd.width]
        self.rx = (u - Kd.cx) / Kd.fx
        self.ry = (v - Kd.cy) / Kd.fy

    def images(
        self, frame: RGBDFrame, max_jump_m: float, skew: Skew | None = None
    ) -> tuple[NDArray[np.uint8] | None, F32]:
        """The frame's colour and depth, undistorted and downsampled; with ``skew``, also moved
        from each row's reading to the middle row's (:class:`Skew`)."""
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
            if skew is not None and skew.colour_readout_s > 0.0:
                rgb = self._deskewed_colour(rgb, skew)
            elif self.distorted:
                rgb = np.asarray(
                    cv2.remap(rgb, self.map_x, self.map_y, cv2.INTER_LINEAR), dtype=np.uint8
                )
        depth = downsample_depth(depth, self.factor, max_jump_m)
        if rgb is not None and self.factor > 1:
            rgb = np.asarray(
                cv2.resize(rgb, (self.K.width, self.K.height), interpolation=cv2.INTER_AREA),
                dtype=np.uint8,
            )
        depth = np.ascontiguousarray(depth[: self.K.height, : self.K.width])
        if skew is not None and skew.depth_readout_s > 0.0:
            depth = self._deskewed_depth(depth, skew, max_jump_m)
        return rgb, depth

    def _deskewed_colour(self, rgb: NDArray[np.uint8], skew: Skew) -> NDArray[np.uint8]:
        """``rgb`` (as recorded, full size) resampled onto the undistorted middle-row camera: the
        pixel of bearing ``b`` was read ``tau`` after the middle row, from a camera turned by
        ``omega tau``, where it lay along ``b - tau omega x b`` (to first order). The camera's
        translation during the readout is left out here: its parallax needs each pixel's depth
        (at 0.4 m/s and 1 m, 3 px between the top and the bottom row at 640 columns, against 7 px
        for a turn at 1 rad/s); the depth, drawn again from its points, includes it."""
        import cv2

        K = self.full
        if self._bearings is None:
            v, u = np.mgrid[0 : K.height, 0 : K.width].astype(np.float32)
            self._bearings = np.stack(
                [(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1
            )
        b = self._bearings
        rows = row_offsets_s(np.arange(K.height), K.height, skew.colour_readout_s)
        tau = rows.astype(np.float32)[:, None, None]
        seen = b - tau * np.cross(skew.omega.astype(np.float32), b)
        u = (K.fx * seen[..., 0] / seen[..., 2] + K.cx).astype(np.float32)
        v = (K.fy * seen[..., 1] / seen[..., 2] + K.cy).astype(np.float32)
        if self.distorted:  # where the undistortion maps send those undistorted pixels
            u, v = (
                cv2.remap(self.map_x, u, v, cv2.INTER_LINEAR, borderValue=-1.0),
                cv2.remap(self.map_y, u, v, cv2.INTER_LINEAR, borderValue=-1.0),
            )
        return np.asarray(cv2.remap(rgb, u, v, cv2.INTER_LINEAR), dtype=np.uint8)

    def _deskewed_depth(self, depth: F32, skew: Skew, max_jump_m: float) -> F32:
        """The downsampled depth ``depth`` re-rendered from the middle row's pose: each pixel's
        point, read ``tau`` after the middle row, moves by ``tau (omega x p + v)`` into the middle
        row's camera and is drawn at its pixel there, the nearest point winning; a pixel left
        empty between two agreeing neighbours (a row or column the motion stretched) gets their
        mean."""
        K = self.K
        h, w = depth.shape
        tau = row_offsets_s(np.arange(h), h, skew.depth_readout_s)[:, None, None]
        p = self.vertex(depth)
        moved = p + tau * (np.cross(skew.omega, p) + skew.v)
        z = moved[..., 2]
        ok = np.isfinite(z) & (z > 0.0)
        zs = z[ok]
        u = np.rint(K.fx * moved[..., 0][ok] / zs + K.cx).astype(np.int64)
        v = np.rint(K.fy * moved[..., 1][ok] / zs + K.cy).astype(np.int64)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        index, zs = v[inside] * w + u[inside], zs[inside]
        order = np.argsort(-zs, kind="stable")  # far first: the nearest point is written last
        out = np.full(h * w, np.nan, np.float32)
        out[index[order]] = zs[order]
        out = out.reshape(h, w)
        return _fill_cracks(out, max_jump_m)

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


@dataclass(slots=True)
class _Frame:
    rgb: NDArray[np.uint8] | None  # the downsampled colour image
    vertex: F64  # (h, w, 3) camera frame, NaN invalid
    camera: _Camera
    points: int  # valid depth pixels
    grey: F32  # (h, w) intensity in [0, 1]
    depth: F32  # (h, w) [m], NaN invalid
    source: RGBDFrame  # the frame as recorded
    pyramid: _Pyramid | None = None  # the hybrid odometry's source pyramid, built on first use
    image: Any = None  # its open3d.t.geometry.RGBDImage, built on first use (Open3D's losses)
    median: float | None = None  # its median depth [m], computed on first use

    def median_depth(self) -> float:
        """The frame's median valid depth [m] (1 m without any), computed once."""
        if self.median is None:
            with np.errstate(invalid="ignore"):
                self.median = float(np.nanmedian(self.depth)) if self.points else 1.0
        return self.median

    def rgbd_image(self) -> Any:
        """The frame as Open3D's ``rgbd_odometry_multi_scale`` takes it (built once, when a
        point-to-plane or intensity registration first needs it)."""
        if self.image is None:
            import open3d as o3d

            depth = np.where(np.isfinite(self.depth), self.depth, 0.0).astype(np.float32)
            if self.rgb is None:
                color = np.zeros((*depth.shape, 3), np.float32)
            else:
                color = np.ascontiguousarray(self.rgb, dtype=np.float32) * np.float32(1.0 / 255.0)
            self.image = o3d.t.geometry.RGBDImage(
                o3d.t.geometry.Image(_tensor(color)), o3d.t.geometry.Image(_tensor(depth))
            )
        return self.image


#: A skew (top and bottom rows against the middle one) below which a frame is not registered
#: again: the depth drawn again is rounded to whole pixels, which moves it by as much.
_MIN_SKEW_PX = 0.5

#: The longest gap over which the mean velocity from the last accepted pose stands for the
#: motion during a frame's readout (three frame periods at 30 Hz: every 3rd frame kept).
_SKEW_HORIZON_S = 0.11


def _readout(configured_ms: float, from_log_s: float | None) -> float:
    """A readout time [s]: the configured one, or (negative) the log's (0 when it does not say)."""
    if configured_ms < 0.0:
        return 0.0 if from_log_s is None else float(from_log_s)
    return configured_ms * 1e-3


class RgbdOdometryLocalizer(OdometryLocalizer[_Frame]):
    """Keyframe-based RGB-D odometry with Open3D's tensor multi-scale odometry."""

    name: ClassVar[str] = "rgbd-odometry"
    description: ClassVar[str] = (
        "Open3D tensor multi-scale RGB-D odometry (point-to-plane or hybrid) against keyframes"
    )
    Config: ClassVar[type[RgbdOdometryConfig]] = RgbdOdometryConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.DEPTH, Need.RGB})
    config: RgbdOdometryConfig

    def __init__(self, config: RgbdOdometryConfig, context: LocalizerContext) -> None:
        self._cameras: dict[CameraIntrinsics, _Camera] = {}
        self._deskewed: tuple[Fit, _Frame] | None = None
        self.colour_readout_s = _readout(config.readout_ms, context.colour_readout_s)
        self.depth_readout_s = _readout(config.depth_readout_ms, context.depth_readout_s)
        super().__init__(config, context)

    def reset_reference(self) -> None:
        self._keyframe: _Keyframe | None = None

    def threads(self) -> Any:
        return open3d_threads(self.config.threads)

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

    def prepare(self, frame: RGBDFrame) -> _Frame | Miss:
        return self._prepare(frame)

    def _prepare(self, frame: RGBDFrame, skew: Skew | None = None) -> _Frame | Miss:
        cfg = self.config
        if frame.depth_m is None:
            return Miss("no depth image")
        if cfg.method != "point-to-plane" and frame.rgb is None:
            return Miss("no colour image")
        camera = self._camera(frame.intrinsics)
        rgb, depth = camera.images(frame, cfg.depth_outlier_m, skew)
        with np.errstate(invalid="ignore"):
            depth[~((depth >= cfg.min_depth_m) & (depth <= cfg.max_depth_m))] = np.nan
        n_valid = int(np.isfinite(depth).sum())
        if n_valid < cfg.min_points:
            return Miss(f"{n_valid} valid depth pixels", {"points": n_valid})
        if rgb is None:
            grey = np.zeros(depth.shape, np.float32)
        else:
            import cv2

            grey = np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), dtype=np.float32) * np.float32(
                1.0 / 255.0
            )
            grey = _normalized_intensity(grey, np.isfinite(depth))
        return _Frame(rgb, camera.vertex(depth), camera, n_valid, grey, depth, frame)

    def start(self, prepared: _Frame) -> None:
        self._keyframe = self._make_keyframe(prepared, np.eye(4), skewed=True)

    def _pyramid_of(self, prepared: _Frame, gradients: bool) -> _Pyramid:
        """The frame's pyramid at every level its camera has (with gradients for a keyframe)."""
        return _pyramid(
            prepared.grey,
            prepared.depth,
            prepared.camera.K,
            len(prepared.camera.iterations),
            self.config.depth_outlier_m,
            gradients=gradients,
        )

    def _make_keyframe(self, prepared: _Frame, T_odom_cam: F64, skewed: bool) -> _Keyframe:
        pyramid = self._pyramid_of(prepared, gradients=True)
        return _Keyframe(
            prepared,
            pyramid,
            T_odom_cam.copy(),
            prepared.vertex,
            _normal_map(prepared.vertex),
            skewed and self._rolling,
        )

    @property
    def _rolling(self) -> bool:
        return self.colour_readout_s > 0.0 or self.depth_readout_s > 0.0

    @property
    def variants(self) -> int:  # type: ignore[override]
        """Two when the loss is photometric: the configured loss, then the geometry alone."""
        return 1 if self.config.method == "point-to-plane" else 2

    def register(self, prepared: _Frame, guess: F64, widen: float, variant: int = 0) -> Fit | Miss:
        fit = self._register(prepared, guess, widen, variant)
        if not isinstance(fit, Fit):
            return fit
        skew = self._skew(prepared.source.stamp_ns, fit.T_odom_cam)
        if skew is None:
            return fit
        if self._skew_px(prepared, skew) < _MIN_SKEW_PX:
            self._deskewed = (fit, prepared)  # its rows are as good as at the middle row's pose
            return fit
        kf = self._keyframe
        assert kf is not None
        if kf.skewed and kf.frame.source.stamp_ns == self._motion.last_stamp_ns:
            # a keyframe made before its rates were known (the first frame, or the first after
            # a gap), one step before this frame: de-skewed with this step's rates
            fixed = self._prepare(kf.frame.source, skew)
            if not isinstance(fixed, Miss):
                self._keyframe = self._make_keyframe(fixed, kf.T_world_cam, skewed=False)
        # the rows' motion from this registration: the frame again, each row moved to the
        # middle row's pose, registered from there
        again = self._prepare(prepared.source, skew)
        if isinstance(again, Miss):
            return fit
        refined = self._register(again, fit.T_odom_cam, widen, variant)
        if not isinstance(refined, Fit):
            return fit
        self._deskewed = (refined, again)
        return refined

    def _skew_px(self, prepared: _Frame, skew: Skew) -> float:
        """How far the skew moves the top and bottom rows against the middle one, in pixels of
        the registration's images: rotation, and translation over the frame's median depth."""
        depth = prepared.median_depth()
        motion = float(np.linalg.norm(skew.omega)) + float(np.linalg.norm(skew.v)) / max(depth, 0.1)
        readout = max(skew.colour_readout_s, skew.depth_readout_s)
        return prepared.camera.K.fx * motion * 0.5 * readout

    def _skew(self, stamp_ns: int, T_odom_cam: F64) -> Skew | None:
        """How the rows of the frame at ``stamp_ns`` moved, from the last accepted pose to
        ``T_odom_cam`` (``None`` with global shutters, or when the last pose is too old for its
        mean velocity to say how the camera moved during this frame's readout)."""
        if self.colour_readout_s <= 0.0 and self.depth_readout_s <= 0.0:
            return None
        motion = self._motion
        if motion.last is None:
            return None
        dt = (stamp_ns - motion.last_stamp_ns) * 1e-9
        if not 0.0 < dt <= _SKEW_HORIZON_S:
            return None
        step = invert_pose(motion.last) @ T_odom_cam
        omega, v = so3_log(step[:3, :3]) / dt, step[:3, 3] / dt
        return Skew(omega, v, self.colour_readout_s, self.depth_readout_s)

    def _register(self, prepared: _Frame, guess: F64, widen: float, variant: int = 0) -> Fit | Miss:
        cfg = self.config
        kf = self._keyframe
        assert kf is not None
        camera = prepared.camera
        outlier = cfg.depth_outlier_m * widen
        guess_kf = invert_pose(kf.T_world_cam) @ guess
        levels = self._levels(camera, prepared, widen)
        methods = [cfg.method if variant == 0 else "point-to-plane"]
        if widen > 1.0 and methods[0] != "point-to-plane":
            # recovering: geometry first (its basin is wider than the photometric term's),
            # then the configured loss from there
            methods.insert(0, "point-to-plane")
        result = None
        for method in methods:
            try:
                result = self._odometry(prepared, kf, guess_kf, method, widen, levels)
            except RuntimeError as exc:
                # Open3D gives up on a singular system: "Singular 6x6 linear system detected"
                return Miss(
                    "Open3D odometry failed"
                    + (" (singular system)" if "Singular" in str(exc) else "")
                )
            guess_kf = result
        assert result is not None
        T_kf_cam = rigid(result)
        T = rigid(kf.T_world_cam @ T_kf_cam)

        s = cfg.check_stride
        sub = prepared.vertex[::s, ::s].reshape(-1, 3)
        points = sub[np.isfinite(sub[:, 2])]
        idx, tv, tn = projective_matches(points, T_kf_cam, kf.vertex, kf.normal, camera.K, outlier)
        fitness = idx.size / max(1, points.shape[0])
        details: dict[str, Any] = {
            "points": int(points.shape[0]),
            "T_kf_cam": T_kf_cam,
        }
        if idx.size < 12:
            return Miss(f"{idx.size} matches", details)
        # the check in the keyframe frame, moved to the world: q_world = T_world_kf q
        Rk, tk = kf.T_world_cam[:3, :3], kf.T_world_cam[:3, 3]
        # the residuals' second depth is the keyframe's own measurement
        return point_to_plane_fit(
            points[idx],
            tv @ Rk.T + tk,
            tn @ Rk.T,
            T,
            fitness,
            self.noise,
            target_depth_m=tv[:, 2],
            **details,
        )

    def _levels(self, camera: _Camera, prepared: _Frame, widen: float) -> int:
        """How many pyramid levels (finest first) this frame's registration uses.

        The constant-velocity guess is off by about one step's change of motion, so the last
        step's image motion (rotation and translation over the median depth, times the focal
        length) sets how coarse the pyramid must reach for the guess to lie within
        ``level_motion_px`` of the answer at its coarsest level: coarse levels widen the basin
        but blur detail (on the slow synthetic log a 40 px level alone cost 2 cm of ATE).
        """
        cfg = self.config
        available = len(camera.iterations)
        delta = self._motion.delta
        if widen > 1.0 or delta is None:
            return available
        depth = prepared.median_depth()
        angle = float(np.linalg.norm(so3_log(delta[:3, :3])))
        shift = float(np.linalg.norm(delta[:3, 3])) / max(depth, 0.1)
        px = camera.K.fx * (angle + shift)
        levels = min(cfg.min_levels, available)
        while levels < available and px / 2 ** (levels - 1) > cfg.level_motion_px:
            levels += 1
        return levels

    def _odometry(
        self,
        prepared: _Frame,
        kf: _Keyframe,
        guess_kf: F64,
        method: str,
        widen: float,
        levels: int,
    ) -> F64:
        """``T_kf_cam``: the multi-scale odometry of the frame to the keyframe from ``guess_kf``.

        The hybrid loss runs on vico's pyramids (:func:`hybrid_odometry`, bit-identical from
        run to run); the point-to-plane and intensity losses are Open3D's
        ``rgbd_odometry_multi_scale`` (the point-to-plane one is deterministic; the intensity
        one uses Open3D's own intensity pyramid and gradients).
        """
        import open3d as o3d

        cfg = self.config
        if method == "hybrid":
            if prepared.pyramid is None:
                prepared.pyramid = self._pyramid_of(prepared, gradients=False)
            T, _ = hybrid_odometry(
                _Pyramid(prepared.pyramid.levels[-levels:]),
                _Pyramid(kf.pyramid.levels[-levels:]),
                guess_kf,
                prepared.camera.iterations[-levels:],
                cfg.depth_outlier_m * widen,
                cfg.depth_huber_m * widen,
                cfg.intensity_huber,
            )
            return T
        odo = o3d.t.pipelines.odometry
        return odo.rgbd_odometry_multi_scale(
            prepared.rgbd_image(),
            kf.frame.rgbd_image(),
            _tensor(prepared.camera.K.K),
            _tensor(guess_kf),
            1.0,
            float(cfg.max_depth_m),
            [odo.OdometryConvergenceCriteria(int(n)) for n in prepared.camera.iterations[-levels:]],
            getattr(odo.Method, _METHODS[method]),
            odo.OdometryLossParams(
                cfg.depth_outlier_m * widen, cfg.depth_huber_m * widen, cfg.intensity_huber
            ),
        ).transformation.numpy()

    def commit(self, prepared: _Frame, fit: Fit) -> bool:
        cfg = self.config
        skewed = True
        if self._deskewed is not None and self._deskewed[0] is fit:
            prepared, skewed = self._deskewed[1], False  # its rows at its middle row's pose
        self._deskewed = None
        T_kf_cam = fit.details["T_kf_cam"]
        new_kf = (
            float(np.linalg.norm(T_kf_cam[:3, 3])) > cfg.keyframe_distance_m
            or math.degrees(float(np.linalg.norm(so3_log(T_kf_cam[:3, :3]))))
            > cfg.keyframe_angle_deg
            or fit.fitness < cfg.keyframe_fitness
        )
        if new_kf:
            self._keyframe = self._make_keyframe(prepared, fit.T_odom_cam, skewed)
        return new_kf
