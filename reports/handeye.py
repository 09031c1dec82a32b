"""Hand-eye calibration of a motion-capture body to the camera: ``T_body_cam`` from the estimates and the ground truth.

Motion capture tracks a marker body; the camera's optical frame sits at an unknown, fixed
``X = T_body_cam`` on it. With the body poses ``B_i = T_world_body(t_i)`` and the camera
estimates ``C_i = T_odom_cam(t_i)`` at matched stamps, every pair of epochs gives
``A X = X B`` with ``A = B_i^-1 B_j`` (the body's motion) and ``B = C_i^-1 C_j`` (the camera's),
whatever the world and odometry frames are.

:func:`estimate_T_body_cam` associates the stamps as :func:`vico.reports.evaluate` does, pairs
each matched pose with the first one ``pair_spacing_s`` later (pairs whose body turns by less
than ``min_pair_rotation_deg`` are dropped: they say little about the rotation), and solves

- the rotation by Park and Martin's least squares on the axis-angle vectors
  (``log R_A = R_X log R_B``, a Kabsch fit over all pairs), then
- the translation by linear least squares on ``(R_A - I) t_X = R_X t_B - t_A``;

one pass then drops the pairs whose residuals are far above the median (a marker pose flip,
a relocalization jump) and solves again. Only the rotation and the translation of ``X`` are
identifiable, the estimate's scale is taken as 1 (vico's localizers are metric), and the
motion must turn about at least two non-parallel axes; otherwise :class:`EvaluationError`
says so, with how much the log turned.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vico.datasets.errors import EvaluationError
from vico.datasets.geometry import invert_pose
from vico.datasets.types import PoseEstimate, Status, Trajectory

from .association import associate
from .estimates import EstimateTable
from .evaluation import EvalOptions

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "HandEyeResult",
    "describe_T_body_cam",
    "estimate_T_body_cam",
    "given_T_body_cam_metrics",
    "solve_ax_xb",
]

F64 = NDArray[np.float64]

#: the fewest pose pairs a solution is accepted from
MIN_PAIRS = 3
#: a pair is an outlier when a residual exceeds this many times the median ...
_OUTLIER_FACTOR = 5.0
#: ... and these floors [deg], [m] (noise-free data keep every pair)
_OUTLIER_FLOOR_DEG = 0.5
_OUTLIER_FLOOR_M = 0.005
_PREFIX = "cannot estimate T_body_cam"


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    """``T_body_cam`` (4x4) solved from ``n_pairs`` pose pairs of ``n_matched`` matched poses.

    ``rotation_rms_deg`` and ``translation_rms_m`` are the RMS rotation angle and translation
    norm of ``(A X)^-1 X B`` over the pairs used; ``rotation_spread_deg`` the RMS rotation of
    those pairs about the three principal axes of their rotation vectors (largest first: the
    second is what makes ``X`` observable); ``n_rejected`` the pairs dropped as outliers.
    """

    T_body_cam: F64
    n_pairs: int
    n_matched: int
    rotation_rms_deg: float
    translation_rms_m: float
    rotation_spread_deg: tuple[float, float, float]
    pair_spacing_s: float
    n_rejected: int = 0

    def to_metrics(self) -> dict[str, Any]:
        """The keys this result adds to the ``reference`` block of ``metrics.json``."""
        return {
            "T_body_cam": [[float(v) for v in row] for row in self.T_body_cam],
            "T_body_cam_source": "estimated",
            "T_body_cam_fit": {
                "pairs": int(self.n_pairs),
                "rejected_pairs": int(self.n_rejected),
                "matched": int(self.n_matched),
                "pair_spacing_s": float(self.pair_spacing_s),
                "rotation_rms_deg": float(self.rotation_rms_deg),
                "translation_rms_m": float(self.translation_rms_m),
                "rotation_spread_deg": [float(v) for v in self.rotation_spread_deg],
            },
        }

    def describe(self) -> str:
        """One line: ``T_body_cam estimated from N pose pairs: t = [...] m, rpy = [...] deg (residual ...)``."""
        return _estimated_line(
            self.T_body_cam, self.n_pairs, self.rotation_rms_deg, self.translation_rms_m
        )


def given_T_body_cam_metrics(T_body_cam: Any, file: str | Path | None = None) -> dict[str, Any]:
    """The ``reference`` keys of a given ``T_body_cam`` (``--gt-T-body-cam FILE.yaml``)."""
    T = np.asarray(T_body_cam, dtype=np.float64)
    out: dict[str, Any] = {
        "T_body_cam": [[float(v) for v in row] for row in T],
        "T_body_cam_source": "given",
    }
    if file is not None:
        out["T_body_cam_file"] = str(file)
    return out


def _rpy_deg(R: F64) -> F64:
    """Roll, pitch, yaw [deg] of ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(R).as_euler("xyz", degrees=True), dtype=np.float64)


def _vector(values: Iterable[float], digits: int) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _pose_text(T: F64) -> str:
    return f"t = {_vector(T[:3, 3], 4)} m, rpy = {_vector(_rpy_deg(T[:3, :3]), 2)} deg"


