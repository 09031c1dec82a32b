"""Separate accelerometer and gyroscope topics united into one IMU stream, as realsense-ros does.

realsense-ros publishes by default the accelerometer (``/camera/accel/sample``, ~63-250 Hz) and
the gyroscope (``/camera/gyro/sample``, ~200-400 Hz) as two ``sensor_msgs/Imu`` topics, each
with only its own field valid. Its ``unite_imu_method: linear_interpolation`` merges them into
one stream at the gyroscope stamps, the accelerometer linearly interpolated to each of them.
This module does the same to a log:

* :func:`unite` on whole arrays (vectorized), and
* :class:`UnitedImu`, a streaming merger whose memory is the samples still waiting: messages are
  pushed in the log's order (each stream's stamps strictly increasing, the two interleaved
  arbitrarily) and :class:`~vico.datasets.types.ImuSample`\\ s come out in stamp order.

Both give bit-identical results. A gyroscope sample at stamp ``g`` is kept when the
accelerometer samples span it (``a_first <= g <= a_last``), its acceleration interpolated
between the two accelerometer samples bracketing ``g`` (exactly the accelerometer sample's value
when ``g`` equals its stamp); gyroscope samples before the first or after the last
accelerometer sample are dropped. The interpolation runs on ``float64(stamp - t0)`` with ``t0``
the first accelerometer stamp, exact for integer nanoseconds over 104 days.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import DataError, LogError
from .types import ImuSample

__all__ = ["ACCEL_STREAM", "GYRO_STREAM", "UnitedImu", "unite"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: Names of the two streams in error messages.
ACCEL_STREAM = "accelerometer"
GYRO_STREAM = "gyroscope"


def _vectors(values: ArrayLike, n: int, stream: str) -> F64:
    out = np.asarray(values, dtype=np.float64)
    if out.ndim == 1 and n == 0 and out.size == 0:
        out = out.reshape(0, 3)
    if out.shape != (n, 3):
        msg = f"{stream}: {n} stamps but values of shape {out.shape} (expected ({n}, 3))"
        raise DataError(msg)
    return out


def _check_increasing(stamps: I64, stream: str) -> None:
    if stamps.shape[0] < 2:
        return
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if bad.size:
        i = int(bad[0])
        raise _order_error(stream, int(stamps[i + 1]), int(stamps[i]))


def _order_error(stream: str, stamp_ns: int, previous_ns: int) -> LogError:
    return LogError(
        f"{stream}: stamp {stamp_ns} ns is not after the previous {stream} stamp "
        f"{previous_ns} ns (each IMU stream's stamps must strictly increase)"
    )


def _interpolate(x_ns: I64, xp_ns: I64, fp: F64, t0_ns: int) -> F64:
    """``fp`` (``(len(xp), 3)``) linearly interpolated at ``x_ns``, per axis, on ``float64(t - t0)``."""
    x = (x_ns - t0_ns).astype(np.float64)
    xp = (xp_ns - t0_ns).astype(np.float64)
    out = np.empty((x.shape[0], 3), dtype=np.float64)
    for axis in range(3):
        out[:, axis] = np.interp(x, xp, fp[:, axis])
    return out


def unite(
    accel_stamps_ns: ArrayLike,
    accel: ArrayLike,
    gyro_stamps_ns: ArrayLike,
    gyro: ArrayLike,
) -> tuple[I64, F64, F64]:
    """The united stream ``(stamps (M,), gyro (M, 3), accel (M, 3))`` at the gyroscope stamps.

    Only gyroscope samples with ``accel_stamps[0] <= stamp <= accel_stamps[-1]`` are kept, their
    gyro values unchanged, the acceleration interpolated linearly between the bracketing
    accelerometer samples. Stamps are integer nanoseconds, strictly increasing per stream (else
    :class:`LogError` naming the stream); mismatched shapes are a :class:`DataError`.
    """
    a_stamps = np.asarray(accel_stamps_ns, dtype=np.int64).reshape(-1)
    g_stamps = np.asarray(gyro_stamps_ns, dtype=np.int64).reshape(-1)
    a_values = _vectors(accel, a_stamps.shape[0], ACCEL_STREAM)
    g_values = _vectors(gyro, g_stamps.shape[0], GYRO_STREAM)
    _check_increasing(a_stamps, ACCEL_STREAM)
    _check_increasing(g_stamps, GYRO_STREAM)
    if a_stamps.shape[0] == 0:
        return np.empty(0, dtype=np.int64), np.empty((0, 3)), np.empty((0, 3))
    keep = (g_stamps >= a_stamps[0]) & (g_stamps <= a_stamps[-1])
    stamps = g_stamps[keep]
    accel_at = _interpolate(stamps, a_stamps, a_values, int(a_stamps[0]))
    return stamps, g_values[keep].copy(), accel_at


class UnitedImu:
    """Streaming :func:`unite`: push accelerometer and gyroscope samples in log order.

    Each push returns the :class:`ImuSample`\\ s that became ready, in stamp order across all
    calls: a gyroscope sample is emitted once an accelerometer sample at or after its stamp has
    arrived (and dropped, counted in :attr:`dropped_before`, if it precedes the first
    accelerometer sample). :meth:`flush` at the end of the log drops the gyroscope samples past
    the last accelerometer sample (counted in :attr:`dropped_after`) and returns what is left to
    emit (nothing: every interpolable sample has already been emitted).

    Memory is the samples waiting: gyroscope samples newer than the newest accelerometer
    sample, and the accelerometer samples from the last one at or before the newest gyroscope
    stamp on (all of them until the first gyroscope sample arrives). With the two streams
    interleaved within a bounded window this stays bounded.
    """

    def __init__(self) -> None:
        self._accel_stamps: deque[int] = deque()
        self._accel_values: deque[F64] = deque()
        self._gyro_stamps: deque[int] = deque()
        self._gyro_values: deque[F64] = deque()
        self._t0_ns: int | None = None  # first accelerometer stamp
        self._last_accel_ns: int | None = None
        self._last_gyro_ns: int | None = None
        self._flushed = False
        #: Gyroscope samples dropped because they precede the first accelerometer sample.
        self.dropped_before = 0
        #: Gyroscope samples dropped at :meth:`flush` because they follow the last accelerometer sample.
        self.dropped_after = 0
        #: United samples emitted so far.
        self.emitted = 0

    @property
    def pending(self) -> int:
        """How many samples (accelerometer and gyroscope) are buffered."""
        return len(self._accel_stamps) + len(self._gyro_stamps)

    def _check_open(self) -> None:
        if self._flushed:
            msg = "IMU streams: a sample was pushed after flush() ended the log"
            raise LogError(msg)

    @staticmethod
    def _vector(xyz: ArrayLike, stream: str) -> F64:
        value = np.array(xyz, dtype=np.float64).reshape(-1)
        if value.shape != (3,):
            msg = f"{stream}: a sample has 3 components, got shape {np.shape(xyz)}"
            raise DataError(msg)
        return value

    def push_accel(self, stamp_ns: int, xyz: ArrayLike) -> list[ImuSample]:
        """Add an accelerometer sample [m/s^2]; returns the united samples now ready."""
        self._check_open()
        stamp = int(stamp_ns)
        value = self._vector(xyz, ACCEL_STREAM)
        if self._last_accel_ns is not None and stamp <= self._last_accel_ns:
            raise _order_error(ACCEL_STREAM, stamp, self._last_accel_ns)
        self._last_accel_ns = stamp
        self._accel_stamps.append(stamp)
        self._accel_values.append(value)
        if self._t0_ns is None:
            self._t0_ns = stamp
            while self._gyro_stamps and self._gyro_stamps[0] < stamp:
                self._gyro_stamps.popleft()
                self._gyro_values.popleft()
                self.dropped_before += 1
        n_ready = 0
        while n_ready < len(self._gyro_stamps) and self._gyro_stamps[n_ready] <= stamp:
            n_ready += 1
        return self._emit(n_ready)

    def push_gyro(self, stamp_ns: int, xyz: ArrayLike) -> list[ImuSample]:
        """Add a gyroscope sample [rad/s]; returns the united samples now ready."""
        self._check_open()
        stamp = int(stamp_ns)
        value = self._vector(xyz, GYRO_STREAM)
        if self._last_gyro_ns is not None and stamp <= self._last_gyro_ns:
            raise _order_error(GYRO_STREAM, stamp, self._last_gyro_ns)
        self._last_gyro_ns = stamp
        if self._t0_ns is not None and stamp < self._t0_ns:
            self.dropped_before += 1
            return []
        self._gyro_stamps.append(stamp)
        self._gyro_values.append(value)
        ready = self._last_accel_ns is not None and stamp <= self._last_accel_ns
        # every buffered gyro stamp is below this one, so it is ready only if all are
        return self._emit(len(self._gyro_stamps) if ready else 0)

    def flush(self) -> list[ImuSample]:
        """End of the log: drop the gyroscope samples no accelerometer sample follows."""
        self._flushed = True
        self.dropped_after += len(self._gyro_stamps)
        self._gyro_stamps.clear()
        self._gyro_values.clear()
        self._accel_stamps.clear()
        self._accel_values.clear()
        return []

    def _emit(self, n: int) -> list[ImuSample]:
        """Emit the first ``n`` buffered gyroscope samples (all within the accelerometer span)."""
        if n == 0:
            self._trim_accel()
            return []
        assert self._t0_ns is not None
        stamps = np.fromiter(
            (self._gyro_stamps.popleft() for _ in range(n)), dtype=np.int64, count=n
        )
        gyros = [self._gyro_values.popleft() for _ in range(n)]
        # the accelerometer samples from the last one at or before the first stamp to the
        # first one at or after the last stamp bracket them all
        a_stamps = np.fromiter(self._accel_stamps, dtype=np.int64, count=len(self._accel_stamps))
        lo = max(int(np.searchsorted(a_stamps, stamps[0], side="right")) - 1, 0)
        hi = int(np.searchsorted(a_stamps, stamps[-1], side="left")) + 1
        a_values = np.stack([self._accel_values[i] for i in range(lo, hi)])
        accel = _interpolate(stamps, a_stamps[lo:hi], a_values, self._t0_ns)
        self._trim_accel()
        self.emitted += n
        return [
            ImuSample(int(stamp), gyro, accel[i])
            for i, (stamp, gyro) in enumerate(zip(stamps, gyros, strict=True))
        ]

    def _trim_accel(self) -> None:
        """Drop the accelerometer samples no future gyroscope sample can need."""
        if self._last_gyro_ns is None:
            return
        # future gyro stamps exceed the last one: keep from the last accel at or before it
        while len(self._accel_stamps) > 1 and self._accel_stamps[1] <= self._last_gyro_ns:
            self._accel_stamps.popleft()
            self._accel_values.popleft()
