"""What the replay pipeline adds to a localizer's own time, and the benchmark grid's speed-up with 2 workers.

1. Overhead: a 640x480 log is decoded into memory once; the localizer alone is timed on
   those frames (its ``update_imu``/``update_frame`` calls only). Then ``vico replay`` runs end
   to end on the same log (reading, localizer, evaluation, the TA controller on the estimates
   and on the ground truth, every output file and the HTML report). Target (issue 8): the
   pipeline adds at most 15 % to the localizer's time. CPU seconds (every thread) are measured
   beside the wall time: the localizer alone keeps more than one core busy (OpenCV's pool), and
   the replay adds decompression (the reader's thread), control and writing, so on N cores the
   replay cannot end before its CPU seconds / N; that bound, as an overhead, is reported too.
2. Grid: the ``vico benchmark`` command (a fresh process each time, as users run it) on 2 logs
   x every localizer with ``--jobs 1`` and ``--jobs 2``. Target: at least 1.7x with 2 workers on
   this 2-core machine. One worker lets OpenCV use every core (ArUco and ORB detection run in
   its thread pool); two workers get one core each. So the speed-up is also given against one
   worker held to one core (``OPENCV_FOR_THREADS_NUM=1``): how well the workers themselves scale,
   and with the ceiling N x (one worker's wall time) / (two workers' CPU seconds).

    .venv/bin/python benchmarks/replay_overhead.py [--seconds 20] [--localizers marker-ekf,p2plane]
"""

from __future__ import annotations

import argparse
import os
import resource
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


def localizer_alone(log_path: Path, name: str) -> tuple[float, float, int]:
    """Wall and CPU seconds (every thread) of the localizer's calls on frames decoded beforehand,
    and the frame count."""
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
        t0, c0 = time.perf_counter(), time.process_time()
        for event in events:
            if isinstance(event, ImuSample):
                localizer.update_imu(event)
            else:
                localizer.update_frame(event)
                frames += 1
        return time.perf_counter() - t0, time.process_time() - c0, frames


def pipeline(log_path: Path, name: str) -> tuple[float, float, dict[str, float]]:
    """Wall and CPU seconds (every thread) of one ``replay`` with the TA controller, and its stages."""
    from vico.replay.run import ReplayOptions, replay

    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        result = replay(log_path, tmp, ReplayOptions(localizer=name, controller="ta"))
        return time.perf_counter() - t0, time.process_time() - c0, result.seconds


def bare_read(log_path: Path) -> float:
    """CPU seconds of a bare ``mcap`` iteration over every message of the file (nothing decoded)."""
    from mcap.reader import make_reader

    c0 = time.process_time()
    with log_path.open("rb") as handle:
        for _ in make_reader(handle).iter_messages():
            pass
    return time.process_time() - c0


