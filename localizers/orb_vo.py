"""``orb-vo``: ORB features with depth-backprojected 3D points, PnP RANSAC against a keyframe map (the PTAM role).

Each frame's ORB features (OpenCV) are matched (Hamming distance, ratio test) to the map
points of the most recent keyframes; ``cv2.solvePnPRansac`` from the constant-velocity
prediction, refined by Levenberg-Marquardt on the inliers, gives the pose. Too few features,
matches or inliers make the frame ``LOST``. A tracked frame becomes a keyframe when its
parallax to the last keyframe (travel over the median scene depth, or rotation) is large, or
when it overlaps little with it (few of its features matched); its features with valid
depth, back-projected with the estimated pose, become new map points.

Eight recent keyframes, not three: each keyframe's points come from one depth image and one
pose estimate, and a frame matched to the points of more of them averages those errors down.
On the real TUM subsets (ATE after an SE(3) alignment, every frame / every 2nd / every 3rd)
three gave 1.46 / 1.40 / 1.53 cm on fr1_xyz and 5.45 / 3.30 / 3.34 cm on fr1_rpy, eight 1.06 /
0.97 / 1.02 and 3.65 / 2.86 / 3.25 (five and ten lie between or level). Matched with
``BFMatcher.knnMatch`` the eight ran at about 70 % of the three's frame rate; ``_match`` takes
the nearest descriptors from ``cv2.batchDistance`` instead, which wins part of it back. Older
keyframes chosen by how many of their points the predicted view sees (covisibility) were tried
too: as good on fr1_xyz, worse on fr1_rpy (3.8 to 4.2 cm, 97 % tracked every 3rd frame), where
the older keyframes' poses have drifted from the recent ones.

The colour cameras of consumer RGB-D sensors have a rolling shutter: their rows are read one
after the other over the readout time (``readout_ms``; by default what the log says, see
:meth:`~vico.datasets.logs.Log.colour_readout`: 28 ms for the Kinect v1 / Xtion of the TUM
freiburg folders, 0 for vico's renders). A turning camera then sees each row from a slightly
different orientation, and a global-shutter PnP is biased by several pixels at the top and
bottom rows. With a readout, the matched pixels are de-skewed to the middle row's pose
(:mod:`.rolling_shutter`) with the motion model's angular rate, and once more, before the final
refinement, with the rate from the last accepted pose to this frame's PnP pose; a keyframe's
map points are de-skewed with its own rate, the first keyframe's once the first step has given
one. On the real TUM subsets (every frame / every 2nd / every 3rd) this took orb-vo from 3.65 /
2.86 / 3.25 to 1.48 / 1.52 / 1.49 cm on fr1_rpy (up to 2.7 rad/s) and from 1.06 / 0.97 / 1.02 to
0.79 / 0.71 / 0.80 cm on fr1_xyz. Every readout from 10 to 28 ms gave 1.2 to 2.4 cm on fr1_rpy
and 0.64 to 0.86 cm on fr1_xyz (``benchmarks/real_logs.py``'s sweep), so the gain does not hang
on one fitted figure; 33 ms, the whole frame period, over-corrects (3.7 cm on fr1_rpy, every
frame). A second de-skew and refine round was worse: it feeds the pose's noise back into the
rate. The same correction of whole images for ``rgbd-odometry`` (its dense terms de-skewed with
the motion model's rate) was tried and not kept: better on some of those runs, much worse on
others.

After a rejected frame (``PREDICTED``, then ``LOST``: the shared skeleton of :mod:`.odometry`)
the next frames are tried against the recent keyframes from the motion model's guess and, if
that fails, re-localized: like PTAM, all stored keyframes are ranked by the difference of small
blurred thumbnails to the current image and PnP is tried against the best few; tracking resumes
when one gives enough inliers. With ``extend_map`` false only the first
view is mapped, the failure mode of PTAM in the paper (Fig. 4): the camera is lost once it
leaves that view and found again when it comes back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.geometry import invert_pose, so3_log
from vico.datasets.types import CameraIntrinsics, PoseEstimate, RGBDFrame

from .base import LocalizerContext, Need, check_config
from .clouds import normalized_rays, rigid, rt_to_T
from .odometry import Fit, Miss, OdometryLocalizer, RecoveryConfig, check_recovery_config
from .rolling_shutter import deskew_pixels, deskew_points
from .uncertainty import image_tiles, registration_covariances

__all__ = [
    "OrbVoConfig",
    "OrbVoLocalizer",
    "reprojection_covariances",
    "reprojection_information",
    "reprojection_jacobian",
]

F64 = NDArray[np.float64]
U8 = NDArray[np.uint8]

_THUMB = (40, 30)  # PTAM's small blurry image [px]


@dataclass(frozen=True)
class OrbVoConfig(RecoveryConfig):
    """Settings of :class:`OrbVoLocalizer` (pixels of the full image, metres, degrees)."""

    features: int = doc("ORB features per frame", default=1000)
    scale_factor: float = doc("ORB pyramid scale factor", default=1.2)
    levels: int = doc("ORB pyramid levels", default=8)
    fast_threshold: int = doc("ORB FAST threshold (grey levels)", default=20)
    min_depth_m: float = doc("nearest depth of a map point [m]", default=0.3)
    max_depth_m: float = doc("farthest depth of a map point [m]", default=5.0)
    ratio: float = doc("Lowe's ratio test: best over second-best Hamming distance", default=0.8)
    max_hamming: int = doc("largest Hamming distance of a match (of 256 bits)", default=64)
    local_keyframes: int = doc(
        "recent keyframes whose map points a frame is matched to (8 at the default keyframe angle"
        " span about 80 degrees, more than a Kinect's 57-degree field of view)",
        default=8,
    )
    max_keyframes: int = doc("keyframes stored for re-localization (oldest dropped)", default=300)
    ransac_iterations: int = doc("PnP RANSAC iterations", default=200)
    reprojection_px: float = doc("PnP RANSAC inlier threshold [px]", default=3.0)
    min_features: int = doc("fewest ORB features a frame must have", default=50)
    min_inliers: int = doc("fewest PnP inliers of an accepted pose", default=30)
    min_fitness: float = doc(
        "smallest accepted fraction of matches that are PnP inliers", default=0.3
    )
    keyframe_parallax: float = doc(
        "camera travel over the median scene depth that makes a new keyframe", default=0.08
    )
    keyframe_angle_deg: float = doc("camera rotation that makes a new keyframe [deg]", default=10.0)
    keyframe_overlap: float = doc(
        "a frame matching fewer than this fraction of its features to the last keyframe makes a new one",
        default=0.35,
    )
    extend_map: bool = doc(
        "add keyframes as the camera moves (false: only the first view is mapped, as a map that never grows)",
        default=True,
    )
    relocalization_candidates: int = doc(
        "keyframes tried when re-localizing (best thumbnails first)", default=3
    )
    seed: int = doc("seed of OpenCV's random generator for RANSAC", default=0)
    readout_ms: float = doc(
        "rolling-shutter readout time of the colour camera, first row to last [ms]; 0: a global"
        " shutter; negative: what the log says (28 for the Kinect / Xtion of TUM freiburg folders,"
        " 0 for vico's renders and for logs that do not say)",
        default=-1.0,
    )
    max_position_std_m: float = doc(
        "largest accepted position standard deviation (degenerate geometry) [m]", default=0.05
    )

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "features",
                "levels",
                "fast_threshold",
                "max_hamming",
                "local_keyframes",
                "max_keyframes",
                "ransac_iterations",
                "reprojection_px",
                "min_features",
                "min_inliers",
                "keyframe_parallax",
                "keyframe_angle_deg",
                "relocalization_candidates",
            ),
            depth_range=True,
        )
        if not self.scale_factor > 1.0:
            msg = f"scale_factor must exceed 1, got {self.scale_factor}"
            raise LocalizerError(msg)
        for name in ("ratio", "min_fitness", "keyframe_overlap"):
            if not 0.0 < getattr(self, name) <= 1.0:
                msg = f"{name} must be in (0, 1], got {getattr(self, name)}"
                raise LocalizerError(msg)
        if self.min_inliers < 6:
            msg = f"min_inliers must be at least 6 (a pose has 6 unknowns), got {self.min_inliers}"
            raise LocalizerError(msg)
        if self.seed < 0:
            msg = f"seed must be non-negative, got {self.seed}"
            raise LocalizerError(msg)
        if not (math.isfinite(self.readout_ms) and self.readout_ms <= 1000.0):
            msg = (
                f"readout_ms must be at most 1000, or negative for the log's, got {self.readout_ms}"
            )
            raise LocalizerError(msg)
        check_recovery_config(self)


@dataclass(slots=True)
class _Keyframe:
    T_world_cam: F64
    descriptors: U8  # (M, 32) of the features with a map point
    points_world: F64  # (M, 3)
    thumbnail: NDArray[np.float32]  # zero-mean small blurred image
    median_depth_m: float


@dataclass(slots=True)
class _Features:
    uv: F64  # (N, 2) [px]
    descriptors: U8  # (N, 32)
    points_cam: F64  # (N, 3), NaN without valid depth


def reprojection_jacobian(points_world: F64, T_world_cam: F64, K: CameraIntrinsics) -> F64:
    """Pinhole reprojection Jacobian ``(N, 2, 6)`` [px per m, px per rad] of map points over
    vico's ``[position, body rotation]`` of ``T_world_cam``.

    With ``X_c = R^T (X_w - t)``, ``t' = t + dp`` and ``R' = R exp(dtheta)``:
    ``dX_c/ddp = -R^T`` and ``dX_c/ddtheta = [X_c]x``, chained with the projection Jacobian.
    """
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    Xc = (points_world - t) @ R
    x, y, z = Xc[:, 0], Xc[:, 1], Xc[:, 2]
    n = Xc.shape[0]
    P = np.zeros((n, 2, 3))
    P[:, 0, 0] = K.fx / z
    P[:, 0, 2] = -K.fx * x / z**2
    P[:, 1, 1] = K.fy / z
    P[:, 1, 2] = -K.fy * y / z**2
    D = np.zeros((n, 3, 6))
    D[:, :, :3] = -R.T
    # [X_c]x
    D[:, 0, 4], D[:, 0, 5] = -z, y
    D[:, 1, 3], D[:, 1, 5] = z, -x
    D[:, 2, 3], D[:, 2, 4] = -y, x
    return np.einsum("nij,njk->nik", P, D)


def reprojection_covariances(
    points_world: F64, T_world_cam: F64, K: CameraIntrinsics, pixels: F64, residuals_px: F64
) -> tuple[F64, F64] | None:
    """White-noise and cluster-robust covariance of a PnP pose over vico's ``[position, body
    rotation]`` (:func:`~vico.localizers.uncertainty.registration_covariances`, the residuals
    clustered in 8 x 8 tiles of the image where the features were seen, ``pixels``), ``None``
    when singular. Features of one image region share their map points' keyframe depth errors
    and their descriptors' blur, so they are not independent."""
    J = reprojection_jacobian(points_world, T_world_cam, K)
    tiles = np.repeat(image_tiles(pixels[:, 0], pixels[:, 1]), 2)
    return registration_covariances(
        J.reshape(-1, 6), residuals_px.reshape(-1), tiles, min_variance=1e-6
    )


