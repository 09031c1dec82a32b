"""The reader process: the same events as the in-thread reader, errors that name the log, and
nothing left behind (no child process, no shared-memory segment)."""

from __future__ import annotations

import os
import pickle
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosfixtures import log_path, sensor_log

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_unregistered_depth import realsense_ros_log

from vico.datasets.errors import LogError
from vico.datasets.logs import Log, open_log
from vico.datasets.reader_tum import write_frame_subset
from vico.datasets.shm_events import ProcessEvents
from vico.datasets.types import ImuSample, RGBDFrame

TUM = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "tum"
SHM = Path("/dev/shm")


def segments() -> set[str]:
    return {p.name for p in SHM.iterdir()} if SHM.is_dir() else set()


def assert_same_events(a: list[Any], b: list[Any]) -> None:
    assert len(a) == len(b) and len(a) > 0
    for x, y in zip(a, b, strict=True):
        assert type(x) is type(y)
        assert x.stamp_ns == y.stamp_ns
        if isinstance(x, RGBDFrame):
            assert x.intrinsics == y.intrinsics and x.frame_id == y.frame_id
            for u, v in ((x.rgb, y.rgb), (x.depth_m, y.depth_m)):
                assert (u is None) == (v is None)
                if u is not None:
                    assert u.dtype == v.dtype and u.shape == v.shape
                    assert u.tobytes() == v.tobytes()  # bit for bit, NaN included
        else:
            assert isinstance(x, ImuSample)
            assert x.gyro_rad_s.tobytes() == y.gyro_rad_s.tobytes()
            assert x.accel_m_s2.tobytes() == y.accel_m_s2.tobytes()
            assert x.frame_id == y.frame_id


def both(log: Log, *window: int | None, **streams: bool) -> tuple[list[Any], list[Any]]:
    in_thread = list(log.events(*window, **streams))
    stats = log.stats
    truth = log.pass_ground_truth() if streams.get("ground_truth") else None
    before = segments()
    source = ProcessEvents(log, *window, **streams)
    in_process = list(source)
    assert source.stats == stats
    if truth is not None:
        other = source.pass_ground_truth()
        assert other is not None
        np.testing.assert_array_equal(other.stamps_ns, truth.stamps_ns)
        np.testing.assert_array_equal(other.positions, truth.positions)
    assert segments() <= before  # the ring is gone
    return in_thread, in_process


@pytest.mark.parametrize("container", ["mcap-ros2", "bag1"])
def test_same_events_as_the_in_thread_reader(container: str, tmp_path: Path) -> None:
    b, _, _ = sensor_log(container, n=6)
    path = b.write(log_path(tmp_path, container))
    with open_log(path) as log:
        assert_same_events(*both(log, ground_truth=True))
        start, end = log.time_range_ns()
        assert_same_events(*both(log, start + 40_000_000, end - 40_000_000))
        assert_same_events(*both(log, depth=False))
        assert_same_events(*both(log, rgb=False, imu=False))


@pytest.mark.parametrize(("compression", "heavy"), [("zstd", True), ("lz4", True), ("none", False)])
def test_compressed_mcap_chunks_make_decoding_heavy(
    compression: str, heavy: bool, tmp_path: Path
) -> None:
    """Decompressing a chunk of raw images costs about as much per frame as a marker
    localizer: ``auto`` takes the reader process for compressed MCAP chunks, not for plain."""
    b, _, _ = sensor_log("mcap-ros2", n=4)
    path = b.write(log_path(tmp_path, "mcap-ros2"), mcap_compression=compression)
    with open_log(path) as log:
        assert log.decoding_is_heavy() is heavy
        assert_same_events(*both(log, ground_truth=True))


def test_imu_samples_cross_the_pipe_exactly() -> None:
    """IMU samples travel as packed arrays: stamps stay exact integers (past 2**53), values
    bit for bit, and frame ids per sample when they differ."""
    from vico.datasets.shm_events import _imu_batch, _imu_samples

    rng = np.random.default_rng(3)
    stamps = [2**62 + 1, 2**62 + 3, 1_305_031_102_175_304_001]
    for ids in (["imu", "imu", "imu"], ["imu", "imu_link", ""]):
        batch = [
            ImuSample(s, rng.normal(size=3), rng.normal(size=3) * 1e-300, f)
            for s, f in zip(stamps, ids, strict=True)
        ]
        back = _imu_samples(pickle.loads(pickle.dumps(_imu_batch(batch))))
        assert [s.stamp_ns for s in back] == stamps
        assert all(type(s.stamp_ns) is int for s in back)
        assert [s.frame_id for s in back] == ids
        assert_same_events(batch, back)
        back[0].gyro_rad_s[:] = 0  # each sample's arrays are its own to change
        assert back[1].gyro_rad_s.tobytes() == batch[1].gyro_rad_s.tobytes()


