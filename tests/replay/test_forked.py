"""Replay stages in forked children: same values, same errors, no fork where it cannot help."""

from __future__ import annotations

import json
import multiprocessing
import os
from pathlib import Path

import numpy as np
import pytest

from vico.datasets.errors import ControlError, ReportError
from vico.replay import forked


def _square(x: np.ndarray) -> tuple[int, np.ndarray]:
    return os.getpid(), x * x


def _fails(message: str) -> None:
    raise ControlError(message)


def _dies(code: int) -> None:
    os._exit(code)


needs_fork = pytest.mark.skipif(not forked.available(), reason="one core or no fork here")


@needs_fork
def test_a_forked_stage_returns_the_value_computed_in_another_process() -> None:
    x = np.arange(100_000, dtype=np.float64)
    pending = forked.start(_square, x)
    assert pending.forked
    pid, value = pending.result()
    assert pid != os.getpid()
    np.testing.assert_array_equal(value, x * x)
    assert pending.result()[0] == pid  # asked again: the same value, no second child


@needs_fork
def test_an_error_in_the_child_is_raised_in_the_parent() -> None:
    pending = forked.start(_fails, "no feasible task at 1.5 s")
    with pytest.raises(ControlError, match="no feasible task at 1.5 s"):
        pending.result()


@needs_fork
def test_a_child_that_dies_is_one_clear_error() -> None:
    pending = forked.start(_dies, 3)
    with pytest.raises(RuntimeError, match=r"died \(exit 3\)"):
        pending.result()


def test_disabled_computes_in_the_caller(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(forked, "ENABLED", False)
    pending = forked.start(_square, np.array([3.0]))
    assert not pending.forked
    pid, value = pending.result()
    assert pid == os.getpid()
    assert value.tolist() == [9.0]
    with pytest.raises(ControlError, match="late"):
        forked.start(_fails, "late").result()


def _in_pool_worker(_: int) -> tuple[bool, int, int]:
    pending = forked.start(_square, np.array([2.0]))
    pid, _value = pending.result()
    return pending.forked, pid, os.getpid()


def test_a_daemonic_process_computes_in_the_caller() -> None:
    with multiprocessing.get_context("fork").Pool(1) as pool:
        was_forked, pid, worker = pool.map(_in_pool_worker, [0])[0]
    assert not was_forked
    assert pid == worker


def test_a_replay_writes_the_same_files_with_its_stages_forked_or_not(
    small_logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from vico.replay.run import ReplayOptions, replay

    folders = []
    for enabled in (True, False):
        monkeypatch.setattr(forked, "ENABLED", enabled)
        result = replay(
            small_logs["marker-dropout"], tmp_path / str(enabled), ReplayOptions("marker-ekf")
        )
        folders.append(result.out_dir)
    assert sorted(p.name for p in folders[0].iterdir()) == sorted(
        p.name for p in folders[1].iterdir()
    )
    for name in ("poses.mcap", "control.parquet", "control_gt.parquet"):
        assert (folders[0] / name).read_bytes() == (folders[1] / name).read_bytes(), name
    # estimates.parquet: equal but for the frames' measured processing times
    from vico.reports.estimates import PROCESSING_COLUMN
    from vico.reports.tables import read_parquet

    tables = [read_parquet(f / "estimates.parquet") for f in folders]
    assert set(tables[0]) == set(tables[1]) and PROCESSING_COLUMN in tables[0]
    for column in set(tables[0]) - {PROCESSING_COLUMN}:
        np.testing.assert_array_equal(tables[0][column], tables[1][column], err_msg=column)
    metrics = [json.loads((f / "metrics.json").read_text()) for f in folders]
    for m in metrics:
        m.pop("timing")
    assert metrics[0] == metrics[1]
    assert metrics[0]["control_gt"]["e_P_max"] > 0


def test_a_failing_forked_stage_fails_the_replay_and_leaves_no_folder(
    small_logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from vico.replay import run

    def broken(*_: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(run, "_write_poses", broken)
    with pytest.raises(ReportError, match="cannot write the results"):
        run.replay(small_logs["handheld"], tmp_path, run.ReplayOptions("marker"))
    assert not any(tmp_path.rglob("metrics.json"))