def grid(
    logs: list[Path], names: list[str], jobs: int, one_core: bool = False
) -> tuple[float, float]:
    """Wall and CPU seconds (the command and its workers) of ``vico benchmark LOGS --localizers
    NAMES --jobs JOBS`` in a fresh process."""
    vico = Path(sys.executable).with_name("vico")
    with tempfile.TemporaryDirectory() as tmp:
        command = [str(vico), "benchmark", *map(str, logs), "--localizers", ",".join(names)]
        command += ["--jobs", str(jobs), "--out", str(Path(tmp) / "b"), "--quiet"]
        env = dict(os.environ, OPENCV_FOR_THREADS_NUM="1") if one_core else None
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, check=False, env=env)
        elapsed = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if done.returncode != 0:
            print(f"  vico benchmark --jobs {jobs} failed: {done.stderr.strip()}", file=sys.stderr)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return elapsed, cpu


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
    cores = (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    )
    log = cached_log("handheld", args.seconds, (640, 480))
    rows = []
    decompress = min(bare_read(log) for _ in range(3))
    for name in [n.strip() for n in args.localizers.split(",") if n.strip()]:
        alone, alone_cpu, frames = localizer_alone(log, name)
        total, total_cpu, stages = pipeline(log, name)
        overhead = total / alone - 1.0
        bound = max(alone, total_cpu / cores) / alone - 1.0
        rows.append((name, frames, alone, alone_cpu, total, total_cpu, overhead, bound, stages))
        stage_text = ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "total")
        print(
            f"{name:15s} {frames} frames  alone {alone:6.2f} s ({alone_cpu / alone:.2f} cores)"
            f"  replay {total:6.2f} s (CPU {total_cpu:.2f} s)  overhead {overhead * 100:5.1f} %"
            f"  least its CPU allows on {cores} cores {bound * 100:5.1f} %  ({stage_text})",
            flush=True,
        )
    grid_logs = [
        cached_log(s, args.grid_seconds, (640, 480)) for s in ("handheld", "marker-dropout")
    ]
    from vico.localizers import available

    grid_names = sorted(available())
    one, one_cpu = grid(grid_logs, grid_names, 1)
    single, _ = grid(grid_logs, grid_names, 1, one_core=True)
    two, two_cpu = grid(grid_logs, grid_names, 2)
    ceiling = cores * one / two_cpu
    print(
        f"grid 2 logs x {len(grid_names)} localizers: --jobs 1 {one:.1f} s (CPU {one_cpu:.1f} s, "
        f"{one_cpu / one:.2f} cores; one core per cell: {single:.1f} s), --jobs 2 {two:.1f} s "
        f"(CPU {two_cpu:.1f} s), speed-up {one / two:.2f}x ({single / two:.2f}x against one core; "
        f"at most {ceiling:.2f}x with this CPU on {cores} cores)",
        flush=True,
    )
    if not args.no_write:
        from results_md import update_section

        lines = [
            "## Replay overhead and benchmark grid (`benchmarks/replay_overhead.py`)",
            "",
            "`vico replay` end to end (reading, localizer, evaluation, TA controller on the estimates and on the",
            "ground truth, every output file, the HTML report) against the localizer alone on the same frames,",
            f"decoded beforehand; `handheld`, 640x480, {args.seconds:g} s. Target: at most +15 %. CPU seconds count every",
            "thread: OpenCV runs ArUco detection on both cores and the MCAP reader decompresses in its own thread, so the",
            f"localizer alone already keeps more than one core busy. On {cores} cores no schedule of the replay's CPU work",
            "can end before (replay CPU) / cores: the last column is the overhead that bound leaves. Decompression alone",
            f"(a bare `mcap` iteration of the file) takes {decompress:.2f} s of CPU.",
            "",
            "| localizer | frames | alone [s] | alone cores | replay [s] | replay CPU [s] | overhead | least overhead the CPU allows | stages [s] |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
        ]
        for name, frames, alone, alone_cpu, total, total_cpu, overhead, bound, stages in rows:
            stage_text = ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "total")
            lines.append(
                f"| {name} | {frames} | {alone:.2f} | {alone_cpu / alone:.2f} | {total:.2f} | {total_cpu:.2f} "
                f"| {overhead * 100:+.1f} % | {bound * 100:+.1f} % | {stage_text} |"
            )
        lines += [
            "",
            f"`vico benchmark` (the command, a fresh process each) on 2 logs ({args.grid_seconds:g} s, 640x480) x {', '.join(grid_names)}:",
            f"`--jobs 1` {one:.1f} s (CPU {one_cpu:.1f} s: {one_cpu / one:.2f} cores busy on average), `--jobs 2` {two:.1f} s "
            f"(CPU {two_cpu:.1f} s), speed-up **{one / two:.2f}x** (target >= 1.7x).",
            f"Two workers cannot beat {cores} x (`--jobs 1` wall) / (`--jobs 2` CPU) = **{ceiling:.2f}x** on {cores} cores, because",
            "one worker already uses the second core (OpenCV's pool, the reader's decompression thread). Held to one",
            f"OpenCV thread (`OPENCV_FOR_THREADS_NUM=1`) `--jobs 1` takes {single:.1f} s, and two workers scale **{single / two:.2f}x** over it.",
        ]
        update_section("replay_overhead", "\n".join(lines))
    shutil.rmtree(CACHE / "tmp", ignore_errors=True)


if __name__ == "__main__":
    main()
