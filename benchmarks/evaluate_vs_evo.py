"""vico against evo end to end on the same pair: association, SE(3) alignment, APE, RPE (delta 1 frame).

Both start from the same arrays (stamps, positions, quaternions) and build their own trajectory
objects inside the timed region. Prints both times, the ratio, and the largest difference of the
statistics (APE and RPE, translation part and rotation angle). Usage:
``.venv/bin/python benchmarks/evaluate_vs_evo.py [N ...]`` (default 20000 200000).
"""

from __future__ import annotations

import logging
import sys
import time
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from vico.datasets.types import Trajectory
from vico.reports import (
    AlignMethod,
    EvalOptions,
    PoseRelation,
    align,
    ape,
    associate,
    delta_pairs,
    evaluate,
    rpe,
    statistics,
)

Arrays = tuple[np.ndarray, np.ndarray, np.ndarray]


def make_pair(n: int, seed: int = 0) -> tuple[Arrays, Arrays]:
    """A 100 Hz reference random walk and an estimate in another frame with noise and stamp jitter."""
    rng = np.random.default_rng(seed)
    stamps = 1_600_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    positions = np.cumsum(rng.normal(0.0, 0.01, (n, 3)), axis=0)
    quats = Rotation.from_rotvec(np.cumsum(rng.normal(0.0, 0.01, (n, 3)), axis=0)).as_quat()
    R = Rotation.from_euler("zyx", [0.7, -0.2, 0.1])
    offset = np.array([1.0, -2.0, 0.5])
    est_positions = R.apply(positions) + offset + rng.normal(0.0, 0.005, (n, 3))
    est_rot = R * Rotation.from_quat(quats) * Rotation.from_rotvec(rng.normal(0.0, 0.005, (n, 3)))
    jitter = rng.integers(-2_000_000, 2_000_000, n)
    return (stamps, positions, quats), (stamps + jitter, est_positions, est_rot.as_quat())


def run_evo(ref: Arrays, est: Arrays) -> tuple[float, dict[str, dict[str, float]]]:
    from evo import main_ape
    from evo.core import metrics, sync
    from evo.core.trajectory import PoseTrajectory3D
    from evo.core.units import Unit

    start = time.perf_counter()
    ref_e = PoseTrajectory3D(ref[1], np.roll(ref[2], 1, axis=1), ref[0] * 1e-9)
    est_e = PoseTrajectory3D(est[1], np.roll(est[2], 1, axis=1), est[0] * 1e-9)
    ref_e, est_e = sync.associate_trajectories(ref_e, est_e, max_diff=0.01)
    # evo's library entry point; it aligns est_e in place, so RPE sees the aligned estimate too
    ape_trans = main_ape.ape(ref_e, est_e, metrics.PoseRelation.translation_part, align=True)
    out = {"ape.trans_part": ape_trans.stats}
    ape_angle = metrics.APE(metrics.PoseRelation.rotation_angle_deg)
    ape_angle.process_data((ref_e, est_e))
    out["ape.angle_deg"] = ape_angle.get_all_statistics()
    for name, relation in (
        ("rpe.trans_part", metrics.PoseRelation.translation_part),
        ("rpe.angle_deg", metrics.PoseRelation.rotation_angle_deg),
    ):
        m = metrics.RPE(relation, 1, Unit.frames)
        m.process_data((ref_e, est_e))
        out[name] = m.get_all_statistics()
    return time.perf_counter() - start, out


def run_vico(ref: Arrays, est: Arrays) -> tuple[float, dict[str, dict[str, float]]]:
    start = time.perf_counter()
    reference = Trajectory(*ref)
    estimate = Trajectory(*est)
    assoc = associate(reference, estimate, t_max_diff_s=0.01)
    aligned = align(assoc.reference, assoc.estimate, AlignMethod.SE3).apply(assoc.estimate)
    pairs = delta_pairs(aligned, 1, "f")
    out: dict[str, dict[str, float]] = {}
    for relation in (PoseRelation.TRANS_PART, PoseRelation.ANGLE_DEG):
        errors = ape(assoc.reference, aligned, relation)
        out[f"ape.{relation.value}"] = {s.value: v for s, v in statistics(errors).items()}
        errors = rpe(assoc.reference, aligned, relation, pairs=pairs).errors
        out[f"rpe.{relation.value}"] = {s.value: v for s, v in statistics(errors).items()}
    return time.perf_counter() - start, out


def run_vico_evaluate(ref: Arrays, est: Arrays) -> float:
    """The whole ``evaluate()``: all six relations, per-epoch tables, availability, jumps."""
    start = time.perf_counter()
    evaluate(Trajectory(*ref), Trajectory(*est), EvalOptions(align=AlignMethod.SE3)).to_metrics()
    return time.perf_counter() - start


def largest_difference(a: dict[str, Any], b: dict[str, Any]) -> tuple[float, float]:
    """Largest absolute and relative difference over every statistic of every metric."""
    abs_diff = rel_diff = 0.0
    for metric, stats in a.items():
        for name, value in stats.items():
            other = float(b[metric][name])
            d = abs(float(value) - other)
            abs_diff = max(abs_diff, d)
            rel_diff = max(rel_diff, d / max(abs(other), 1e-300))
    return abs_diff, rel_diff


def main(sizes: list[int]) -> None:
    logging.getLogger("evo").setLevel(logging.WARNING)
    print(
        f"{'poses':>8} {'evo [s]':>9} {'vico [s]':>9} {'ratio':>7} "
        f"{'evaluate() [s]':>15} {'ratio':>7} {'max abs diff':>13} {'max rel diff':>13}"
    )
    for n in sizes:
        ref, est = make_pair(n)
        run_vico(*make_pair(1000))  # warm up imports and caches
        t_vico, s_vico = run_vico(ref, est)
        t_full = run_vico_evaluate(ref, est)
        t_evo, s_evo = run_evo(ref, est)
        abs_diff, rel_diff = largest_difference(s_vico, s_evo)
        print(
            f"{n:>8} {t_evo:>9.3f} {t_vico:>9.3f} {t_evo / t_vico:>7.1f} "
            f"{t_full:>15.3f} {t_evo / t_full:>7.1f} {abs_diff:>13.2e} {rel_diff:>13.2e}",
            flush=True,
        )


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [20_000, 200_000])
