"""Marker corners from straight-line fits to the four edges of a marker's black border.

ArUco's sub-pixel refinement (``cv2.cornerSubPix``) looks at a window around each corner; on
small markers OpenCV shrinks that window to a fraction of a cell, and the corners come out
biased towards the marker's inside (measured on rendered 320x240 views: 4 mrad of pose bias, as
much as the pose's spread; ``benchmarks/corner_noise.py``). ARToolKit instead fits a line to
each side of the square and takes the corners as the lines' intersections, which uses every
pixel of the edge. This module does that on the grey image:

1. along each side (between 12 % and 88 % of its length, away from the corners) the intensity
   is sampled across the edge (bilinear, over at most 0.45 of a cell each way so the marker's
   inner pattern stays out);
2. the edge point on each profile is the centroid of the dark-to-bright gradient (the edge of a
   symmetric blur is its centre, so blur moves no corner);
3. a total-least-squares line through each side's edge points (up to two rounds of 3-sigma
   outlier rejection), and the corners where adjacent lines meet; then once more, with the
   profiles centred on those lines (a narrow window no longer cuts the edge off on one side);
4. the corners' 8x8 covariance follows from the fits themselves: each line's offset and angle
   carry the spread of its own residuals (``sigma^2 / n`` and ``sigma^2 / sum(s^2)``, one
   independent point per two pixels of edge), and the two corners at the ends of a side share
   that side's errors (their correlation is kept).

A side with too few edge points, or a corner that moved more than a cell from ArUco's (ArUco's
own corners are up to two thirds of a cell off on small oblique markers), keeps ArUco's corners
for that marker (``ok`` is then false and no covariance is given).

:func:`_refine_markers` states the algorithm as scalar loops (the reference the tests use);
:func:`refine_corners` runs it vectorized over every side of every marker at once, about 0.5 ms
per frame of three markers here (numba would take 0.3 ms, but its import and cache load cost
every process a second).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["SAMPLES_PER_SIDE", "refine_corners"]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

#: Edge profiles per side, and samples across the edge per profile.
SAMPLES_PER_SIDE = 16
ACROSS = 11
#: Fraction of the side, from each corner, left out (the corners' rounded neighbourhood).
END = 0.12
#: Fewest edge points a side needs (of SAMPLES_PER_SIDE).
MIN_POINTS = 6
#: Line fits per side in the last pass (up to two rounds of outlier rejection), and in the
#: passes before it (a rough line to centre the next pass's profiles on: no rejection).
ROUNDS = 3
FIRST_ROUNDS = 1
#: Profiles with less contrast than this [grey levels] hold no edge.
MIN_CONTRAST = 8.0


def _sample(patch: F32, x: float, y: float) -> float:
    """Bilinear sample of ``patch`` at ``(x, y)`` (pixel centres at integers), edges replicated."""
    h, w = patch.shape
    x = min(max(x, 0.0), w - 1.0)
    y = min(max(y, 0.0), h - 1.0)
    ix = min(int(x), w - 2) if w > 1 else 0
    iy = min(int(y), h - 2) if h > 1 else 0
    fx = x - ix
    fy = y - iy
    jx = min(ix + 1, w - 1)
    jy = min(iy + 1, h - 1)
    top = patch[iy, ix] * (1.0 - fx) + patch[iy, jx] * fx
    bottom = patch[jy, ix] * (1.0 - fx) + patch[jy, jx] * fx
    return float(top * (1.0 - fy) + bottom * fy)


def _one_pass(patch: F32, c: F64, cells: float, out: F64, cov: F64, rounds: int) -> bool:
    """One pass over one marker: corners ``c`` (4, 2) in ``patch`` coordinates -> ``out`` (4, 2)
    and ``cov`` (8, 8); whether every check passed. ``rounds``: line fits per side, each after
    the first without the previous fit's 3-sigma outliers (1: no rejection)."""
    M, J = SAMPLES_PER_SIDE, ACROSS
    length = np.empty(4)
    t = np.empty((4, 2))
    n = np.empty((4, 2))
    cx = 0.25 * (c[0, 0] + c[1, 0] + c[2, 0] + c[3, 0])
    cy = 0.25 * (c[0, 1] + c[1, 1] + c[2, 1] + c[3, 1])
    for i in range(4):
        k = (i + 1) % 4
        dx, dy = c[k, 0] - c[i, 0], c[k, 1] - c[i, 1]
        L = math.sqrt(dx * dx + dy * dy)
        if L < 4.0:
            return False
        length[i] = L
        t[i, 0], t[i, 1] = dx / L, dy / L
        nx, ny = -t[i, 1], t[i, 0]
        if nx * (0.5 * (c[i, 0] + c[k, 0]) - cx) + ny * (0.5 * (c[i, 1] + c[k, 1]) - cy) < 0:
            nx, ny = -nx, -ny
        n[i, 0], n[i, 1] = nx, ny
    cell_min = min(length[0], length[1], length[2], length[3]) / cells
    s = np.empty(M)
    offset = np.empty(M)
    valid = np.empty(M, np.bool_)
    keep = np.empty(M, np.bool_)
    prof = np.empty(J)
    lm = np.empty((4, 2))  # a point of each line
    ld = np.empty((4, 2))  # its direction
    var_rho = np.empty(4)
    var_theta = np.empty(4)
    for i in range(4):
        across_cell = min(length[(i + 3) % 4], length[(i + 1) % 4]) / cells
        half = min(max(0.45 * across_cell, 0.6), 8.0)
        for m in range(M):
            s[m] = (END + (1.0 - 2.0 * END) * m / (M - 1)) * length[i]
            bx = c[i, 0] + s[m] * t[i, 0]
            by = c[i, 1] + s[m] * t[i, 1]
            lo, hi = math.inf, -math.inf
            for j in range(J):
                o = (-1.0 + 2.0 * j / (J - 1)) * half
                v = _sample(patch, bx + o * n[i, 0], by + o * n[i, 1])
                prof[j] = v
                lo, hi = min(lo, v), max(hi, v)
            weight = 0.0
            moment = 0.0
            for j in range(J - 1):
                rise = prof[j + 1] - prof[j]
                if rise > 0.0:
                    mid = (-1.0 + (2.0 * j + 1.0) / (J - 1)) * half
                    weight += rise
                    moment += rise * mid
            contrast = hi - lo
            valid[m] = weight > 0.25 * max(contrast, 1e-6) and contrast > MIN_CONTRAST
            offset[m] = moment / weight if valid[m] else 0.0
            keep[m] = valid[m]
        # total least squares in the side's frame (s along, offset across), outliers out
        count = sm = om = sxx = sxy = syy = ang = sigma = 0.0
        for rnd in range(rounds):
            count = sm = om = 0.0
            for m in range(M):
                if keep[m]:
                    count += 1.0
                    sm += s[m]
                    om += offset[m]
            if count < 2.0:
                return False
            sm /= count
            om /= count
            sxx = sxy = syy = 0.0
            for m in range(M):
                if keep[m]:
                    ds, do = s[m] - sm, offset[m] - om
                    sxx += ds * ds
                    sxy += ds * do
                    syy += do * do
            ang = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
            sa, ca = math.sin(ang), math.cos(ang)
            rss = 0.0
            for m in range(M):
                if keep[m]:
                    r = -(s[m] - sm) * sa + (offset[m] - om) * ca
                    rss += r * r
            sigma = math.sqrt(rss / max(count - 2.0, 1.0))
            if rnd == rounds - 1:
                break
            limit = max(3.0 * sigma, 0.05)
            changed = False
            for m in range(M):
                now = valid[m] and abs(-(s[m] - sm) * sa + (offset[m] - om) * ca) <= limit
                if now != keep[m]:
                    keep[m] = now
                    changed = True
            if not changed:
                break
        if count < MIN_POINTS:
            return False
        ca, sa = math.cos(ang), math.sin(ang)
        lm[i, 0] = c[i, 0] + sm * t[i, 0] + om * n[i, 0]
        lm[i, 1] = c[i, 1] + sm * t[i, 1] + om * n[i, 1]
        ld[i, 0] = ca * t[i, 0] + sa * n[i, 0]
        ld[i, 1] = ca * t[i, 1] + sa * n[i, 1]
        # a pixel enters the bilinear profiles of a blurred edge up to two pixels apart: one
        # independent point per two pixels of the sampled stretch
        independent = min(count, 0.5 * (1.0 - 2.0 * END) * length[i])
        var_rho[i] = sigma * sigma / max(independent, 1.0)
        var_theta[i] = sigma * sigma / max(sxx * independent / count, 1e-9)
    # corner i where lines i-1 and i meet; its covariance from the lines' offsets and angles:
    # nn_j . dx = drho_j + l_j dtheta_j for the two lines j through it
    cov[:, :] = 0.0
    Jm = np.zeros((8, 8))
    for i in range(4):
        p = (i + 3) % 4
        d1x, d1y, d2x, d2y = ld[p, 0], ld[p, 1], ld[i, 0], ld[i, 1]
        det = d1x * (-d2y) - (-d2x) * d1y
        if abs(det) <= 0.05:
            return False
        rx, ry = lm[i, 0] - lm[p, 0], lm[i, 1] - lm[p, 1]
        lam = (rx * (-d2y) - ry * (-d2x)) / det
        ux, uy = lm[p, 0] + lam * d1x, lm[p, 1] + lam * d1y
        if not (math.isfinite(ux) and math.isfinite(uy)):
            return False
        if math.hypot(ux - c[i, 0], uy - c[i, 1]) > cell_min:
            return False
        out[i, 0], out[i, 1] = ux, uy
        l1 = (ux - lm[p, 0]) * d1x + (uy - lm[p, 1]) * d1y
        l2 = (ux - lm[i, 0]) * d2x + (uy - lm[i, 1]) * d2y
        n1x, n1y, n2x, n2y = -d1y, d1x, -d2y, d2x
        detn = n1x * n2y - n1y * n2x
        # columns of N^-1: dx per unit normal offset of line p, of line i
        a0, a1 = n2y / detn, -n2x / detn
        b0, b1 = -n1y / detn, n1x / detn
        Jm[2 * i, 2 * p] = a0
        Jm[2 * i + 1, 2 * p] = a1
        Jm[2 * i, 2 * p + 1] = a0 * l1
        Jm[2 * i + 1, 2 * p + 1] = a1 * l1
        Jm[2 * i, 2 * i] = b0
        Jm[2 * i + 1, 2 * i] = b1
        Jm[2 * i, 2 * i + 1] = b0 * l2
        Jm[2 * i + 1, 2 * i + 1] = b1 * l2
    for r in range(8):
        for q in range(r, 8):
            acc = 0.0
            for k in range(4):
                acc += Jm[r, 2 * k] * var_rho[k] * Jm[q, 2 * k]
                acc += Jm[r, 2 * k + 1] * var_theta[k] * Jm[q, 2 * k + 1]
            cov[r, q] = acc
            cov[q, r] = acc
    return True


