"""The controller run during the localizer's pass (vico.replay.ahead): the same files as the
controller run after it, bit for bit, and the replay's own path when the child fails."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vico.datasets.errors import EvaluationError
from vico.datasets.logs import open_log
from vico.replay import ahead, forked
from vico.replay import run as run_module
from vico.replay.pipeline import LocalizerRun, run_localizer

needs_fork = pytest.mark.skipif(not forked.available(), reason="one core or no fork here")


def replay_both_ways(
    log: Path, out: Path, monkeypatch: pytest.MonkeyPatch, **options: Any
) -> tuple[list[Path], list[Any]]:
    """The replay with the controller during the pass and after it; the children made."""
    made: list[Any] = []
    original = run_module._control_ahead

    def spy(*args: Any) -> Any:
        child = original(*args)
        made.append(child)
        return child

    monkeypatch.setattr(run_module, "_control_ahead", spy)
    folders = []
    for enabled in (True, False):
        monkeypatch.setattr(ahead, "ENABLED", enabled)
        result = run_module.replay(log, out / str(enabled), run_module.ReplayOptions(**options))
        folders.append(result.out_dir)
    return folders, made


def assert_same_control(folders: list[Path]) -> dict[str, Any]:
    for name in ("control.parquet", "control_gt.parquet", "poses.mcap"):
        assert (folders[0] / name).read_bytes() == (folders[1] / name).read_bytes(), name
    metrics = [json.loads((f / "metrics.json").read_text()) for f in folders]
    for m in metrics:
        m.pop("timing")
    assert metrics[0] == metrics[1]
    return metrics[0]


@needs_fork
@pytest.mark.parametrize(
    ("localizer", "options"),
    [
        ("marker-ekf", {}),
        ("marker", {"latency": 0.04, "control": {"predict": True}}),
        ("marker-ekf-imu", {"controller": "pg", "control": {"reference": "interpolate"}}),
    ],
    ids=["ta", "latency-predict", "pg-interpolate"],
)
def test_the_controller_during_the_pass_writes_what_it_writes_after(
    small_logs: dict[str, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    localizer: str,
    options: dict[str, Any],
) -> None:
    folders, made = replay_both_ways(
        small_logs["handheld"], tmp_path, monkeypatch, localizer=localizer, **options
    )
    metrics = assert_same_control(folders)
    assert metrics["control"]["e_P_max"] > 0 and metrics["control_gt"]["e_P_max"] > 0
    child = made[0]
    assert child is not None and made[1] is None  # the second replay controlled after the pass
    # both runs took most of their 400 steps of the 2 s log during the pass, none again
    assert min(child.steps_ahead) > 150, child.steps_ahead
    assert child.restarts == (0, 0)


@needs_fork
def test_a_child_that_dies_leaves_the_controller_to_after_the_pass(
    small_logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    feed = ahead.ControlAhead.feed

    def feed_then_die(self: ahead.ControlAhead, run: LocalizerRun, truth: Any) -> None:
        feed(self, run, truth)
        if self._process.is_alive():
            os.kill(self._process.pid, signal.SIGKILL)
            self._process.join()

    monkeypatch.setattr(ahead.ControlAhead, "feed", feed_then_die)
    folders, made = replay_both_ways(
        small_logs["marker-dropout"], tmp_path, monkeypatch, localizer="marker-ekf"
    )
    assert_same_control(folders)
    assert made[0] is not None and made[0].steps_ahead == (0, 0)


@needs_fork
def test_a_child_only_where_the_controller_can_run_during_the_pass(
    small_logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    made: list[Any] = []
    original = run_module._control_ahead

    def spy(*args: Any) -> Any:
        made.append(original(*args))
        return made[-1]

    monkeypatch.setattr(run_module, "_control_ahead", spy)
    log = small_logs["handheld"]
    run_module.replay(log, tmp_path / "a", run_module.ReplayOptions("marker", controller="none"))
    # hand-eye calibration moves the estimates after the pass (this short log turns about one
    # axis only, so the calibration then fails: the decision came before)
    with pytest.raises(EvaluationError, match="cannot estimate T_body_cam"):
        run_module.replay(
            log, tmp_path / "b", run_module.ReplayOptions("marker", estimate_T_body_cam=True)
        )
    # a base given: known before the pass
    options = run_module.ReplayOptions("marker", robot_base="-0.3,0.1,0.0,20")
    run_module.replay(log, tmp_path / "c", options)
    assert made[0] is None and made[1] is None and made[2] is not None
    assert min(made[2].steps_ahead) > 150


@pytest.mark.parametrize("reader", ["thread", "process"])
def test_the_ground_truth_so_far_is_a_prefix_of_the_passes(
    small_logs: dict[str, Path], reader: str
) -> None:
    from vico.localizers import build_localizer
    from vico.localizers.base import LocalizerContext

    if reader == "process" and not forked.available():
        pytest.skip("one core or no fork here")
    snapshots = []

    def feed(run: LocalizerRun, truth_so_far: Any) -> None:
        snapshots.append((run.frames, truth_so_far()))

    with open_log(small_logs["handheld"]) as log:
        localizer = build_localizer("marker", {}, LocalizerContext.from_log(log))
        run = run_localizer(log, localizer, ground_truth=True, reader=reader, feed=feed)
    whole = run.ground_truth
    assert whole is not None and len(whole) > 50
    assert len(snapshots) == run.frames  # once after every frame
    seen = [t for _, t in snapshots if t is not None]
    lengths = [len(t) for t in seen]
    assert lengths == sorted(lengths) and 0 < lengths[len(lengths) // 2] < len(whole)
    for truth in seen[:: max(1, len(seen) // 6)]:
        n = len(truth)
        np.testing.assert_array_equal(truth.stamps_ns, whole.stamps_ns[:n])
        np.testing.assert_array_equal(truth.positions, whole.positions[:n])
        np.testing.assert_array_equal(truth.quats_xyzw, whole.quats_xyzw[:n])


@needs_fork
def test_measured_latencies_reach_the_child_frame_by_frame(
    small_logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # measured processing times differ from run to run: both ways compared in one replay
    seen: dict[str, Any] = {}
    original = run_module._control_ahead
    results = ahead.ControlAhead.results

    def spy(opts: Any, config: Any, opened: Any) -> Any:
        seen.update(config=config, base=opened.base_of_log)
        return original(opts, config, opened)

    def both(self: ahead.ControlAhead, run: LocalizerRun, window: Any) -> Any:
        seen["streamed"] = results(self, run, window)
        lag = np.asarray(run.processing_s, dtype=np.float64)
        seen["after"] = run_module._control_runs(
            run.estimates, window, "ta", seen["config"], lag, seen["base"]
        )
        seen["no_lag"] = run_module._control_runs(
            run.estimates, window, "ta", seen["config"], 0.0, seen["base"]
        )
        return seen["streamed"]

    monkeypatch.setattr(run_module, "_control_ahead", spy)
    monkeypatch.setattr(ahead.ControlAhead, "results", both)
    options = run_module.ReplayOptions("marker-ekf", latency="measured", control={"predict": True})
    run_module.replay(small_logs["handheld"], tmp_path, options)
    streamed, after = seen["streamed"], seen["after"]
    assert streamed is not None and streamed[0][0] and streamed[1][0]
    for mine, batch in zip((streamed[0][1], streamed[1][1]), after[:2], strict=True):
        np.testing.assert_array_equal(mine.q, batch.q)
        np.testing.assert_array_equal(mine.e_P_true, batch.e_P_true)
    # and the latencies mattered: without them the run on the estimates differs
    assert not np.array_equal(seen["no_lag"][0].q, after[0].q)


@needs_fork
def test_hand_overs_thin_out_on_long_logs(monkeypatch: pytest.MonkeyPatch) -> None:
    # each hand-over plans the whole prefix again: on a 10 min log at 30 Hz, a fixed second
    # would be 600 of them (quadratic planning); growing with the log keeps it near 20 ln(T)
    from vico.control.config import ControlConfig
    from vico.datasets.types import PoseEstimate

    child = ahead.ControlAhead("ta", ControlConfig(), np.eye(4), 0.0, None, 50_000_000)
    sent: list[int] = []
    monkeypatch.setattr(child, "_send", lambda msg: sent.append(len(msg[1])))
    run = LocalizerRun()
    stamps = []
    try:
        for k in range(30 * 600):
            stamp = round(k * 1e9 / 30)
            run.estimates.append(PoseEstimate.lost(stamp))
            before = len(sent)
            child.feed(run, lambda: None)
            if len(sent) > before:
                stamps.append(stamp)
    finally:
        child.close()
    # every estimate handed over once, in order; what is left for after the pass (results()
    # sends it) is under 1 / GROWTH of the log
    assert sum(sent) == child._sent
    assert 0 <= len(run.estimates) - sum(sent) <= len(run.estimates) / ahead.GROWTH
    gaps = np.diff(stamps) * 1e-9
    assert 60 < len(stamps) < 120
    assert gaps[:19].max() < 1.0 + 1 / 30  # a second apart while the log is short
    elapsed = (np.array(stamps[1:]) - stamps[0]) * 1e-9
    assert (gaps <= np.maximum(1.0, elapsed / ahead.GROWTH) + 1 / 30).all()
