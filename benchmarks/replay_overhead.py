"""What the replay pipeline adds to a localizer's own time, and the benchmark grid's speed-up with 2 workers.

1. Overhead: a 640x480 log is decoded into memory once; the localizer alone is timed on
   those frames (its ``update_imu``/``update_frame`` calls only). Then ``vico replay`` runs end
   to end on the same log (reading, localizer, evaluation, the TA controller on the estimates
   and on the ground truth, every output file and the HTML report). Target (issue 8): the
   pipeline adds at most 15 % to the localizer's time. Beside it, the floor no pipeline can go
   under: a bare ``mcap`` iteration of the same file's messages (decompression only, nothing
   decoded), as a fraction of the localizer's time.
2. Grid: the ``vico benchmark`` command (a fresh process each time, as users run it) on 2 logs
   x every localizer with ``--jobs 1`` and ``--jobs 2``. Target: at least 1.7x with 2 workers on
   this 2-core machine. One worker lets OpenCV use every core (ArUco and ORB detection run in
   its thread pool); two workers get one core each. So the speed-up is also given against one
   worker held to one core (``OPENCV_FOR_THREADS_NUM=1``): how well the workers themselves scale.

    .venv/bin/python benchmarks/replay_overhead.py [--seconds 20] [--localizers marker-ekf,p2plane]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CACHE = HERE / "out"


def cached_log(scenario: str, seconds: float, size: tuple[int, int]) -> Path:
    from vico.datasets.generate import GenerateOptions, generate_log

    CACHE.mkdir(exist_ok=True)
    path = CACHE / f"{scenario}-{seconds:g}s-{size[0]}x{size[1]}.mcap"
    if not path.exists():
        print(f"generating {path.name} ...", flush=True)
        generate_log(
            path,
            GenerateOptions(
                scenario=scenario, seed=0, duration_s=seconds, width=size[0], height=size[1]
            ),
        )
    return path


def localizer_alone(log_path: Path, name: str) -> tuple[float, int]:
    """Seconds inside the localizer's calls on frames decoded beforehand, and the frame count."""
    from vico.datasets.logs import open_log
    from vico.datasets.memory import retained_heap
    from vico.datasets.types import ImuSample
    from vico.localizers import build_localizer
    from vico.localizers.base import LocalizerContext, Need, ReportFrame
    from vico.replay.pipeline import first_frame_stamp, pose_at

    with open_log(log_path) as log:
        context = LocalizerContext.from_log(log)
        localizer = build_localizer(name, {}, context)
        needs = localizer.needs
        events = list(
            log.events(rgb=Need.RGB in needs, depth=Need.DEPTH in needs, imu=Need.IMU in needs)
        )
        initial = None
        if localizer.reports_in is ReportFrame.ODOMETRY:
            gt = log.ground_truth()
            stamp = first_frame_stamp(log)
            initial = pose_at(gt, stamp) if gt is not None and stamp is not None else None
    localizer.reset(initial)
    frames = 0
    with retained_heap():  # the allocator setting the pipeline's reading loop runs under
        t0 = time.perf_counter()
        for event in events:
            if isinstance(event, ImuSample):
                localizer.update_imu(event)
            else:
                localizer.update_frame(event)
                frames += 1
        return time.perf_counter() - t0, frames


def pipeline(log_path: Path, name: str) -> tuple[float, dict[str, float]]:
    from vico.replay.run import ReplayOptions, replay

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = replay(log_path, tmp, ReplayOptions(localizer=name, controller="ta"))
        return time.perf_counter() - t0, result.seconds


def bare_read(log_path: Path) -> float:
    """Seconds of a bare ``mcap`` iteration over every message of the file (nothing decoded)."""
    from mcap.reader import make_reader

    t0 = time.perf_counter()
    with log_path.open("rb") as handle:
        for _ in make_reader(handle).iter_messages():
            pass
    return time.perf_counter() - t0


