"""TransformTree: lookups between any two frames, interpolation of /tf, errors, ROS messages."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest
from rosfixtures import T0, transform_stamped, typestore
from scipy.spatial.transform import Rotation, Slerp

from vico.datasets.errors import DataError, LogError
from vico.datasets.tf_tree import TransformTree, normalize_frame_id

S = 1_000_000_000


def rigid(rotvec: object, t: object) -> np.ndarray:
    """A 4x4 transform built with scipy (independent of vico.datasets.geometry)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec, dtype=float)).as_matrix()
    T[:3, 3] = np.asarray(t, dtype=float)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    return np.linalg.inv(T)


# ----------------------------------------------------------------------------- a static tree
#        world
#        /    \
#     base    marker
#     /  \
#   arm   cam
#    |
#   tool
EDGES = {
    ("world", "base"): rigid([0.1, -0.2, 0.3], [1.0, 2.0, 0.5]),
    ("base", "arm"): rigid([0.0, 0.0, 1.2], [0.2, 0.0, 0.8]),
    ("arm", "tool"): rigid([0.5, 0.4, -0.3], [0.0, 0.0, 0.4]),
    ("base", "cam"): rigid([-1.0, 0.2, 0.1], [0.05, -0.1, 1.1]),
    ("world", "marker"): rigid([0.0, 2.0, 0.0], [3.0, -1.0, 0.0]),
}


@pytest.fixture
def tree() -> TransformTree:
    t = TransformTree()
    for (parent, child), T in EDGES.items():
        t.add_static(parent, child, T)
    return t


def test_frames_and_parents(tree: TransformTree) -> None:
    assert tree.frames() == ["arm", "base", "cam", "marker", "tool", "world"]
    assert tree.parent("tool") == "arm"
    assert tree.parent("world") is None
    assert tree.is_static("cam")
    assert not tree.is_static("world")


def test_lookup_of_an_edge_is_the_edge(tree: TransformTree) -> None:
    for (parent, child), T in EDGES.items():
        np.testing.assert_allclose(tree.lookup(parent, child), T, atol=1e-12)
        np.testing.assert_allclose(tree.lookup(child, parent), inv(T), atol=1e-12)