def _estimated_line(T: F64, pairs: int, rotation_deg: float, translation_m: float) -> str:
    return (
        f"T_body_cam estimated from {pairs} pose pairs: {_pose_text(T)} "
        f"(residual {rotation_deg:.3g} deg, {1000.0 * translation_m:.3g} mm)"
    )


def describe_T_body_cam(reference: Mapping[str, Any]) -> str | None:
    """The one-line description of the ``T_body_cam`` of a ``reference`` metrics block
    (``None`` when it has none or it is malformed)."""
    try:
        T = np.asarray(reference.get("T_body_cam"), dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return None
    pose = _pose_text(T)
    source = reference.get("T_body_cam_source")
    if source == "estimated":
        fit = reference.get("T_body_cam_fit")
        fit = fit if isinstance(fit, Mapping) else {}
        try:
            return _estimated_line(
                T,
                int(fit["pairs"]),
                float(fit["rotation_rms_deg"]),
                float(fit["translation_rms_m"]),
            )
        except (KeyError, TypeError, ValueError):
            return f"T_body_cam estimated: {pose}"
    if source == "given":
        file = reference.get("T_body_cam_file")
        return f"T_body_cam given{f' in {file}' if file else ''}: {pose}"
    return f"T_body_cam: {pose}"


# ----------------------------------------------------------------------------- the solver


def _rotvecs(R: F64) -> F64:
    """Rotation vectors [rad] of a stack of rotation matrices ``(N, 3, 3)``."""
    from scipy.spatial.transform import Rotation

    if len(R) == 0:
        return np.zeros((0, 3))
    return np.asarray(Rotation.from_matrix(R).as_rotvec(), dtype=np.float64).reshape(-1, 3)


def _residuals(A: F64, B: F64, X: F64) -> tuple[F64, F64]:
    """Rotation angle [rad] and translation norm [m] of ``(A X)^-1 (X B)`` per pair."""
    E = invert_pose(A @ X) @ (X @ B)
    return np.linalg.norm(_rotvecs(E[:, :3, :3]), axis=1), np.linalg.norm(E[:, :3, 3], axis=1)


def solve_ax_xb(A: F64, B: F64) -> F64:
    """The least-squares ``X`` of ``A_k X = X B_k`` over stacks of rigid transforms ``(N, 4, 4)``.

    Rotation: Park and Martin, ``log R_A = R_X log R_B`` fitted over all pairs (Kabsch, so
    the result is a proper rotation); translation: ``(R_A - I) t_X = R_X t_B - t_A`` in linear
    least squares. Needs rotation about two non-parallel axes among the pairs (not checked here).
    """
    alpha = _rotvecs(A[:, :3, :3])
    beta = _rotvecs(B[:, :3, :3])
    H = beta.T @ alpha  # sum of beta_k alpha_k^T
    U, _, Vt = np.linalg.svd(H)
    d = 1.0 if np.linalg.det(Vt.T @ U.T) >= 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    M = (A[:, :3, :3] - np.eye(3)).reshape(-1, 3)
    rhs = (np.einsum("ij,kj->ki", R, B[:, :3, 3]) - A[:, :3, 3]).reshape(-1)
    t = np.linalg.lstsq(M, rhs, rcond=None)[0]
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = t
    return X


def _spread_deg(alpha: F64) -> tuple[float, float, float]:
    """RMS rotation [deg] of the pairs about the principal axes of their rotation vectors."""
    s = np.linalg.svd(np.degrees(alpha) / math.sqrt(len(alpha)), compute_uv=False)
    return float(s[0]), float(s[1]), float(s[2])


def _tracked(estimate: Any) -> Trajectory:
    table = EstimateTable.coerce(estimate)
    keep = table.usable_indices((Status.TRACKING,))
    return Trajectory(table.stamps_ns[keep], table.positions[keep], table.quats_xyzw[keep])


def _pairs(stamps_ns: NDArray[np.int64], spacing_s: float) -> tuple[NDArray[np.intp], ...]:
    """Each matched pose with the first one at least ``spacing_s`` later (within 1.5 times that)."""
    spacing = round(spacing_s * 1e9)
    i = np.arange(len(stamps_ns), dtype=np.intp)
    j = np.searchsorted(stamps_ns, stamps_ns + spacing, side="left").astype(np.intp)
    ok = j < len(stamps_ns)
    i, j = i[ok], j[ok]
    near = stamps_ns[j] - stamps_ns[i] <= 1.5 * spacing
    return i[near], j[near]


def _axes_needed(what: str) -> EvaluationError:
    return EvaluationError(
        f"{_PREFIX}: {what}; hand-eye calibration needs rotation about at least two non-parallel axes"
    )


def estimate_T_body_cam(
    reference: Trajectory,
    estimate: Trajectory | EstimateTable | pd.DataFrame | Iterable[PoseEstimate],
    options: EvalOptions | None = None,
    *,
    pair_spacing_s: float = 1.0,
    min_pair_rotation_deg: float = 3.0,
    min_axis_spread_deg: float = 1.0,
) -> HandEyeResult:
    """Solve ``T_body_cam`` from the body poses ``reference`` (``T_world_body``) and the camera
    ``estimate`` (``T_odom_cam``, any odometry or world frame; its ``TRACKING`` poses are used).

    Stamps are associated by ``options`` (rule, ``t_max_diff_s``, ``t_offset_s``,
    ``max_gap_s``; evo's nearest rule by default) exactly as :func:`vico.reports.evaluate`
    does. Pairs are ``pair_spacing_s`` apart and turn by at least ``min_pair_rotation_deg``;
    their RMS rotation about the second principal axis must reach ``min_axis_spread_deg``.
    Raises :class:`EvaluationError` (one line: what was missing and how much the log turned)
    when the motion cannot determine ``X``.
    """
    opts = options or EvalOptions()
    for name, value in (
        ("pair spacing", pair_spacing_s),
        ("minimum pair rotation", min_pair_rotation_deg),
        ("minimum axis spread", min_axis_spread_deg),
    ):
        if not (math.isfinite(value) and value > 0):
            msg = f"{_PREFIX}: the {name} must be a positive number, got {value}"
            raise EvaluationError(msg)
    tracked = _tracked(estimate)
    if len(tracked) == 0:
        msg = f"{_PREFIX}: the estimate has no tracked pose"
        raise EvaluationError(msg)
    try:
        assoc = associate(
            reference,
            tracked,
            rule=opts.association,
            t_max_diff_s=opts.t_max_diff_s,
            t_offset_s=opts.t_offset_s,
            max_gap_s=opts.max_gap_s,
        )
    except EvaluationError as exc:
        raise EvaluationError(f"{_PREFIX}: {exc}") from None
    body = assoc.reference.poses()
    cam = assoc.estimate.poses()
    stamps = assoc.estimate.stamps_ns
    n = len(stamps)
    span = (stamps[-1] - stamps[0]) * 1e-9
    i, j = _pairs(stamps, pair_spacing_s)
    if i.size == 0 and span < pair_spacing_s:
        msg = f"{_PREFIX}: the {n} matched poses span {span:.3g} s, less than the pair spacing of {pair_spacing_s:g} s"
        raise EvaluationError(msg)
    if i.size == 0:
        msg = f"{_PREFIX}: no two of the {n} matched poses are {pair_spacing_s:g} to {1.5 * pair_spacing_s:g} s apart (the estimate's tracked stretches are too short)"
        raise EvaluationError(msg)
    A = invert_pose(body[i]) @ body[j]
    B = invert_pose(cam[i]) @ cam[j]
    alpha = _rotvecs(A[:, :3, :3])
    angle = np.degrees(np.linalg.norm(alpha, axis=1))
    turning = angle >= min_pair_rotation_deg
    spacing = f"{pair_spacing_s:g} s apart"
    if not turning.any():
        raise _axes_needed(
            f"no pose pair {spacing} turns by {min_pair_rotation_deg:g} deg or more "
            f"(the most is {angle.max():.2f} deg, over {i.size} pairs of {n} matched poses)"
        )
    if int(turning.sum()) < MIN_PAIRS:
        raise _axes_needed(
            f"only {int(turning.sum())} pose pairs {spacing} turn by {min_pair_rotation_deg:g} deg "
            f"or more (at least {MIN_PAIRS} needed; the most is {angle.max():.2f} deg)"
        )
    A, B, alpha = A[turning], B[turning], alpha[turning]
    spread = _spread_deg(alpha)
    if spread[1] < min_axis_spread_deg:
        raise _axes_needed(
            f"the {len(A)} pose pairs {spacing} turn about one axis only "
            f"({spread[0]:.2f} deg RMS about it, {spread[1]:.2f} deg about any axis across it, "
            f"at least {min_axis_spread_deg:g} deg needed)"
        )
    X = solve_ax_xb(A, B)
    rot, trans = _residuals(A, B, X)
    keep = (
        rot <= max(_OUTLIER_FACTOR * float(np.median(rot)), math.radians(_OUTLIER_FLOOR_DEG))
    ) & (trans <= max(_OUTLIER_FACTOR * float(np.median(trans)), _OUTLIER_FLOOR_M))
    rejected = 0
    if not keep.all() and int(keep.sum()) >= MIN_PAIRS:
        kept_spread = _spread_deg(alpha[keep])
        if kept_spread[1] >= min_axis_spread_deg:
            rejected = int((~keep).sum())
            A, B, spread = A[keep], B[keep], kept_spread
            X = solve_ax_xb(A, B)
            rot, trans = _residuals(A, B, X)
    return HandEyeResult(
        T_body_cam=X,
        n_pairs=len(A),
        n_matched=n,
        rotation_rms_deg=math.degrees(float(np.sqrt(np.mean(rot**2)))),
        translation_rms_m=float(np.sqrt(np.mean(trans**2))),
        rotation_spread_deg=spread,
        pair_spacing_s=float(pair_spacing_s),
        n_rejected=rejected,
    )