def grid(logs: list[Path], names: list[str], jobs: int, one_core: bool = False) -> float:
    """Wall seconds of ``vico benchmark LOGS --localizers NAMES --jobs JOBS`` in a fresh process."""
    vico = Path(sys.executable).with_name("vico")
    with tempfile.TemporaryDirectory() as tmp:
        command = [str(vico), "benchmark", *map(str, logs), "--localizers", ",".join(names)]
        command += ["--jobs", str(jobs), "--out", str(Path(tmp) / "b"), "--quiet"]
        t0 = time.perf_counter()
        env = dict(os.environ, OPENCV_FOR_THREADS_NUM="1") if one_core else None
        done = subprocess.run(command, capture_output=True, text=True, check=False, env=env)
        elapsed = time.perf_counter() - t0
        if done.returncode != 0:
            print(f"  vico benchmark --jobs {jobs} failed: {done.stderr.strip()}", file=sys.stderr)
        return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=20.0, help="length of the overhead log [s]"
    )
    parser.add_argument(
        "--localizers",
        default="marker-ekf,marker-ekf-imu,p2plane",
        help="localizers for the overhead",
    )
    parser.add_argument(
        "--grid-seconds", type=float, default=20.0, help="length of each grid log [s]"
    )
    parser.add_argument(
        "--no-write", action="store_true", help="do not update benchmarks/RESULTS.md"
    )
    args = parser.parse_args()
    log = cached_log("handheld", args.seconds, (640, 480))
    rows = []
    floor = min(bare_read(log) for _ in range(3))
    for name in [n.strip() for n in args.localizers.split(",") if n.strip()]:
        alone, frames = localizer_alone(log, name)
        total, stages = pipeline(log, name)
        overhead = total / alone - 1.0
        rows.append((name, frames, alone, total, overhead, stages))
        stage_text = ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "total")
        print(
            f"{name:15s} {frames} frames  alone {alone:6.2f} s  replay {total:6.2f} s  overhead {overhead * 100:5.1f} %"
            f"  (bare mcap read {floor / alone * 100:.0f} % of alone; {stage_text})",
            flush=True,
        )
    grid_logs = [
        cached_log(s, args.grid_seconds, (640, 480)) for s in ("handheld", "marker-dropout")
    ]
    from vico.localizers import available

    grid_names = sorted(available())
    one = grid(grid_logs, grid_names, 1)
    single = grid(grid_logs, grid_names, 1, one_core=True)
    two = grid(grid_logs, grid_names, 2)
    print(
        f"grid 2 logs x {len(grid_names)} localizers: --jobs 1 {one:.1f} s "
        f"(one core per cell: {single:.1f} s), --jobs 2 {two:.1f} s, "
        f"speed-up {one / two:.2f}x ({single / two:.2f}x against one core)",
        flush=True,
    )
    if not args.no_write:
        from results_md import update_section

        lines = [
            "## Replay overhead and benchmark grid (`benchmarks/replay_overhead.py`)",
            "",
            "`vico replay` end to end (reading, localizer, evaluation, TA controller on the estimates and on the",
            "ground truth, every output file, the HTML report) against the localizer alone on the same frames,",
            f"decoded beforehand; `handheld`, 640x480, {args.seconds:g} s. Target: at most +15 %. The floor: a bare",
            f"`mcap` iteration of the file's messages (decompression only, nothing decoded) takes {floor:.2f} s.",
            "",
            "| localizer | frames | localizer alone [s] | vico replay [s] | overhead | bare mcap read / alone | stages [s] |",
            "| --- | ---: | ---: | ---: | ---: | ---: | --- |",
        ]
        for name, frames, alone, total, overhead, stages in rows:
            stage_text = ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "total")
            lines.append(
                f"| {name} | {frames} | {alone:.2f} | {total:.2f} | {overhead * 100:+.1f} % | {floor / alone * 100:.0f} % | {stage_text} |"
            )
        lines += [
            "",
            f"`vico benchmark` (the command, a fresh process each) on 2 logs ({args.grid_seconds:g} s, 640x480) x {', '.join(grid_names)}:",
            f"`--jobs 1` {one:.1f} s, `--jobs 2` {two:.1f} s, speed-up **{one / two:.2f}x** (target >= 1.7x). One worker lets OpenCV's",
            f"thread pool use both cores (ArUco, ORB); held to one core (`OPENCV_FOR_THREADS_NUM=1`) `--jobs 1` takes {single:.1f} s,",
            f"so the two workers scale **{single / two:.2f}x** over one.",
        ]
        update_section("replay_overhead", "\n".join(lines))
    shutil.rmtree(CACHE / "tmp", ignore_errors=True)


if __name__ == "__main__":
    main()