def test_round_trips_between_every_pair(tree: TransformTree) -> None:
    for a, b in itertools.product(tree.frames(), repeat=2):
        np.testing.assert_allclose(tree.lookup(a, b) @ tree.lookup(b, a), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(tree.lookup("cam", "cam"), np.eye(4), atol=0)


def test_composition_through_a_common_ancestor(tree: TransformTree) -> None:
    E = EDGES
    T_world_tool = E["world", "base"] @ E["base", "arm"] @ E["arm", "tool"]
    T_world_cam = E["world", "base"] @ E["base", "cam"]
    T_world_marker = E["world", "marker"]
    # common ancestor base
    np.testing.assert_allclose(
        tree.lookup("cam", "tool"),
        inv(E["base", "cam"]) @ E["base", "arm"] @ E["arm", "tool"],
        atol=1e-12,
    )
    # common ancestor world (the root)
    np.testing.assert_allclose(
        tree.lookup("marker", "tool"), inv(T_world_marker) @ T_world_tool, atol=1e-12
    )
    np.testing.assert_allclose(
        tree.lookup("tool", "marker"), inv(T_world_tool) @ T_world_marker, atol=1e-12
    )
    # one frame an ancestor of the other
    np.testing.assert_allclose(tree.lookup("world", "tool"), T_world_tool, atol=1e-12)
    np.testing.assert_allclose(
        tree.lookup("tool", "base"), inv(T_world_tool) @ E["world", "base"], atol=1e-12
    )
    # points map like the tf2 convention says: p_target = T_target_source @ p_source
    p_tool = np.array([0.3, -0.2, 0.1, 1.0])
    p_world = T_world_tool @ p_tool
    np.testing.assert_allclose(
        tree.lookup("cam", "tool") @ p_tool, inv(T_world_cam) @ p_world, atol=1e-12
    )


def test_leading_slash_is_ignored(tree: TransformTree) -> None:
    assert normalize_frame_id("/camera_link") == "camera_link"
    tree.add_static("/cam", "/cam_optical", rigid([0.1, 0.0, 0.0], [0.0, 0.0, 0.1]))
    assert "cam_optical" in tree.frames()
    assert "/cam_optical" not in tree.frames()
    np.testing.assert_allclose(
        tree.lookup("/world", "cam_optical"), tree.lookup("world", "/cam_optical"), atol=0
    )
    assert tree.parent("/cam_optical") == "cam"
    assert tree.can_transform("/tool", "/cam_optical")
    # the same edge under either spelling is one edge, not a second parent
    tree.add_static("cam", "/cam_optical", np.eye(4))
    np.testing.assert_allclose(tree.lookup("cam", "cam_optical"), np.eye(4), atol=0)


# ----------------------------------------------------------------------------- errors


def test_unknown_frame_names_both_frames_and_lists_the_frames(tree: TransformTree) -> None:
    with pytest.raises(LogError) as err:
        tree.lookup("camera_color_optical_frame", "tool")
    text = str(err.value)
    assert "no transform from tool to camera_color_optical_frame" in text
    assert "no frame 'camera_color_optical_frame'" in text
    assert "frames: arm, base, cam, marker, tool, world" in text
    with pytest.raises(LogError, match="no frames 'a' and 'b'"):
        tree.lookup("b", "a")
    assert not tree.can_transform("tool", "nowhere")


def test_disconnected_trees(tree: TransformTree) -> None:
    tree.add_static("odom", "robot", np.eye(4))
    assert not tree.can_transform("robot", "cam")
    with pytest.raises(LogError) as err:
        tree.lookup("robot", "cam")
    text = str(err.value)
    assert "no transform from cam to robot" in text
    assert "different trees" in text
    assert "root of cam is world" in text and "root of robot is odom" in text
    assert "frames: arm, base, cam, marker, odom, robot, tool, world" in text


def test_two_parents_is_an_error_naming_the_child_and_both_parents(tree: TransformTree) -> None:
    with pytest.raises(LogError) as err:
        tree.add_static("world", "cam", np.eye(4))
    text = str(err.value)
    assert "frame cam has two parents: base and world" in text
    # the tree is unchanged
    assert tree.parent("cam") == "base"
    np.testing.assert_allclose(tree.lookup("base", "cam"), EDGES["base", "cam"], atol=0)
    with pytest.raises(LogError, match="frame tool has two parents: arm and marker"):
        tree.add("marker", "/tool", T0, np.eye(4))


def test_same_static_edge_again_replaces_it(tree: TransformTree) -> None:
    T = rigid([0.0, 0.3, 0.0], [1.0, 0.0, 0.0])
    tree.add_static("base", "cam", T)
    np.testing.assert_allclose(tree.lookup("base", "cam"), T, atol=1e-12)


def test_cycles_and_self_parents_are_errors(tree: TransformTree) -> None:
    with pytest.raises(
        LogError, match=r"would close a cycle: world -> base -> arm -> tool -> world"
    ):
        tree.add_static("tool", "world", np.eye(4))
    with pytest.raises(LogError, match="own parent"):
        tree.add_static("/cam", "cam", np.eye(4))
    with pytest.raises(LogError, match="empty frame id"):
        tree.add_static("", "cam2", np.eye(4))
    assert tree.parent("world") is None


def test_an_edge_is_static_or_dynamic(tree: TransformTree) -> None:
    with pytest.raises(LogError, match=r"base -> cam is on /tf_static already"):
        tree.add("base", "cam", T0, np.eye(4))
    tree.add("world", "drone", T0, np.eye(4))
    with pytest.raises(LogError, match=r"world -> drone is on /tf already"):
        tree.add_static("world", "drone", np.eye(4))


@pytest.mark.parametrize(
    "T",
    [np.eye(3), np.full((4, 4), np.nan), np.diag([1.0, 1.0, 1.0, 2.0]), np.diag([2.0, 1, 1, 1])],
)
def test_malformed_matrices_are_rejected_before_touching_the_tree(T: np.ndarray) -> None:
    tree = TransformTree()
    with pytest.raises(DataError, match="transform a -> b"):
        tree.add_static("a", "b", T)
    with pytest.raises(DataError):
        tree.add("a", "b", T0, T)
    assert tree.frames() == []


# ----------------------------------------------------------------------------- dynamic edges


def _dynamic_tree(tolerance_ns: int = 0) -> tuple[TransformTree, np.ndarray, np.ndarray]:
    tree = TransformTree(tolerance_ns=tolerance_ns)
    T_a = rigid([0.2, -0.4, 1.0], [1.0, 2.0, 3.0])
    T_b = rigid([-0.3, 0.5, 2.0], [2.0, 0.0, 3.5])
    # added out of order, with a third later sample
    tree.add("odom", "base", T0 + 2 * S, rigid([0.0, 0.0, 0.1], [0.0, 0.0, 0.0]))
    tree.add("odom", "base", T0, T_a)
    tree.add("odom", "base", T0 + S, T_b)
    tree.add_static("base", "camera", rigid([0.0, 0.1, 0.0], [0.1, 0.0, 0.2]))
    return tree, T_a, T_b


@pytest.mark.parametrize("fraction", [0.5, 0.25, 0.9])
def test_interpolation_against_scipy_slerp(fraction: float) -> None:
    tree, T_a, T_b = _dynamic_tree()
    stamp = T0 + round(fraction * S)
    got = tree.lookup("odom", "base", stamp)
    rots = Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]]))
    expected_R = Slerp([0.0, 1.0], rots)([fraction]).as_matrix()[0]
    expected_t = (1.0 - fraction) * T_a[:3, 3] + fraction * T_b[:3, 3]
    np.testing.assert_allclose(got[:3, :3], expected_R, atol=1e-9)
    np.testing.assert_allclose(got[:3, 3], expected_t, atol=1e-9)
    np.testing.assert_allclose(got[3], [0, 0, 0, 1], atol=0)
    # a static edge below the dynamic one composes at the same time
    T_base_camera = tree.lookup("base", "camera")
    np.testing.assert_allclose(
        tree.lookup("odom", "camera", stamp), got @ T_base_camera, atol=1e-12
    )
    np.testing.assert_allclose(
        tree.lookup("camera", "odom", stamp), inv(got @ T_base_camera), atol=1e-9
    )


