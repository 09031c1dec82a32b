"""Depth that is not registered to colour (realsense-ros' ``/camera/depth/image_rect_raw``: its
own optical frame, camera_info, size and intrinsics) is registered by the reader, with
``T_color_depth`` from the log's tf; a depth stream that cannot be related to colour is an error.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from rosfixtures import DT, T0, LogBuilder, build, camera_info_msg, image_msg, log_path
from rosfixtures import transform_stamped as tf_msg

from vico.datasets.depth_registration import register_depth
from vico.datasets.geometry import invert_pose, pose_from_pq
from vico.datasets.logs import open_log
from vico.datasets.types import CameraIntrinsics, RGBDFrame
from vico.replay.cli import main

COLOUR_K = CameraIntrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
DEPTH_K = CameraIntrinsics(48, 36, 36.0, 36.0, 24.0, 17.5)
COLOUR_FRAME = "camera_color_optical_frame"
DEPTH_FRAME = "camera_depth_optical_frame"
# realsense-ros' optical frames under camera_link (x forward, y left, z up -> z forward, x right)
Q_OPTICAL = (-0.5, 0.5, -0.5, 0.5)
P_COLOUR = (0.0, 0.015, 0.0)
P_DEPTH = (0.0, -0.010, 0.002)
T_LINK_COLOUR = pose_from_pq(np.array(P_COLOUR), np.array(Q_OPTICAL))
T_LINK_DEPTH = pose_from_pq(np.array(P_DEPTH), np.array(Q_OPTICAL))
T_COLOUR_DEPTH = invert_pose(T_LINK_COLOUR) @ T_LINK_DEPTH  # p_colour = T @ p_depth

#: a wall 1.2 m in front of the colour camera, tilted about its y axis (n . p = d, colour frame)
N = np.array([np.sin(0.3), 0.0, np.cos(0.3)])
D = 1.2


def plane_depth(K: CameraIntrinsics, T_plane_cam: np.ndarray) -> np.ndarray:
    """Depth [m] along the optical axis of camera ``K`` at pose ``T_plane_cam`` (camera to the
    frame in which the plane is ``N . p = D``)."""
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(float)
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1)
    R, t = T_plane_cam[:3, :3], T_plane_cam[:3, 3]
    # n . (R z r + t) = d  ->  z = (d - n . t) / (n . R r)
    return (D - N @ t) / (rays @ (R.T @ N))


def realsense_ros_log(
    tmp_path: Path,
    container: str = "mcap-ros2",
    *,
    tf: str = "static",
    depth_info: bool = True,
    depth_K: CameraIntrinsics = DEPTH_K,
    depth_frame: str = DEPTH_FRAME,
    n: int = 3,
) -> tuple[Path, np.ndarray]:
    """A realsense-ros layout at its default settings; returns the path and the raw depth [mm]."""
    b = LogBuilder(container)
    s = b.store
    mm = np.round(plane_depth(depth_K, T_COLOUR_DEPTH) * 1000.0).astype(np.uint16)
    mm[:3, :4] = 0  # invalid pixels
    rgb = np.random.default_rng(0).integers(0, 256, (COLOUR_K.height, COLOUR_K.width, 3), np.uint8)
    transforms = [
        tf_msg(s, T0, "camera_link", COLOUR_FRAME, P_COLOUR, Q_OPTICAL),
        tf_msg(s, T0, "camera_link", DEPTH_FRAME, P_DEPTH, Q_OPTICAL),
    ]
    if tf != "none":
        topic = "/tf_static" if tf == "static" else "/tf"
        for i in range(1 if tf == "static" else n):
            b.add(
                topic, "tf2_msgs/msg/TFMessage", T0 + i * DT,
                build(s, "tf2_msgs/msg/TFMessage", transforms=transforms),
            )  # fmt: skip
    for i in range(n):
        t = T0 + i * DT
        k = COLOUR_K
        b.add(
            "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", t,
            camera_info_msg(s, t, k.width, k.height, k.fx, k.fy, k.cx, k.cy),
        )  # fmt: skip
        b.add(
            "/camera/color/image_raw", "sensor_msgs/msg/Image", t,
            image_msg(s, t, rgb, "rgb8", COLOUR_FRAME),
        )  # fmt: skip
        if depth_info:
            k = depth_K
            b.add(
                "/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", t,
                camera_info_msg(s, t, k.width, k.height, k.fx, k.fy, k.cx, k.cy),
            )  # fmt: skip
        b.add(
            "/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", t + 1_000_000,
            image_msg(s, t + 1_000_000, mm, "16UC1", depth_frame),
        )  # fmt: skip
    return b.write(log_path(tmp_path, container)), mm


def frames_of(path: Path) -> list[RGBDFrame]:
    with open_log(path) as log:
        return [e for e in log.events() if isinstance(e, RGBDFrame)]


@pytest.mark.parametrize("container", ["mcap-ros2", "bag1", "bag2-sqlite3"])
def test_depth_in_its_own_frame_is_registered_to_colour(container: str, tmp_path: Path) -> None:
    path, mm = realsense_ros_log(tmp_path, container)
    frames = frames_of(path)
    assert len(frames) == 3
    depth = frames[0].depth_m
    assert depth is not None and depth.shape == (COLOUR_K.height, COLOUR_K.width)
    raw = np.where(mm > 0, mm * 0.001, np.nan).astype(np.float32)
    expected = register_depth(raw, DEPTH_K, COLOUR_K, T_COLOUR_DEPTH)
    np.testing.assert_array_equal(np.isnan(depth), np.isnan(expected))
    np.testing.assert_allclose(depth, expected, atol=1e-6)
    # The wall lands where the colour camera sees it: its depth along the colour axis, to the
    # 1 mm quantization of the recording plus the change of depth across one (coarser) depth
    # pixel, whose footprint covers about 2x2 colour pixels.
    truth = plane_depth(COLOUR_K, np.eye(4))
    step = float(np.nanmax(np.abs(np.diff(raw, axis=1))))
    seen = np.isfinite(depth)
    assert seen.mean() > 0.9
    error = np.abs(depth[seen] - truth[seen])
    assert np.max(error) < step + 0.001
    assert np.median(error) < 0.5 * step + 0.001
    with open_log(path) as log:
        plan = log.depth_plan()  # type: ignore[attr-defined]
        assert plan is not None
        np.testing.assert_allclose(plan.T_color_depth, T_COLOUR_DEPTH, atol=1e-12)
        assert plan.depth_K == dataclasses.replace(DEPTH_K, distortion=(0.0,) * 5)


def test_inspect_says_vico_registers_depth_and_with_which_extrinsic(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = realsense_ros_log(tmp_path)
    assert main(["inspect", str(path), "--json"]) == 0
    text = json.loads(capsys.readouterr().out)["depth_registration"]
    assert text.startswith("registered to colour by vico: depth camera 48x36 fx 36.00")
    assert "from /camera/depth/camera_info" in text
    assert f"T_color_depth from /tf_static ({COLOUR_FRAME} <- {DEPTH_FRAME})" in text
    assert main(["inspect", str(path)]) == 0
    assert "registered to colour by vico" in capsys.readouterr().out


def test_extrinsics_on_tf_are_used_when_there_is_no_tf_static(tmp_path: Path) -> None:
    path, _ = realsense_ros_log(tmp_path, tf="dynamic")
    with open_log(path) as log:
        plan = log.depth_plan()  # type: ignore[attr-defined]
    assert plan is not None and plan.extrinsic_source.startswith("tf (")
    np.testing.assert_allclose(plan.T_color_depth, T_COLOUR_DEPTH, atol=1e-12)


def test_same_size_but_other_intrinsics_is_not_taken_as_registered(tmp_path: Path) -> None:
    """The silent misuse the reader must not make: depth at the colour's size, but its own
    camera (intrinsics and frame)."""
    other = CameraIntrinsics(64, 48, 45.0, 45.0, 32.0, 24.0)
    path, mm = realsense_ros_log(tmp_path, depth_K=other)
    depth = frames_of(path)[0].depth_m
    raw = np.where(mm > 0, mm * 0.001, np.nan).astype(np.float32)
    assert depth is not None
    expected = register_depth(raw, other, COLOUR_K, T_COLOUR_DEPTH)
    np.testing.assert_array_equal(np.isnan(depth), np.isnan(expected))
    np.testing.assert_allclose(depth, expected, atol=1e-6)
    assert not np.array_equal(np.isnan(depth), np.isnan(raw))


def test_depth_in_the_colour_frame_with_colour_intrinsics_is_used_as_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, mm = realsense_ros_log(tmp_path, depth_K=COLOUR_K, depth_frame=COLOUR_FRAME, tf="none")
    depth = frames_of(path)[0].depth_m
    assert depth is not None
    np.testing.assert_array_equal(np.isnan(depth), mm == 0)
    np.testing.assert_allclose(depth[mm > 0], mm[mm > 0] * 0.001, rtol=1e-6)
    assert main(["inspect", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["depth_registration"] == "registered in the log"


@pytest.mark.parametrize(
    ("case", "message"),
    [
        (
            "no tf",
            f"depth images are in frame '{DEPTH_FRAME}', colour images in '{COLOUR_FRAME}', and "
            "the log has no /tf_static or /tf to relate them",
        ),
        (
            "no depth camera_info",
            "depth images are 48x36 and colour images 64x48, and there is no camera_info for the "
            "depth images (looked for /camera/depth/camera_info)",
        ),
        ("tf to another tree", "the log's tf does not relate them"),
    ],
)
def test_depth_that_cannot_be_related_to_colour_is_an_error(
    case: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if case == "no tf":
        path, _ = realsense_ros_log(tmp_path, tf="none")
    elif case == "no depth camera_info":
        path, _ = realsense_ros_log(tmp_path, depth_info=False)
    else:
        # the tf names the realsense depth frame; the images carry another one
        path, _ = realsense_ros_log(tmp_path, depth_frame="depth_of_another_rig")
    out = tmp_path / "out"
    code = main(["replay", str(path), "--localizer", "p2plane", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert str(path) in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()
    # inspect still shows the log, with the problem in the depth row
    assert main(["inspect", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (
        summary["depth_registration"].startswith("error: ")
        and message in summary["depth_registration"]
    )
