"""Frames per second of depth registration to colour, beside the bare decode of a depth PNG.

640x480 depth registered to 640x480 colour (RealSense-like intrinsics, a 5 cm baseline along
x and a small rotation) on one core, against ``cv2.imdecode`` of a 640x480 16-bit PNG encoded
from the same synthetic depth image. Prints both rates and their ratio. Target: >= 300
frames/s for the registration.

    .venv/bin/python benchmarks/depth_registration_speed.py [--seconds 3] [--size 640x480]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time
from collections.abc import Callable

import cv2
import numpy as np

from vico.datasets.depth_registration import DepthRegistration
from vico.datasets.types import CameraIntrinsics

TARGET = 300.0


def _rate(fn: Callable[[], object], seconds: float) -> float:
    fn()
    best = 0.0
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        for _ in range(20):
            fn()
        best = max(best, 20 / (time.perf_counter() - t0))
    return best


def synthetic_depth(w: int, h: int) -> np.ndarray:
    """A tilted wall with a box in front and a few holes [m], float32, NaN invalid."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    depth = 1.5 + 0.6 * u / w + 0.3 * v / h
    depth[h // 4 : h // 2, w // 3 : w // 2] = 0.6
    depth[(u - w * 0.7) ** 2 + (v - h * 0.7) ** 2 < (h * 0.08) ** 2] = np.nan
    return np.round(depth * 1000.0) / 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--size", default="640x480", help="depth and colour size WxH")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    w, h = (int(x) for x in args.size.split("x"))
    sx = w / 640
    depth_K = CameraIntrinsics(w, h, 385.0 * sx, 385.0 * sx, 319.5 * sx, 239.5 * sx)
    color_K = CameraIntrinsics(w, h, 610.0 * sx, 610.0 * sx, 321.0 * sx, 241.0 * sx)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.radians([0.3, -0.4, 0.2]))[0]
    T[:3, 3] = (0.015, 0.0003, -0.0002)
    depth = synthetic_depth(w, h)
    png = cv2.imencode(".png", np.nan_to_num(depth * 1000.0).astype(np.uint16))[1]

    reg = DepthRegistration(depth_K, color_K, T)
    decode = _rate(lambda: cv2.imdecode(png, cv2.IMREAD_UNCHANGED), args.seconds)
    register = _rate(lambda: reg(depth), args.seconds)
    valid = np.isfinite(reg(depth)).mean()
    print(f"{w}x{h} depth -> {w}x{h} colour, one core, {np.isfinite(depth).mean():.0%} valid depth")
    print(f"  PNG decode (cv2.imdecode, 16-bit): {decode:8.1f} frames/s")
    print(
        f"  register_depth:                    {register:8.1f} frames/s  ({valid:.0%} colour covered)"
    )
    print(f"  ratio register / decode:           {register / decode:8.2f}")
    print(f"  target {TARGET:.0f} frames/s: {'met' if register >= TARGET else 'NOT met'}")


if __name__ == "__main__":
    main()
