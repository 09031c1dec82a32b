"""Real recordings (TUM RGB-D): the odometry localizers and stock Open3D on Kinect logs, every frame and frame-skipped.

For every TUM RGB-D folder under ``--data`` (a folder with an ``rgb.txt``) and every skip k of
``--skips``, the folder itself (k = 1) or a frame-skipped copy in a temporary folder
``<name>_every<k>`` (``vico.datasets.reader_tum.write_frame_subset``: every k-th colour frame
and the depth image exposed with it (by the depth timing vico measures on the whole folder),
at its stamp as recorded, the images named by absolute path, the ground truth linked; the name
keeps ``freiburg1``, so vico applies the same preset intrinsics). The inputs are only read.

Each localizer of ``--localizers`` runs on each copy with its default config, starting at the
true first pose, and so does ``stock Open3D (frame to frame)`` (``peers.open3d_frame_to_frame``:
the tutorial's hybrid RGB-D odometry from each frame to the next, chained; a failed pair keeps
the previous pose; colour and depth paired by the stamps as recorded, as TUM's
``associate.py`` pairs them, and again as vico pairs them: ``stock Open3D, vico's depth
timing``). The estimates are scored by ``vico.reports.evaluate`` against the recording's
motion-capture ground truth after an SE(3) alignment: ATE (RMS position error), RPE (RMS
translation error over pairs 1 s apart), the shares of frames TRACKING and PREDICTED, and
frames per second of the whole loop (reading and decoding included). Every ATE and RPE is
recomputed with evo from the estimate files and the ground-truth file (they must agree to
1e-6 m). The estimates (TUM files) and the rows (``rows.json``, ``table.md``) go to ``--out``.

    .venv/bin/python benchmarks/real_logs.py [--data DIR] [--localizers a,b] [--skips 1,2,3]
        [--out DIR] [--no-peer] [--no-readout-sweep] [--write-results]

orb-vo and rgbd-odometry also run on every copy at each rolling-shutter readout of
``READOUTS_MS`` (orb-vo's ``readout_ms``; rgbd-odometry's ``readout_ms`` and
``depth_readout_ms`` together; by default the folder's, 28 ms for a freiburg folder), unless
``--no-readout-sweep``: the table shows how much of their accuracy depends on that one figure.

With ``--write-results`` the table replaces the ``Real recordings (TUM RGB-D)`` section of
``benchmarks/RESULTS.md`` (``make bench`` passes it).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum"
OUT = Path(tempfile.gettempdir()) / "vico-real-logs"
LOCALIZERS = ("p2plane", "rgbd-odometry", "kiss-icp", "orb-vo")
PEER = "stock Open3D (frame to frame)"
#: The peer on the same frames, with colour and depth paired as vico pairs them.
PEER_VICO_TIMING = "stock Open3D, vico's depth timing"
#: RPE pairs this far apart [s].
RPE_DELTA_S = 1.0
#: ATE and RPE of vico and of evo must agree to this [m].
EVO_TOLERANCE_M = 1e-6
#: Shifts of the estimates' stamps [ms] at which the every-frame runs' ATE is also given: how
#: far the camera's clock may sit from the motion capture's.
SHIFTS_MS = (-30, -20, -10, 0, 10)
#: Rolling-shutter readouts [ms] of the sweep (28: the Kinect default; 0: a global shutter; 33:
#: the whole frame period).
READOUTS_MS = (0.0, 10.0, 20.0, 28.0, 33.0)
#: The localizers of the readout sweep and the fields it sets to each readout.
READOUT_FIELDS = {
    "orb-vo": ("readout_ms",),
    "rgbd-odometry": ("readout_ms", "depth_readout_ms"),
}


#: Files of a TUM folder linked into its frame-skipped copies.
def tum_folders(data: Path) -> list[Path]:
    """The TUM RGB-D folders under ``data`` (itself included), sorted by path."""
    found = {p.parent.resolve() for p in data.rglob("rgb.txt")}
    return sorted(found)


def skipped_copy(folder: Path, k: int, into: Path) -> Path:
    """The frame-skipped copy ``into/<name>_every<k>`` of the TUM folder ``folder``: every k-th
    colour frame with its nearest depth image (``write_frame_subset``), as a camera at 1/k of
    the frame rate would record; the name keeps ``freiburgN`` for the preset intrinsics."""
    from vico.datasets.reader_tum import write_frame_subset

    return write_frame_subset(folder, into / f"{folder.name}_every{k}", k)


def short_name(folder: Path) -> str:
    return folder.name.removeprefix("rgbd_dataset_")


def shares(estimates: list[Any]) -> tuple[float, float]:
    """Fractions of the estimates TRACKING and PREDICTED."""
    from vico.datasets.types import Status

    n = max(len(estimates), 1)
    return (
        sum(e.status is Status.TRACKING for e in estimates) / n,
        sum(e.status is Status.PREDICTED for e in estimates) / n,
    )


def score(reference: Any, estimates: list[Any]) -> tuple[float, float, int]:
    """``(ATE, RPE [m], RPE pairs)`` after an SE(3) alignment; NaN for what cannot be scored
    (the ATE alone when the poses span less than the RPE delta)."""
    from vico.datasets.errors import VicoError
    from vico.reports import EvalOptions, evaluate

    try:
        m = evaluate(
            reference, estimates, EvalOptions(align="se3", delta=RPE_DELTA_S, delta_unit="s")
        ).to_metrics()
    except VicoError:
        try:  # no pair 1 s apart: the ATE with evaluate's default RPE (consecutive poses)
            m = evaluate(reference, estimates, EvalOptions(align="se3")).to_metrics()
        except VicoError:  # fewer than the poses an SE(3) alignment needs
            return math.nan, math.nan, 0
        return float(m["ape"]["trans_part"]["rmse"]), math.nan, 0
    ate = float(m["ape"]["trans_part"]["rmse"])
    rpe = m.get("rpe", {})
    return ate, float(rpe.get("trans_part", {}).get("rmse", math.nan)), int(rpe.get("n_pairs", 0))


def shifted_ates(reference: Any, estimates: list[Any]) -> dict[int, float]:
    """The ATE [m] (SE(3) alignment) with the estimates' stamps moved by each of ``SHIFTS_MS``
    (``vico evaluate --t-offset``); NaN where nothing can be scored."""
    from vico.datasets.errors import VicoError
    from vico.reports import EvalOptions, evaluate

    out: dict[int, float] = {}
    for ms in SHIFTS_MS:
        try:
            m = evaluate(
                reference, estimates, EvalOptions(align="se3", t_offset_s=ms / 1000.0)
            ).to_metrics()
            out[ms] = float(m["ape"]["trans_part"]["rmse"])
        except VicoError:
            out[ms] = math.nan
    return out


def readout_markdown(sweep: dict[tuple[str, str, int], dict[float, float]]) -> str:
    """The readout sweep's table: a row per localizer and readout, a column per sequence and
    skip."""
    keys = list(dict.fromkeys((s, k) for _, s, k in sweep))
    names = list(dict.fromkeys(name for name, _, _ in sweep))
    head = "| localizer | readout [ms] | " + " | ".join(f"{s} every {k}" for s, k in keys) + " |"
    lines = [head, "| --- | ---: | " + " | ".join("---:" for _ in keys) + " |"]
    for name in names:
        for i, ms in enumerate(READOUTS_MS):
            cells = " | ".join(_cm(sweep.get((name, s, k), {}).get(ms, math.nan)) for s, k in keys)
            lines.append(f"| {name if i == 0 else ''} | {ms:g} | {cells} |")
    return "\n".join(lines)


def shift_markdown(rows: list[dict[str, Any]]) -> str:
    """The every-frame runs' ATE [cm] at each stamp shift, and the shift of the least."""
    lines = [
        "| sequence | localizer | "
        + " | ".join(f"{ms:+d} ms" for ms in SHIFTS_MS)
        + " | least at |",
        "| --- | --- |" + " ---: |" * (len(SHIFTS_MS) + 1),
    ]
    previous = None
    for row in rows:
        if row["skip"] != 1:
            continue
        first = row["sequence"] != previous
        previous = row["sequence"]
        ates = row["ate_shifted"]
        finite = {ms: v for ms, v in ates.items() if math.isfinite(v)}
        least = f"{min(finite, key=finite.__getitem__):+d} ms" if finite else "n/a"
        lines.append(
            f"| {row['sequence'] if first else ''} | {row['localizer']} | "
            + " | ".join(_cm(ates[ms]) for ms in SHIFTS_MS)
            + f" | {least} |"
        )
    return "\n".join(lines)


