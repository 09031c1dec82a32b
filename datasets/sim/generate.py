"""Synthetic RGB-D logs: a scenario rendered, with IMU and exact ground truth, written as ROS 2 MCAP.

The log looks like a RealSense recording (colour, aligned depth, camera_info, IMU) plus a
motion-capture ground truth, so every vico stage and other tools (evo, rosbags, Foxglove) read
it like a real one. The same options and seed give a byte-identical file.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ScenarioError, VicoError
from ..logs import METADATA_SCENARIO
from ..memory import retained_heap
from ..types import CameraIntrinsics
from .imu import DEFAULT_T_CAM_IMU, ImuModel, synthesize_imu
from .render import DEFAULT_INTRINSICS, RenderedFrame, Renderer, SensorModel
from .scenarios import SCENARIOS, ScenarioPlan, get_scenario, plan_scenario
from .scene import build_scene
from .scene_spec import SceneSpec, default_scene_spec

__all__ = [
    "DEPTH_TOPIC",
    "FRAME_ID",
    "GT_CHILD_FRAME",
    "GT_TOPIC",
    "IMU_TOPIC",
    "INFO_TOPIC",
    "METADATA_SCENARIO",
    "RGB_TOPIC",
    "GenerateOptions",
    "GenerateSummary",
    "generate_log",
    "parse_size",
]

RGB_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/color/camera_info"
IMU_TOPIC = "/camera/imu"
GT_TOPIC = "/ground_truth/pose"
FRAME_ID = "camera_color_optical_frame"
IMU_FRAME_ID = "imu"
WORLD_FRAME = "world"
GT_CHILD_FRAME = "camera_gt"
#: Log start time [ns]: 2023-11-14T22:13:20Z (real-looking, non-zero stamps).
DEFAULT_START_NS = 1_700_000_000_000_000_000
MAX_SIDE_PX = 4096

_SIZE = re.compile(r"^\s*(-?\d+)\s*[xX]\s*(-?\d+)\s*$")


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``; anything else is a :class:`ScenarioError`."""
    match = _SIZE.match(text)
    if not match:
        msg = f"image size {text!r} is not WIDTHxHEIGHT such as 640x480"
        raise ScenarioError(msg)
    return int(match.group(1)), int(match.group(2))


@dataclass(frozen=True, slots=True)
class GenerateOptions:
    """What to generate: scenario, seed, duration [s] (None: the scenario's), size [px], rates [Hz].

    ``workers`` frames are rendered at once in threads; the file does not depend on it.
    """

    scenario: str
    seed: int = 0
    duration_s: float | None = None
    width: int = DEFAULT_INTRINSICS.width
    height: int = DEFAULT_INTRINSICS.height
    rate_hz: float = 30.0
    gt_rate_hz: float = 100.0
    imu: ImuModel = field(default_factory=ImuModel)
    sensor: SensorModel = field(default_factory=SensorModel)
    scene: SceneSpec | None = None
    compression: str = "zstd"
    start_ns: int = DEFAULT_START_NS
    workers: int = 2

    def validate(self) -> float:
        """Check every value; returns the duration [s]. Problems are :class:`ScenarioError`."""
        scenario = get_scenario(self.scenario)
        duration = scenario.default_duration_s if self.duration_s is None else self.duration_s
        if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
            msg = f"duration must be a positive number of seconds, got {self.duration_s}"
            raise ScenarioError(msg)
        if not (isinstance(self.seed, int) and self.seed >= 0):
            msg = f"seed must be a non-negative integer, got {self.seed}"
            raise ScenarioError(msg)
        if self.width <= 0 or self.height <= 0:
            msg = f"image size must be positive, got {self.width}x{self.height}"
            raise ScenarioError(msg)
        if self.width > MAX_SIDE_PX or self.height > MAX_SIDE_PX:
            msg = f"image size {self.width}x{self.height} exceeds {MAX_SIDE_PX} px per side"
            raise ScenarioError(msg)
        for name, rate in (("frame rate", self.rate_hz), ("ground-truth rate", self.gt_rate_hz)):
            if not (math.isfinite(rate) and 0 < rate <= 1000):
                msg = f"{name} must be in (0, 1000] Hz, got {rate}"
                raise ScenarioError(msg)
        if self.compression not in ("zstd", "lz4", "none"):
            msg = f"unknown compression {self.compression!r} (valid: zstd, lz4, none)"
            raise ScenarioError(msg)
        if not (isinstance(self.workers, int) and self.workers >= 1):
            msg = f"workers must be a positive integer, got {self.workers}"
            raise ScenarioError(msg)
        return float(duration)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        if (self.width, self.height) == (DEFAULT_INTRINSICS.width, DEFAULT_INTRINSICS.height):
            return DEFAULT_INTRINSICS
        return DEFAULT_INTRINSICS.scaled(self.width, self.height)


