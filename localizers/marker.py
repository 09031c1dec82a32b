"""The ``marker`` localizer (the paper's ARToolKit role): ArUco markers, IPPE per marker or a joint PnP, no filtering.

Each frame stands alone: the camera pose ``T_world_cam`` comes from the detected map markers
(:class:`MarkerPoseSolver`), with a covariance from the PnP Jacobian and the corner noise, or
the frame is ``LOST`` when no usable marker is in view.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import LocalizerError
from vico.datasets.geometry import invert_pose, so3_log, so3_right_jacobian_inv
from vico.datasets.types import (
    CameraIntrinsics,
    ImuSample,
    Marker,
    MarkerMap,
    PoseEstimate,
    RGBDFrame,
    Status,
)

from .aruco import CornerRefinement, Detection, MarkerDetector, Region
from .base import LocalizerContext, Need, ReportFrame
from .clouds import rt_to_T
from .uncertainty import pose_error

__all__ = [
    "MarkerConfig",
    "MarkerFix",
    "MarkerLocalizer",
    "MarkerPoseSolver",
    "corner_covariance",
    "pose_covariance",
    "projection_jacobian",
    "reprojection_residuals",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class MarkerConfig:
    """Detection and pose settings shared by the three marker localizers."""

    select: Literal["best", "all"] = doc(
        "best: the single most confident marker (the paper); all: joint PnP over every visible map marker",
        default="all",
    )
    corner_refinement: CornerRefinement = field(
        default=CornerRefinement.LINES,
        metadata={
            "doc": "corner refinement: lines (edge-line fits with their own covariance), or"
            " ArUco's subpix, contour, apriltag, none"
        },
    )
    aruco3: bool = doc("use OpenCV's ArUco3 detection mode (useAruco3Detection)", default=False)
    corner_sigma_px: float = doc(
        "standard deviation of a detected corner, per image axis, where no refinement measured"
        " it (subpix, contour, apriltag, none; a marker the line fits failed on) [px]",
        default=0.5,
    )
    corner_shift_sigma_px: float = doc(
        "with corner_sigma_px: standard deviation of a common shift of a marker's corners"
        " towards or away from its centre [px]",
        default=0.3,
    )
    corner_floor_px: float = doc(
        "lines: added per image axis to each corner's measured covariance, what the line fits"
        " cannot see (pixel sampling, texture filtering) [px] (benchmarks/corner_noise.py)",
        default=0.02,
    )
    exposure_s: float = doc(
        "camera exposure time: the corner noise grows with the image motion over it [s] (0: off)",
        default=0.012,
    )
    blur_sigma_fraction: float = doc(
        "corner noise added per pixel of image motion over the exposure [px/px]"
        " (benchmarks/corner_noise.py)",
        default=0.02,
    )
    ambiguity_ratio: float = doc(
        "a marker's IPPE pose is ambiguous when its reprojection error is above this fraction of the flipped solution's",
        default=0.6,
    )
    max_reprojection_px: float = doc(
        "markers whose RMS reprojection error exceeds this are not used [px]", default=2.5
    )
    variance_test: float = doc(
        "significance level of the test of each fix's reprojection residuals against the corner"
        " noise model; when it rejects, the fix's covariance is scaled by chi^2 / dof (the a"
        " posteriori variance factor). 0: off, the filters' default (their gate tests each fix"
        " against the prediction, with 6 dof where a single marker's residuals have 2)",
        default=0.001,
    )
    continuity_s: float = doc(
        "marker: a single-marker fix takes the IPPE solution nearest in orientation to the last"
        " trusted fix when that is at most this old [s]; without one an ambiguous fix's"
        " covariance is widened to cover both (the filters choose by their prediction instead)",
        default=0.5,
    )

    def __post_init__(self) -> None:
        if self.select not in ("best", "all"):
            msg = f"select must be 'best' or 'all', got {self.select!r}"
            raise LocalizerError(msg)
        object.__setattr__(self, "corner_refinement", CornerRefinement(self.corner_refinement))
        if not (math.isfinite(self.corner_sigma_px) and self.corner_sigma_px > 0):
            msg = f"corner_sigma_px must be positive, got {self.corner_sigma_px}"
            raise LocalizerError(msg)
        if not (math.isfinite(self.corner_shift_sigma_px) and self.corner_shift_sigma_px >= 0):
            msg = f"corner_shift_sigma_px must be non-negative, got {self.corner_shift_sigma_px}"
            raise LocalizerError(msg)
        if not (0 < self.ambiguity_ratio <= 1):
            msg = f"ambiguity_ratio must be in (0, 1], got {self.ambiguity_ratio}"
            raise LocalizerError(msg)
        if not (math.isfinite(self.max_reprojection_px) and self.max_reprojection_px > 0):
            msg = f"max_reprojection_px must be positive, got {self.max_reprojection_px}"
            raise LocalizerError(msg)
        for name in ("corner_floor_px", "exposure_s", "blur_sigma_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                msg = f"{name} must be non-negative, got {value}"
                raise LocalizerError(msg)
        if not (math.isfinite(self.variance_test) and 0 <= self.variance_test < 1):
            msg = f"variance_test must be in [0, 1), got {self.variance_test}"
            raise LocalizerError(msg)
        if not (math.isfinite(self.continuity_s) and self.continuity_s >= 0):
            msg = f"continuity_s must be non-negative, got {self.continuity_s}"
            raise LocalizerError(msg)


# ----------------------------------------------------------------------------- PnP math


def reprojection_residuals(
    T_world_cam: F64, points_world: F64, pixels: F64, intrinsics: CameraIntrinsics
) -> F64:
    """Pinhole projections of world points ``(N, 3)`` minus the observed ``pixels`` ``(N, 2)`` [px], as ``(2N,)``."""
    R, p = T_world_cam[:3, :3], T_world_cam[:3, 3]
    X = (points_world - p) @ R  # rows: R^T (X - p)
    u = intrinsics.fx * X[:, 0] / X[:, 2] + intrinsics.cx
    v = intrinsics.fy * X[:, 1] / X[:, 2] + intrinsics.cy
    return (np.stack([u, v], axis=1) - pixels).reshape(-1)


def projection_jacobian(T_world_cam: F64, points_world: F64, intrinsics: CameraIntrinsics) -> F64:
    """Jacobian ``(2N, 6)`` of the projections of world points with respect to the camera pose.

    The pose perturbation is ``[dp, dtheta]``: ``p = p_hat + dp`` (world frame [m]) and
    ``R = R_hat exp(dtheta)`` (right, body [rad]), the covariance convention of vico. With
    ``X_c = R^T (X - p)``: ``dX_c/ddp = -R^T`` and ``dX_c/ddtheta = [X_c]_x``.
    """
    R, p = T_world_cam[:3, :3], T_world_cam[:3, 3]
    Xc = (points_world - p) @ R
    x, y, z = Xc[:, 0], Xc[:, 1], Xc[:, 2]
    n = Xc.shape[0]
    J_pi = np.zeros((n, 2, 3))
    J_pi[:, 0, 0] = intrinsics.fx / z
    J_pi[:, 0, 2] = -intrinsics.fx * x / z**2
    J_pi[:, 1, 1] = intrinsics.fy / z
    J_pi[:, 1, 2] = -intrinsics.fy * y / z**2
    A = np.zeros((n, 3, 6))
    A[:, :, :3] = -R.T
    A[:, 0, 4], A[:, 0, 5] = -z, y  # [X_c]_x rows
    A[:, 1, 3], A[:, 1, 5] = z, -x
    A[:, 2, 3], A[:, 2, 4] = -y, x
    return np.einsum("nij,njk->nik", J_pi, A).reshape(2 * n, 6)


def corner_covariance(corners_px: list[F64], sigma_px: float, shift_sigma_px: float) -> F64:
    """Covariance ``(8M, 8M)`` of the corners of ``M`` markers ``(4, 2)`` each [px^2].

    Each coordinate has independent noise ``sigma_px``; in addition the four corners of a
    marker move together towards or away from its centre by a shift of standard deviation
    ``shift_sigma_px`` (what blur and corner refinement do to a marker's apparent size).
    """
    n = len(corners_px)
    S = np.eye(8 * n) * sigma_px**2
    for k, c in enumerate(corners_px):
        d = c - c.mean(axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        u = d.reshape(8)
        S[8 * k : 8 * k + 8, 8 * k : 8 * k + 8] += shift_sigma_px**2 * np.outer(u, u)
    return S


def pose_covariance(J: F64, corner_cov: F64) -> F64:
    """Covariance (6x6) of a least-squares pose fitted to pixels with covariance ``corner_cov``.

    ``A Sigma A^T`` with ``A = (J^T J)^-1 J^T`` (the unweighted fit's sensitivity); for
    ``Sigma = sigma^2 I`` this is the Gauss-Newton ``sigma^2 (J^T J)^-1``.
    """
    return _sandwich(_sensitivity(J), corner_cov)


def _sensitivity(J: F64) -> F64:
    """``A = (J^T J)^-1 J^T`` (6 x 2N): the unweighted fit's pose change per pixel."""
    return np.asarray(np.linalg.solve(J.T @ J, J.T), dtype=np.float64)


def _sandwich(A: F64, corner_cov: F64) -> F64:
    """``A Sigma A^T``, symmetrized."""
    cov = A @ corner_cov @ A.T
    return 0.5 * (cov + cov.T)


def variance_factor(
    J: F64,
    corner_cov: F64,
    residuals: F64,
    significance: float,
    gate: dict[int, float],
    sensitivity: F64 | None = None,
) -> float:
    """The a posteriori variance factor of a PnP fit: ``chi^2 / dof`` of its reprojection
    residuals when their global test rejects the corner noise model at ``significance``, else 1.

    ``chi^2 = r^T (P Sigma P^T)^+ r`` with ``P = I - J (J^T J)^-1 J^T``: the residuals of the
    unweighted fit (``J``: :func:`projection_jacobian`) and their covariance under the corners'
    ``Sigma``, ``dof = 2 n - 6`` for ``n`` corners (``sensitivity``: ``(J^T J)^-1 J^T`` when the
    caller has it). ``gate`` caches the chi-square quantile per
    ``dof``. The geodesists' global test of a least-squares adjustment (Baarda's
    ``alpha = 0.001``, the default of ``variance_test``): when the corners are noisier than their
    model says (small, blurred markers: the edge profiles of a blur wider than the window the
    line fits sample are pinned to the window's centre), the residuals show it.
    """
    dof = len(residuals) - 6
    if dof <= 0:
        return 1.0
    P = np.eye(len(residuals)) - J @ (_sensitivity(J) if sensitivity is None else sensitivity)
    Cr = P @ corner_cov @ P.T
    chi2 = float(
        residuals @ np.linalg.pinv(0.5 * (Cr + Cr.T), rcond=1e-9, hermitian=True) @ residuals
    )
    if dof not in gate:
        from vico.datasets.chi2 import chi2_ppf

        gate[dof] = chi2_ppf(1.0 - significance, dof)
    return chi2 / dof if chi2 > gate[dof] else 1.0


def _projections(T_world_cam: F64, points_world: F64, intrinsics: CameraIntrinsics) -> F64:
    """Pinhole projections ``(S, N, 2)`` of world points under ``S`` camera poses ``(S, 4, 4)``."""
    R = T_world_cam[:, :3, :3]
    X = np.einsum("snk,ski->sni", points_world[None] - T_world_cam[:, None, :3, 3], R)
    u = intrinsics.fx * X[..., 0] / X[..., 2] + intrinsics.cx
    v = intrinsics.fy * X[..., 1] / X[..., 2] + intrinsics.cy
    return np.stack([u, v], axis=-1)


@dataclass(frozen=True, slots=True, eq=False)
class MarkerFix:
    """A camera pose from markers: ``T_world_cam``, its 6x6 covariance, the markers used, their RMS reprojection [px]."""

    T_world_cam: F64
    covariance: F64
    marker_ids: tuple[int, ...]
    rms_px: float
    ambiguous: bool  # a single marker whose two IPPE solutions fit about equally well
    #: for a single-marker fix, the marker's other IPPE solution (the planar flip) as a fix of
    #: its own; continuity or a filter's prediction chooses between the two
    alternative: MarkerFix | None = None
    #: the part of ``covariance`` from the corner noise that one view shares between
    #: consecutive frames (``corner_floor_px``), which averaging fixes does not reduce
    systematic: F64 | None = None

    @property
    def white_covariance(self) -> F64:
        """``covariance`` without :attr:`systematic`: the noise that is new in every frame."""
        return self.covariance if self.systematic is None else self.covariance - self.systematic

    def nearest(self, T_world_cam: F64) -> MarkerFix:
        """This fix or its :attr:`alternative`, whichever is closer in orientation to ``T_world_cam``."""
        if self.alternative is None:
            return self
        here = _rotation_angle(self.T_world_cam, T_world_cam)
        there = _rotation_angle(self.alternative.T_world_cam, T_world_cam)
        return self.alternative if there < here else self

    def covering(self) -> MarkerFix:
        """This fix with a covariance that also covers the flipped solution.

        An ambiguous fix is one of two poses that fit the corners about equally well. A single
        Gaussian cannot describe that, so the covariance becomes ``S0 + d d^T + J S1 J^T``: ``d``
        is the pose difference to the other solution and ``J S1 J^T`` that solution's own
        covariance carried to this pose (``J = diag(I, J_r^-1(d_rot))``, first order). It bounds
        the second moment of the error about this pose whichever solution is the true one.
        """
        if self.alternative is None:
            return self
        d = pose_error(self.T_world_cam, self.alternative.T_world_cam)
        J = np.eye(6)
        J[3:, 3:] = so3_right_jacobian_inv(d[3:])
        cov = self.covariance + np.outer(d, d) + J @ self.alternative.covariance @ J.T
        return dataclasses.replace(self, covariance=0.5 * (cov + cov.T), alternative=None)


def _rotation_angle(A: F64, B: F64) -> float:
    c = (float(np.trace(A[:3, :3].T @ B[:3, :3])) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


@dataclass(slots=True, eq=False)
class _Candidate:
    marker: Marker
    detection: Detection
    poses: tuple[F64, ...]  # T_world_cam of the IPPE solutions, best first
    errors: tuple[float, ...]  # their RMS reprojection errors [px]
    ratio: float  # errors[0] / errors[1]: near 1 is ambiguous
    corners_world: F64
    covariances: tuple[F64, F64 | None] | None = None  # of poses[0] (_pose_covs), when needed


class MarkerPoseSolver:
    """Detected markers -> camera pose in the world, as :class:`MarkerConfig` says."""

    def __init__(
        self, config: MarkerConfig, marker_map: MarkerMap, intrinsics: CameraIntrinsics
    ) -> None:
        self.config = config
        self.marker_map = marker_map
        self.intrinsics = intrinsics
        self.detector = MarkerDetector(
            marker_map.dictionaries or (marker_map.dictionary,),
            config.corner_refinement,
            aruco3=config.aruco3,
            min_marker_length_ratio=0.02,
        )
        self._K = intrinsics.K
        self._dist = intrinsics.distortion_coefficients
        self._distorted = bool(np.any(self._dist))
        self._zero = np.zeros(5)
        self._variance_gate: dict[int, float] = {}
        #: added (in quadrature) to the corner noise of the next solve, e.g. for motion blur [px]
        self.extra_sigma_px = 0.0

    # -- detection
    def detect(
        self, rgb: NDArray[np.uint8], regions: list[Region] | None = None
    ) -> list[Detection]:
        """Map markers in the image (undistorted corners when the camera has distortion)."""
        import cv2

        found = []
        for d in self.detector.detect(rgb, regions):
            if self.marker_map.get(d.marker_id, d.dictionary) is None:
                continue
            if self._distorted:
                pts = cv2.undistortPoints(
                    d.corners_px.reshape(-1, 1, 2), self._K, self._dist, P=self._K
                ).reshape(4, 2)
                d = Detection(
                    d.dictionary,
                    d.marker_id,
                    pts.astype(np.float64),
                    _undistorted_covariance(d, self._K, self._dist),
                )
            found.append(d)
        return found

    # -- pose
    def _corner_cov(self, detections: list[Detection]) -> F64:
        """The corners' covariance ``(8N, 8N)`` [px^2]: what the refinement measured (``lines``)
        plus ``corner_floor_px`` per axis, else the ``corner_sigma_px`` /
        ``corner_shift_sigma_px`` model; the motion-blur term ``extra_sigma_px`` is added per
        axis either way."""
        c = self.config
        blur2 = self.extra_sigma_px**2
        if all(d.covariance is not None for d in detections):
            out = np.zeros((8 * len(detections), 8 * len(detections)))
            for k, d in enumerate(detections):
                assert d.covariance is not None
                out[8 * k : 8 * k + 8, 8 * k : 8 * k + 8] = d.covariance
            return out + np.eye(len(out)) * (c.corner_floor_px**2 + blur2)
        sigma = math.sqrt(c.corner_sigma_px**2 + blur2)
        return corner_covariance([d.corners_px for d in detections], sigma, c.corner_shift_sigma_px)

    def _candidate(self, marker: Marker, detection: Detection) -> _Candidate | None:
        import cv2

        n, rvecs, tvecs, errors = cv2.solvePnPGeneric(
            marker.corners_marker(),
            detection.corners_px,
            self._K,
            self._zero,
            flags=cv2.SOLVEPNP_IPPE_SQUARE,
        )
        if n < 1:
            return None
        errs = [float(e) for e in np.asarray(errors).reshape(-1)]
        poses = tuple(
            marker.T_world_marker @ invert_pose(rt_to_T(r, t))
            for r, t in zip(rvecs, tvecs, strict=True)
        )
        if not math.isfinite(errs[0]) or errs[0] > self.config.max_reprojection_px:
            return None
        ratio = errs[0] / errs[1] if len(errs) > 1 and errs[1] > 0 else 1.0
        return _Candidate(
            marker, detection, poses, tuple(errs), float(ratio), marker.corners_world()
        )

    def _pose_covs(
        self, T: F64, detections: list[Detection], points_world: F64
    ) -> tuple[F64, F64 | None]:
        """The pose covariance from the corners' covariance through the PnP Jacobian, and its
        part from ``corner_floor_px`` alone (measured corners only, else ``None``), both times
        the fit's :func:`variance_factor` when ``variance_test`` is on."""
        J = projection_jacobian(T, points_world, self.intrinsics)
        A = _sensitivity(J)
        corner_cov = self._corner_cov(detections)
        factor = 1.0
        if self.config.variance_test > 0:
            pixels = np.concatenate([d.corners_px for d in detections])
            r = reprojection_residuals(T, points_world, pixels, self.intrinsics)
            factor = variance_factor(
                J, corner_cov, r, self.config.variance_test, self._variance_gate, A
            )
        cov = factor * _sandwich(A, corner_cov)
        if not all(d.covariance is not None for d in detections):
            return cov, None
        # the floor is white per axis: A (floor^2 I) A^T
        return cov, (factor * self.config.corner_floor_px**2) * (A @ A.T)

    def _fix(
        self,
        T: F64,
        cands: list[_Candidate],
        rms_px: float,
        ambiguous: bool,
        alternative: MarkerFix | None = None,
    ) -> MarkerFix:
        """The fix of pose ``T`` from the markers of ``cands``, with its covariances."""
        if len(cands) == 1 and T is cands[0].poses[0]:
            cov, systematic = self._covariances(cands[0])
        else:
            pts = np.concatenate([c.corners_world for c in cands])
            cov, systematic = self._pose_covs(T, [c.detection for c in cands], pts)
        ids = tuple(c.marker.id for c in cands)
        return MarkerFix(T, cov, ids, rms_px, ambiguous, alternative, systematic)

    def _covariances(self, c: _Candidate) -> tuple[F64, F64 | None]:
        if c.covariances is None:
            c.covariances = self._pose_covs(c.poses[0], [c.detection], c.corners_world)
        return c.covariances

    def _rms(self, T: F64, cands: list[_Candidate]) -> F64:
        """RMS reprojection errors [px] ``(S, M)`` of each candidate's corners under poses ``T`` ``(S, 4, 4)``."""
        pts = np.concatenate([c.corners_world for c in cands])
        pix = np.concatenate([c.detection.corners_px for c in cands])
        r = (_projections(T, pts, self.intrinsics) - pix).reshape(T.shape[0], len(cands), 8)
        with np.errstate(invalid="ignore"):
            out = np.sqrt((r**2).mean(axis=2) * 2.0)
        return np.where(np.isfinite(out), out, np.inf)

    def _joint(self, cands: list[_Candidate]) -> tuple[F64, list[_Candidate]] | None:
        import cv2

        starts = np.stack([T for c in cands for T in c.poses])
        scores = (self._rms(starts, cands) ** 2).mean(axis=1)
        T0 = starts[int(np.argmin(scores))]
        used = list(cands)
        for _ in range(2):
            pts = np.concatenate([c.corners_world for c in used])
            pix = np.concatenate([c.detection.corners_px for c in used])
            T_cw = invert_pose(T0)
            rvec0 = cv2.Rodrigues(np.ascontiguousarray(T_cw[:3, :3]))[0]
            tvec0 = T_cw[:3, 3].reshape(3, 1).copy()
            rvec, tvec = cv2.solvePnPRefineLM(pts, pix, self._K, self._zero, rvec0, tvec0)
            T0 = invert_pose(rt_to_T(rvec, tvec))
            rms = self._rms(T0[None], used)[0]
            keep = [
                c for c, e in zip(used, rms, strict=True) if e <= self.config.max_reprojection_px
            ]
            if len(keep) == len(used):
                return T0, used
            if not keep:
                return None
            used = keep
        return T0, used

    def solve(self, detections: list[Detection]) -> MarkerFix | None:
        """The camera pose from the detected map markers, or ``None`` when none is usable."""
        cands = []
        for d in detections:
            marker = self.marker_map.get(d.marker_id, d.dictionary)
            if marker is None:
                continue
            c = self._candidate(marker, d)
            if c is not None:
                cands.append(c)
        if not cands:
            return None
        if self.config.select == "best" or len(cands) == 1:
            # confidence: unambiguous before ambiguous, then the most precise position
            best = min(
                cands,
                key=lambda c: (
                    c.ratio > self.config.ambiguity_ratio,
                    float(np.trace(self._covariances(c)[0][:3, :3])),
                ),
            )
            ambiguous = best.ratio > self.config.ambiguity_ratio and len(best.poses) > 1
            alternative = (
                self._fix(best.poses[1], [best], best.errors[1], ambiguous)
                if len(best.poses) > 1
                else None
            )
            return self._fix(best.poses[0], [best], best.errors[0], ambiguous, alternative)
        joint = self._joint(cands)
        if joint is None:
            return None
        T, used = joint
        rms = float(np.sqrt(np.mean(self._rms(T[None], used) ** 2)))
        # joint PnP over two or more markers is not ambiguous (it starts from every marker's
        # IPPE solutions and keeps the best joint fit)
        ambiguous = len(used) == 1 and used[0].ratio > self.config.ambiguity_ratio
        return self._fix(T, used, rms, ambiguous)

    def measure(
        self, rgb: NDArray[np.uint8], regions: list[Region] | None = None
    ) -> MarkerFix | None:
        """Detect and solve in one call."""
        return self.solve(self.detect(rgb, regions))


def corners_at(
    stamp_ns: int, detections: list[Detection]
) -> tuple[int, dict[tuple[str, int], F64]]:
    """A frame's marker corners by (dictionary, id), with its stamp, for :func:`corner_speed`."""
    return stamp_ns, {(d.dictionary, d.marker_id): d.corners_px for d in detections}


def image_speed(T_before: F64, T_after: F64, dt_s: float, intrinsics: CameraIntrinsics) -> float:
    """The image speed [px/s] of a camera moving from ``T_before`` to ``T_after`` (world poses)
    in ``dt_s``: ``f (|omega| + |v| / 1 m)``, the motion of a point about 1 m away (as the
    filters predict it)."""
    f = max(intrinsics.fx, intrinsics.fy)
    angle = float(np.linalg.norm(so3_log(T_before[:3, :3].T @ T_after[:3, :3])))
    shift = float(np.linalg.norm(T_after[:3, 3] - T_before[:3, 3]))
    return f * (angle + shift) / dt_s


def corner_speed(
    previous: tuple[int, dict[tuple[str, int], F64]] | None,
    stamp_ns: int,
    detections: list[Detection],
    max_gap_s: float = 0.1,
) -> float:
    """The fastest mean corner motion [px/s] of a marker seen in this frame and in ``previous``
    (:func:`corners_at` of an earlier frame at most ``max_gap_s`` before), else 0."""
    if previous is None or not (0 < (stamp_ns - previous[0]) * 1e-9 <= max_gap_s):
        return 0.0
    dt = (stamp_ns - previous[0]) * 1e-9
    speed = 0.0
    for d in detections:
        before = previous[1].get((d.dictionary, d.marker_id))
        if before is not None:
            speed = max(speed, float(np.linalg.norm(d.corners_px - before, axis=1).mean()) / dt)
    return speed


def _undistorted_covariance(detection: Detection, K: F64, dist: F64) -> F64 | None:
    """A detection's corner covariance carried through the undistortion (its local Jacobian,
    by central differences of half a pixel), or ``None`` when it has none."""
    import cv2

    if detection.covariance is None:
        return None
    J = np.zeros((8, 8))
    h = 0.5
    for k, corner in enumerate(detection.corners_px):
        for axis in range(2):
            step = np.zeros(2)
            step[axis] = h
            pts = np.stack([corner + step, corner - step]).reshape(-1, 1, 2)
            moved = cv2.undistortPoints(pts, K, dist, P=K).reshape(2, 2)
            J[2 * k : 2 * k + 2, 2 * k + axis] = (moved[0] - moved[1]) / (2 * h)
    cov: F64 = J @ detection.covariance @ J.T
    return cov


def frame_rgb(frame: RGBDFrame, source: str) -> NDArray[np.uint8]:
    """The frame's colour image, or a :class:`LocalizerError` naming the log."""
    if frame.rgb is None:
        msg = f"{source}: frame at {frame.stamp_ns} ns has no colour image"
        raise LocalizerError(msg)
    return frame.rgb


class MarkerLocalizer:
    """ArUco + IPPE / joint PnP per frame, no filtering: ``TRACKING`` with a covariance, or ``LOST``.

    The one memory it keeps is the last fix, to resolve a single marker's planar ambiguity
    (its two IPPE solutions can fit about equally well) by continuity, as ARToolKit's
    ``arGetTransMatCont`` does: a single-marker fix takes the solution nearest the last
    trusted fix (an unambiguous one, or one resolved so) within ``continuity_s``. Without one,
    an ambiguous fix is reported with a covariance that covers both solutions
    (:meth:`MarkerFix.covering`) and is not trusted.
    """

    name: ClassVar[str] = "marker"
    description: ClassVar[str] = (
        "fiducial markers per frame (ArUco, IPPE or joint PnP), no filter: the paper's ARToolKit"
    )
    Config: ClassVar[type[MarkerConfig]] = MarkerConfig
    needs: ClassVar[frozenset[Need]] = frozenset({Need.RGB, Need.MARKER_MAP})
    reports_in: ClassVar[ReportFrame] = ReportFrame.WORLD

    def __init__(self, config: MarkerConfig, context: LocalizerContext) -> None:
        if context.marker_map is None or context.intrinsics is None:
            msg = f"{context.source}: marker needs a marker map and camera intrinsics"
            raise LocalizerError(msg)
        self.config = config
        self.context = context
        self.solver = MarkerPoseSolver(config, context.marker_map, context.intrinsics)
        self.last_detections: list[Detection] = []
        self._last: tuple[int, F64] | None = None  # stamp and pose of the last fix
        self._previous_corners: tuple[int, dict[tuple[str, int], F64]] | None = None
        self._image_speed: tuple[int, float] | None = None  # stamp, px/s (image_speed)

    def reset(self, initial: PoseEstimate | None = None) -> None:
        """Forget the last fix (the initial pose, when given, takes its place)."""
        self._last = None
        self._previous_corners = None
        self._image_speed = None
        if initial is not None and initial.status is not Status.LOST:
            self._last = (initial.stamp_ns, initial.T_world_cam)

    def update_imu(self, sample: ImuSample) -> None:
        """Not used."""

    def update_frame(self, frame: RGBDFrame) -> PoseEstimate:
        self.last_detections = self.solver.detect(frame_rgb(frame, self.context.source))
        previous = self._previous_corners
        self._previous_corners = corners_at(frame.stamp_ns, self.last_detections)
        c = self.config
        # motion blur from how fast the corners moved since the previous frame; a marker that
        # was not in it (entering the view) is blurred by the camera's motion all the same:
        # then the image speed of the last two trusted fixes (within continuity_s)
        speed = corner_speed(previous, frame.stamp_ns, self.last_detections)
        motion = self._image_speed
        if (
            speed == 0.0
            and motion is not None
            and 0 <= (frame.stamp_ns - motion[0]) * 1e-9 <= c.continuity_s
        ):
            speed = motion[1]
        self.solver.extra_sigma_px = c.blur_sigma_fraction * c.exposure_s * speed
        fix = self.solver.solve(self.last_detections) if self.last_detections else None
        if fix is None:
            return PoseEstimate.lost(frame.stamp_ns)
        trusted = True  # unambiguous, or resolved from a trusted fix
        last = self._last
        if fix.alternative is not None:
            if (
                last is not None
                and 0 <= (frame.stamp_ns - last[0]) * 1e-9 <= self.config.continuity_s
            ):
                fix = fix.nearest(last[1])
            elif fix.ambiguous:
                fix, trusted = fix.covering(), False
        if trusted:
            if last is not None and 0 < (frame.stamp_ns - last[0]) * 1e-9 <= c.continuity_s:
                self._image_speed = (
                    frame.stamp_ns,
                    image_speed(
                        last[1],
                        fix.T_world_cam,
                        (frame.stamp_ns - last[0]) * 1e-9,
                        self.solver.intrinsics,
                    ),
                )
            self._last = (frame.stamp_ns, fix.T_world_cam)
        return PoseEstimate(frame.stamp_ns, fix.T_world_cam, fix.covariance, Status.TRACKING)
