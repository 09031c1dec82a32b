"""The odometry localizers on real Kinect v1 recordings (TUM RGB-D benchmark subsets).

The subsets live beside the repository in ``shared/data/tum`` (CC BY 4.0, Sturm et al. 2012);
these tests skip, saying so, when the folder is absent. Each test takes a few dozen frames
of a sequence, every frame and every second frame (twice the motion per frame, as many
frames where the sequence has them), as a TUM folder in tmp_path whose lists point at the
original images. Every localizer must track
at least 95 % of the frames and be more accurate (ATE after SE(3) alignment) than stock Open3D
hybrid RGB-D odometry run frame to frame on the same frames, measured here.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vico.datasets.logs import open_log
from vico.datasets.reader_tum import write_frame_subset
from vico.datasets.types import PoseEstimate, Status
from vico.localizers import LocalizerContext, build_localizer
from vico.replay.pipeline import pose_at, run_localizer
from vico.reports import EvalOptions, evaluate

ROOT = Path(__file__).resolve().parents[2]
TUM = ROOT.parent / "shared" / "data" / "tum"
sys.path.insert(0, str(ROOT / "benchmarks"))

NAMES = ("p2plane", "rgbd-odometry", "kiss-icp", "orb-vo")
#: sequence -> frames used at each step (the first ones: fr1_rpy turns at up to 2 rad/s right
#: away); every 2nd frame takes them from twice as long a stretch
SEQUENCES = {
    "rgbd_dataset_freiburg1_xyz_first150": 60,
    "rgbd_dataset_freiburg1_rpy_first90": 60,
}

pytestmark = pytest.mark.skipif(
    not TUM.is_dir(), reason=f"the real TUM RGB-D subsets are not at {TUM}"
)


def tum_subset(folder: Path, into: Path, frames: int, step: int) -> Path:
    """Every ``step``-th of the first ``frames`` colour frames of ``folder``
    (:func:`~vico.datasets.reader_tum.write_frame_subset`)."""
    return write_frame_subset(folder, into / f"{folder.name}_every{step}", step, frames)


def ate(reference: object, estimates: list[PoseEstimate]) -> float:
    m = evaluate(reference, estimates, EvalOptions(align="se3")).to_metrics()  # type: ignore[arg-type]
    return float(m["ape"]["trans_part"]["rmse"])


PARAMS = [(s, k) for s in SEQUENCES for k in (1, 2)]


def stock_ate(folder: Path) -> float:
    """ATE [m] of stock Open3D frame-to-frame odometry on the TUM folder ``folder``."""
    from peers import open3d_frame_to_frame

    with open_log(folder) as log:
        gt = log.ground_truth()
    peer = open3d_frame_to_frame(folder)
    return ate(gt, [PoseEstimate(stamp, T, None, Status.TRACKING) for stamp, T in peer])


@pytest.fixture(scope="module")
def stock(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[tuple[str, int], Any]]:
    """Every subset, and the stock Open3D ATE on it computed in a background process.

    The peer takes about half a second per frame pair here, single-threaded; a spawned worker
    computes all four, in the order the tests use them, on the core the localizers leave idle.
    """
    folders = {
        (name, step): tum_subset(
            TUM / name, tmp_path_factory.mktemp("tum"), SEQUENCES[name] * step, step
        )
        for name, step in PARAMS
    }
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield {key: (folder, pool.submit(stock_ate, folder)) for key, folder in folders.items()}


@pytest.fixture(scope="module", params=PARAMS)
def sequence(
    request: pytest.FixtureRequest, stock: dict[tuple[str, int], Any]
) -> tuple[Path, float]:
    """A real subset and the ATE of stock Open3D frame-to-frame odometry on it [m]."""
    folder, future = stock[request.param]
    return folder, float(future.result())


@pytest.mark.parametrize("name", NAMES)
def test_tracks_real_kinect_frames_and_beats_stock_open3d(
    name: str, sequence: tuple[Path, float]
) -> None:
    folder, stock_ate = sequence
    with open_log(folder) as log:
        assert log.intrinsics_source().startswith("freiburg1 preset")
        gt = log.ground_truth()
        assert gt is not None
        loc = build_localizer(name, {}, LocalizerContext.from_log(log))
        run = run_localizer(log, loc)
    statuses = [e.status for e in run.estimates]
    tracked = statuses.count(Status.TRACKING) / len(statuses)
    assert tracked >= 0.95, f"{name} tracked {tracked:.0%} of {folder.name}"
    vico_ate = ate(gt, run.estimates)
    assert vico_ate < stock_ate, (
        f"{name} on {folder.name}: ATE {vico_ate * 100:.2f} cm, stock Open3D {stock_ate * 100:.2f} cm"
    )


def test_a_blank_stretch_in_a_real_recording_is_bridged(tmp_path: Path) -> None:
    """Ten real frames with their depth blanked (a covered sensor) in the middle of fr1_xyz:
    PREDICTED while covered, TRACKING again after, and still accurate."""
    import dataclasses

    folder = tum_subset(TUM / "rgbd_dataset_freiburg1_xyz_first150", tmp_path, 40, 1)
    with open_log(folder) as log:
        gt = log.ground_truth()
        assert gt is not None
        loc = build_localizer("p2plane", {}, LocalizerContext.from_log(log))
        frames = list(log.events(imu=False))
    loc.reset(pose_at(gt, frames[0].stamp_ns))
    out = []
    for i, f in enumerate(frames):
        if 15 <= i < 25:
            assert f.depth_m is not None
            f = dataclasses.replace(f, depth_m=np.full_like(f.depth_m, np.nan))
        out.append(loc.update_frame(f))
    statuses = [e.status for e in out]
    assert statuses[15:25] == [Status.PREDICTED] * 10
    assert all(s is Status.TRACKING for s in statuses[25:])
    errors = [
        np.linalg.norm(e.T_world_cam[:3, 3] - pose_at(gt, e.stamp_ns).T_world_cam[:3, 3])
        for e in out[25:]
    ]
    assert max(errors) < 0.05