def test_samples_are_returned_at_their_stamps() -> None:
    tree, T_a, T_b = _dynamic_tree()
    np.testing.assert_allclose(tree.lookup("odom", "base", T0), T_a, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("odom", "base", T0 + S), T_b, atol=1e-12)
    assert tree.span("base") == (T0, T0 + 2 * S)
    assert tree.span("camera") is None


def test_a_repeated_stamp_replaces_the_sample() -> None:
    tree, _, _ = _dynamic_tree()
    T_new = rigid([0.0, 0.0, -0.5], [4.0, 4.0, 4.0])
    tree.add("odom", "base", T0, T_new)
    np.testing.assert_allclose(tree.lookup("odom", "base", T0), T_new, atol=1e-12)
    assert tree.span("base") == (T0, T0 + 2 * S)


def test_outside_the_span_is_an_error_beyond_the_tolerance() -> None:
    tree, T_a, _ = _dynamic_tree()
    with pytest.raises(LogError) as err:
        tree.lookup("camera", "odom", T0 - 1)
    text = str(err.value)
    assert "no transform from odom to camera" in text
    assert f"at {T0 - 1} ns" in text
    assert f"odom -> base has samples from {T0} to {T0 + 2 * S} ns only (tolerance 0 ns)" in text
    assert not tree.can_transform("camera", "odom", T0 + 2 * S + 1)
    assert tree.can_transform("camera", "odom", T0 + 2 * S)
    # within the tolerance the nearest sample is held
    np.testing.assert_allclose(
        tree.lookup("odom", "base", T0 - 1000, tolerance_ns=1000), T_a, atol=1e-12
    )
    loose, T_a, _ = _dynamic_tree(tolerance_ns=10_000_000)
    np.testing.assert_allclose(loose.lookup("odom", "base", T0 - 10_000_000), T_a, atol=1e-12)
    with pytest.raises(LogError, match="tolerance 10000000 ns"):
        loose.lookup("odom", "base", T0 - 10_000_001)
    # static-only paths do not care about time
    np.testing.assert_allclose(
        tree.lookup("base", "camera", 0), tree.lookup("base", "camera", T0), atol=0
    )