@dataclass(frozen=True, slots=True)
class GenerateSummary:
    """What :func:`generate_log` wrote."""

    path: Path
    scenario: str
    frames: int
    imu_samples: int
    tf_poses: int
    duration_s: float
    bytes: int
    seconds: float

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else math.inf


def _stamps(duration: float, rate: float, start_ns: int) -> NDArray[np.int64]:
    n = math.floor(duration * rate + 1e-9) + 1
    return start_ns + np.round(np.arange(n) * (1e9 / rate)).astype(np.int64)


def check_output(path: str | os.PathLike[str], force: bool) -> Path:
    """The output path, if it can be written: a ``.mcap`` file in an existing folder."""
    out = Path(path)
    if out.suffix != ".mcap":
        msg = f"{out}: the output must be a .mcap file"
        raise ScenarioError(msg)
    if out.is_dir():
        msg = f"{out}: is a folder"
        raise ScenarioError(msg)
    if out.exists() and not force:
        msg = f"{out}: already exists (use --force to overwrite)"
        raise ScenarioError(msg)
    if not out.parent.is_dir():
        msg = f"{out}: the folder {out.parent} does not exist"
        raise ScenarioError(msg)
    return out


def _metadata(
    options: GenerateOptions,
    plan: ScenarioPlan,
    intrinsics: CameraIntrinsics,
    frames: int,
    spec: SceneSpec,
) -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    try:
        vico_version = version("vico")
    except PackageNotFoundError:
        vico_version = "unknown"
    scenario = SCENARIOS[plan.name]
    return {
        "scenario": plan.name,
        "description": scenario.summary,
        "seed": str(options.seed),
        "duration_s": repr(plan.duration_s),
        "width": str(intrinsics.width),
        "height": str(intrinsics.height),
        "rate_hz": repr(options.rate_hz),
        "frames": str(frames),
        "start_ns": str(options.start_ns),
        "gt_rate_hz": repr(options.gt_rate_hz),
        "imu_rate_hz": repr(options.imu.rate_hz),
        "intrinsics": json.dumps(intrinsics.to_dict()),
        "sensor": json.dumps(options.sensor.to_dict()),
        "imu": json.dumps(options.imu.to_dict()),
        "T_cam_imu": json.dumps(np.asarray(DEFAULT_T_CAM_IMU).tolist()),
        "stretches": json.dumps([s.to_list() for s in plan.stretches]),
        "movers": json.dumps([m.shape.name for m in plan.movers]),
        "scene": json.dumps(spec.to_dict()),
        # T_world_base of the robot (4x4, metres): the scene is built around a base at the origin
        "robot_base": json.dumps(np.eye(4).tolist()),
        "topics": json.dumps(
            {"rgb": RGB_TOPIC, "depth": DEPTH_TOPIC, "camera_info": INFO_TOPIC, "imu": IMU_TOPIC}
            | {"ground_truth": GT_TOPIC, "tf": f"/tf {WORLD_FRAME}->{GT_CHILD_FRAME}"}
        ),
        "generator": f"vico {vico_version}",
    }


def _frame_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence((seed, 1, index)))