def evo_score(gt_file: Path, est_file: Path) -> tuple[float, float]:
    """``(ATE, RPE)`` [m] from evo's own reading of the two TUM files (NaN when evo cannot).

    ATE as ``evo_ape tum GT EST -a``. evo 1.38's RPE has no delta in seconds, so the pairs 1 s
    apart are chosen here (from the first matched pose on, each pair ending at the first pose
    at least 1 s after its start) and evo's RPE over 1 frame runs on the poses of that chain.
    """
    import copy
    import logging

    import numpy as np
    from evo import EvoException
    from evo.core import metrics, sync
    from evo.tools import file_interface

    logging.getLogger("evo").setLevel(logging.WARNING)
    try:
        ref = file_interface.read_tum_trajectory_file(str(gt_file))
        est = file_interface.read_tum_trajectory_file(str(est_file))
        ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
        est = copy.deepcopy(est)
        est.align(ref, correct_scale=False)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        ate = float(ape.get_statistic(metrics.StatisticsType.rmse))
    except EvoException:  # too few poses matched
        return math.nan, math.nan
    chain = [0]
    for j, t in enumerate(est.timestamps):
        if t >= est.timestamps[chain[-1]] + RPE_DELTA_S:
            chain.append(j)
    if len(chain) < 2:
        return ate, math.nan
    ref.reduce_to_ids(np.array(chain))
    est.reduce_to_ids(np.array(chain))
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1, metrics.Unit.frames)
    rpe.process_data((ref, est))
    return ate, float(rpe.get_statistic(metrics.StatisticsType.rmse))


