"""Localizers a user would write instead of vico: the baselines of ``benchmarks/real_logs.py``.

``open3d_frame_to_frame`` is stock Open3D hybrid RGB-D odometry run from each frame to the
next, as Open3D's RGBD Odometry tutorial does for one pair (``compute_rgbd_odometry`` with
``RGBDOdometryJacobianFromHybridTerm`` and the default ``OdometryOption``), the relative motions
chained into a trajectory. The frames are read through vico (so the pairing of colour and depth
and the intrinsics are vico's), and each one is handed to Open3D exactly as the tutorial's user
would hand it over from the PNGs: ``create_from_color_and_depth`` of the 8-bit RGB image and the
depth in metres that Open3D itself makes of the 16-bit PNG (``float32(units) / float32(5000)``,
truncated at ``depth_trunc``; vico's own metres, ``float32(units) * float32(1 / 5000)``, differ
from these in the last bit on about a quarter of the pixels, so the units are recovered and
divided again). :func:`check_same_input` compares the two routes image by image.

Not part of make bench: this module only holds the peers (``run_all.py`` skips it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "TUM_DEPTH_UNITS",
    "PeerPoses",
    "check_same_input",
    "open3d_frame_to_frame",
    "rgbd_image",
]

#: Units per metre of TUM RGB-D depth PNGs (what the tutorial's user passes as ``depth_scale``).
TUM_DEPTH_UNITS = 5000.0
#: Open3D's own depth truncation for TUM images (``RGBDImage.create_from_tum_format``) [m].
TUM_DEPTH_TRUNC = 4.0


class PeerPoses(list[tuple[int, NDArray[np.float64]]]):
    """``(stamp_ns, T_world_cam)`` per frame, with what the run cost and how often it failed."""

    def __init__(self) -> None:
        super().__init__()
        self.pairs = 0  # frame pairs registered
        self.failures = 0  # pairs Open3D reported as failed (the previous pose was kept)
        self.wall_seconds = 0.0  # the whole loop, reading and decoding included
        self.threads = 0  # Open3D's thread limit during the run


def depth_as_open3d_reads_it(
    depth_m: NDArray[np.float32], units_per_m: float, depth_trunc: float
) -> NDArray[np.float32]:
    """The float depth [m] Open3D makes of the integer PNG that ``depth_m`` was decoded from.

    ``ConvertDepthToFloatImage``: ``float(units) / float(depth_scale)``, set to 0 where it is
    ``>= depth_trunc``; invalid (NaN) pixels are 0 units.
    """
    units = np.rint(np.nan_to_num(depth_m, nan=0.0).astype(np.float64) * units_per_m)
    metres = units.astype(np.float32) / np.float32(units_per_m)
    metres[metres >= np.float32(depth_trunc)] = 0.0
    return np.ascontiguousarray(metres, dtype=np.float32)


def rgbd_image(
    rgb: NDArray[np.uint8],
    depth_m: NDArray[np.float32],
    *,
    units_per_m: float = TUM_DEPTH_UNITS,
    depth_trunc: float = TUM_DEPTH_TRUNC,
) -> Any:
    """The ``o3d.geometry.RGBDImage`` the tutorial's user makes from this frame's two PNGs."""
    import open3d as o3d

    depth = depth_as_open3d_reads_it(depth_m, units_per_m, depth_trunc)
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(rgb, dtype=np.uint8)),
        o3d.geometry.Image(depth),
        depth_scale=1.0,  # already metres; x / 1 is exact, the truncation is Open3D's again
        depth_trunc=depth_trunc,
        convert_rgb_to_intensity=True,
    )


def open3d_frame_to_frame(
    folder: str | Path,
    stride: int = 1,
    *,
    initial: NDArray[np.float64] | None = None,
    units_per_m: float = TUM_DEPTH_UNITS,
    depth_trunc: float = TUM_DEPTH_TRUNC,
    threads: int = 1,
    progress: Callable[[], None] | None = None,
    depth_time_offset_s: float = 0.0,
) -> PeerPoses:
    """Stock Open3D hybrid RGB-D odometry from every ``stride``-th frame to the next one.

    Colour and depth are paired by nearest stamp, as TUM's ``associate.py`` pairs them (the
    stamps as recorded: ``depth_time_offset_s`` 0; ``None`` pairs as vico does, with the
    depth timing it measures).

    ``compute_rgbd_odometry(source=previous, target=current)`` returns the motion taking points
    of the previous camera frame into the current one, so ``T_world_cur = T_world_prev @
    inv(motion)``; a pair Open3D reports as failed keeps the previous pose (counted in
    ``failures``). The first pose is ``initial`` (identity when not given). ``threads`` limits
    Open3D's threads during the run (1: the parallel reductions sum in a fixed order, so the
    result is the same every run; 0: Open3D's own choice). ``progress`` is called per frame.
    """
    import open3d as o3d

    from vico.datasets.logs import open_log
    from vico.datasets.types import RGBDFrame

    if stride < 1:
        msg = f"stride must be at least 1, got {stride}"
        raise ValueError(msg)
    out = PeerPoses()
    previous_threads = int(o3d.utility.get_max_threads())
    if threads > 0:
        o3d.utility.set_max_threads(int(threads))
    out.threads = int(o3d.utility.get_max_threads())
    try:
        t_start = time.perf_counter()
        with open_log(folder, depth_time_offset_s=depth_time_offset_s) as log:
            intr = log.intrinsics()
            assert intr is not None
            camera = o3d.camera.PinholeCameraIntrinsic(
                intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy
            )
            option = o3d.pipelines.odometry.OdometryOption()
            jacobian = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
            pose = np.eye(4) if initial is None else np.array(initial, dtype=np.float64)
            source = None
            index = 0
            for event in log.events(imu=False):
                if not isinstance(event, RGBDFrame) or event.rgb is None or event.depth_m is None:
                    continue
                index += 1
                if (index - 1) % stride:
                    continue
                target = rgbd_image(
                    event.rgb, event.depth_m, units_per_m=units_per_m, depth_trunc=depth_trunc
                )
                if source is not None:
                    success, motion, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
                        source, target, camera, np.eye(4), jacobian, option
                    )
                    out.pairs += 1
                    if success:
                        pose = pose @ np.linalg.inv(np.asarray(motion))
                    else:
                        out.failures += 1
                out.append((event.stamp_ns, pose.copy()))
                source = target
                if progress is not None:
                    progress()
        out.wall_seconds = time.perf_counter() - t_start
    finally:
        o3d.utility.set_max_threads(previous_threads)
    return out


def check_same_input(folder: str | Path, frames: int | None = None) -> tuple[int, int]:
    """``(frames compared, frames identical)``: the RGBD images built from vico's frames against
    those built from the PNG files with ``o3d.io.read_image`` and the tutorial's call (the first
    ``frames``, or all).

    The depth PNG of a frame is found as the TUM tools pair them, and as the peer has vico pair
    them (the stamps as recorded): one to one, in time order, the nearest depth image after
    the one the previous frame took.
    """
    import open3d as o3d

    from vico.datasets.logs import open_log
    from vico.datasets.types import RGBDFrame, seconds_text_to_ns

    folder = Path(folder)

    def listed(name: str) -> list[tuple[int, Path]]:
        rows = []
        for line in (folder / name).read_text(encoding="utf-8").splitlines():
            if line.strip() and not line.lstrip().startswith("#"):
                stamp, file = line.split()[:2]
                rows.append((seconds_text_to_ns(stamp), folder / file))
        return rows

    rgb_files = dict(listed("rgb.txt"))
    depth_files = listed("depth.txt")
    compared = same = 0
    first_free = 0
    with open_log(folder, depth_time_offset_s=0.0) as log:
        for event in log.events(imu=False):
            if not isinstance(event, RGBDFrame) or event.rgb is None or event.depth_m is None:
                continue
            j = min(
                range(first_free, len(depth_files)),
                key=lambda i: abs(depth_files[i][0] - event.stamp_ns),
            )
            first_free = j + 1
            depth_file = depth_files[j][1]
            from_png = o3d.geometry.RGBDImage.create_from_color_and_depth(
                o3d.io.read_image(str(rgb_files[event.stamp_ns])),
                o3d.io.read_image(str(depth_file)),
                depth_scale=TUM_DEPTH_UNITS,
                depth_trunc=TUM_DEPTH_TRUNC,
                convert_rgb_to_intensity=True,
            )
            from_vico = rgbd_image(event.rgb, event.depth_m)
            compared += 1
            same += bool(
                np.array_equal(np.asarray(from_png.depth), np.asarray(from_vico.depth))
                and np.array_equal(np.asarray(from_png.color), np.asarray(from_vico.color))
            )
            if frames is not None and compared >= frames:
                break
    return compared, same
