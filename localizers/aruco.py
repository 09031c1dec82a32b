"""ArUco marker detection with OpenCV, on the full image or in regions of interest predicted from a prior pose.

Detection in a region gives the same markers as on the full image (the same detector settings,
with the perimeter limits rescaled to the crop) as long as each region holds its marker with a
margin; :func:`predicted_regions` builds such regions from a predicted camera pose.
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vico.datasets.errors import LocalizerError
from vico.datasets.geometry import invert_pose
from vico.datasets.types import CameraIntrinsics, Marker, MarkerMap

__all__ = [
    "CornerRefinement",
    "Detection",
    "MarkerDetector",
    "Region",
    "predicted_regions",
    "project_marker_corners",
]

F64 = NDArray[np.float64]

#: A predicted region extends this fraction of the marker's side beyond its projected corners.
SIDE_MARGIN = 0.1
#: Regions whose total area exceeds this fraction of the image are replaced by the full image.
FULL_IMAGE_FRACTION = 0.5


class CornerRefinement(enum.StrEnum):
    """OpenCV's corner refinement methods (named, never by their integer values)."""

    NONE = "none"
    SUBPIX = "subpix"
    CONTOUR = "contour"
    APRILTAG = "apriltag"
    #: vico's: ArUco's sub-pixel corners, then a line fitted to each edge of the border
    #: (:mod:`vico.localizers.edge_lines`), with each marker's corner covariance from its fits
    LINES = "lines"

    def cv_constant(self) -> int:
        import cv2

        name = {
            CornerRefinement.NONE: "CORNER_REFINE_NONE",
            CornerRefinement.SUBPIX: "CORNER_REFINE_SUBPIX",
            CornerRefinement.CONTOUR: "CORNER_REFINE_CONTOUR",
            CornerRefinement.APRILTAG: "CORNER_REFINE_APRILTAG",
            CornerRefinement.LINES: "CORNER_REFINE_SUBPIX",  # the start of the line fits
        }[self]
        return int(getattr(cv2.aruco, name))


@dataclass(frozen=True, slots=True, eq=False)
class Detection:
    """One detected marker: its dictionary, id and four corners ``(4, 2)`` [px] in detection order.

    ``covariance`` ``(8, 8)`` [px^2] (rows ``u0, v0, u1, ...``) is the corners' covariance when
    the refinement measured it (``lines``), else ``None``.
    """

    dictionary: str
    marker_id: int
    corners_px: F64
    covariance: F64 | None = None

    @property
    def side_px(self) -> float:
        """Mean side length [px]."""
        d = np.roll(self.corners_px, -1, axis=0) - self.corners_px
        return float(np.linalg.norm(d, axis=1).mean())


