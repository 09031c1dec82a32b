"""United IMU stream: accelerometer interpolated to the gyroscope stamps, streaming and vectorized."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vico.datasets.errors import DataError, LogError
from vico.datasets.imu_streams import UnitedImu, unite
from vico.datasets.types import ImuSample

T_START_NS = 1_700_000_000_123_456_789  # a realistic epoch stamp: float64 of it is not exact
A0 = np.array([0.3, -9.81, 1.2])
K = np.array([0.5, -0.25, 2.0])  # [m/s^3]


def _ramp(stamps_ns: np.ndarray) -> np.ndarray:
    t = (np.asarray(stamps_ns, dtype=np.int64) - T_START_NS) * 1e-9
    return A0 + K * t[:, None]


def _stamps(rate_hz: float, n: int, offset_ns: int = 0) -> np.ndarray:
    return T_START_NS + offset_ns + np.round(np.arange(n) * 1e9 / rate_hz).astype(np.int64)


def _streams(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 63 Hz accelerometer ramp over 2 s and a 200 Hz gyroscope starting before and ending after."""
    rng = np.random.default_rng(seed)
    a_stamps = _stamps(63.0, 127, offset_ns=20_000_000)
    g_stamps = _stamps(200.0, 430)
    return a_stamps, _ramp(a_stamps), g_stamps, rng.normal(size=(g_stamps.shape[0], 3))


def _interleave(
    a_stamps: np.ndarray, g_stamps: np.ndarray, rng: np.random.Generator, window_ns: int
) -> list[tuple[str, int]]:
    """A message order: each stream in order, the two mixed by stamps jittered within a window."""
    keys = [(int(s) + int(rng.integers(0, window_ns + 1)), "a", i) for i, s in enumerate(a_stamps)]
    keys += [(int(s) + int(rng.integers(0, window_ns + 1)), "g", i) for i, s in enumerate(g_stamps)]
    keys.sort()
    # restore each stream's own order (the jitter may swap two samples of one stream)
    order: list[tuple[str, int]] = []
    next_index = {"a": 0, "g": 0}
    for _, kind, _i in keys:
        order.append((kind, next_index[kind]))
        next_index[kind] += 1
    return order


def _run(
    order: list[tuple[str, int]],
    a_stamps: np.ndarray,
    accel: np.ndarray,
    g_stamps: np.ndarray,
    gyro: np.ndarray,
    max_pending: list[int] | None = None,
) -> tuple[UnitedImu, list[ImuSample]]:
    merger = UnitedImu()
    out: list[ImuSample] = []
    for kind, i in order:
        if kind == "a":
            out += merger.push_accel(int(a_stamps[i]), accel[i])
        else:
            out += merger.push_gyro(int(g_stamps[i]), gyro[i])
        if max_pending is not None:
            max_pending.append(merger.pending)
    out += merger.flush()
    return merger, out


def _arrays(samples: list[ImuSample]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (
        np.array([s.stamp_ns for s in samples], dtype=np.int64),
        np.array([s.gyro_rad_s for s in samples]).reshape(-1, 3),
        np.array([s.accel_m_s2 for s in samples]).reshape(-1, 3),
    )


def test_unite_interpolates_a_linear_ramp_exactly() -> None:
    a_stamps, accel, g_stamps, gyro = _streams()
    stamps, g_out, a_out = unite(a_stamps, accel, g_stamps, gyro)
    inside = (g_stamps >= a_stamps[0]) & (g_stamps <= a_stamps[-1])
    assert stamps.dtype == np.int64
    np.testing.assert_array_equal(stamps, g_stamps[inside])
    np.testing.assert_array_equal(g_out, gyro[inside])
    np.testing.assert_allclose(a_out, _ramp(stamps), rtol=0, atol=1e-12)
    # 20 ms of gyro before the first accel sample at 200 Hz: stamps 0, 5, 10, 15 ms
    assert int((g_stamps < a_stamps[0]).sum()) == 4
    assert int((g_stamps > a_stamps[-1]).sum()) > 0


def test_streaming_in_stamp_order_matches_the_ramp_and_counts_drops() -> None:
    a_stamps, accel, g_stamps, gyro = _streams()
    order = sorted(
        [(int(s), 1, "a", i) for i, s in enumerate(a_stamps)]
        + [(int(s), 0, "g", i) for i, s in enumerate(g_stamps)]
    )
    merger, out = _run([(k, i) for _, _, k, i in order], a_stamps, accel, g_stamps, gyro)
    stamps, g_out, a_out = _arrays(out)
    inside = (g_stamps >= a_stamps[0]) & (g_stamps <= a_stamps[-1])
    np.testing.assert_array_equal(stamps, g_stamps[inside])
    np.testing.assert_array_equal(g_out, gyro[inside])
    np.testing.assert_allclose(a_out, _ramp(stamps), rtol=0, atol=1e-12)
    assert merger.dropped_before == int((g_stamps < a_stamps[0]).sum()) == 4
    assert merger.dropped_after == int((g_stamps > a_stamps[-1]).sum())
    assert merger.emitted == len(out) == int(inside.sum())
    assert merger.pending == 0


def test_gyro_at_an_accel_stamp_takes_that_sample_exactly() -> None:
    a_stamps = np.array([0, 10, 20], dtype=np.int64) + T_START_NS
    accel = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 7.0], [0.1, 0.2, 0.3]])
    g_stamps = np.array([0, 5, 10, 20], dtype=np.int64) + T_START_NS
    gyro = np.arange(12.0).reshape(4, 3)
    _, _, a_out = unite(a_stamps, accel, g_stamps, gyro)
    np.testing.assert_array_equal(a_out[[0, 2, 3]], accel)
    np.testing.assert_array_equal(a_out[1], [2.5, 3.5, 5.0])
    merger = UnitedImu()
    out = merger.push_gyro(int(g_stamps[0]), gyro[0])
    assert out == []  # no accel yet: it might still come at or before this stamp
    out = merger.push_accel(int(a_stamps[0]), accel[0])
    assert [s.stamp_ns for s in out] == [int(g_stamps[0])]
    np.testing.assert_array_equal(out[0].accel_m_s2, accel[0])
    np.testing.assert_array_equal(out[0].gyro_rad_s, gyro[0])
    assert merger.push_gyro(int(g_stamps[1]), gyro[1]) == []  # waits for the next accel
    out = merger.push_accel(int(a_stamps[1]), accel[1])
    assert [s.stamp_ns for s in out] == [int(g_stamps[1])]
    out = merger.push_gyro(int(g_stamps[2]), gyro[2])  # already bracketed: emitted at once
    np.testing.assert_array_equal(out[0].accel_m_s2, accel[1])


