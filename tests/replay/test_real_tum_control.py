"""``vico replay`` with the controller on a real Kinect recording (TUM RGB-D fr1_rpy, its
first 30 frames): the mocap world frame is nowhere near a sensible robot base, so the base is
placed automatically and the controller runs; before, this replay had no feasible task.

The subsets live beside the repository in ``shared/data/tum`` (CC BY 4.0, Sturm et al. 2012);
the test skips, saying so, when the folder is absent."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vico.datasets.reader_tum import write_frame_subset
from vico.replay.cli import main
from vico.reports import resultsdir as rd

ROOT = Path(__file__).resolve().parents[2]
TUM = ROOT.parent / "shared" / "data" / "tum"
SEQUENCE = TUM / "rgbd_dataset_freiburg1_rpy_first90"

pytestmark = pytest.mark.skipif(
    not SEQUENCE.is_dir(), reason=f"the real TUM RGB-D subset is not at {SEQUENCE}"
)


def test_auto_robot_base_lets_the_controller_run_on_a_real_recording(tmp_path: Path) -> None:
    log = write_frame_subset(SEQUENCE, tmp_path / "fr1_rpy_30", 1, 30)
    out = tmp_path / "out"
    args = ["replay", str(log), "--localizer", "rgbd-odometry", "--intrinsics", "freiburg1"]
    assert main([*args, "--out", str(out), "--quiet", "--no-mcap"]) == 0
    folder = out / "fr1_rpy_30" / "rgbd-odometry"
    metrics = json.loads((folder / rd.METRICS).read_text())
    config = json.loads((folder / rd.CONFIG).read_text())
    base = config["robot_base"]
    assert base["source"] == "auto"
    assert base["auto"]["feasible_share"] >= 0.9
    # the mocap origin is metres away from where the robot has to stand
    assert np.linalg.norm(base["position"]) > 0.5
    for section in ("control", "control_gt"):
        c = metrics[section]
        assert c["status"] == "ok"
        for key in ("e_P_max", "e_P_rms", "e_P_true_max", "e_P_true_rms", "e_rp_true_max"):
            assert math.isfinite(c[key]), (section, key)
        assert c["q_dot_peak_ratio"] <= 1.0 + 1e-9
        assert c["q_dot_demand_peak_ratio"] >= c["q_dot_peak_ratio"] - 1e-12
    # a localizer with centimetre errors moves the robot off the true task by about as much
    ate = metrics["ape"]["trans_part"]["rmse"]
    assert metrics["control"]["e_P_true_rms"] >= metrics["control_gt"]["e_P_true_rms"]
    assert (
        metrics["control"]["e_P_true_rms"] < metrics["control_gt"]["e_P_true_rms"] + 5 * ate + 0.02
    )
    assert config["latency"]["model"] == "constant" and config["latency"]["seconds"] == 0.0