@dataclass(frozen=True, slots=True)
class Region:
    """A rectangle of the image, ``x0 <= x < x1``, ``y0 <= y < y1`` [px]."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def area(self) -> int:
        return max(0, self.x1 - self.x0) * max(0, self.y1 - self.y0)

    def overlaps(self, other: Region) -> bool:
        return not (
            self.x1 <= other.x0 or other.x1 <= self.x0 or self.y1 <= other.y0 or other.y1 <= self.y0
        )

    def union(self, other: Region) -> Region:
        return Region(
            min(self.x0, other.x0),
            min(self.y0, other.y0),
            max(self.x1, other.x1),
            max(self.y1, other.y1),
        )


@functools.cache
def _cells(name: str) -> int:
    """Cells across a marker of the dictionary ``name``, black border included."""
    return int(_dictionary(name).markerSize) + 2


def _dictionary(name: str) -> Any:
    import cv2

    value = getattr(cv2.aruco, name, None)
    if not isinstance(value, int):
        msg = f"{name!r} is not an OpenCV ArUco dictionary (such as DICT_4X4_50)"
        raise LocalizerError(msg)
    return cv2.aruco.getPredefinedDictionary(value)


class MarkerDetector:
    """``cv2.aruco.ArucoDetector`` for every dictionary of a marker map, keeping map markers only.

    ``refinement`` is the corner refinement (sub-pixel by default), ``aruco3`` switches on
    OpenCV's ArUco3 mode (``useAruco3Detection``).
    """

    def __init__(
        self,
        dictionaries: Sequence[str],
        refinement: CornerRefinement = CornerRefinement.SUBPIX,
        *,
        aruco3: bool = False,
        min_marker_length_ratio: float = 0.0,
    ) -> None:
        import cv2

        params = cv2.aruco.DetectorParameters()
        self.refinement = CornerRefinement(refinement)
        params.cornerRefinementMethod = self.refinement.cv_constant()
        params.useAruco3Detection = bool(aruco3)
        if aruco3:
            params.minMarkerLengthRatioOriginalImg = float(min_marker_length_ratio)
        self.parameters = params
        self._min_rate = float(params.minMarkerPerimeterRate)
        self._max_rate = float(params.maxMarkerPerimeterRate)
        self._detectors = [
            (name, cv2.aruco.ArucoDetector(_dictionary(name), params))
            for name in sorted(set(dictionaries))
        ]
        self._scaled_for: int | None = None

    def _set_image_side(self, side: int, full_side: int) -> None:
        """Scale the perimeter limits (fractions of the image's larger side) to a crop."""
        if self._scaled_for == side:
            return
        scale = full_side / side
        self.parameters.minMarkerPerimeterRate = self._min_rate * scale
        self.parameters.maxMarkerPerimeterRate = self._max_rate * scale
        for _, det in self._detectors:
            det.setDetectorParameters(self.parameters)
        self._scaled_for = side

    def detect_gray(
        self,
        gray: NDArray[np.uint8],
        offset: tuple[int, int] = (0, 0),
        full_side: int | None = None,
        *,
        refine: bool = True,
    ) -> list[Detection]:
        """Markers in a grey image; ``offset`` (x, y) [px] is added to the corners.

        ``full_side`` is the larger side of the full image when ``gray`` is a crop of it, so
        that the detector's perimeter limits mean the same as on the full image. ``refine``:
        apply the ``lines`` refinement here (:meth:`detect` refines the markers of all its
        regions at once instead).
        """
        side = max(gray.shape[:2])
        self._set_image_side(side, full_side or side)
        found: list[Detection] = []
        shift = np.asarray(offset, dtype=np.float64)
        for name, det in self._detectors:
            corners, ids, _ = det.detectMarkers(gray)
            if ids is None or len(corners) == 0:
                continue
            for q, marker_id in zip(corners, ids.reshape(-1), strict=True):
                found.append(Detection(name, int(marker_id), q.reshape(4, 2).astype(np.float64)))
        if refine:
            found = self._refined(gray, found)
        if offset != (0, 0):
            found = [
                Detection(d.dictionary, d.marker_id, d.corners_px + shift, d.covariance)
                for d in found
            ]
        return found

    def _refined(self, gray: NDArray[np.uint8], found: list[Detection]) -> list[Detection]:
        """``found`` (corners in ``gray``'s pixels) with the ``lines`` refinement applied, in
        one call for all of them (its cost is per call, not per marker)."""
        if self.refinement is not CornerRefinement.LINES or not found:
            return found
        from .edge_lines import refine_corners

        c = np.stack([d.corners_px for d in found])
        cells = np.array([_cells(d.dictionary) for d in found])
        refined, covs, ok = refine_corners(gray, c, cells)
        return [
            Detection(d.dictionary, d.marker_id, refined[k], covs[k] if ok[k] else None)
            for k, d in enumerate(found)
        ]

    def detect(
        self, rgb: NDArray[np.uint8], regions: Sequence[Region] | None = None
    ) -> list[Detection]:
        """Markers in an RGB image, on the whole image or only inside ``regions``.

        A marker found in two overlapping regions is kept once (from the first).
        """
        import cv2

        H, W = rgb.shape[:2]
        if regions is None:
            return self.detect_gray(np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), np.uint8))
        out: list[Detection] = []
        seen: set[tuple[str, int]] = set()
        for r in regions:
            crop = rgb[r.y0 : r.y1, r.x0 : r.x1]
            if crop.shape[0] < 8 or crop.shape[1] < 8:
                continue
            gray = np.asarray(cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY), np.uint8)
            for d in self.detect_gray(gray, (r.x0, r.y0), full_side=max(H, W), refine=False):
                key = (d.dictionary, d.marker_id)
                if key not in seen:
                    seen.add(key)
                    out.append(d)
        if self.refinement is not CornerRefinement.LINES or not out:
            return out
        # one refinement for the markers of every region, on the grey of their bounding box
        corners = np.concatenate([d.corners_px for d in out])
        margin = 12
        x0 = max(0, int(corners[:, 0].min()) - margin)
        y0 = max(0, int(corners[:, 1].min()) - margin)
        x1 = min(W, int(corners[:, 0].max()) + margin + 1)
        y1 = min(H, int(corners[:, 1].max()) + margin + 1)
        gray = np.asarray(cv2.cvtColor(rgb[y0:y1, x0:x1], cv2.COLOR_RGB2GRAY), np.uint8)
        shift = np.array([x0, y0], dtype=np.float64)
        local = [Detection(d.dictionary, d.marker_id, d.corners_px - shift) for d in out]
        return [
            Detection(d.dictionary, d.marker_id, d.corners_px + shift, d.covariance)
            for d in self._refined(gray, local)
        ]


