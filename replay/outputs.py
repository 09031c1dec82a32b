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
    encode_joint_state_series,
    encode_point_stamped_series,
    encode_pose_stamped_series,
    encode_pose_with_covariance_stamped_series,
    encode_tf_series,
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
    "robot_base": "/tf_static",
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
    """Write ``poses.mcap`` (atomically). ``control`` is a ``TrackingResult`` or ``None``.

    Each stream is serialized in one vectorized pass (:func:`~vico.datasets.rosmsg.cdr_series`);
    the messages are written in the same order as one at a time: per estimate its pose, its
    covariance when it has one and its ``tf``; then the reference; then per control step.
    """
    pose_type, tf_type = "geometry_msgs/msg/PoseStamped", "tf2_msgs/msg/TFMessage"
    cov_type = "geometry_msgs/msg/PoseWithCovarianceStamped"
    usable = [e for e in estimates if e.status is not Status.LOST]
    with McapLogWriter(path) as w:
        if info:
            w.add_metadata(METADATA_INFO, info)
        if usable:
            stamps = np.array([e.stamp_ns for e in usable], dtype=np.int64)
            positions, quats = poses_to_pq(np.stack([e.T_world_cam for e in usable]))
            poses = encode_pose_stamped_series(stamps, "world", positions, quats)
            tfs = encode_tf_series(stamps, "world", "camera_est", positions, quats)
            ros_cov = {
                i: ros_pose_covariance(e.T_world_cam, e.covariance)
                for i, e in enumerate(usable)
                if e.covariance is not None
            }
            covs: dict[int, bytes] = {}
            if ros_cov:
                with_cov = list(ros_cov)
                encoded = encode_pose_with_covariance_stamped_series(
                    stamps[with_cov],
                    "world",
                    positions[with_cov],
                    quats[with_cov],
                    np.stack(list(ros_cov.values())),
                )
                covs = dict(zip(with_cov, encoded, strict=True))
            pose_ch = w.cdr_channel(OUTPUT_TOPICS["estimate"], pose_type)
            cov_ch = w.cdr_channel(OUTPUT_TOPICS["estimate_cov"], cov_type) if covs else -1
            tf_ch = w.cdr_channel("/tf", tf_type)
            for i, t in enumerate(stamps.tolist()):
                w.write_cdr_on(pose_ch, poses[i], t)
                if i in covs:
                    w.write_cdr_on(cov_ch, covs[i], t)
                w.write_cdr_on(tf_ch, tfs[i], t)
        if reference is not None and len(reference) > 0:
            stamps = np.asarray(reference.stamps_ns, dtype=np.int64)
            poses = encode_pose_stamped_series(
                stamps, "world", reference.positions, reference.quats_xyzw
            )
            tfs = encode_tf_series(
                stamps, "world", "camera_gt", reference.positions, reference.quats_xyzw
            )
            gt_ch = w.cdr_channel(OUTPUT_TOPICS["ground_truth"], pose_type)
            tf_ch = w.cdr_channel("/tf", tf_type)
            for i, t in enumerate(stamps.tolist()):
                w.write_cdr_on(gt_ch, poses[i], t)
                w.write_cdr_on(tf_ch, tfs[i], t)
        if control is not None:
            _write_control(w, control)


def _write_control(w: McapLogWriter, result: Any) -> None:
    point, joints = "geometry_msgs/msg/PointStamped", "sensor_msgs/msg/JointState"
    stamps = np.asarray(result.stamps_ns, dtype=np.int64)
    if stamps.shape[0] == 0:
        return
    x_d = encode_point_stamped_series(stamps, "world", result.x_d)
    tool = encode_point_stamped_series(stamps, "world", result.x)
    state = encode_joint_state_series(stamps, "robot_base", JOINT_NAMES, result.q, result.q_dot)
    # where the robot stands: world -> robot_base, once, on /tf_static (latched in ROS terms)
    T_world_base = getattr(result, "T_world_base", None)
    base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
    position, quat = poses_to_pq(base[None])
    static = encode_tf_series(stamps[:1], "world", "robot_base", position, quat)
    w.write_cdr_on(w.cdr_channel("/tf_static", "tf2_msgs/msg/TFMessage"), static[0], int(stamps[0]))
    x_d_ch = w.cdr_channel(OUTPUT_TOPICS["x_d"], point)
    tool_ch = w.cdr_channel(OUTPUT_TOPICS["tool"], point)
    joints_ch = w.cdr_channel(OUTPUT_TOPICS["joints"], joints)
    for k, t in enumerate(stamps.tolist()):
        w.write_cdr_on(x_d_ch, x_d[k], t)
        w.write_cdr_on(tool_ch, tool[k], t)
        w.write_cdr_on(joints_ch, state[k], t)
