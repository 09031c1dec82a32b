"""When a log's depth images were exposed, on its colour images' clock.

An RGB-D camera whose depth and colour streams are not hardware-synchronized stamps each
stream on its own: a Kinect v1 computes depth on the device and the driver stamps each image
when it arrives, so a depth image's stamp can lag its exposure by a good part of a frame
period (ROS' openni_camera driver has a ``depth_time_offset`` parameter for exactly this).
Paired by nearest stamp, such a colour image then gets the depth image exposed a whole frame
before it, and depth-only localizers stamp their poses late.

The offset is measured from the images themselves, with no ground truth: where the camera
moves, a depth image exposed with a colour image has its depth discontinuities on the colour
image's edges, and one exposed a frame earlier or later has them displaced by the motion.
For colour frames spread over the log, every depth image within one and a half frame periods
is scored by how strongly the colour image's gradient lies on its depth discontinuities; the
peak of the score over the stamp offsets (a parabola through the best candidate and its
neighbours) is that frame's estimate, and the median over the frames is the log's.

A depth discontinuity is a jump of more than :data:`DISCONTINUITY` of the range between
neighbouring pixels: far above the noise of structured-light or time-of-flight depth (under
1 % of the range within 4 m; Khoshelham and Elberink, Sensors 2012), so it marks an edge of
the scene, not noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from .logs import Item, Log

#: Relative range jump between neighbouring depth pixels that marks a discontinuity.
DISCONTINUITY = 0.05
#: Colour frames scored, spread over the log in :data:`WINDOWS` stretches.
FRAMES = 60
WINDOWS = 4
#: Depth candidates of a colour frame: those within this many depth frame periods of it.
REACH_PERIODS = 2.5
#: Colour and depth stamps closer than this everywhere are one synchronized capture.
COINCIDE_NS = 1_000_000
#: Fewest scored frames, and the least share of them whose own estimate lies within half a
#: depth frame period of the median, for an estimate to count (else the offset is 0).
MIN_FRAMES = 8
MIN_AGREEMENT = 0.6
#: The one-sided sign-test level at which the measured offset must pair better than the stamps:
#: of the frames whose partner it changes (within the pair tolerance; a frame it leaves without
#: one counts against it), the share whose new partner scores higher must be this unlikely
#: under even odds.
SIGN_TEST_P = 0.01
#: The least ratio of the best candidate's score to the next best's, per frame, for that
#: frame to tell its candidates apart (a still camera gives ratios near 1).
MIN_CONTRAST = 1.05


@dataclass(frozen=True, slots=True)
class DepthSync:
    """``offset_s``: depth images were exposed this long before their stamps, on the colour
    stamps' clock (a depth image's stamp minus ``offset_s`` is its exposure); ``source``: how
    it was found; ``frames``: the colour frames an estimate rests on (0 if none was made)."""

    offset_s: float
    source: str
    frames: int = 0


def _gray(rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
    import cv2

    g = rgb if rgb.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    g = cv2.resize(g, (g.shape[1] // 2, g.shape[0] // 2), interpolation=cv2.INTER_AREA)
    g = cv2.GaussianBlur(g.astype(np.float32), (0, 0), 1.0)
    grad = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
    mean = float(grad.mean())
    return np.asarray(grad / mean if mean > 0 else grad, dtype=np.float32)


def _discontinuities(depth_m: NDArray[np.float32]) -> NDArray[np.bool_]:
    import cv2

    d = np.asarray(depth_m, dtype=np.float32)[::2, ::2]
    d = np.where(np.isfinite(d) & (d > 0), d, np.nan)
    with np.errstate(invalid="ignore"):
        gx = np.abs(np.diff(d, axis=1, append=np.nan))
        gy = np.abs(np.diff(d, axis=0, append=np.nan))
        jump = np.nan_to_num(np.fmax(gx, gy) / d, nan=0.0) > DISCONTINUITY
    return cv2.dilate(jump.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0


def edge_alignment(rgb: NDArray[np.uint8], depth_m: NDArray[np.float32]) -> float:
    """How strongly the colour image's gradient lies on the depth image's discontinuities:
    the mean gradient there over the mean gradient everywhere (both at half resolution);
    NaN where the depth has no discontinuity."""
    return _alignment(_gray(rgb), _discontinuities(depth_m))


def _alignment(grad: NDArray[np.float32], mask: NDArray[np.bool_]) -> float:
    h, w = min(grad.shape[0], mask.shape[0]), min(grad.shape[1], mask.shape[1])
    on = grad[:h, :w][mask[:h, :w]]
    return float(on.mean()) if on.size else math.nan


def peak_offset(offsets: NDArray[np.float64], scores: NDArray[np.float64]) -> float:
    """The vertex of the parabola through the best-scored offset and its two neighbours
    (sorted offsets), kept between the midpoints to them; the best offset itself when it has
    no neighbour on one side."""
    order = np.argsort(offsets)
    x, y = offsets[order], scores[order]
    i = int(np.nanargmax(y))
    if i == 0 or i == len(x) - 1:
        return float(x[i])
    (xl, x0, xr), (yl, y0, yr) = x[i - 1 : i + 2], y[i - 1 : i + 2]
    a, b, _ = np.polyfit([xl - x0, 0.0, xr - x0], [yl, y0, yr], 2)
    vertex = x0 - b / (2 * a) if a < 0 else x0
    return float(min(max(vertex, 0.5 * (xl + x0)), 0.5 * (x0 + xr)))


def _partner(offsets: NDArray[np.float64], shift: float, tol: float) -> int | None:
    """The candidate nearest in time once the stamps move back by ``shift``, if within ``tol``."""
    i = int(np.argmin(np.abs(offsets - shift)))
    return i if abs(offsets[i] - shift) <= tol else None


def sign_test(
    candidates: list[tuple[NDArray[np.float64], NDArray[np.float64]]], offset: float, tol: float
) -> tuple[int, int, float]:
    """``(better, changed, p)``: of the frames (candidate stamp offsets [s] and their scores)
    whose partner within ``tol`` changes when the stamps move back by ``offset``, how many get
    a better-scored one (a frame left without one does not), and the one-sided sign-test
    probability of at least that many under even odds."""
    better, changed = 0, 0
    for x, y in candidates:
        by_stamp, by_offset = _partner(x, 0.0, tol), _partner(x, offset, tol)
        if by_stamp != by_offset:
            changed += 1
            better += by_offset is not None and (by_stamp is None or y[by_offset] > y[by_stamp])
    p = sum(math.comb(changed, k) for k in range(better, changed + 1)) / 2.0**changed
    return better, changed, p


def _windows(log: Log) -> list[tuple[int, int]]:
    """:data:`WINDOWS` stretches of at most a second each, spread evenly over the log."""
    start, end = log.time_range_ns()
    span = max(end - start, 0)
    width = min(span // WINDOWS, 1_000_000_000)
    step = (span - width) // (WINDOWS - 1)
    return [(start + k * step, start + k * step + width) for k in range(WINDOWS)]


def estimate(log: Log) -> DepthSync:
    """The depth time offset of ``log`` from its images (see the module docstring)."""
    from .logs import StreamKind

    streams = log.sensor_streams()
    if streams.get(StreamKind.RGB) is None or streams.get(StreamKind.DEPTH) is None:
        return DepthSync(0.0, "no colour and depth streams to compare")
    kinds = frozenset({StreamKind.RGB, StreamKind.DEPTH})
    per_window = max(1, FRAMES // WINDOWS)
    estimates: list[float] = []
    candidates: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    coincide = True
    periods: list[float] = []
    for lo, hi in _windows(log):
        rgb: list[Item] = []
        depth: list[Item] = []
        for item in log._items(lo, hi, kinds):
            if not lo <= item.stamp_ns <= hi:
                continue
            (rgb if item.kind is StreamKind.RGB else depth).append(item)
        if not rgb or not depth:
            continue
        d_stamps = np.array([d.stamp_ns for d in depth], dtype=np.int64)
        r_stamps = np.array([r.stamp_ns for r in rgb], dtype=np.int64)
        nearest = np.abs(d_stamps[None, :] - r_stamps[:, None]).min(axis=1)
        coincide = coincide and bool(np.all(nearest <= COINCIDE_NS))
        period = float(np.median(np.diff(d_stamps))) if len(d_stamps) > 1 else math.inf
        if len(d_stamps) > 1:
            periods.append(period)
        if coincide:
            continue
        reach = REACH_PERIODS * period
        masks: dict[int, NDArray[np.bool_]] = {}  # a depth image serves several colour frames
        pick = np.linspace(0, len(rgb) - 1, min(per_window, len(rgb))).round().astype(int)
        for k in dict.fromkeys(pick.tolist()):
            r = rgb[k]
            near = [j for j in range(len(depth)) if abs(d_stamps[j] - r.stamp_ns) <= reach]
            if len(near) < 2:
                continue
            grad = _gray(log._decode_rgb(r))
            offsets, scores = [], []
            for j in near:
                if j not in masks:
                    masks[j] = _discontinuities(log._decode_depth(depth[j]))
                s = _alignment(grad, masks[j])
                if math.isfinite(s):
                    offsets.append((d_stamps[j] - r.stamp_ns) * 1e-9)
                    scores.append(s)
            if len(scores) < 2:
                continue
            ranked = sorted(scores, reverse=True)
            if ranked[0] < MIN_CONTRAST * ranked[1]:
                continue
            x, y = np.array(offsets), np.array(scores)
            estimates.append(peak_offset(x, y))
            candidates.append((x, y))
    if coincide:
        return DepthSync(0.0, "colour and depth stamps coincide (one synchronized capture)")
    if len(estimates) < MIN_FRAMES:
        return DepthSync(
            0.0,
            f"not estimated: {len(estimates)} colour frames told their depth candidates apart "
            f"(the camera barely moves, or the depth has no edges); {MIN_FRAMES} are needed",
        )
    offset = float(np.median(estimates))
    half = 0.5 * (float(np.median(periods)) * 1e-9 if periods else math.inf)
    agree = float(np.mean([abs(e - offset) <= half for e in estimates]))
    if agree < MIN_AGREEMENT:
        return DepthSync(
            0.0,
            f"not estimated: the frames disagree (only {agree:.0%} of {len(estimates)} "
            f"lie within half a depth frame period of the median offset)",
        )
    better, changed, p = sign_test(candidates, offset, log.options.pair_tolerance_s)
    if changed and p > SIGN_TEST_P:
        return DepthSync(
            0.0,
            f"not estimated: the {offset * 1e3:.1f} ms the edges suggest pairs better than the "
            f"stamps in only {better} of the {changed} frames it changes",
        )
    return DepthSync(
        offset,
        f"estimated from the depth edges on the colour edges of {len(estimates)} frames"
        + (
            f"; it pairs better than the stamps in {better} of the {changed} frames it changes"
            if changed
            else ""
        ),
        len(estimates),
    )
