"""``poses.mcap``: a replay's estimates, ground truth, task point and robot state for viewers.

Standard ROS 2 messages with header stamps, so Foxglove, rosbags and evo open it as it is:

| topic | type | content |
| --- | --- | --- |
| ``/vico/estimate/pose`` | ``geometry_msgs/msg/PoseStamped`` | every non-LOST estimate ``T_world_cam`` |
| ``/vico/estimate/pose_cov`` | ``geometry_msgs/msg/PoseWithCovarianceStamped`` | the estimates that carry a covariance |
| ``/vico/ground_truth/pose`` | ``geometry_msgs/msg/PoseStamped`` | the reference over the replayed span |
| ``/tf`` | ``tf2_msgs/msg/TFMessage`` | ``world -> camera_est`` and ``world -> camera_gt`` |
| ``/vico/task/x_d`` | ``geometry_msgs/msg/PointStamped`` | the controller's desired task point, per control step |
| ``/vico/robot/tool`` | ``geometry_msgs/msg/PointStamped`` | the robot's tool tip per control step |
| ``/joint_states`` | ``sensor_msgs/msg/JointState`` | the KUKA LWR IV joint positions and velocities |

ROS covariances of a pose are over (x, y, z, rotation about the fixed X, Y, Z axes); vico's
rotation block is a right (body) perturbation, so it is rotated into the world frame here.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vico.datasets.geometry import poses_to_pq
from vico.datasets.mcap_writer import METADATA_INFO, McapLogWriter
from vico.datasets.rosmsg import (
    encode_joint_state,
    encode_point_stamped,
    encode_pose_stamped,
    encode_tf_message,
)
from vico.datasets.types import PoseEstimate, Status, Trajectory

__all__ = ["JOINT_NAMES", "OUTPUT_TOPICS", "ros_pose_covariance", "write_poses_mcap"]

OUTPUT_TOPICS = {
    "estimate": "/vico/estimate/pose",
    "estimate_cov": "/vico/estimate/pose_cov",
    "ground_truth": "/vico/ground_truth/pose",
    "x_d": "/vico/task/x_d",
    "tool": "/vico/robot/tool",
    "joints": "/joint_states",
}
JOINT_NAMES = tuple(f"lwr_joint_{i}" for i in range(1, 8))


def ros_pose_covariance(
    T_world_cam: NDArray[np.float64], covariance: NDArray[np.float64]
) -> NDArray[np.float64]:
    """vico's ``[p_world, theta_body]`` covariance as ROS's ``[p, theta_world]`` (6x6).

    With ``theta_world = R theta_body``, ``J = blockdiag(I, R)`` and ``J C J^T``.
    """
    J = np.eye(6)
    J[3:, 3:] = T_world_cam[:3, :3]
    return J @ covariance @ J.T


def write_poses_mcap(
    path: str | Path,
    estimates: Sequence[PoseEstimate],
    reference: Trajectory | None = None,
    control: Any | None = None,
    info: dict[str, str] | None = None,
) -> None:
    """Write ``poses.mcap`` (atomically). ``control`` is a ``TrackingResult`` or ``None``."""
    pose_type, tf_type = "geometry_msgs/msg/PoseStamped", "tf2_msgs/msg/TFMessage"
    usable = [e for e in estimates if e.status is not Status.LOST]
    with McapLogWriter(path) as w:
        if info:
            w.add_metadata(METADATA_INFO, info)
        if usable:
            positions, quats = poses_to_pq(np.stack([e.T_world_cam for e in usable]))
            for e, p, q in zip(usable, positions, quats, strict=True):
                t = e.stamp_ns
                w.write_cdr(
                    OUTPUT_TOPICS["estimate"], pose_type, encode_pose_stamped(t, "world", p, q), t
                )
                if e.covariance is not None:
                    cov = ros_pose_covariance(e.T_world_cam, e.covariance)
                    w.write_pose_with_covariance(
                        OUTPUT_TOPICS["estimate_cov"], t, e.T_world_cam, cov, frame_id="world"
                    )
                w.write_cdr(
                    "/tf", tf_type, encode_tf_message([(t, "world", "camera_est", p, q)]), t
                )
        if reference is not None:
            for stamp, p, q in zip(
                reference.stamps_ns, reference.positions, reference.quats_xyzw, strict=True
            ):
                t = int(stamp)
                w.write_cdr(
                    OUTPUT_TOPICS["ground_truth"],
                    pose_type,
                    encode_pose_stamped(t, "world", p, q),
                    t,
                )
                w.write_cdr("/tf", tf_type, encode_tf_message([(t, "world", "camera_gt", p, q)]), t)
        if control is not None:
            _write_control(w, control)


def _write_control(w: McapLogWriter, result: Any) -> None:
    point, joints = "geometry_msgs/msg/PointStamped", "sensor_msgs/msg/JointState"
    for k, stamp in enumerate(np.asarray(result.stamps_ns, dtype=np.int64)):
        t = int(stamp)
        w.write_cdr(OUTPUT_TOPICS["x_d"], point, encode_point_stamped(t, "world", result.x_d[k]), t)
        w.write_cdr(OUTPUT_TOPICS["tool"], point, encode_point_stamped(t, "world", result.x[k]), t)
        w.write_cdr(
            OUTPUT_TOPICS["joints"],
            joints,
            encode_joint_state(t, "lwr_base", JOINT_NAMES, result.q[k], result.q_dot[k]),
            t,
        )