def reprojection_information(
    points_world: F64, T_world_cam: F64, K: CameraIntrinsics, residuals_px: F64
) -> tuple[F64, float]:
    """Gauss-Newton information of pinhole reprojection residuals over vico's ``[position, body rotation]``
    (Jacobian: :func:`reprojection_jacobian`).

    ``residuals_px`` ``(N, 2)`` give the variance ``sigma^2`` per image axis [px^2]; returns
    ``J^T J / sigma^2`` and ``sigma`` [px].
    """
    n = points_world.shape[0]
    J = reprojection_jacobian(points_world, T_world_cam, K).reshape(2 * n, 6)
    sigma2 = max(float((residuals_px**2).sum()) / max(1, 2 * n - 6), 1e-6)
    return (J.T @ J) / sigma2, math.sqrt(sigma2)


def _pose(rvec: Any, tvec: Any) -> F64:
    """``T_world_cam`` of OpenCV's world-to-camera ``(rvec, tvec)``."""
    return rigid(invert_pose(rt_to_T(rvec, tvec)))


@dataclass(slots=True)
class _Prepared:
    features: _Features
    thumb: NDArray[np.float32]
    K: CameraIntrinsics


class OrbVoLocalizer(OdometryLocalizer[_Prepared]):
    """ORB + depth visual odometry with a keyframe map and PTAM-style re-localization."""

    name: ClassVar[str] = "orb-vo"
    description: ClassVar[str] = (
        "ORB features with depth, PnP RANSAC against a keyframe map, re-localization (the PTAM role)"
    )
    Config: ClassVar[type[OrbVoConfig]] = OrbVoConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.RGB, Need.DEPTH})
    config: OrbVoConfig

    def __init__(self, config: OrbVoConfig, context: LocalizerContext) -> None:
        import cv2

        self._orb = cv2.ORB.create(
            nfeatures=config.features,
            scaleFactor=config.scale_factor,
            nlevels=config.levels,
            fastThreshold=config.fast_threshold,
        )
        self._tried_relocalization = False
        if config.readout_ms < 0.0:
            readout = context.colour_readout_s
            self.readout_s = 0.0 if readout is None else float(readout)
        else:
            self.readout_s = config.readout_ms * 1e-3
        self._stamp_ns = 0
        super().__init__(config, context)

    def reset_reference(self) -> None:
        self._keyframes: list[_Keyframe] = []
        self._first_unskewed: _Prepared | None = None

    # -- features
    def _features(self, frame: RGBDFrame) -> tuple[_Features, NDArray[np.float32]]:
        import cv2

        assert frame.rgb is not None
        grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        keypoints, descriptors = self._orb.detectAndCompute(grey, None)
        small = cv2.resize(grey, _THUMB, interpolation=cv2.INTER_AREA).astype(np.float32)
        thumb = np.asarray(cv2.GaussianBlur(small, (5, 5), 1.0), dtype=np.float32)
        thumb -= thumb.mean()
        if descriptors is None or not keypoints:
            empty = _Features(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros((0, 3)))
            return empty, thumb
        uv = np.array([kp.pt for kp in keypoints], dtype=np.float64)
        points = np.full((uv.shape[0], 3), np.nan)
        if frame.depth_m is not None:
            K = frame.intrinsics
            ui = np.clip(np.rint(uv[:, 0]).astype(np.intp), 0, K.width - 1)
            vi = np.clip(np.rint(uv[:, 1]).astype(np.intp), 0, K.height - 1)
            z = frame.depth_m[vi, ui].astype(np.float64)
            with np.errstate(invalid="ignore"):
                ok = (z >= self.config.min_depth_m) & (z <= self.config.max_depth_m)
            rays = normalized_rays(K, uv[ok])
            points[ok] = np.column_stack([rays * z[ok, None], z[ok]])
        return _Features(uv, np.ascontiguousarray(descriptors), points), thumb

    def _match(self, query: U8, train: U8) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Indices ``(query, train)`` of matches passing the ratio test and the distance limit, one per train feature.

        The two nearest train descriptors of every query come from ``cv2.batchDistance`` as
        arrays (the same neighbours as ``BFMatcher.knnMatch``, without a Python object per match).
        """
        import cv2

        if query.shape[0] == 0 or train.shape[0] < 2:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        dist, nearest = cv2.batchDistance(query, train, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2)
        best, second = dist[:, 0].astype(np.float64), dist[:, 1].astype(np.float64)
        ok = (best <= self.config.max_hamming) & (best < self.config.ratio * second)
        qa = np.flatnonzero(ok).astype(np.intp)
        if qa.size == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        ta, da = nearest[ok, 0].astype(np.intp), best[ok]
        # one query per train feature: keep the closest (stable order for determinism)
        order = np.lexsort((qa, da))
        _, first = np.unique(ta[order], return_index=True)
        keep = np.sort(order[first])
        return qa[keep], ta[keep]

    # -- pose
    def _pnp(
        self,
        features: _Features,
        keyframes: list[_Keyframe],
        guess: F64 | None,
        K: CameraIntrinsics,
        relocalized: bool = False,
    ) -> Fit | Miss:
        """The PnP pose of ``features`` against the map points of ``keyframes``, or why there is none."""
        import cv2

        cfg = self.config
        object_points: list[F64] = []
        image_points: list[F64] = []
        # the rows of the first keyframe's matches while it is not de-skewed yet
        first_rows: NDArray[np.intp] | None = None
        first_train: NDArray[np.intp] = np.zeros(0, np.intp)
        for kf in keyframes:
            qi, ti = self._match(features.descriptors, kf.descriptors)
            if self._first_unskewed is not None and kf is self._keyframes[0]:
                start = sum(p.shape[0] for p in object_points)
                first_rows = np.arange(start, start + len(ti))
                first_train = ti
            object_points.append(kf.points_world[ti])
            image_points.append(features.uv[qi])
        X = np.vstack(object_points) if object_points else np.zeros((0, 3))
        uv = np.vstack(image_points) if image_points else np.zeros((0, 2))
        n = X.shape[0]
        details: dict[str, Any] = {
            "features": features.uv.shape[0],
            "matches": n,
            "relocalized": relocalized,
        }
        if n < cfg.min_inliers:
            return Miss(f"{n} matches", details)
        dist: F64 | None = K.distortion_coefficients
        rolling = self.readout_s > 0.0
        uv_seen = uv
        if rolling:
            # undistorted pinhole pixels at the middle row's pose, from the motion model's rate
            uv = deskew_pixels(
                K, uv_seen, self.readout_s, np.zeros(3) if relocalized else self._rate()
            )
            dist = None
        if guess is not None:
            T_cw = invert_pose(guess)
            rvec0 = cv2.Rodrigues(T_cw[:3, :3])[0]
            tvec0 = T_cw[:3, 3].reshape(3, 1).copy()
        else:
            rvec0, tvec0 = np.zeros((3, 1)), np.zeros((3, 1))
        cv2.setRNGSeed(cfg.seed)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            X,
            uv,
            K.K,
            dist,
            rvec0,
            tvec0,
            useExtrinsicGuess=guess is not None,
            iterationsCount=cfg.ransac_iterations,
            reprojectionError=cfg.reprojection_px,
            confidence=0.999,
            flags=cv2.SOLVEPNP_EPNP,
        )
        if not ok or inliers is None or len(inliers) < cfg.min_inliers:
            found = 0 if inliers is None else len(inliers)
            return Miss(f"{found} PnP inliers of {n} matches", details)
        idx = inliers.reshape(-1)
        details["inliers"] = int(idx.size)
        rvec, tvec = cv2.solvePnPRefineLM(X[idx], uv[idx], K.K, dist, rvec, tvec)
        T = _pose(rvec, tvec)
        rate = self._rate_to(T) if rolling and not relocalized else None
        if rate is not None:
            # de-skewed again with this frame's own rate (and the first keyframe with it, the
            # best rate known for the first frame), and refined once: a second round feeds the
            # pose's noise back into the rate (on the real TUM subsets 2 and 3 rounds gave
            # larger and more scattered errors than 1)
            uv = deskew_pixels(K, uv_seen, self.readout_s, rate)
            if first_rows is not None:
                X[first_rows] = self._first_points(rate)[first_train]
            rvec, tvec = cv2.solvePnPRefineLM(X[idx], uv[idx], K.K, dist, rvec, tvec)
            T = _pose(rvec, tvec)
        projected = cv2.projectPoints(X[idx], rvec, tvec, K.K, dist)[0].reshape(-1, 2)
        residuals = projected - uv[idx]
        # the inlier set after refinement: points behind the camera cannot be inliers
        depth_ok = ((X[idx] - T[:3, 3]) @ T[:3, :3])[:, 2] > 0
        if int(depth_ok.sum()) < cfg.min_inliers:
            return Miss("PnP pose puts the map behind the camera", details)
        ok_residuals = residuals[depth_ok]
        details["rmse_px"] = math.sqrt(
            max(float((ok_residuals**2).sum()) / max(1, 2 * ok_residuals.shape[0] - 6), 1e-6)
        )
        both = reprojection_covariances(X[idx][depth_ok], T, K, uv[idx][depth_ok], ok_residuals)
        white, error = (None, None) if both is None else both
        # reprojection residuals are not depths: the RANSAC threshold judged them
        return Fit(T, white, idx.size / n, math.nan, details, error)

    def _relocalize(
        self, features: _Features, thumb: NDArray[np.float32], K: CameraIntrinsics
    ) -> Fit | Miss:
        scores = np.array([float(((kf.thumbnail - thumb) ** 2).sum()) for kf in self._keyframes])
        order = np.argsort(scores, kind="stable")[: self.config.relocalization_candidates]
        miss = Miss("no keyframe")
        for i in order:
            kf = self._keyframes[int(i)]
            found = self._pnp(features, [kf], kf.T_world_cam, K, relocalized=True)
            if isinstance(found, Fit):
                return found
            miss = found
        return Miss(f"re-localization failed ({miss.reason})", miss.details)

    # -- the odometry skeleton
    def prepare(self, frame: RGBDFrame) -> _Prepared | Miss:
        cfg = self.config
        if frame.rgb is None:
            return Miss("no colour image")
        features, thumb = self._features(frame)
        n_features = features.uv.shape[0]
        if n_features < cfg.min_features:
            return Miss(f"{n_features} ORB features", {"features": n_features})
        if not self._keyframes:
            with_depth = int(np.isfinite(features.points_cam[:, 2]).sum())
            if with_depth < cfg.min_inliers:
                return Miss(f"{with_depth} features with depth", {"features": n_features})
        return _Prepared(features, thumb, frame.intrinsics)

    def start(self, prepared: _Prepared) -> None:
        self._add_keyframe(prepared, np.eye(4))
        # the first keyframe is made before any rate is known: de-skewed at the next accepted frame
        self._first_unskewed = prepared if self.readout_s > 0.0 and self._keyframes else None

    def register(
        self, prepared: _Prepared, guess: F64, widen: float, variant: int = 0
    ) -> Fit | Miss:
        local = self._keyframes[-self.config.local_keyframes :]
        found = self._pnp(prepared.features, local, guess, prepared.K)
        if isinstance(found, Fit) or widen <= 1.0 or self._tried_relocalization:
            return found
        # recovering: like PTAM, also look for the best-matching stored keyframes (once per frame)
        self._tried_relocalization = True
        return self._relocalize(prepared.features, prepared.thumb, prepared.K)

    def commit(self, prepared: _Prepared, fit: Fit) -> bool:
        if self._first_unskewed is not None:  # the first step's rate: the first frame's best
            self._keyframes[0].points_world = self._first_points(self._rate())
            self._first_unskewed = None
        new_kf = self.config.extend_map and self._wants_keyframe(prepared.features, fit.T_odom_cam)
        if new_kf:
            self._add_keyframe(prepared, fit.T_odom_cam)
        return new_kf

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        self._tried_relocalization = False
        self._stamp_ns = frame.stamp_ns
        return super().update_frame(frame)

    # -- rolling shutter
    def _rate(self) -> F64:
        """Body-frame angular velocity [rad/s] of the motion model's last step (zero before one)."""
        rate = self._motion.body_rate()
        return np.zeros(3) if rate is None else rate

    def _map_points(self, prepared: _Prepared, rate: F64) -> F64:
        """The camera-frame points of a frame's features with depth, de-skewed with the body
        rate ``rate`` when the camera has a rolling shutter."""
        features = prepared.features
        ok = np.isfinite(features.points_cam[:, 2])
        points = features.points_cam[ok]
        if self.readout_s > 0.0:
            points = deskew_points(prepared.K, features.uv[ok], points, self.readout_s, rate)
        return points

    def _first_points(self, rate: F64) -> F64:
        """The first keyframe's map points de-skewed with the body rate ``rate``."""
        assert self._first_unskewed is not None
        T = self._keyframes[0].T_world_cam
        return self._map_points(self._first_unskewed, rate) @ T[:3, :3].T + T[:3, 3]

    def _rate_to(self, T: F64) -> F64 | None:
        """Body-frame angular velocity [rad/s] from the last accepted pose to ``T`` at this frame's stamp."""
        motion = self._motion
        dt = motion.unobserved_s(self._stamp_ns)
        if motion.last is None or dt <= 0.0:
            return None
        return so3_log((invert_pose(motion.last) @ T)[:3, :3]) / dt

    def _wants_keyframe(self, features: _Features, T: F64) -> bool:
        cfg = self.config
        last = self._keyframes[-1]
        rel = invert_pose(last.T_world_cam) @ T
        parallax = float(np.linalg.norm(rel[:3, 3])) / max(last.median_depth_m, 1e-3)
        angle = math.degrees(float(np.linalg.norm(so3_log(rel[:3, :3]))))
        if parallax > cfg.keyframe_parallax or angle > cfg.keyframe_angle_deg:
            return True
        qi, _ = self._match(features.descriptors, last.descriptors)
        return qi.size < cfg.keyframe_overlap * features.uv.shape[0]

    def _add_keyframe(self, prepared: _Prepared, T: F64) -> None:
        features = prepared.features
        ok = np.isfinite(features.points_cam[:, 2])
        if int(ok.sum()) < self.config.min_inliers:
            return
        # the frame's rate: the motion model has just accepted it
        points = self._map_points(prepared, self._rate())
        world = points @ T[:3, :3].T + T[:3, 3]
        self._keyframes.append(
            _Keyframe(
                T.copy(),
                features.descriptors[ok].copy(),
                world,
                prepared.thumb,
                float(np.median(points[:, 2])),
            )
        )
        del self._keyframes[: -self.config.max_keyframes]