def test_same_registered_depth_as_the_in_thread_reader(tmp_path: Path) -> None:
    path, _ = realsense_ros_log(tmp_path, n=4)
    with open_log(path) as log:
        assert log.decoding_is_heavy()  # registration: the reader process pays
        assert_same_events(*both(log))


@pytest.mark.skipif(not TUM.is_dir(), reason=f"the real TUM RGB-D subsets are not at {TUM}")
def test_same_events_on_a_real_tum_folder(tmp_path: Path) -> None:
    folder = write_frame_subset(TUM / "rgbd_dataset_freiburg1_xyz_first150", tmp_path / "s", 1, 12)
    with open_log(folder) as log:
        assert log.decoding_is_heavy()
        assert_same_events(*both(log, ground_truth=True))


def _poison(monkeypatch: pytest.MonkeyPatch, action: str) -> None:
    """Make the reader fail at its third colour image (the child is forked: it inherits this)."""
    from vico.datasets.reader_ros import RosLog

    original = RosLog._decode_rgb
    calls = {"n": 0}
    parent = os.getpid()

    def decode(self: RosLog, item: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 3 and os.getpid() != parent:
            if action == "die":
                os._exit(7)
            raise LogError(f"{self.path}: a malformed image at {item.stamp_ns} ns")
        return original(self, item)

    monkeypatch.setattr(RosLog, "_decode_rgb", decode)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ("die", "the reader process died (exit code 7)"),
        ("raise", "a malformed image at"),
    ],
)
def test_a_failing_reader_is_one_clear_error_and_leaves_nothing(
    action: str, message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    b, _, _ = sensor_log("mcap-ros2", n=6)
    path = b.write(log_path(tmp_path, "mcap-ros2"))
    _poison(monkeypatch, action)
    before = segments()
    with open_log(path) as log:
        source = ProcessEvents(log)
        delivered: list[Any] = []

        def drain() -> None:
            delivered.extend(e for e in source if isinstance(e, RGBDFrame))

        with pytest.raises(LogError, match=re.escape(message)) as caught:
            drain()
        assert str(path) in str(caught.value)
        assert len(delivered) == 2  # what came before the failure was delivered
        assert not source._proc.is_alive()
    assert segments() <= before


def test_the_reader_runs_below_the_callers_priority(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The reader takes the time the localizer's threads leave: its niceness is ten above the
    parent's (the child says it through the error channel)."""
    from vico.datasets.reader_ros import RosLog

    def decode(self: RosLog, item: Any) -> Any:
        raise LogError(f"niceness {os.nice(0)}")

    monkeypatch.setattr(RosLog, "_decode_rgb", decode)
    b, _, _ = sensor_log("mcap-ros2", n=3)
    path = b.write(log_path(tmp_path, "mcap-ros2"))
    with open_log(path) as log, pytest.raises(LogError, match=r"niceness \d+") as caught:
        list(ProcessEvents(log))
    assert str(caught.value) == f"niceness {min(os.nice(0) + 10, 19)}"


def test_stopping_early_ends_the_reader(tmp_path: Path) -> None:
    b, _, _ = sensor_log("mcap-ros2", n=8)
    path = b.write(log_path(tmp_path, "mcap-ros2"))
    before = segments()
    with open_log(path) as log:
        source = ProcessEvents(log, slots=2)
        events = iter(source)
        first = next(e for e in events if isinstance(e, RGBDFrame))
        assert first.rgb is not None
        events.close()  # what a `break` out of the loop does
        assert not source._proc.is_alive()
        first.rgb[:] = 0  # the frame owns its pixels: the ring is gone, the frame is not
    assert segments() <= before


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_the_ring_has_no_name_once_the_child_has_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, method: str
) -> None:
    # a replay killed with every process of it (SIGKILL, nobody left to unlink) leaks no
    # segment: a forked child inherits the mapping (no name from the start), a spawned one
    # attaches by name, which goes once it has (its first message)
    import multiprocessing

    from vico.datasets import shm_events

    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {method} start method here")
    monkeypatch.setattr(shm_events, "_context", lambda: multiprocessing.get_context(method))
    b, _, _ = sensor_log("mcap-ros2", n=12)
    path = b.write(log_path(tmp_path, "mcap-ros2"))

    def rings() -> set[str]:  # shared-memory segments (a spawn context also names semaphores)
        return {n for n in segments() if n.startswith("psm_")}

    before = rings()
    with open_log(path) as log:
        source = ProcessEvents(log, slots=2)
        named = rings() - before
        assert len(named) == (0 if method == "fork" else 1)
        events = iter(source)
        frames = [next(e for e in events if isinstance(e, RGBDFrame))]
        assert rings() <= before
        frames += [e for e in events if isinstance(e, RGBDFrame)]  # the ring still works
    in_thread = [e for e in open_log(path).events() if isinstance(e, RGBDFrame)]
    assert len(frames) == 12
    assert all(a.rgb.tobytes() == b.rgb.tobytes() for a, b in zip(frames, in_thread, strict=True))
    assert rings() <= before


def test_reports_of_the_ground_truth_so_far_thin_out_on_long_logs(tmp_path: Path) -> None:
    # each report is the whole ground truth so far: every 5 frames up to frame 200, then every
    # 1/40 of the frames so far (a fixed 5 would be 120 reports over 600 frames)
    from vico.datasets.shm_events import TRUTH_GROWTH

    b, _, _ = sensor_log("mcap-ros2", n=600)
    path = b.write(log_path(tmp_path, "mcap-ros2"))
    with open_log(path) as log:
        source = ProcessEvents(log, rgb=False, ground_truth=True, truth_every=5)
        lengths, frames = [], 0
        for event in source:
            if isinstance(event, RGBDFrame):
                frames += 1
                truth = source.ground_truth_so_far()
                if truth is not None and (not lengths or len(truth) != lengths[-1][1]):
                    lengths.append((frames, len(truth)))
        whole = source.pass_ground_truth()
    assert frames == 600 and whole is not None and len(whole) == 600
    reports = [n for n, _ in lengths]
    expected, k = [], 5
    while k <= 600:
        expected.append(k)
        k += max(5, k // TRUTH_GROWTH)
    # a report reaches the parent after its frame, possibly after the next few (after the
    # last frame: only once the pass is over)
    assert len(expected) - 1 <= len(reports) <= len(expected) < 90
    assert all(0 <= r - e <= 6 for r, e in zip(reports, expected, strict=False))
    assert lengths[-1][1] <= len(whole)  # the whole of it after the pass


def test_run_localizer_gives_the_same_estimates_with_either_reader(tmp_path: Path) -> None:
    from vico.localizers import LocalizerContext, build_localizer
    from vico.replay.pipeline import run_localizer

    path, _ = realsense_ros_log(tmp_path, n=4)
    with open_log(path) as log:
        runs = []
        for reader in ("thread", "process"):
            localizer = build_localizer("p2plane", {}, LocalizerContext.from_log(log))
            runs.append(run_localizer(log, localizer, reader=reader))
    a, b = runs
    assert a.frames == b.frames == 4 and a.stats == b.stats
    for x, y in zip(a.estimates, b.estimates, strict=True):
        assert x.status is y.status and x.stamp_ns == y.stamp_ns
        np.testing.assert_array_equal(x.T_world_cam, y.T_world_cam)
    with pytest.raises(Exception, match="reader must be auto, process or thread"):
        run_localizer(log, localizer, reader="fiber")


def _in_daemonic_worker(path: str) -> tuple[bool, int, str]:
    from vico.datasets.shm_events import process_reader_available

    with open_log(Path(path)) as log:
        available = process_reader_available()
        frames = sum(isinstance(e, RGBDFrame) for e in log.events())
        try:
            ProcessEvents(log)
        except LogError as exc:
            return available, frames, str(exc)
    return available, frames, ""


def test_a_daemonic_worker_reads_in_its_thread(tmp_path: Path) -> None:
    """Workers of multiprocessing.Pool and dask are daemonic and may not have children: the
    reader process is not offered there, and asking for it is a clear error."""
    import multiprocessing as mp

    b, _, _ = sensor_log("mcap-ros2", n=3)
    path = b.write(log_path(tmp_path, "mcap-ros2"))
    with mp.get_context("fork").Pool(1) as pool:
        available, frames, error = pool.apply(_in_daemonic_worker, (str(path),))
    assert not available and frames == 3
    assert "a daemonic process" in error and str(path) in error


def test_a_benchmark_worker_with_one_core_reads_in_its_thread(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``vico benchmark``'s workers size themselves to their share of the cores: with one each,
    no reader process (it would take its time from the other worker), with two, one."""
    import cv2

    from vico.datasets import shm_events
    from vico.datasets.shm_events import process_reader_available
    from vico.replay import benchmark, forked

    monkeypatch.setattr(shm_events, "ENABLED", True)
    monkeypatch.setattr(forked, "ENABLED", True)
    monkeypatch.setattr(shm_events, "available_cores", lambda: 2)
    threads = cv2.getNumThreads()
    try:
        benchmark._share_cores(1)
        assert not process_reader_available() and not forked.ENABLED
        benchmark._share_cores(2)
        assert process_reader_available() and forked.ENABLED
    finally:
        cv2.setNumThreads(threads)
