"""Availability by status, gaps, jumps and outliers on hand-built streams with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vico.datasets.errors import EvaluationError
from vico.datasets.types import Trajectory
from vico.reports import availability, jumps, outliers

S = 1_000_000_000


def _status(text: str) -> np.ndarray:
    names = {"T": "TRACKING", "P": "PREDICTED", "L": "LOST"}
    return np.array([names[c] for c in text])


def test_fractions_and_gaps_of_a_known_stream() -> None:
    stamps = np.arange(10, dtype=np.int64) * S  # one estimate per second over [0, 10] s
    a = availability((0, 10 * S), stamps, _status("TTPPLLTTLT"))
    assert a.tracking == pytest.approx(0.5)
    assert a.predicted == pytest.approx(0.2)
    assert a.lost == pytest.approx(0.3)
    assert a.gaps.tolist() == [[4 * S, 6 * S], [8 * S, 9 * S]]
    assert a.n_gaps == 2
    assert a.max_gap_s == pytest.approx(2.0)
    assert a.hold_ns == 2 * S  # twice the median step


def test_uncovered_time_is_lost() -> None:
    # the stream starts 2 s late, stops after 5 s (hold 1 s) and skips 1 s in the middle
    stamps = np.array([2, 3, 5, 6], dtype=np.int64) * S
    a = availability((0, 10 * S), stamps, _status("TTTT"), hold_s=1.0)
    assert a.tracking == pytest.approx(0.4)
    assert a.lost == pytest.approx(0.6)
    assert a.gaps.tolist() == [[0, 2 * S], [4 * S, 5 * S], [7 * S, 10 * S]]
    assert a.tracking + a.predicted + a.lost == pytest.approx(1.0)


def test_offset_moves_the_stream_into_the_reference_clock() -> None:
    stamps = np.arange(5, dtype=np.int64) * S
    a = availability((5 * S, 10 * S), stamps, _status("TTTTT"), t_offset_s=5.0, hold_s=1.0)
    assert a.tracking == pytest.approx(1.0)
    assert a.n_gaps == 0
    b = availability((5 * S, 10 * S), stamps, _status("TTTTT"), hold_s=1.0)
    assert b.tracking == 0.0 and b.gaps.tolist() == [[5 * S, 10 * S]]


def test_availability_needs_a_span() -> None:
    with pytest.raises(EvaluationError, match="spans some time"):
        availability((3, 3), np.array([3]), _status("T"))


def _line(n: int) -> Trajectory:
    stamps = np.arange(n, dtype=np.int64) * S // 10
    positions = np.zeros((n, 3))
    positions[:, 0] = 0.1 * np.arange(n)
    quats = Rotation.from_euler("z", 0.05 * np.arange(n)[:, None]).as_quat()
    return Trajectory(stamps, positions, quats)


def test_jumps_measure_the_excess_over_the_true_step() -> None:
    truth = _line(20)
    positions = np.array(truth.positions) + np.array([3.0, -1.0, 2.0])  # a constant offset: no jump
    positions[12:] += [0.0, 0.5, 0.0]  # the estimate jumps by 0.5 m between poses 11 and 12
    rot = Rotation.from_quat(truth.quats_xyzw)
    quats = np.array(rot.as_quat())
    quats[15:] = (rot[15:] * Rotation.from_euler("x", 10.0, degrees=True)).as_quat()
    steps = jumps(truth, Trajectory(truth.stamps_ns, positions, quats))
    assert steps.max_m == pytest.approx(0.5, abs=1e-12)
    assert int(np.argmax(steps.step_m)) == 11
    assert steps.max_deg == pytest.approx(10.0, abs=1e-9)
    assert int(np.argmax(steps.step_deg)) == 14
    assert np.delete(steps.step_m, 11).max() < 1e-12


def test_outliers_count_position_and_optional_angle_errors() -> None:
    errors_m = np.array([0.01, 0.2, 0.05, 0.3])
    angles = np.array([1.0, 1.0, 20.0, 1.0])
    assert outliers(errors_m, 0.1).tolist() == [False, True, False, True]
    assert outliers(errors_m, 0.1, angles, 10.0).sum() == 3
    with pytest.raises(EvaluationError, match="angle errors"):
        outliers(errors_m, 0.1, None, 10.0)
