"""Frames per second of depth registration to colour, beside the bare decode of a depth PNG.

640x480 depth registered to 640x480 colour (RealSense-like intrinsics: depth fx 385, colour
fx 610, so a depth pixel's footprint is about 2x2 colour pixels; a 1.5 cm baseline along x and
a small rotation) on one core, against ``cv2.imdecode`` of a 640x480 16-bit PNG encoded from
the same synthetic depth image. The registration is a single-threaded numba kernel; its first
call in a process loads it from numba's on-disk cache (or compiles it when the cache is empty
or stale), which is timed apart from the steady-state rate: in this process (building the
registration, then the first call), and in a fresh process with an empty numba cache (the
compile). Prints both rates and their ratio, and writes them to the ``depth_registration_speed``
section of ``benchmarks/RESULTS.md`` (not with ``--no-write``). Target: >= 300 frames/s for
the registration.

    .venv/bin/python benchmarks/depth_registration_speed.py [--seconds 3] [--size 640x480]
        [--no-cold] [--no-write]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from vico.datasets.depth_registration import DepthRegistration, _kernel
from vico.datasets.types import CameraIntrinsics

TARGET = 300.0
HERE = Path(__file__).resolve().parent

#: Run in a fresh process with an empty numba cache: build, first call, second call [s].
_COLD = """
import json, sys, time
sys.path.insert(0, {here!r})
from depth_registration_speed import cameras, synthetic_depth
from vico.datasets.depth_registration import DepthRegistration
depth_K, color_K, T = cameras({w}, {h})
depth = synthetic_depth({w}, {h})
t1 = time.perf_counter()
reg = DepthRegistration(depth_K, color_K, T)
t2 = time.perf_counter()
reg(depth)
t3 = time.perf_counter()
reg(depth)
t4 = time.perf_counter()
print(json.dumps({{"build": t2 - t1, "first": t3 - t2, "second": t4 - t3}}))
"""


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


def cameras(w: int, h: int) -> tuple[CameraIntrinsics, CameraIntrinsics, np.ndarray]:
    """RealSense-like depth and colour intrinsics at ``w x h`` and ``T_color_depth``."""
    sx = w / 640
    depth_K = CameraIntrinsics(w, h, 385.0 * sx, 385.0 * sx, 319.5 * sx, 239.5 * sx)
    color_K = CameraIntrinsics(w, h, 610.0 * sx, 610.0 * sx, 321.0 * sx, 241.0 * sx)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.radians([0.3, -0.4, 0.2]))[0]
    T[:3, 3] = (0.015, 0.0003, -0.0002)
    return depth_K, color_K, T


def cold_first_call(w: int, h: int) -> dict[str, float]:
    """Build and first call in a fresh process whose numba cache is empty (a compile)."""
    with tempfile.TemporaryDirectory(prefix="vico-numba-cache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        run = subprocess.run(
            [sys.executable, "-c", _COLD.format(here=str(HERE), w=w, h=h)],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
    result: dict[str, float] = json.loads(run.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--size", default="640x480", help="depth and colour size WxH")
    parser.add_argument(
        "--no-cold", action="store_true", help="skip the compile in a fresh process"
    )
    parser.add_argument(
        "--no-write", action="store_true", help="print only, leave RESULTS.md alone"
    )
    args = parser.parse_args()
    cv2.setNumThreads(1)
    w, h = (int(x) for x in args.size.split("x"))
    depth_K, color_K, T = cameras(w, h)
    depth = synthetic_depth(w, h)
    png = cv2.imencode(".png", np.nan_to_num(depth * 1000.0).astype(np.uint16))[1]

    # First use in this process: numba's import, the rays, then the kernel's cache load.
    t0 = time.perf_counter()
    reg = DepthRegistration(depth_K, color_K, T)
    t1 = time.perf_counter()
    registered = reg(depth)
    t2 = time.perf_counter()
    build, first = t1 - t0, t2 - t1
    loaded = sum(_kernel().stats.cache_hits.values()) > 0
    how = "cache load" if loaded else "compile, the cache was empty or stale"
    cold = None if args.no_cold else cold_first_call(w, h)

    decode = _rate(lambda: cv2.imdecode(png, cv2.IMREAD_UNCHANGED), args.seconds)
    register = _rate(lambda: reg(depth), args.seconds)
    valid = np.isfinite(registered).mean()
    ratio = register / decode
    met = register >= TARGET
    print(f"{w}x{h} depth -> {w}x{h} colour, one core, {np.isfinite(depth).mean():.0%} valid depth")
    print(f"  PNG decode (cv2.imdecode, 16-bit):  {decode:8.1f} frames/s")
    print(
        f"  register_depth (steady state):      {register:8.1f} frames/s  ({valid:.0%} colour covered)"
    )
    print(f"  ratio register / decode:            {ratio:8.2f}")
    print(f"  first use: build {build:.3f} s, first call {first:.3f} s ({how})")
    if cold is not None:
        print(
            f"  first use, empty numba cache (fresh process): build {cold['build']:.3f} s, "
            f"first call {cold['first']:.3f} s (compile), second call {cold['second'] * 1e3:.1f} ms"
        )
    print(f"  target {TARGET:.0f} frames/s: {'met' if met else 'NOT met'}")

    if not args.no_write:
        sys.path.insert(0, str(HERE))
        from results_md import update_section

        command = shlex.join(
            [".venv/bin/python", "benchmarks/depth_registration_speed.py", *sys.argv[1:]]
        )
        compile_cell = f"{cold['first']:.2f}" if cold is not None else "not measured"
        lines = [
            "## Depth registration (`benchmarks/depth_registration_speed.py`)",
            "",
            f"{w}x{h} depth registered to {w}x{h} colour (RealSense-like: depth fx 385, colour fx 610,"
            " footprints about 2x2 colour pixels; 1.5 cm baseline, small rotation), one core,"
            " synthetic wall with a box and a hole, against `cv2.imdecode` of the same depth as a"
            f" 16-bit PNG; best of 20-frame batches over {args.seconds:g} s. The registration is"
            " `DepthRegistration.__call__`, a single-threaded numba kernel; first call: building the"
            " registration is timed apart, then its first call in this process"
            f" ({how}), and the first call in a fresh process with an empty numba cache (the"
            f" compile). Target: >= {TARGET:.0f} frames/s.",
            "",
            "| registration [frames/s] | PNG decode [frames/s] | ratio | first call [s] | compile, empty cache [s] | build [s] |",
            "| ---: | ---: | ---: | ---: | ---: | ---: |",
            f"| {register:.0f} | {decode:.0f} | {ratio:.2f} | {first:.2f} | {compile_cell} | {build:.2f} |",
            "",
            f"`{command}`",
        ]
        update_section("depth_registration_speed", "\n".join(lines))


if __name__ == "__main__":
    main()
