"""Running a localizer over a log: events in time order in, one ``PoseEstimate`` per frame out.

This is the inner loop of ``vico replay`` and ``vico benchmark``: it decodes only the streams
the localizer needs, times the localizer's own calls separately from reading, and can start an
odometry localizer at the true pose of the first frame. Where decoding is heavy, a reader
process decodes on the other core (:func:`run_localizer`'s ``reader``); otherwise reading
stays in the localizer's thread: a reader thread running ahead was measured slower (the GIL
hand-overs between it and the localizer's many short OpenCV calls cost more than the overlap
gained; the MCAP reader already decompresses the next chunk in a worker thread).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vico.datasets.errors import EvaluationError
from vico.datasets.geometry import pose_from_pq, quat_slerp
from vico.datasets.logs import EventStats, Log
from vico.datasets.types import ImuSample, PoseEstimate, RGBDFrame, Status, Trajectory
from vico.localizers.base import Localizer, Need

__all__ = [
    "LocalizerRun",
    "estimate_span",
    "first_frame_stamp",
    "ground_truth_near",
    "pose_at",
    "run_localizer",
]


#: Frames between the reader process's reports of the ground truth gathered so far, when a
#: ``feed`` asks for it (:func:`run_localizer`).
TRUTH_EVERY = 15


@dataclass(slots=True)
class LocalizerRun:
    """The estimates of one localizer on one log, and where the time went [s]."""

    estimates: list[PoseEstimate] = field(default_factory=list)
    #: Seconds ``update_frame`` took for each estimate (same order): the frame's processing
    #: time, which ``--latency measured`` adds to its stamp.
    processing_s: list[float] = field(default_factory=list)
    frames: int = 0
    imu_samples: int = 0
    localizer_seconds: float = 0.0  # inside update_frame / update_imu
    wall_seconds: float = 0.0  # the whole loop, reading and decoding included
    stats: EventStats = field(default_factory=EventStats)
    ground_truth: Trajectory | None = None  # gathered in the same pass (``ground_truth=True``)

    @property
    def fps(self) -> float:
        """Frames per second of the whole loop."""
        return self.frames / self.wall_seconds if self.wall_seconds > 0 else float("nan")


def estimate_span(estimates: list[PoseEstimate]) -> tuple[int, int] | None:
    """The first and last stamp of ``estimates`` [ns] (``None`` without any)."""
    stamps = [e.stamp_ns for e in estimates]
    return (min(stamps), max(stamps)) if stamps else None


def first_frame_stamp(
    log: Log, start_ns: int | None = None, end_ns: int | None = None
) -> int | None:
    """Stamp of the first frame ``events`` would yield, or ``None`` when there is none."""
    for event in log.events(start_ns, end_ns, imu=False):
        if isinstance(event, RGBDFrame):
            return event.stamp_ns
    return None


def ground_truth_near(log: Log, stamp_ns: int, half_window_s: float = 0.15) -> Trajectory | None:
    """The log's ground truth within ``half_window_s`` of ``stamp_ns`` (a short read, not the file).

    The default brackets the stamp wherever :func:`pose_at` can interpolate (it bridges gaps up
    to 0.1 s), and decompresses a few chunks rather than a second of the log.

    Readers whose ground truth is not in the message stream (TUM folders) give all of it.
    """
    half = round(half_window_s * 1e9)
    for _ in log.events(
        stamp_ns - half, stamp_ns + half, rgb=False, depth=False, imu=False, ground_truth=True
    ):
        pass
    return log.pass_ground_truth()


def pose_at(trajectory: Trajectory, stamp_ns: int, max_gap_s: float = 0.1) -> PoseEstimate:
    """The trajectory's pose at ``stamp_ns``: linear in position, slerp in rotation.

    Raises :class:`EvaluationError` when the stamp lies outside the trajectory or inside a gap
    longer than ``max_gap_s``.
    """
    stamps = trajectory.stamps_ns
    if len(trajectory) == 0 or stamp_ns < stamps[0] or stamp_ns > stamps[-1]:
        span = f"{stamps[0] * 1e-9:.3f}..{stamps[-1] * 1e-9:.3f} s" if len(trajectory) else "empty"
        msg = f"no ground truth at {stamp_ns * 1e-9:.3f} s (ground truth covers {span})"
        raise EvaluationError(msg)
    i = int(np.searchsorted(stamps, stamp_ns))
    if stamps[i] == stamp_ns:
        T = trajectory.pose(i)
    else:
        a, b = i - 1, i
        gap = (stamps[b] - stamps[a]) * 1e-9
        if gap > max_gap_s:
            msg = f"ground truth has a {gap:.3f} s gap at {stamp_ns * 1e-9:.3f} s"
            raise EvaluationError(msg)
        w = (stamp_ns - stamps[a]) / (stamps[b] - stamps[a])
        q = quat_slerp(trajectory.quats_xyzw[a], trajectory.quats_xyzw[b], w)
        T = pose_from_pq((1 - w) * trajectory.positions[a] + w * trajectory.positions[b], q)
    return PoseEstimate(stamp_ns, T, None, Status.TRACKING)


def run_localizer(
    log: Log,
    localizer: Localizer,
    *,
    start_ns: int | None = None,
    end_ns: int | None = None,
    initial: PoseEstimate | None = None,
    progress: Callable[[RGBDFrame], None] | None = None,
    ground_truth: bool = False,
    reader: str = "auto",
    feed: Callable[[LocalizerRun, Callable[[], Trajectory | None]], None] | None = None,
) -> LocalizerRun:
    """Reset ``localizer`` (at ``initial`` when given), feed it the log, collect its estimates.

    Only the streams in ``localizer.needs`` are decoded. ``progress`` is called after each
    frame. With ``ground_truth`` the same pass gathers the ground truth
    (``log.pass_ground_truth()`` afterwards, or :attr:`LocalizerRun.ground_truth`).
    ``feed(run, truth_so_far)`` is called after each frame with the run so far and a function
    giving the ground truth gathered so far (``None`` when none yet; with the reader process,
    as of its last report, every :data:`TRUTH_EVERY` frames, less often on long logs):
    :mod:`vico.replay.ahead` runs the controller on them during the pass.
    ``reader``: ``"process"`` reads and decodes the log in a child process that hands frames
    over through shared memory (:class:`~vico.datasets.shm_events.ProcessEvents`), so the
    localizer does not wait for decoding; ``"thread"`` reads in the localizer's thread;
    ``"auto"`` takes the process when there are two cores or more and decoding is heavy
    (:meth:`Log.decoding_is_heavy`: PNG / JPEG images, depth registration, compressed MCAP
    chunks). Both give the same events. Measured (``benchmarks/reader_process.py``, TUM fr1_xyz,
    2 cores, best of 3): the process cuts the reading overhead of orb-vo from 31 % to 4 %, of
    rgbd-odometry from 19 % to 3 % and of p2plane (depth PNGs only) from 13 % to 3 %. On a zstd
    MCAP of raw images the MCAP reader
    decompresses in a worker thread, but parsing, pairing and the copies stay in the
    localizer's thread (0.6 ms a frame at 640x480, an eighth of what marker-ekf-imu takes);
    the process hands a frame over for about half of that.
    """
    from vico.datasets.shm_events import ProcessEvents, process_reader_available

    if reader not in ("auto", "process", "thread"):
        msg = f"reader must be auto, process or thread, not {reader!r}"
        raise EvaluationError(msg)
    needs = frozenset(localizer.needs)
    use_process = reader == "process" or (
        reader == "auto" and process_reader_available() and log.decoding_is_heavy()
    )
    run = LocalizerRun()
    localizer.reset(initial)
    clock = time.perf_counter
    t_start = clock()
    in_localizer = 0.0
    streams = {
        "rgb": Need.RGB in needs,
        "depth": Need.DEPTH in needs,
        "imu": Need.IMU in needs,
        "ground_truth": ground_truth,
    }
    every = TRUTH_EVERY if feed is not None and ground_truth else 0
    source = (
        ProcessEvents(log, start_ns, end_ns, truth_every=every, **streams) if use_process else None
    )
    events = source if source is not None else log.events(start_ns, end_ns, **streams)
    truth_so_far: Callable[[], Trajectory | None] = (
        (lambda: None)
        if not ground_truth
        else source.ground_truth_so_far
        if source is not None
        else log.pass_ground_truth
    )
    for event in events:
        if isinstance(event, ImuSample):
            t0 = clock()
            localizer.update_imu(event)
            in_localizer += clock() - t0
            run.imu_samples += 1
            continue
        t0 = clock()
        estimate = localizer.update_frame(event)
        took = clock() - t0
        in_localizer += took
        run.estimates.append(estimate)
        run.processing_s.append(took)
        run.frames += 1
        if progress is not None:
            progress(event)
        if feed is not None:
            feed(run, truth_so_far)
    run.wall_seconds = clock() - t_start
    run.localizer_seconds = in_localizer
    if source is not None:
        assert source.stats is not None
        run.stats = source.stats
        run.ground_truth = source.pass_ground_truth()
    else:
        run.stats = log.stats
        run.ground_truth = log.pass_ground_truth() if ground_truth else None
    return run
