"""Core types: validation, exact TUM/KITTI/pandas round trips, marker-map YAML."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vico.datasets.errors import DataError, LogError
from vico.datasets.geometry import (
    invert_pose,
    pose_from_pq,
    quat_to_rotmat,
    rotmat_to_quat,
    so3_exp,
    so3_log,
    so3_right_jacobian,
    so3_right_jacobian_inv,
)
from vico.datasets.types import (
    CameraIntrinsics,
    Marker,
    MarkerMap,
    PoseEstimate,
    RGBDFrame,
    Status,
    Trajectory,
    ns_to_seconds_text,
    seconds_text_to_ns,
)


def random_trajectory(
    n: int, seed: int = 0, start_ns: int = 1_305_031_102_175_304_123
) -> Trajectory:
    rng = np.random.default_rng(seed)
    stamps = start_ns + np.cumsum(rng.integers(1, 50_000_000, n))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Trajectory(stamps, rng.normal(size=(n, 3)) * 3.0, q)


def test_seconds_text_is_exact() -> None:
    assert seconds_text_to_ns("1305031102.175304") == 1_305_031_102_175_304_000
    assert seconds_text_to_ns("-0.5") == -500_000_000
    assert seconds_text_to_ns("1e-9") == 1
    for ns in (0, 1, 999_999_999, 1_305_031_102_175_304_123, -1_000_000_001):
        assert seconds_text_to_ns(ns_to_seconds_text(ns)) == ns
    with pytest.raises(DataError, match="not a time stamp"):
        seconds_text_to_ns("nan")


def test_tum_round_trip_keeps_stamps_to_the_nanosecond(tmp_path: Path) -> None:
    traj = random_trajectory(200)
    path = tmp_path / "est.tum"
    traj.write_tum(path)
    back = Trajectory.read_tum(path)
    np.testing.assert_array_equal(back.stamps_ns, traj.stamps_ns)
    np.testing.assert_allclose(back.positions, traj.positions, atol=1e-9)
    np.testing.assert_allclose(back.quats_xyzw, traj.quats_xyzw, atol=1e-8)


def test_tum_reads_evo_style_files(tmp_path: Path) -> None:
    from evo.tools import file_interface

    traj = random_trajectory(50, seed=3)
    path = tmp_path / "t.tum"
    traj.write_tum(path)
    theirs = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(theirs.timestamps, traj.timestamps_s, rtol=0, atol=1e-6)
    np.testing.assert_allclose(theirs.positions_xyz, traj.positions, atol=1e-9)
    # evo stores quaternions w first
    np.testing.assert_allclose(
        theirs.orientations_quat_wxyz[:, [1, 2, 3, 0]], traj.quats_xyzw, atol=1e-8
    )


def test_kitti_round_trip(tmp_path: Path) -> None:
    traj = random_trajectory(30, seed=1)
    path = tmp_path / "poses.txt"
    traj.write_kitti(path)
    back = Trajectory.read_kitti(path, traj.stamps_ns)
    np.testing.assert_allclose(back.poses(), traj.poses(), atol=1e-8)
    default = Trajectory.read_kitti(path)
    assert default.stamps_ns[2] == 2_000_000_000


def test_dataframe_round_trip() -> None:
    traj = random_trajectory(40, seed=2)
    frame = traj.to_dataframe()
    assert list(frame.columns) == ["stamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]
    back = Trajectory.from_dataframe(frame)
    np.testing.assert_array_equal(back.stamps_ns, traj.stamps_ns)
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_array_equal(back.quats_xyzw, traj.quats_xyzw)


def test_trajectory_rejects_bad_values() -> None:
    stamps = np.array([0, 1, 2])
    good_q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    with pytest.raises(DataError, match="non-unit quaternion at pose 1"):
        Trajectory(
            stamps, np.zeros((3, 3)), np.array([[0, 0, 0, 1.0], [0, 0, 0, 2.0], [0, 0, 0, 1.0]])
        )
    with pytest.raises(DataError, match="NaN"):
        Trajectory(stamps, np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 0.0]]), good_q)
    with pytest.raises(DataError, match="strictly increasing at index 2"):
        Trajectory(np.array([0, 5, 5]), np.zeros((3, 3)), good_q)
    with pytest.raises(DataError, match="shapes"):
        Trajectory(stamps, np.zeros((2, 3)), good_q)
    # a slightly unnormalized quaternion (as printed with few digits) is renormalized
    t = Trajectory(stamps, np.zeros((3, 3)), good_q * 1.0004)
    np.testing.assert_allclose(np.linalg.norm(t.quats_xyzw, axis=1), 1.0)


def test_tum_file_errors_name_the_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.tum"
    path.write_text("# header\n0.0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 0\n")
    with pytest.raises(LogError, match=r"bad\.tum:3: a TUM pose line has 8 fields"):
        Trajectory.read_tum(path)
    path.write_text("0.0 1 2 3 0 0 0 1\n0.1 x 2 3 0 0 0 1\n")
    with pytest.raises(LogError, match=r"bad\.tum:2: not a number"):
        Trajectory.read_tum(path)
    path.write_text("0.0 1 2 3 0 0 0 3\n")
    with pytest.raises(LogError, match=r"bad\.tum: trajectory: non-unit quaternion"):
        Trajectory.read_tum(path)
    with pytest.raises(LogError, match="no such file"):
        Trajectory.read_tum(tmp_path / "missing.tum")


def test_from_estimates_skips_lost() -> None:
    T = pose_from_pq([1.0, 2.0, 3.0], [0, 0, 0, 1])
    estimates = [
        PoseEstimate(10, T, None, Status.TRACKING),
        PoseEstimate.lost(20),
        PoseEstimate(30, T, np.eye(6), Status.PREDICTED),
    ]
    traj = Trajectory.from_estimates(estimates)
    np.testing.assert_array_equal(traj.stamps_ns, [10, 30])
    assert np.isnan(estimates[1].T_world_cam).all()
    assert len(Trajectory.from_estimates([PoseEstimate.lost(1)])) == 0


def test_intrinsics_validation_and_scaling() -> None:
    K = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    half = K.scaled(320, 240)
    assert (half.fx, half.cx, half.cy) == (262.5, 159.5, 119.5)
    with pytest.raises(DataError, match="focal lengths"):
        CameraIntrinsics(640, 480, 0.0, 525.0, 319.5, 239.5)
    with pytest.raises(DataError, match="image size"):
        CameraIntrinsics(0, 480, 525.0, 525.0, 319.5, 239.5)
    with pytest.raises(DataError, match="cx"):
        CameraIntrinsics(640, 480, 525.0, 525.0, float("nan"), 239.5)
    assert CameraIntrinsics.from_dict(K.to_dict()) == K


def test_rgbd_frame_checks_shapes() -> None:
    K = CameraIntrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    RGBDFrame(0, np.zeros((3, 4, 3), np.uint8), np.zeros((3, 4), np.float32), K)
    with pytest.raises(DataError, match="colour image"):
        RGBDFrame(0, np.zeros((4, 3, 3), np.uint8), None, K)
    with pytest.raises(DataError, match="depth image"):
        RGBDFrame(0, None, np.zeros((3, 4), np.float64), K)
    with pytest.raises(DataError, match="colour, depth or both"):
        RGBDFrame(0, None, None, K)


def test_marker_map_yaml_round_trip_and_corners(tmp_path: Path) -> None:
    text = """
