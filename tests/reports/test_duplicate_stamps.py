"""Reference files with repeated stamps (evo's fr2_desk_groundtruth.txt has them): first pose
kept, the rest counted in ``reference.duplicate_stamps``, the numbers still evo's; a stamp going
backwards is a one-line error unless ``--sort-stamps``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync
from evo.tools import file_interface

from vico.replay.cli import main

N_REF, REF_DT, N_EST = 300, 0.01, 90


def _line(t: float, p: np.ndarray, yaw: float) -> str:
    q = (0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2))
    return f"{t:.4f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {q[0]:.6f} {q[1]:.6f} {q[2]:.6f} {q[3]:.6f}\n"


def _files(tmp_path: Path, *, identical: bool) -> tuple[Path, Path, int]:
    """A 100 Hz reference with 11 repeated stamps and a 30 Hz estimate whose stamps lie 3 ms
    before the reference stamps they match. The repeat is the same line (``identical``) or
    another pose 2 cm away."""
    rng = np.random.default_rng(3)
    t = 1000.0 + np.arange(N_REF) * REF_DT
    pos = np.cumsum(rng.normal(0, 0.01, (N_REF, 3)), axis=0)
    yaw = np.cumsum(rng.normal(0, 0.01, N_REF))
    lines, repeats = [], 0
    for k in range(N_REF):
        lines.append(_line(t[k], pos[k], yaw[k]))
        if k % 29 == 5:
            lines.append(_line(t[k], pos[k] + (0.0 if identical else 0.02), yaw[k]))
            repeats += 1
    ref = tmp_path / "ref.txt"
    ref.write_text("".join(lines))
    idx = np.round(np.arange(N_EST) * (1 / 30) / REF_DT).astype(int)
    est_t = t[idx] - 0.003
    est_p = pos[idx] + rng.normal(0, 0.005, (N_EST, 3))
    est = tmp_path / "est.txt"
    est.write_text("".join(_line(est_t[k], est_p[k], yaw[idx[k]]) for k in range(N_EST)))
    return ref, est, repeats


def _evo(ref: Path, est: Path) -> tuple[int, float, float]:
    r, e = sync.associate_trajectories(
        file_interface.read_tum_trajectory_file(str(ref)),
        file_interface.read_tum_trajectory_file(str(est)),
        max_diff=0.01,
    )
    e.align(r, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    rpe = evo_metrics.RPE(
        evo_metrics.PoseRelation.translation_part, 1, evo_metrics.Unit.frames, all_pairs=False
    )
    rpe.process_data((r, e))
    rmse = evo_metrics.StatisticsType.rmse
    return r.num_poses, ape.get_statistic(rmse), rpe.get_statistic(rmse)


@pytest.mark.parametrize("identical", [True, False])
def test_repeated_reference_stamps_give_evos_numbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], identical: bool
) -> None:
    """evo's nearest-stamp search takes the first pose of a repeated stamp for an estimate
    stamp before it (the last for one at or after it): here every estimate comes from before,
    so keeping the first is what evo does even when the repeats differ."""
    ref, est, repeats = _files(tmp_path, identical=identical)
    out = tmp_path / "metrics.json"
    args = ["evaluate", str(ref), str(est), "--align", "se3", "--out", str(out), "--json"]
    assert main(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert json.loads(out.read_text()) == data
    assert data["reference"]["duplicate_stamps"] == repeats == 11
    n, ape_rmse, rpe_rmse = _evo(ref, est)
    assert data["n_matched"] == n == N_EST
    assert data["ape"]["trans_part"]["rmse"] == pytest.approx(ape_rmse, rel=1e-9)
    assert data["rpe"]["trans_part"]["rmse"] == pytest.approx(rpe_rmse, rel=1e-9)


def test_no_repeats_count_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ref, est, _ = _files(tmp_path, identical=True)
    ref.write_text("".join(dict.fromkeys(ref.read_text().splitlines(keepends=True))))
    assert main(["evaluate", str(ref), str(est), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["reference"]["duplicate_stamps"] == 0


def test_backwards_stamp_is_one_line_naming_file_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ref, est, _ = _files(tmp_path, identical=True)
    lines = ref.read_text().splitlines(keepends=True)
    lines[40], lines[41] = lines[41], lines[40]  # line 42 is earlier than line 41
    ref.write_text("".join(lines))
    out = tmp_path / "metrics.json"
    assert main(["evaluate", str(ref), str(est), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in captured.err
    assert err[0].startswith(f"vico: error: {ref}:42: stamp ")
    assert "earlier than" in err[0] and "line 41" in err[0] and "--sort-stamps" in err[0]
    assert captured.out == ""
    assert not out.exists()

    assert main(["evaluate", str(ref), str(est), "--sort-stamps", "--out", str(out)]) == 0
    sorted_metrics = json.loads(out.read_text())
    capsys.readouterr()
    lines[40], lines[41] = lines[41], lines[40]
    ref.write_text("".join(lines))
    assert main(["evaluate", str(ref), str(est), "--json"]) == 0
    in_order = json.loads(capsys.readouterr().out)
    assert sorted_metrics == in_order
