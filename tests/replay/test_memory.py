"""A replay's memory does not grow with the log's length: frames stream through, none is kept.

``vico replay`` on the same scene recorded for 100 and for 1000 frames (160x120): a reader or a
pipeline that kept its frames would hold about 130 MB more for the long log; streaming holds a
few MB more (the estimates, the controller's steps, the report's series).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from rosfixtures import LogBuilder, camera_info_msg, image_msg, pose_message

W, H = 160, 120
T0 = 1_700_000_000_000_000_000
DT = 33_333_333


def wall_log(path: Path, n: int) -> Path:
    """A camera before a textured wall 1.5 m away, moving slowly sideways, ``n`` frames."""
    b = LogBuilder("mcap-ros2")
    s = b.store
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, (H, W + 2 * n // 10 + 8, 3), dtype=np.uint8)
    depth = np.full((H, W), 1500, np.uint16)
    for i in range(n):
        t = T0 + i * DT
        shift = i // 10
        rgb = np.ascontiguousarray(texture[:, shift : shift + W])
        b.add(
            "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", t,
            camera_info_msg(s, t, W, H, 140.0, 140.0, 79.5, 59.5),
        )  # fmt: skip
        b.add("/camera/color/image_raw", "sensor_msgs/msg/Image", t, image_msg(s, t, rgb, "rgb8"))
        b.add(
            "/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", t,
            image_msg(s, t, depth, "16UC1"),
        )  # fmt: skip
        b.add(
            "/ground_truth/pose", "geometry_msgs/msg/PoseStamped", t,
            pose_message(s, "geometry_msgs/msg/PoseStamped", t, (0.001 * i, 0, 0), (0, 0, 0, 1)),
        )  # fmt: skip
    return b.write(path)


def peak_rss_kib(log: Path, out: Path) -> int:
    """Peak resident set [KiB] of ``vico replay LOG`` run as its own process."""
    script = (
        "import resource, subprocess, sys\n"
        "done = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
        "sys.stderr.write(done.stderr)\n"
        "print(done.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
    )
    command = [sys.executable, "-m", "vico.replay.cli", "replay", str(log)]
    command += ["--localizer", "p2plane", "--out", str(out), "--quiet"]
    done = subprocess.run(
        [sys.executable, "-c", script, *command], capture_output=True, text=True, check=True
    )
    code, rss = done.stdout.split()
    assert code == "0", done.stderr
    return int(rss)


def test_replay_memory_does_not_grow_with_the_log(tmp_path: Path) -> None:
    short = wall_log(tmp_path / "short.mcap", 100)
    long = wall_log(tmp_path / "long.mcap", 1000)
    rss_short = peak_rss_kib(short, tmp_path / "out_short")
    rss_long = peak_rss_kib(long, tmp_path / "out_long")
    metrics = json.loads(next((tmp_path / "out_long").rglob("metrics.json")).read_text())
    assert metrics["timing"]["frames"] == 1000  # every frame went through
    frame_kib = (W * H * 3 + W * H * 4) / 1024
    kept = 900 * frame_kib  # what keeping the extra frames (decoded) would cost: ~130 MB
    assert rss_long - rss_short < 0.25 * kept, (rss_short, rss_long)