def project_marker_corners(
    marker: Marker, intrinsics: CameraIntrinsics, T_world_cam: F64
) -> tuple[F64, F64]:
    """Pinhole projections ``(4, 2)`` [px] of a marker's corners and their depths ``(4,)`` [m]."""
    T_cam_world = invert_pose(T_world_cam)
    X = marker.corners_world() @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * X[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * X[:, 1] / z + intrinsics.cy
    return np.stack([u, v], axis=1), z


def predicted_regions(
    marker_map: MarkerMap,
    intrinsics: CameraIntrinsics,
    T_world_cam: F64,
    covariance: F64 | None,
    *,
    margin_px: float = 12.0,
    sigmas: float = 3.0,
    min_depth_m: float = 0.05,
) -> list[Region] | None:
    """Regions that hold every map marker predicted in view from a camera pose, or ``None`` for the full image.

    Each marker's box is its projected corners widened by ``margin_px`` plus ``SIDE_MARGIN`` of its side, plus
    ``sigmas`` standard deviations of the image motion that the pose ``covariance`` (6x6,
    ``[position world, rotation body]``) allows; overlapping boxes are merged. ``None`` when the
    regions would cover more than half the image (detecting on it all is then as cheap); an
    empty list when no marker can be in view.
    """
    W, H = intrinsics.width, intrinsics.height
    f = max(intrinsics.fx, intrinsics.fy)
    if covariance is not None:
        sigma_p = math.sqrt(max(float(np.linalg.eigvalsh(covariance[:3, :3]).max()), 0.0))
        sigma_r = math.sqrt(max(float(np.linalg.eigvalsh(covariance[3:, 3:]).max()), 0.0))
    else:
        sigma_p = sigma_r = 0.0
    boxes: list[Region] = []
    corners = np.stack([m.corners_world() for m in marker_map])  # (M, 4, 3)
    T_cam_world = invert_pose(T_world_cam)
    X = corners @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    Z = X[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        UV = np.stack(
            [
                intrinsics.fx * X[..., 0] / Z + intrinsics.cx,
                intrinsics.fy * X[..., 1] / Z + intrinsics.cy,
            ],
            axis=-1,
        )
    for uv, z in zip(UV, Z, strict=True):
        if (z < min_depth_m).any():
            if (z > 0).any() and sigma_p + sigma_r > 0:
                return None  # straddles the image plane under uncertainty: look everywhere
            continue
        side = float(np.linalg.norm(np.roll(uv, -1, axis=0) - uv, axis=1).max())
        # image motion [px] of a 1-sigma pose error: translation at the marker's depth, rotation
        spread = sigmas * (
            f * sigma_p / float(z.min()) + f * sigma_r * (1.0 + (0.5 * max(W, H) / f) ** 2)
        )
        m = margin_px + SIDE_MARGIN * side + spread
        x0, y0 = uv.min(axis=0) - m
        x1, y1 = uv.max(axis=0) + m
        if x1 <= 0 or y1 <= 0 or x0 >= W or y0 >= H:
            continue
        boxes.append(
            Region(
                max(0, math.floor(x0)),
                max(0, math.floor(y0)),
                min(W, math.ceil(x1)),
                min(H, math.ceil(y1)),
            )
        )
    merged = _merge(boxes)
    if sum(r.area for r in merged) > FULL_IMAGE_FRACTION * W * H:
        return None
    return merged


def _merge(boxes: list[Region]) -> list[Region]:
    """Union overlapping boxes whose union is no larger than the two apart, until none is left."""
    out = list(boxes)
    changed = True
    while changed:
        changed = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                if (
                    out[i].overlaps(out[j])
                    and out[i].union(out[j]).area <= out[i].area + out[j].area
                ):
                    out[i] = out[i].union(out.pop(j))
                    changed = True
                    break
            if changed:
                break
    return out