def _refine_markers(
    patch: F32, corners: F64, cells: F64, passes: int, out: F64, cov: F64, ok: NDArray[np.bool_]
) -> None:
    """Every marker (corners in ``patch`` coordinates): see :func:`refine_corners`."""
    first = np.empty((4, 2))
    again = np.empty((4, 2))
    cov2 = np.empty((8, 8))
    for d in range(corners.shape[0]):
        c = corners[d]
        out[d] = c
        cov[d] = np.nan
        ok[d] = _one_pass(patch, c, cells[d], first, cov[d], FIRST_ROUNDS if passes > 1 else ROUNDS)
        if not ok[d]:
            cov[d] = np.nan
            continue
        out[d] = first
        side = math.inf
        for i in range(4):
            k = (i + 1) % 4
            side = min(side, math.hypot(c[k, 0] - c[i, 0], c[k, 1] - c[i, 1]))
        for _ in range(passes - 1):
            if not _one_pass(patch, out[d].copy(), cells[d], again, cov2, ROUNDS):
                break
            moved = 0.0
            for i in range(4):
                moved = max(moved, math.hypot(again[i, 0] - c[i, 0], again[i, 1] - c[i, 1]))
            if moved > side / cells[d]:
                break
            out[d] = again
            cov[d] = cov2


