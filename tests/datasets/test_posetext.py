"""The vectorized pose-file parser gives exactly what the line-by-line parser gives: the same
stamps to the nanosecond, the same floats bit for bit, the same errors naming the same lines."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import vico.datasets.posetext as posetext
from vico.datasets.errors import LogError
from vico.datasets.types import Trajectory, seconds_text_to_ns


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def stamp_text(rng: np.random.Generator, seconds: int) -> str:
    """A stamp as various tools write it: 0 to 9 decimals, more than 9, exponent, sign."""
    style = rng.integers(0, 8)
    if style == 0:
        return str(seconds)
    if style == 1:
        return f"{seconds}."
    if style == 2:
        return f"{seconds}.{rng.integers(0, 10**12):012d}"  # beyond nanoseconds: rounded
    if style == 3:
        return f"+{seconds}.{rng.integers(0, 1000):03d}"
    if style == 4:
        return f"{seconds:.9e}".replace("e+0", "e")  # 1.600000015e9
    decimals = int(rng.integers(1, 10))
    return f"{seconds}.{rng.integers(0, 10**decimals):0{decimals}d}"


def tum_text(rng: np.random.Generator, n: int, *, messy: bool) -> str:
    q = random_quats(rng, n)
    p = rng.normal(size=(n, 3))
    lines = ["# timestamp tx ty tz qx qy qz qw", "  # another comment"] if messy else []
    base = 1_600_000_000
    for i in range(n):
        stamp = stamp_text(rng, base + 3 * i) if messy else f"{base + 3 * i}.{i:06d}"
        values = [repr(float(v)) for v in (*p[i], *q[i])]
        sep = rng.choice([" ", "\t", ", ", "  "]) if messy else " "
        lines.append(sep.join([stamp, *values]))
        if messy and i % 7 == 3:
            lines.append("")
            lines.append(lines[-2])  # a repeated stamp: dropped, counted
    end = "\r\n" if messy else "\n"
    return end.join(lines) + end


def read_both(
    path: Path, monkeypatch: pytest.MonkeyPatch, **kw: bool
) -> tuple[Trajectory, Trajectory]:
    fast = Trajectory.read_tum(path, **kw)
    with monkeypatch.context() as m:
        m.setattr(posetext, "numeric_table", lambda *a, **k: None)
        slow = Trajectory.read_tum(path, **kw)
    return fast, slow


def assert_same(a: Trajectory, b: Trajectory) -> None:
    np.testing.assert_array_equal(a.stamps_ns, b.stamps_ns)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.quats_xyzw, b.quats_xyzw)
    assert a.duplicate_stamps == b.duplicate_stamps


@pytest.mark.parametrize("messy", [False, True])
def test_fast_tum_reading_equals_the_line_parser(
    messy: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(7)
    path = tmp_path / "traj.txt"
    path.write_bytes(tum_text(rng, 300, messy=messy).encode())
    calls: list[object] = []
    original = posetext.numeric_table
    monkeypatch.setattr(
        posetext, "numeric_table", lambda *a, **k: calls.append(r := original(*a, **k)) or r
    )
    fast = Trajectory.read_tum(path)
    assert calls and calls[0] is not None  # the fast path took the file
    monkeypatch.setattr(posetext, "numeric_table", original)
    fast2, slow = read_both(path, monkeypatch)
    assert_same(fast, slow)
    assert_same(fast2, slow)
    assert len(fast) == 300
    assert fast.duplicate_stamps == (43 if messy else 0)


def test_known_stamps_are_exact(tmp_path: Path) -> None:
    tokens = [
        b"1305031102.175304",
        b"0.5",
        b".5",
        b"5.",
        b"12",
        b"1.123456789",
        b"1.1234567891",  # rounded to nanoseconds as the line parser does
        b"1.1234567895",
        b"-1.5",
        b"+2.25",
        b"1e9",
        b"9223372035.999999999",  # the last second whose nanoseconds fit an int64
        b"007.010",
    ]
    got = posetext.stamps_text_to_ns(np.array(tokens, dtype="S40"))
    assert got is not None
    assert got.tolist() == [seconds_text_to_ns(t.decode()) for t in tokens]
    assert got[0] == 1_305_031_102_175_304_000 and got[7] == 1_123_456_790
    for bad in (b"nan", b".", b"1.2.3", b"9999999999.5"):
        assert posetext.stamps_text_to_ns(np.array([bad], dtype="S40")) is None


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n", "traj.txt:2: a TUM pose line has 8 fields"),
        (
            "1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1 # note\n",
            "traj.txt:2: a TUM pose line has 8 fields",
        ),
        ("1.0 0 0 0 0 0 0 1\n2.0 0 x 0 0 0 0 1\n", "traj.txt:2: not a number"),
        (
            "# h\n\n2.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n",
            "traj.txt:4: stamp 1.000000000 s is earlier",
        ),
        ("1.0 0 0 0 0 0 0 2\n", "non-unit quaternion at pose 0"),
        ("# only a comment\n", "no poses in this TUM file"),
    ],
)
def test_bad_tum_files_give_the_line_parsers_error(body: str, message: str, tmp_path: Path) -> None:
    path = tmp_path / "traj.txt"
    path.write_text(body)
    with pytest.raises(LogError, match=message):
        Trajectory.read_tum(path)


def test_sorted_stamps_on_the_fast_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "traj.txt"
    path.write_text("2.0 1 0 0 0 0 0 1\n1.0 2 0 0 0 0 0 1\n1.0 3 0 0 0 0 0 1\n")
    fast, slow = read_both(path, monkeypatch, sort_stamps=True)
    assert_same(fast, slow)
    assert fast.stamps_ns.tolist() == [1_000_000_000, 2_000_000_000]
    assert fast.positions[:, 0].tolist() == [2.0, 1.0] and fast.duplicate_stamps == 1


def test_fast_kitti_reading_equals_the_line_parser(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(random_quats(rng, 50)).as_matrix()
    rows = np.concatenate([R, rng.normal(size=(50, 3, 1))], axis=2).reshape(50, 12)
    path = tmp_path / "poses.txt"
    path.write_text("\n".join(" ".join(f"{v:.9e}" for v in r) for r in rows) + "\n\n")
    stamps = np.arange(50, dtype=np.int64) * 100_000_000
    stamps[10] = stamps[9]  # a repeated stamp
    fast = Trajectory.read_kitti(path, stamps)
    with monkeypatch.context() as m:
        m.setattr(posetext, "numeric_table", lambda *a, **k: None)
        slow = Trajectory.read_kitti(path, stamps)
    assert_same(fast, slow)
    assert len(fast) == 49
    backwards = stamps.copy()
    backwards[20] = 0
    with pytest.raises(LogError, match=r"poses.txt:21: stamp 0.000000000 s is earlier"):
        Trajectory.read_kitti(path, backwards)


def euroc_text(stamps_ns: np.ndarray, p: np.ndarray, q_xyzw: np.ndarray) -> str:
    """An EuRoC ``state_groundtruth_estimate0/data.csv`` (17 columns: pose, velocity, biases)."""
    header = (
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
        "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
        "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
        "b_a_RS_S_z [m s^-2]"
    )
    lines = [header]
    for t, pi, qi in zip(stamps_ns, p, q_xyzw, strict=True):
        w = [qi[3], qi[0], qi[1], qi[2]]
        values = [*pi, *w, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03]
        lines.append(",".join([str(int(t)), *(repr(float(v)) for v in values)]))
    return "\n".join(lines) + "\n"


def test_euroc_csv_reads_as_its_tum_twin_and_as_evo_reads_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from evo.tools import file_interface

    rng = np.random.default_rng(5)
    n = 200
    stamps = 1_403_636_579_758_555_392 + np.arange(n, dtype=np.int64) * 5_000_000
    p, q = rng.normal(size=(n, 3)), random_quats(rng, n)
    csv = tmp_path / "data.csv"
    csv.write_text(euroc_text(stamps, p, q))
    traj = Trajectory.read_euroc(csv)
    np.testing.assert_array_equal(traj.stamps_ns, stamps)  # exact: 19 digits, beyond a float
    np.testing.assert_allclose(traj.positions, p, rtol=0, atol=0)
    np.testing.assert_allclose(traj.quats_xyzw, q, rtol=0, atol=1e-15)
    with monkeypatch.context() as m:
        m.setattr(posetext, "euroc_table", lambda *a, **k: None)
        assert_same(traj, Trajectory.read_euroc(csv))
    evo_traj = file_interface.read_euroc_csv_trajectory(str(csv))
    np.testing.assert_allclose(traj.positions, evo_traj.positions_xyz, atol=0)
    np.testing.assert_allclose(
        traj.quats_xyzw, np.roll(evo_traj.orientations_quat_wxyz, -1, axis=1), atol=1e-15
    )
    np.testing.assert_allclose(traj.timestamps_s, evo_traj.timestamps, rtol=1e-15)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("#t,x\n1,0,0,0,1,0,0\n", "data.csv:2: an EuRoC pose line has at least 8"),
        ("#t,x\n1,0,0,0,1,0,0,0\n2,0,0,0,1,0,0,x\n", "data.csv:3: not a number"),
        ("1.5,0,0,0,1,0,0,0\n", "data.csv:1: not a number"),  # stamps are integer ns
        ("2,0,0,0,1,0,0,0\n1,0,0,0,1,0,0,0\n", "data.csv:2: stamp 0.000000001 s is earlier"),
    ],
)
def test_bad_euroc_files_name_the_line(body: str, message: str, tmp_path: Path) -> None:
    path = tmp_path / "data.csv"
    path.write_text(body)
    with pytest.raises(LogError, match=message):
        Trajectory.read_euroc(path)


def test_vico_evaluate_takes_euroc_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from vico.replay.cli import main

    rng = np.random.default_rng(6)
    n = 120
    stamps = 1_403_636_579_758_555_392 + np.arange(n, dtype=np.int64) * 50_000_000
    p = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    ref = tmp_path / "data.csv"
    ref.write_text(euroc_text(stamps, p, q))
    est = tmp_path / "est.txt"
    Trajectory(stamps, p + np.array([0.01, 0.0, 0.0]), q).write_tum(est)
    assert main(["evaluate", str(ref), str(est), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["n_matched"] == n
    assert metrics["ape"]["trans_part"]["rmse"] == pytest.approx(0.01, abs=1e-12)