def run_vico(
    folder: Path, name: str, progress: Callable[[], None], config: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One vico localizer on one folder (its default config, or ``config``): estimates and timing."""
    from vico.datasets.logs import open_log
    from vico.localizers import LocalizerContext, ReportFrame, build_localizer
    from vico.replay.pipeline import first_frame_stamp, pose_at, run_localizer

    with open_log(folder) as log:
        reference = log.ground_truth()
        assert reference is not None, f"{folder}: no ground truth"
        localizer = build_localizer(name, config or {}, LocalizerContext.from_log(log))
        initial = None
        if localizer.reports_in is ReportFrame.ODOMETRY:
            stamp = first_frame_stamp(log)
            initial = pose_at(reference, stamp) if stamp is not None else None
        run = run_localizer(log, localizer, initial=initial, progress=lambda _: progress())
    return {
        "reference": reference,
        "estimates": run.estimates,
        "frames": run.frames,
        "wall_seconds": run.wall_seconds,
        "failed_pairs": None,
    }


def run_peer(
    folder: Path, progress: Callable[[], None], depth_time_offset_s: float | None = 0.0
) -> dict[str, Any]:
    """Stock Open3D frame to frame on one folder, its poses as TRACKING estimates; colour and
    depth paired by the stamps as recorded (``depth_time_offset_s`` 0, as TUM's ``associate.py``
    pairs them) or, with ``None``, as vico pairs them."""
    from peers import open3d_frame_to_frame

    from vico.datasets.logs import open_log
    from vico.datasets.types import PoseEstimate, Status
    from vico.replay.pipeline import first_frame_stamp, pose_at

    with open_log(folder) as log:
        reference = log.ground_truth()
        assert reference is not None, f"{folder}: no ground truth"
        stamp = first_frame_stamp(log)
        initial = pose_at(reference, stamp).T_world_cam if stamp is not None else None
    poses = open3d_frame_to_frame(
        folder, initial=initial, progress=progress, depth_time_offset_s=depth_time_offset_s
    )
    return {
        "reference": reference,
        "estimates": [PoseEstimate(s, T, None, Status.TRACKING) for s, T in poses],
        "frames": len(poses),
        "wall_seconds": poses.wall_seconds,
        "failed_pairs": poses.failures,
        "pairs": poses.pairs,
        "threads": poses.threads,
    }


def depth_timing(folders: list[Path]) -> str:
    """A sentence on when each folder's depth images were exposed, as vico measures it."""
    from vico.datasets.logs import open_log

    parts = []
    for folder in folders:
        with open_log(folder) as log:
            sync = log.depth_sync()
        parts.append(f"{short_name(folder)} {sync.offset_s * 1e3:.1f} ms ({sync.source})")
    return (
        "vico pairs each colour image with the depth image exposed with it: depth stamps lag "
        "the exposure, by " + "; ".join(parts) + " (`vico inspect`'s `depth timing`)."
    )


def write_estimates(path: Path, estimates: list[Any]) -> None:
    from vico.datasets.types import Trajectory

    Trajectory.from_estimates(estimates).write_tum(path)


def _gap(a: float, b: float) -> float:
    """``|a - b|``, 0 when both are n/a, infinite when only one is."""
    if math.isnan(a) and math.isnan(b):
        return 0.0
    if math.isnan(a) or math.isnan(b):
        return math.inf
    return abs(a - b)


def _cm(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{100 * value:.2f}"


def _pct(value: float) -> str:
    return f"{100 * value:.0f}"


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| sequence | frames | localizer | ATE [cm] | RPE 1 s [cm] | tracked [%] | predicted [%] | frames/s |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    previous = None
    for row in rows:
        seq = f"{row['sequence']} every {row['skip']}" if row["skip"] > 1 else row["sequence"]
        first = seq != previous
        previous = seq
        label = row["localizer"]
        if row["failed_pairs"] is not None:
            label += f" ({row['failed_pairs']} of {row['pairs']} pairs failed)"
        lines.append(
            f"| {seq if first else ''} | {row['frames']} | {label} | {_cm(row['ate'])} | "
            f"{_cm(row['rpe'])} | {_pct(row['tracked'])} | {_pct(row['predicted'])} | "
            f"{row['fps']:.1f} |"
        )
    return "\n".join(lines)


@contextmanager
def progress_bar(total_runs: int) -> Iterator[Any]:
    """A rich progress bar on stderr: runs done, frames of the current run."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    progress = Progress(
        TextColumn("[bold]real logs"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[current]}"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    with progress:
        yield progress, progress.add_task("runs", total=total_runs, current="")


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA, help="folder of TUM RGB-D folders")
    parser.add_argument(
        "--localizers", default=",".join(LOCALIZERS), help="comma-separated vico localizers"
    )
    parser.add_argument("--skips", default="1,2,3", help="comma-separated frame skips k")
    parser.add_argument("--out", type=Path, default=OUT, help="folder for estimates and rows")
    parser.add_argument("--no-peer", action="store_true", help="leave stock Open3D out")
    parser.add_argument(
        "--no-readout-sweep",
        action="store_true",
        help="leave out orb-vo's runs at other rolling-shutter readouts",
    )
    parser.add_argument(
        "--write-results", action="store_true", help="replace the section of RESULTS.md"
    )
    args = parser.parse_args()
    sys.path.insert(0, str(HERE))
    names = [n for n in args.localizers.split(",") if n]
    skips = [int(k) for k in args.skips.split(",") if k]
    if any(k < 1 for k in skips):
        parser.error("--skips must be positive")
    folders = tum_folders(args.data)
    if not folders:
        parser.error(f"no TUM RGB-D folder (with an rgb.txt) under {args.data}")
    labels = names + ([] if args.no_peer else [PEER])
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join([".venv/bin/python", "benchmarks/real_logs.py", *sys.argv[1:]])
    print(f"$ {command}", flush=True)

    from peers import check_same_input

    for folder in folders:
        compared, same = check_same_input(folder)
        print(
            f"{folder.name}: the peer's RGBD images equal those from the PNG files "
            f"(o3d.io.read_image, depth_scale 5000) on {same} of {compared} frames",
            flush=True,
        )
        if same != compared:
            return 1

    timing = depth_timing(folders)
    print(timing, flush=True)
    rows: list[dict[str, Any]] = []
    evo_checks: list[tuple[str, float, float, float, float]] = []
    sweep: dict[tuple[str, str, int], dict[float, float]] = {}
    t_start = time.perf_counter()
    with (
        tempfile.TemporaryDirectory(prefix="vico-real-logs-") as tmp,
        progress_bar(len(folders) * len(skips) * (len(labels) + (PEER in labels))) as (bar, task),
    ):
        for folder in folders:
            for k in skips:
                copy = folder if k == 1 else skipped_copy(folder, k, Path(tmp))
                for label in labels + ([PEER_VICO_TIMING] if PEER in labels else []):
                    tag = f"{short_name(folder)} every {k}: {label}"
                    bar.update(task, current=tag)
                    frame_task = bar.add_task("frames", total=None, current="frames")

                    def tick(frame_task: Any = frame_task) -> None:
                        bar.advance(frame_task)

                    t0 = time.perf_counter()
                    if label == PEER:
                        result = run_peer(copy, tick)
                    elif label == PEER_VICO_TIMING:
                        result = run_peer(copy, tick, None)
                    else:
                        result = run_vico(copy, label, tick)
                    bar.remove_task(frame_task)
                    ate, rpe, rpe_pairs = score(result["reference"], result["estimates"])
                    tracked, predicted = shares(result["estimates"])
                    ate_shifted = (
                        shifted_ates(result["reference"], result["estimates"]) if k == 1 else {}
                    )
                    slug = re.sub(r"[^A-Za-z0-9.-]+", "_", label).strip("_")
                    est_file = args.out / f"{copy.name}--{slug}.tum"
                    write_estimates(est_file, result["estimates"])
                    evo_ate, evo_rpe = evo_score(folder / "groundtruth.txt", est_file)
                    evo_checks.append((tag, ate, evo_ate, rpe, evo_rpe))
                    frames = result["frames"]
                    wall = result["wall_seconds"]
                    rows.append(
                        {
                            "sequence": short_name(folder),
                            "skip": k,
                            "localizer": label,
                            "frames": frames,
                            "ate": ate,
                            "rpe": rpe,
                            "rpe_pairs": rpe_pairs,
                            "tracked": tracked,
                            "predicted": predicted,
                            "fps": frames / wall if wall > 0 else math.nan,
                            "wall_seconds": wall,
                            "failed_pairs": result["failed_pairs"],
                            "pairs": result.get("pairs"),
                            "evo_ate": evo_ate,
                            "evo_rpe": evo_rpe,
                            "estimates": est_file.name,
                            "ate_shifted": ate_shifted,
                        }
                    )
                    print(
                        f"{tag}: {frames} frames, ATE {_cm(ate)} cm, RPE {_cm(rpe)} cm, "
                        f"{time.perf_counter() - t0:.1f} s",
                        file=sys.stderr,
                        flush=True,
                    )
                    bar.advance(task)
                for name, fields in READOUT_FIELDS.items():
                    if name not in names or args.no_readout_sweep:
                        continue
                    sweep[(name, short_name(folder), k)] = {}
                    for ms in READOUTS_MS:
                        bar.update(
                            task, current=f"{short_name(folder)} every {k}: {name} {ms:g} ms"
                        )
                        config = dict.fromkeys(fields, ms)
                        result = run_vico(copy, name, lambda: None, config)
                        ate, _, _ = score(result["reference"], result["estimates"])
                        sweep[(name, short_name(folder), k)][ms] = ate
    seconds = time.perf_counter() - t_start

    table = markdown(rows)
    shifts = shift_markdown(rows)
    worst_ate = max((_gap(a, b) for _, a, b, _, _ in evo_checks), default=0.0)
    worst_rpe = max((_gap(a, b) for _, _, _, a, b in evo_checks), default=0.0)
    first = next((c for c in evo_checks if math.isfinite(c[1])), evo_checks[0])
    agree = worst_ate <= EVO_TOLERANCE_M and worst_rpe <= EVO_TOLERANCE_M
    evo_lines = [
        f"evo cross-check ({first[0]}): ATE vico {first[1]:.9f} m, evo {first[2]:.9f} m; "
        f"RPE 1 s vico {first[3]:.9f} m, evo {first[4]:.9f} m",
        f"evo cross-check over all {len(evo_checks)} runs: largest |vico - evo| ATE {worst_ate:.2e} m, "
        f"RPE {worst_rpe:.2e} m: {'agree' if agree else 'DISAGREE'} (tolerance {EVO_TOLERANCE_M:g} m)",
    ]
    print(table)
    print()
    print(shifts)
    print()
    readouts = readout_markdown(sweep) if sweep else ""
    if readouts:
        print(readouts)
        print()
    print("\n".join(evo_lines))
    print(f"{len(rows)} runs in {seconds:.0f} s; estimates and rows in {args.out}")
    (args.out / "rows.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    (args.out / "table.md").write_text(table + "\n")

    if args.write_results:
        from results_md import update_section

        body = (
            "## Real recordings (TUM RGB-D)\n\n"
            f"`{command}` ({seconds:.0f} s)\n\n"
            "Kinect v1 recordings with motion-capture ground truth (`freiburg1` preset "
            "intrinsics); `every k`: every k-th colour frame with the depth image exposed with "
            "it, at its stamp as recorded (a k times slower camera). Default configs, started "
            "at the true first pose; "
            "`stock Open3D (frame to frame)` is Open3D's tutorial hybrid RGB-D odometry chained "
            "from each frame to the next (`benchmarks/peers.py`; a failed pair keeps the previous "
            "pose; like the tutorial it ignores the lens distortion, which vico's localizers "
            "undo) pairs colour and depth by the stamps as recorded, as TUM's `associate.py` "
            "does; `stock Open3D, vico's depth timing` is the same on the pairs vico makes. "
            + timing
            + " ATE: RMS position error after an SE(3) alignment; RPE: RMS translation error "
            "over pairs 1 s apart; tracked / predicted: shares of the frames; frames/s: the whole "
            "loop, reading and decoding included (Open3D and KISS-ICP on 1 thread, vico's and the "
            "peer's alike). "
            "p2plane and kiss-icp read depth only, so they also get the depth images that have no "
            "colour partner.\n\n"
            + table
            + "\n\n"
            + "\n".join(f"- {line}" for line in evo_lines)
            + "\n\nThe every-frame runs' ATE [cm] with the estimates' stamps moved by a few "
            "milliseconds (`vico evaluate GT EST --align se3 --t-offset S`): where every "
            "localizer is best at the same shift, the image stamps and the motion capture's "
            "clock disagree by about that much, an error in the recording that no localizer "
            "can remove. The table above scores the stamps as recorded.\n\n" + shifts
        )
        if readouts:
            body += (
                "\n\nThe ATE [cm] of the localizers that correct rolling shutters with other "
                "readouts (orb-vo: the colour camera's, `--localizer-set orb-vo.readout_ms=MS`; "
                "rgbd-odometry: the colour and the depth camera's, `readout_ms` and "
                "`depth_readout_ms` set together; the table above uses the folders' 28 ms, a "
                "Kinect v1's; 0 is a global shutter, 33 the whole frame period):\n\n" + readouts
            )
        update_section("real_logs", body)
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