def test_gyro_arriving_before_the_first_accel_is_kept_if_it_is_inside() -> None:
    merger = UnitedImu()
    assert merger.push_gyro(T_START_NS - 5, [1.0, 0.0, 0.0]) == []
    assert merger.push_gyro(T_START_NS + 5, [2.0, 0.0, 0.0]) == []
    assert merger.push_accel(T_START_NS, [0.0, 0.0, 0.0]) == []
    assert merger.dropped_before == 1
    out = merger.push_accel(T_START_NS + 10, [10.0, 20.0, 30.0])
    assert [s.stamp_ns for s in out] == [T_START_NS + 5]
    np.testing.assert_allclose(out[0].accel_m_s2, [5.0, 10.0, 15.0], rtol=0, atol=1e-12)
    assert merger.push_gyro(T_START_NS + 11, [3.0, 0.0, 0.0]) == []
    assert merger.flush() == []
    assert (merger.dropped_before, merger.dropped_after, merger.emitted) == (1, 1, 1)


@pytest.mark.parametrize("window_ms", [0, 3, 20, 100])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_streaming_agrees_with_unite_on_random_interleavings(window_ms: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a_stamps, accel, g_stamps, gyro = _streams(seed)
    # jittered rates, as on a real camera
    a_stamps = a_stamps + rng.integers(-2_000_000, 2_000_000, size=a_stamps.shape[0])
    g_stamps = g_stamps + rng.integers(-500_000, 500_000, size=g_stamps.shape[0])
    accel = accel + rng.normal(scale=0.1, size=accel.shape)
    order = _interleave(a_stamps, g_stamps, rng, window_ms * 1_000_000)
    merger, out = _run(order, a_stamps, accel, g_stamps, gyro)
    stamps, g_out, a_out = _arrays(out)
    ref_stamps, ref_gyro, ref_accel = unite(a_stamps, accel, g_stamps, gyro)
    np.testing.assert_array_equal(stamps, ref_stamps)
    np.testing.assert_array_equal(g_out, ref_gyro)
    np.testing.assert_array_equal(a_out, ref_accel)  # bit-identical
    assert merger.dropped_before == int((g_stamps < a_stamps[0]).sum())
    assert merger.dropped_after == int((g_stamps > a_stamps[-1]).sum())
    assert merger.dropped_before + merger.dropped_after + merger.emitted == g_stamps.shape[0]


@settings(max_examples=200, deadline=None)
@given(
    a_steps=st.lists(st.integers(1, 50), min_size=0, max_size=12),
    g_steps=st.lists(st.integers(1, 30), min_size=0, max_size=25),
    a_start=st.integers(-100, 100),
    g_start=st.integers(-100, 100),
    choices=st.lists(st.booleans(), min_size=40, max_size=40),
)
def test_streaming_agrees_with_unite_on_any_interleaving(
    a_steps: list[int], g_steps: list[int], a_start: int, g_start: int, choices: list[bool]
) -> None:
    a_stamps = T_START_NS + a_start + np.cumsum([0, *a_steps]).astype(np.int64)
    g_stamps = T_START_NS + g_start + np.cumsum([0, *g_steps]).astype(np.int64)
    rng = np.random.default_rng(len(a_steps) * 31 + len(g_steps))
    accel = rng.normal(size=(a_stamps.shape[0], 3))
    gyro = rng.normal(size=(g_stamps.shape[0], 3))
    order: list[tuple[str, int]] = []
    ia = ig = 0
    picks = iter(choices)
    while ia < a_stamps.shape[0] or ig < g_stamps.shape[0]:
        take_accel = next(picks, ia <= ig)
        if ig >= g_stamps.shape[0] or (take_accel and ia < a_stamps.shape[0]):
            order.append(("a", ia))
            ia += 1
        else:
            order.append(("g", ig))
            ig += 1
    merger, out = _run(order, a_stamps, accel, g_stamps, gyro)
    stamps, g_out, a_out = _arrays(out)
    ref_stamps, ref_gyro, ref_accel = unite(a_stamps, accel, g_stamps, gyro)
    np.testing.assert_array_equal(stamps, ref_stamps)
    np.testing.assert_array_equal(g_out, ref_gyro)
    np.testing.assert_array_equal(a_out, ref_accel)
    assert merger.dropped_before + merger.dropped_after + merger.emitted == g_stamps.shape[0]


def test_memory_stays_bounded_on_a_long_interleaved_stream() -> None:
    rng = np.random.default_rng(7)
    n_accel, n_gyro = 63 * 600, 200 * 600  # ten minutes
    a_stamps = _stamps(63.0, n_accel)
    g_stamps = _stamps(200.0, n_gyro, offset_ns=1_000_000)
    accel = _ramp(a_stamps)
    gyro = rng.normal(size=(n_gyro, 3))
    order = _interleave(a_stamps, g_stamps, rng, 5_000_000)
    pending: list[int] = []
    merger, out = _run(order, a_stamps, accel, g_stamps, gyro, max_pending=pending)
    # 5 ms of disorder: a few gyro samples wait for the next accel (16 ms apart), plus 2 accels
    assert max(pending) <= 8
    assert merger.emitted == len(out) > n_gyro - 10
    assert not merger._accel_stamps and not merger._gyro_stamps


@pytest.mark.parametrize(
    ("stream", "stamps"),
    [("accelerometer", [100, 200, 200]), ("gyroscope", [100, 300, 250])],
)
def test_non_increasing_stamps_are_a_log_error(stream: str, stamps: list[int]) -> None:
    merger = UnitedImu()
    push = merger.push_accel if stream == "accelerometer" else merger.push_gyro
    push(stamps[0], [0.0, 0.0, 0.0])
    push(stamps[1], [0.0, 0.0, 0.0])
    with pytest.raises(LogError, match=rf"{stream}: stamp {stamps[2]} ns .* {stamps[1]} ns"):
        push(stamps[2], [0.0, 0.0, 0.0])
    values = np.zeros((3, 3))
    other = np.array([100, 150, 300], dtype=np.int64)
    args = (
        (stamps, values, other, values)
        if stream == "accelerometer"
        else (other, values, stamps, values)
    )
    with pytest.raises(LogError, match=rf"{stream}: stamp {stamps[2]} ns .* {stamps[1]} ns"):
        unite(*args)


def test_gyro_before_the_first_accel_with_an_earlier_gyro_stamp_is_still_checked() -> None:
    merger = UnitedImu()
    merger.push_accel(1000, [0.0, 0.0, 0.0])
    merger.push_gyro(500, [0.0, 0.0, 0.0])  # dropped, but its stamp still counts
    with pytest.raises(LogError, match="gyroscope: stamp 400 ns"):
        merger.push_gyro(400, [0.0, 0.0, 0.0])


def test_bad_shapes_and_push_after_flush() -> None:
    with pytest.raises(DataError, match="accelerometer"):
        unite([0, 1], np.zeros((2, 2)), [0], np.zeros((1, 3)))
    with pytest.raises(DataError, match="gyroscope"):
        UnitedImu().push_gyro(0, [1.0, 2.0])
    stamps, g_out, a_out = unite([], [], [0, 1], np.zeros((2, 3)))
    assert stamps.shape == (0,) and g_out.shape == (0, 3) and a_out.shape == (0, 3)
    merger = UnitedImu()
    merger.push_gyro(0, [0.0, 0.0, 0.0])
    assert merger.flush() == []
    assert merger.dropped_after == 1  # no accel at all: nothing to interpolate
    with pytest.raises(LogError, match="after flush"):
        merger.push_accel(1, [0.0, 0.0, 0.0])