def generate_log(
    path: str | os.PathLike[str],
    options: GenerateOptions,
    *,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> GenerateSummary:
    """Render ``options.scenario`` into the MCAP file ``path``; nothing is written on error.

    Topics (RealSense-like): ``/camera/color/image_raw`` (rgb8), ``/camera/aligned_depth_to_color/
    image_raw`` (16UC1, mm, 0 invalid), ``/camera/color/camera_info``, ``/camera/imu``
    (sensor_msgs/Imu in the IMU frame), ``/ground_truth/pose`` (PoseStamped ``T_world_cam`` at
    every frame) and ``/tf`` ``world -> camera_gt`` at ``gt_rate_hz``. The marker map and
    ``T_cam_imu`` go into vico's metadata records, the scenario and every parameter into
    ``vico.scenario``. ``progress(done, total)`` is called after each frame.
    """
    from ..mcap_writer import McapLogWriter

    started = time.perf_counter()
    duration = options.validate()
    out = check_output(path, force)
    plan = plan_scenario(options.scenario, duration, options.seed)
    spec = options.scene or default_scene_spec()
    scene = build_scene(spec, plan.movers)
    K = options.intrinsics
    renderer = Renderer(scene, K, options.sensor)
    frame_stamps = _stamps(duration, options.rate_hz, options.start_ns)
    tf_stamps = _stamps(duration, options.gt_rate_hz, options.start_ns)
    imu_rng = np.random.default_rng(np.random.SeedSequence((options.seed, 2)))
    imu = synthesize_imu(plan.path, options.imu, imu_rng, DEFAULT_T_CAM_IMU, options.start_ns)
    frame_t = (frame_stamps - options.start_ns) * 1e-9
    frame_poses = plan.path.sample(frame_t)
    tf_poses = plan.path.sample((tf_stamps - options.start_ns) * 1e-9).poses()
    n = len(frame_stamps)

    def render(k: int) -> RenderedFrame:
        return renderer.render(
            _pose(frame_poses, k),
            float(frame_t[k]),
            frame_poses.velocity[k],
            frame_poses.omega[k],
            _frame_rng(options.seed, k),
        )

    try:
        with (
            retained_heap(),
            ThreadPoolExecutor(options.workers) as pool,
            McapLogWriter(out, compression=options.compression) as writer,
        ):
            writer.add_metadata(METADATA_SCENARIO, _metadata(options, plan, K, n, spec))
            writer.set_marker_map(scene.marker_map)
            writer.set_T_cam_imu(DEFAULT_T_CAM_IMU)
            i_imu = i_tf = 0
            pending: deque[Future[RenderedFrame]] = deque()
            ahead = options.workers + 1
            for k in range(min(ahead, n)):
                pending.append(pool.submit(render, k))
            for k in range(n):
                frame = pending.popleft().result()
                if k + ahead < n:
                    pending.append(pool.submit(render, k + ahead))
                stamp = int(frame_stamps[k])
                while i_imu < len(imu) and imu.stamps_ns[i_imu] <= stamp:
                    writer.write_imu(
                        IMU_TOPIC,
                        int(imu.stamps_ns[i_imu]),
                        imu.gyro_rad_s[i_imu],
                        imu.accel_m_s2[i_imu],
                        frame_id=IMU_FRAME_ID,
                    )
                    i_imu += 1
                while i_tf < len(tf_stamps) and tf_stamps[i_tf] <= stamp:
                    writer.write_tf(
                        int(tf_stamps[i_tf]), [(WORLD_FRAME, GT_CHILD_FRAME, tf_poses[i_tf])]
                    )
                    i_tf += 1
                writer.write_camera_info(INFO_TOPIC, stamp, K, frame_id=FRAME_ID)
                writer.write_image(RGB_TOPIC, stamp, frame.rgb, encoding="rgb8", frame_id=FRAME_ID)
                writer.write_depth(DEPTH_TOPIC, stamp, frame.depth_m, frame_id=FRAME_ID)
                writer.write_pose(GT_TOPIC, stamp, _pose(frame_poses, k), frame_id=WORLD_FRAME)
                if progress is not None:
                    progress(k + 1, n)
            for j in range(i_imu, len(imu)):
                stamp = int(imu.stamps_ns[j])
                writer.write_imu(
                    IMU_TOPIC, stamp, imu.gyro_rad_s[j], imu.accel_m_s2[j], frame_id=IMU_FRAME_ID
                )
            for j in range(i_tf, len(tf_stamps)):
                writer.write_tf(int(tf_stamps[j]), [(WORLD_FRAME, GT_CHILD_FRAME, tf_poses[j])])
    except VicoError:
        raise
    except OSError as exc:
        msg = f"{out}: cannot write ({exc.strerror or exc})"
        raise ScenarioError(msg) from None
    return GenerateSummary(
        out,
        plan.name,
        n,
        len(imu),
        len(tf_stamps),
        duration,
        out.stat().st_size,
        time.perf_counter() - started,
    )


def _pose(sample: Any, k: int) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = sample.R_world_cam[k]
    T[:3, 3] = sample.position[k]
    return T