def test_no_stamp_means_the_latest_common_time() -> None:
    tree = TransformTree()
    tree.add("map", "odom", T0, rigid([0, 0, 0], [0.0, 0, 0]))
    tree.add("map", "odom", T0 + 2 * S, rigid([0, 0, 0], [2.0, 0, 0]))
    tree.add("odom", "base", T0, rigid([0, 0, 0], [0, 0.0, 0]))
    tree.add("odom", "base", T0 + S, rigid([0, 0, 0], [0, 1.0, 0]))
    # odom -> base ends at T0 + 1 s: map -> odom is taken there (half way)
    np.testing.assert_allclose(tree.lookup("map", "base")[:3, 3], [1.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(tree.lookup("map", "odom")[:3, 3], [2.0, 0.0, 0.0], atol=1e-12)
    # edges that never overlap cannot be combined
    tree.add("map", "beacon", T0 + 3 * S, np.eye(4))
    with pytest.raises(LogError, match=rf"at {T0 + S} ns: the edge map -> beacon has samples"):
        tree.lookup("beacon", "base")


# ----------------------------------------------------------------------------- ROS messages


@pytest.mark.parametrize("ros1", [False, True], ids=["ros2", "ros1"])
def test_add_message_with_rosbags_transform_stamped(ros1: bool) -> None:
    store = typestore(ros1)
    q = Rotation.from_rotvec([0.3, -0.1, 0.7]).as_quat()  # x, y, z, w
    p = [0.5, -1.0, 2.0]
    expected = np.eye(4)
    expected[:3, :3] = Rotation.from_quat(q).as_matrix()
    expected[:3, 3] = p
    stamp = T0 + 123_456_789

    static = TransformTree()
    static.add_message(
        transform_stamped(store, stamp, "/base_link", "camera_link", p, q), static=True
    )
    np.testing.assert_allclose(static.lookup("base_link", "camera_link"), expected, atol=1e-12)
    assert static.is_static("camera_link")

    dynamic = TransformTree()
    dynamic.add_message(transform_stamped(store, stamp, "odom", "/base_link", p, q), static=False)
    assert dynamic.span("base_link") == (stamp, stamp)
    np.testing.assert_allclose(dynamic.lookup("odom", "base_link", stamp), expected, atol=1e-12)
    with pytest.raises(LogError, match="no transform from base_link to odom at"):
        dynamic.lookup("odom", "base_link", stamp + 1)

    # a whole tf2_msgs/TFMessage
    tf = store.types["tf2_msgs/msg/TFMessage"](
        transforms=[
            transform_stamped(store, stamp, "odom", "base_link", p, q),
            transform_stamped(store, stamp + S, "odom", "base_link", [0, 0, 0], [0, 0, 0, 1]),
            transform_stamped(store, stamp, "base_link", "imu", [0, 0, 1], [0, 0, 0, 1]),
        ]
    )
    tree = TransformTree()
    tree.add_message(tf, static=False)
    assert tree.frames() == ["base_link", "imu", "odom"]
    assert tree.span("base_link") == (stamp, stamp + S)
    np.testing.assert_allclose(tree.lookup("odom", "base_link", stamp), expected, atol=1e-12)


def test_add_message_with_ros1_secs_nsecs_layout() -> None:
    """genpy (rospy) messages stamp with ``secs``/``nsecs``."""
    v = SimpleNamespace
    msg = v(
        header=v(stamp=v(secs=12, nsecs=500), frame_id="/map"),
        child_frame_id="odom",
        transform=v(
            translation=v(x=1.0, y=2.0, z=3.0),
            rotation=v(x=0.0, y=0.0, z=np.sin(0.25), w=np.cos(0.25)),  # 0.5 rad about z
        ),
    )
    tree = TransformTree()
    tree.add_messages([msg], static=False)
    assert tree.span("odom") == (12 * S + 500, 12 * S + 500)
    T = tree.lookup("map", "odom", 12 * S + 500)
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_euler("z", 0.5).as_matrix(), atol=1e-12)
    with pytest.raises(LogError):
        tree.add_message(v(header=msg.header), static=True)  # no child_frame_id / transform


# ----------------------------------------------------------------------------- realsense-ros

# body frames: x forward, y left, z up; optical frames: x right, y down, z forward
OPTICAL_Q = (-0.5, 0.5, -0.5, 0.5)
# columns: the optical x, y, z axes written in the body frame (right = -y, down = -z, forward = x)
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
COLOR_OFFSET = np.array([0.0, 0.015, 0.0])  # camera_link -> camera_color_frame
ACCEL_OFFSET = np.array([-0.01174, -0.00552, 0.0051])  # a D435i's IMU
GYRO_OFFSET = ACCEL_OFFSET


def _realsense_tree(ros1: bool) -> TransformTree:
    """The /tf_static realsense-ros publishes for a D435i, as rosbags messages."""
    store = typestore(ros1)
    identity = (0.0, 0.0, 0.0, 1.0)
    msgs = []
    for sensor, offset in [
        ("depth", np.zeros(3)),
        ("color", COLOR_OFFSET),
        ("accel", ACCEL_OFFSET),
        ("gyro", GYRO_OFFSET),
    ]:
        body = f"camera_{sensor}_frame"
        optical = f"camera_{sensor}_optical_frame"
        msgs.append(transform_stamped(store, T0, "camera_link", body, offset, identity))
        msgs.append(transform_stamped(store, T0, body, optical, np.zeros(3), OPTICAL_Q))
    tree = TransformTree()
    tree.add_messages(msgs, static=True)
    return tree


def test_optical_quaternion_is_the_optical_rotation() -> None:
    np.testing.assert_allclose(
        Rotation.from_quat(OPTICAL_Q).as_matrix(), R_BODY_OPTICAL, atol=1e-12
    )


@pytest.mark.parametrize("ros1", [False, True], ids=["ros2", "ros1"])
def test_realsense_color_depth_and_cam_imu(ros1: bool) -> None:
    tree = _realsense_tree(ros1)
    assert len(tree.frames()) == 9
    R = R_BODY_OPTICAL
    # p_color_optical = R^T (p_link - c), p_link = R p_depth_optical: T = [I | -R^T c]
    T_color_depth = np.eye(4)
    T_color_depth[:3, 3] = -R.T @ COLOR_OFFSET
    # the colour camera sits 15 mm to the left of the depth camera, so the depth origin is
    # 15 mm to the right (+x optical) in the colour optical frame
    np.testing.assert_allclose(T_color_depth[:3, 3], [0.015, 0.0, 0.0], atol=1e-15)
    got = tree.lookup("camera_color_optical_frame", "camera_depth_optical_frame")
    np.testing.assert_allclose(got, T_color_depth, atol=1e-12)
    np.testing.assert_allclose(
        tree.lookup("camera_depth_optical_frame", "camera_color_optical_frame"),
        inv(T_color_depth),
        atol=1e-12,
    )
    # T_cam_imu: colour optical <- accel optical; same optical rotation, so R^T R = I
    T_cam_imu = np.eye(4)
    T_cam_imu[:3, 3] = R.T @ (ACCEL_OFFSET - COLOR_OFFSET)
    d = ACCEL_OFFSET - COLOR_OFFSET
    np.testing.assert_allclose(T_cam_imu[:3, 3], [-d[1], -d[2], d[0]], atol=1e-15)
    np.testing.assert_allclose(
        tree.lookup("camera_color_optical_frame", "camera_accel_optical_frame"),
        T_cam_imu,
        atol=1e-12,
    )
    np.testing.assert_allclose(
        tree.lookup("camera_accel_optical_frame", "camera_gyro_optical_frame"),
        np.eye(4),
        atol=1e-12,
    )
    # a body-frame IMU sample rotates into the colour optical frame: body forward is optical z
    T_color_accel_body = tree.lookup("camera_color_optical_frame", "camera_accel_frame")
    np.testing.assert_allclose(T_color_accel_body[:3, :3] @ [1.0, 0.0, 0.0], [0, 0, 1], atol=1e-12)


def test_realsense_missing_frame_message() -> None:
    tree = _realsense_tree(ros1=False)
    with pytest.raises(LogError) as err:
        tree.lookup("camera_color_optical_frame", "camera_infra1_optical_frame")
    text = str(err.value)
    assert text.startswith(
        "no transform from camera_infra1_optical_frame to camera_color_optical_frame: "
        "the tree has no frame 'camera_infra1_optical_frame' (frames: camera_accel_frame, "
    )
    assert "camera_link" in text