def _refine_vectorized(
    patch: F32, corners: F64, cells: F64, passes: int
) -> tuple[F64, F64, NDArray[np.bool_]]:
    """:func:`_refine_markers` for all markers at once (NumPy, components kept apart: on
    arrays this small every call costs more than its arithmetic)."""
    x, y = corners[..., 0].copy(), corners[..., 1].copy()
    ux, uy, cov, ok = _pass_vectorized(
        patch, x, y, cells, passes == 1, FIRST_ROUNDS if passes > 1 else ROUNDS
    )
    improved = np.zeros_like(ok)
    side = np.sqrt((x[:, _NEXT] - x) ** 2 + (y[:, _NEXT] - y) ** 2).min(axis=1)
    for _ in range(passes - 1):
        again = _pass_vectorized(patch, ux, uy, cells, True, ROUNDS)
        moved = np.sqrt((again[0] - x) ** 2 + (again[1] - y) ** 2).max(axis=1)
        use = ok & again[3] & (moved <= side / cells)
        ux = np.where(use[:, None], again[0], ux)
        uy = np.where(use[:, None], again[1], uy)
        cov = np.where(use[:, None, None], again[2], cov)
        improved |= use
        if not use.any():
            break
    # a marker whose later pass failed keeps its first pass, with that pass's covariance
    stale = ok & ~improved if passes > 1 else np.zeros_like(ok)
    if stale.any():
        cov[stale] = _pass_vectorized(patch, x[stale], y[stale], cells[stale], True, FIRST_ROUNDS)[
            2
        ]
    ux = np.where(ok[:, None], ux, x)
    uy = np.where(ok[:, None], uy, y)
    cov[~ok] = np.nan
    out = np.empty(corners.shape)
    out[..., 0], out[..., 1] = ux, uy
    return out, cov, ok


