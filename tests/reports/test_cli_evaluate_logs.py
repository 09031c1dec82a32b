"""``vico evaluate`` on logs: ground truth by default, a pose topic or a tf pair by name."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from vico.datasets import mcap_writer
from vico.datasets.types import Trajectory
from vico.replay.cli import main
from vico.reports import evaluate


@pytest.fixture
def log(tools: SimpleNamespace, tmp_path: Path) -> SimpleNamespace:
    rng = np.random.default_rng(8)
    truth = tools.random_trajectory(rng, 60)
    estimate = tools.perturbed(rng, truth, drop=0.1)
    path = tmp_path / "run.mcap"
    with mcap_writer.McapLogWriter(path) as writer:
        for s, T in zip(truth.stamps_ns, truth.poses(), strict=True):
            writer.write_pose("/ground_truth", int(s), T)
            writer.write_tf(int(s), [("world", "camera", T)])
        for s, T in zip(estimate.stamps_ns, estimate.poses(), strict=True):
            writer.write_pose("/estimate", int(s), T)
    tum = tmp_path / "est.tum"
    estimate.write_tum(tum)
    return SimpleNamespace(
        path=str(path), tum=str(tum), truth=truth, exact=estimate, rounded=Trajectory.read_tum(tum)
    )


def _metrics(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["evaluate", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_log_ground_truth_against_a_topic_of_the_same_log(
    log: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    # the log holds full precision, the TUM file nine decimals
    exact = evaluate(log.truth, log.exact).to_metrics()
    rounded = evaluate(log.truth, log.rounded).to_metrics()
    by_topic = _metrics(capsys, log.path, log.path, "--est-topic", "/estimate")
    by_file = _metrics(capsys, log.path, log.tum)
    by_tf = _metrics(
        capsys, log.path, log.tum, "--ref-topic", "/tf", "--ref-frames", "world", "camera"
    )
    for data, expected in ((by_topic, exact), (by_file, rounded), (by_tf, rounded)):
        assert data["n_matched"] == expected["n_matched"]
        for block in ("ape", "rpe"):
            for relation, stats in expected[block].items():
                if isinstance(stats, dict):
                    for name, value in stats.items():
                        assert data[block][relation][name] == pytest.approx(
                            value, rel=1e-9, abs=1e-12
                        )


def test_unknown_topic_is_one_line(
    log: SimpleNamespace, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["evaluate", log.path, log.tum, "--ref-topic", "/nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/nope" in err[0] and log.path in err[0]