dictionary: DICT_4X4_50
markers:
  - id: 3
    size_m: 0.15
    position: [0.40, -0.25, 0.0]
    quaternion_xyzw: [0, 0, 0, 1]
  - id: 7
    size_m: 0.10
    position: [0.5, 0.25, 0.0]
    quaternion_xyzw: [0, 0, 0.7071067811865476, 0.7071067811865476]
    dictionary: DICT_5X5_100
"""
    mm = MarkerMap.from_yaml(text)
    assert [m.id for m in mm] == [3, 7]
    assert mm.get(7, "DICT_5X5_100") is not None
    assert mm.get(7) is None  # default dictionary has no marker 7
    corners = mm.get(3).corners_world()  # type: ignore[union-attr]
    np.testing.assert_allclose(corners[0], [0.40 - 0.075, -0.25 + 0.075, 0.0])
    np.testing.assert_allclose(corners[2], [0.40 + 0.075, -0.25 - 0.075, 0.0])
    rotated = mm.get(7, "DICT_5X5_100").corners_world()  # type: ignore[union-attr]
    # a 90 deg turn about z maps marker x to world y
    np.testing.assert_allclose(rotated[1] - rotated[0], [0.0, 0.10, 0.0], atol=1e-12)
    path = tmp_path / "markers.yaml"
    mm.save(path)
    back = MarkerMap.load(path)
    assert [(m.id, m.size_m, m.dictionary) for m in back] == [
        (m.id, m.size_m, m.dictionary) for m in mm
    ]
    for a, b in zip(back, mm, strict=True):
        np.testing.assert_allclose(a.T_world_marker, b.T_world_marker, atol=1e-15)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "markers:\n  - {id: 1, size_m: 0.1, position: [0,0,0]}\n  - {id: 1, size_m: 0.2, position: [1,0,0]}\n",
            "duplicate marker id 1",
        ),
        ("markers:\n  - {id: 1, size_m: -0.1, position: [0,0,0]}\n", "non-positive size"),
        ("markers:\n  - {id: 1, size_m: 0.1}\n", "lacks 'position'"),
        (
            "markers:\n  - {id: 1, size_m: 0.1, position: [0,0,0], colour: red}\n",
            "unknown field 'colour'",
        ),
        ("markers: 3\n", "'markers' list"),
        ("markers: [\n", "not valid YAML"),
        ("dictionary: aruco\nmarkers: []\n", "not an ArUco dictionary name"),
    ],
)
def test_marker_map_errors_name_the_file(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "map.yaml"
    path.write_text(text)
    with pytest.raises(LogError, match=message) as info:
        MarkerMap.load(path)
    assert str(path) in str(info.value)


def test_marker_rejects_bad_pose() -> None:
    with pytest.raises(DataError, match="invalid pose"):
        MarkerMap((Marker(1, 0.1, np.full((4, 4), np.nan)),))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_so3_exp_log_round_trip(phi: list[float]) -> None:
    v = np.asarray(phi)
    if np.linalg.norm(v) >= np.pi - 1e-3:
        v = v / np.linalg.norm(v) * (np.pi - 1e-3)
    R = so3_exp(v)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(so3_log(R), v, atol=1e-9)
    np.testing.assert_allclose(
        so3_right_jacobian_inv(v) @ so3_right_jacobian(v), np.eye(3), atol=1e-9
    )


def test_right_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(4)
    for _ in range(5):
        phi = rng.normal(size=3)
        J = so3_right_jacobian(phi)
        h = 1e-6
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            # exp(phi + d) = exp(phi) exp(J d)
            col = so3_log(so3_exp(phi).T @ so3_exp(phi + d)) / h
            np.testing.assert_allclose(col, J[:, k], atol=1e-5)


def test_quaternion_conversions_and_inverse() -> None:
    rng = np.random.default_rng(5)
    q = rng.normal(size=(10, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    np.testing.assert_allclose(rotmat_to_quat(quat_to_rotmat(q)), q, atol=1e-12)
    T = pose_from_pq(rng.normal(size=3), q[0])
    np.testing.assert_allclose(invert_pose(T) @ T, np.eye(4), atol=1e-12)
    # 90 deg about z (x, y, z, w): x axis goes to y
    Rz = quat_to_rotmat([0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(Rz @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_trajectory_copies_the_callers_arrays() -> None:
    positions = np.zeros((2, 3))
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    traj = Trajectory(np.array([0, 1]), positions, quats)
    positions[0, 0] = 5.0  # still writable, and the trajectory keeps its own values
    assert traj.positions[0, 0] == 0.0
    assert not traj.positions.flags.writeable


def test_so3_log_closed_form_matches_scipy_everywhere() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    for angle in (0.0, 1e-9, 1e-4, 0.3, 2.0, 3.0, np.pi - 1e-3, np.pi - 1e-7):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = so3_exp(angle * axis)
        np.testing.assert_allclose(so3_log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-9)
    stack = Rotation.random(20, random_state=2)
    np.testing.assert_allclose(so3_log(stack.as_matrix()), stack.as_rotvec(), atol=1e-12)
    for R in stack.as_matrix():
        np.testing.assert_allclose(so3_log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-9)


def test_read_tum_keeps_the_first_pose_of_a_repeated_stamp_and_counts_the_rest(
    tmp_path: Path,
) -> None:
    path = tmp_path / "gt.txt"
    path.write_text(
        "# t x y z qx qy qz qw\n"
        "1.0 0 0 0 0 0 0 1\n"
        "1.0 5 0 0 0 0 0 1\n"
        "2.0 1 0 0 0 0 0 1\n"
        "\n"
        "2.0 9 9 9 0 0 0 1\n"
        "2.0 8 8 8 0 0 0 1\n"
        "3.0 2 0 0 0 0 0 1\n"
    )
    traj = Trajectory.read_tum(path)
    assert traj.stamps_ns.tolist() == [1_000_000_000, 2_000_000_000, 3_000_000_000]
    assert traj.positions[:, 0].tolist() == [0.0, 1.0, 2.0]
    assert traj.duplicate_stamps == 3
    path.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n")
    assert Trajectory.read_tum(path).duplicate_stamps == 0


def test_a_backwards_stamp_names_file_and_line_unless_sorted(tmp_path: Path) -> None:
    path = tmp_path / "gt.txt"
    path.write_text("# header\n1.0 0 0 0 0 0 0 1\n3.0 3 0 0 0 0 0 1\n\n2.0 2 0 0 0 0 0 1\n")
    with pytest.raises(LogError, match=rf"^{re.escape(str(path))}:5: stamp 2\.0+ s is earlier"):
        Trajectory.read_tum(path)
    traj = Trajectory.read_tum(path, sort_stamps=True)
    assert traj.positions[:, 0].tolist() == [0.0, 2.0, 3.0]
    # stable: after sorting, the pose first in the file wins a repeated stamp
    path.write_text("2.0 7 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n2.0 8 0 0 0 0 0 1\n")
    traj = Trajectory.read_tum(path, sort_stamps=True)
    assert traj.positions[:, 0].tolist() == [0.0, 7.0] and traj.duplicate_stamps == 1


def test_read_kitti_with_stamps_treats_repeats_and_backwards_stamps_as_read_tum(
    tmp_path: Path,
) -> None:
    path = tmp_path / "poses.txt"
    rows = [np.hstack([np.eye(3), [[x], [0.0], [0.0]]]).reshape(-1) for x in (0.0, 1.0, 2.0)]
    path.write_text("".join(" ".join(f"{v:g}" for v in r) + "\n" for r in rows))
    traj = Trajectory.read_kitti(path, [10, 10, 20])
    assert traj.stamps_ns.tolist() == [10, 20] and traj.positions[:, 0].tolist() == [0.0, 2.0]
    assert traj.duplicate_stamps == 1
    with pytest.raises(LogError, match=rf"^{re.escape(str(path))}:3: "):
        Trajectory.read_kitti(path, [10, 30, 20])
    assert Trajectory.read_kitti(path, [10, 30, 20], sort_stamps=True).positions[:, 0].tolist() == [
        0.0,
        2.0,
        1.0,
    ]