def _pass_vectorized(
    patch: F32, x: F64, y: F64, cells: F64, with_covariance: bool, rounds: int
) -> tuple[F64, F64, F64, NDArray[np.bool_]]:
    """One pass over every marker: corners ``(D, 4)`` x and y -> refined x, y, covariances,
    and which passed every check (as :func:`_one_pass`)."""
    import cv2

    D = x.shape[0]
    M, J = SAMPLES_PER_SIDE, ACROSS
    dx, dy = x[:, _NEXT] - x, y[:, _NEXT] - y
    length = np.sqrt(dx * dx + dy * dy)  # (D, 4)
    inv = 1.0 / np.maximum(length, 1e-9)
    tx, ty = dx * inv, dy * inv
    cx = (x.sum(axis=1) * 0.25)[:, None]
    cy = (y.sum(axis=1) * 0.25)[:, None]
    inward = (-ty * (x + 0.5 * dx - cx) + tx * (y + 0.5 * dy - cy)) < 0.0
    flip = 1.0 - 2.0 * inward
    nx, ny = -ty * flip, tx * flip
    cell = length / cells[:, None]
    half = np.minimum(np.maximum(0.45 * np.minimum(cell[:, _PREV], cell[:, _NEXT]), 0.6), 8.0)
    s = _FRAC * length[..., None]  # (D, 4, M)
    o = _UNIT_ACROSS * half[..., None]  # (D, 4, J)
    bx = x[..., None] + s * tx[..., None]  # (D, 4, M)
    by = y[..., None] + s * ty[..., None]
    ox = o * nx[..., None]  # (D, 4, J)
    oy = o * ny[..., None]
    mx = (bx[..., None] + ox[:, :, None, :]).astype(np.float32).reshape(-1, J)
    my = (by[..., None] + oy[:, :, None, :]).astype(np.float32).reshape(-1, J)
    profile = cv2.remap(patch, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    profile = profile.reshape(D, 4, M, J).astype(np.float64)
    rise = np.maximum(profile[..., 1:] - profile[..., :-1], 0.0)
    weight = rise.sum(axis=-1)  # (D, 4, M)
    contrast = profile.max(axis=-1) - profile.min(axis=-1)
    mid = _UNIT_MID * half[..., None]  # (D, 4, J-1)
    moment = (rise * mid[:, :, None, :]).sum(axis=-1)
    valid = (weight > 0.25 * np.maximum(contrast, 1e-6)) & (contrast > MIN_CONTRAST)
    offset = moment / np.maximum(weight, 1e-12)
    keep = valid
    for rnd in range(rounds):
        w = keep.astype(np.float64)
        count = w.sum(axis=-1)
        cnt = np.maximum(count, 1.0)
        sm = (w * s).sum(axis=-1) / cnt
        om = (w * offset).sum(axis=-1) / cnt
        ds = s - sm[..., None]
        do = offset - om[..., None]
        wds = w * ds
        sxx = (wds * ds).sum(axis=-1)
        sxy = (wds * do).sum(axis=-1)
        syy = (w * do * do).sum(axis=-1)
        ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
        sa, ca = np.sin(ang), np.cos(ang)
        resid = do * ca[..., None] - ds * sa[..., None]
        sigma = np.sqrt((w * resid * resid).sum(axis=-1) / np.maximum(count - 2.0, 1.0))
        if rnd == rounds - 1:
            break
        new_keep = valid & (np.abs(resid) <= np.maximum(3.0 * sigma, 0.05)[..., None])
        if (new_keep == keep).all():
            break
        keep = new_keep
    # the lines: a point and a direction each
    lmx = x + sm * tx + om * nx
    lmy = y + sm * ty + om * ny
    ldx = ca * tx + sa * nx
    ldy = ca * ty + sa * ny
    # corner i: lines p = i-1 and i meet
    d1x, d1y, m1x, m1y = ldx[:, _PREV], ldy[:, _PREV], lmx[:, _PREV], lmy[:, _PREV]
    det = ldx * d1y - d1x * ldy
    safe = np.where(np.abs(det) > 0.05, det, np.nan)
    lam = ((lmy - m1y) * ldx - (lmx - m1x) * ldy) / safe
    ux = m1x + lam * d1x
    uy = m1y + lam * d1y
    moved = np.sqrt((ux - x) ** 2 + (uy - y) ** 2)
    ok = (
        (count >= MIN_POINTS).all(axis=1)
        & (length >= 4.0).all(axis=1)
        & np.isfinite(ux).all(axis=1)
        & np.isfinite(uy).all(axis=1)
        & (moved <= length.min(axis=1, keepdims=True) / cells[:, None]).all(axis=1)
    )
    cov = np.full((D, 8, 8), np.nan)
    if with_covariance:
        independent = np.minimum(count, 0.5 * (1.0 - 2.0 * END) * length)
        var_rho = sigma * sigma / np.maximum(independent, 1.0)
        var_theta = sigma * sigma / np.maximum(sxx * independent / np.maximum(count, 1.0), 1e-9)
        l1 = (ux - m1x) * d1x + (uy - m1y) * d1y
        l2 = (ux - lmx) * ldx + (uy - lmy) * ldy
        # N rows: the normals (-d_y, d_x) of lines p and i; columns of its inverse
        detn = (-d1y) * ldx - d1x * (-ldy)
        a0, a1 = ldx / detn, ldy / detn
        b0, b1 = -d1x / detn, -d1y / detn
        Jm = np.zeros((D, 8, 8))
        Jm[:, _ROWS_U, _COLS_P] = a0
        Jm[:, _ROWS_V, _COLS_P] = a1
        Jm[:, _ROWS_U, _COLS_P + 1] = a0 * l1
        Jm[:, _ROWS_V, _COLS_P + 1] = a1 * l1
        Jm[:, _ROWS_U, _COLS_I] = b0
        Jm[:, _ROWS_V, _COLS_I] = b1
        Jm[:, _ROWS_U, _COLS_I + 1] = b0 * l2
        Jm[:, _ROWS_V, _COLS_I + 1] = b1 * l2
        variances = np.empty((D, 8))
        variances[:, 0::2] = var_rho
        variances[:, 1::2] = var_theta
        cov = (Jm * variances[:, None, :]) @ Jm.transpose(0, 2, 1)
    return ux, uy, cov, ok


_FRAC = END + (1.0 - 2.0 * END) * np.arange(SAMPLES_PER_SIDE) / (SAMPLES_PER_SIDE - 1)
_UNIT_ACROSS = -1.0 + 2.0 * np.arange(ACROSS) / (ACROSS - 1)
_UNIT_MID = -1.0 + (2.0 * np.arange(ACROSS - 1) + 1.0) / (ACROSS - 1)
_PREV = np.array([3, 0, 1, 2])
_NEXT = np.array([1, 2, 3, 0])
_ROWS_U = 2 * np.arange(4)
_ROWS_V = _ROWS_U + 1
_COLS_P = 2 * _PREV
_COLS_I = 2 * np.arange(4)


def refine_corners(
    gray: NDArray[np.uint8],
    corners: F64,
    cells: NDArray[np.int64],
    passes: int = 2,
    *,
    reference: bool = False,
) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Corners ``(D, 4, 2)`` refined by edge lines, their covariances ``(D, 8, 8)`` [px^2] (rows
    ``u0, v0, u1, v1, ...``) and which markers were refined (``(D,)``; the others keep their
    input corners and a NaN covariance).

    ``corners`` are ArUco's (any consistent order around each square), ``cells`` the cells
    across each marker, black border included (6 for a 4x4 dictionary). Each pass after the
    first samples the edges again centred on the previous pass's lines (two passes take the
    pose error on 320x240 renders from 2.9 to 0.7 mm, ``benchmarks/corner_noise.py``).
    ``reference=True`` runs the scalar loops of :func:`_refine_markers` instead (slow; what
    the tests check the vectorized code against).
    """
    c = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    D = c.shape[0]
    out = c.copy()
    cov = np.full((D, 8, 8), np.nan)
    ok = np.zeros(D, dtype=np.bool_)
    if D == 0:
        return out, cov, ok
    # a float copy of only the markers' neighbourhood
    H, W = gray.shape[:2]
    reach = 8.0 + 2.0
    x0 = int(max(0, math.floor(float(c[..., 0].min()) - reach)))
    y0 = int(max(0, math.floor(float(c[..., 1].min()) - reach)))
    x1 = int(min(W, math.ceil(float(c[..., 0].max()) + reach) + 1))
    y1 = int(min(H, math.ceil(float(c[..., 1].max()) + reach) + 1))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return out, cov, ok
    patch = np.ascontiguousarray(gray[y0:y1, x0:x1], dtype=np.float32)
    shift = np.array([x0, y0], dtype=np.float64)
    local = np.ascontiguousarray(c - shift)
    cells_f = np.asarray(cells, dtype=np.float64)
    if not reference:
        with np.errstate(divide="ignore", invalid="ignore"):  # degenerate sides fail the checks
            out, cov, ok = _refine_vectorized(patch, local, cells_f, int(passes))
    else:
        _refine_markers(patch, local, cells_f, int(passes), out, cov, ok)
    out = out + shift
    out[~ok] = c[~ok]
    return out, cov, ok
