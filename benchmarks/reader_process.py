"""What reading costs a localizer, in the localizer's thread and in a reader process.

For each (log, localizer): the localizer alone on its events decoded beforehand (its calls
only), then ``run_localizer`` with ``reader="thread"`` (decoding in the localizer's thread; the
MCAP reader decompresses chunks in a worker thread) and with ``reader="process"`` (decoding in
a child process, frames handed over through shared memory); wall seconds, best of ``--repeat``
interleaved runs, and each one's overhead over the localizer alone. ``reader="auto"`` picks
the process where :meth:`Log.decoding_is_heavy` (PNG / JPEG images, depth registration,
compressed MCAP chunks).

    .venv/bin/python benchmarks/reader_process.py [--repeat 3] [--mcap PATH] [--tum FOLDER]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
TUM = HERE.parents[1] / "shared" / "data" / "tum" / "rgbd_dataset_freiburg1_xyz_first150"


def _decode_until_stopped(path: str, streams: dict[str, bool], stop: Any) -> None:
    """A child that reads and decodes the log over and over, discarding the events."""
    from vico.datasets.logs import open_log

    with open_log(Path(path)) as log:
        while not stop.is_set():
            for _ in log.events(**streams):
                if stop.is_set():
                    return


def alone_beside_a_decoder(
    localizer: Any, initial: Any, events: list[Any], path: Path, streams: dict[str, bool]
) -> float:
    """Seconds of the localizer alone on decoded events while another process decodes the log
    flat out: what sharing the two cores with decoding costs, with no hand-over at all."""
    import multiprocessing as mp

    from vico.datasets.types import RGBDFrame

    ctx = mp.get_context("fork")
    stop = ctx.Event()
    child = ctx.Process(target=_decode_until_stopped, args=(str(path), streams, stop), daemon=True)
    child.start()
    try:
        time.sleep(0.5)  # let it reach the steady state
        localizer.reset(initial)
        t0 = time.perf_counter()
        for e in events:
            if isinstance(e, RGBDFrame):
                localizer.update_frame(e)
            else:
                localizer.update_imu(e)
        return time.perf_counter() - t0
    finally:
        stop.set()
        child.join(timeout=10)
        if child.is_alive():
            child.kill()


def measure(path: Path, name: str, repeat: int) -> dict[str, Any]:
    from vico.datasets.logs import open_log
    from vico.datasets.types import RGBDFrame
    from vico.localizers import build_localizer
    from vico.localizers.base import LocalizerContext, Need
    from vico.replay.pipeline import first_frame_stamp, pose_at, run_localizer

    with open_log(path) as log:
        localizer = build_localizer(name, {}, LocalizerContext.from_log(log))
        truth = log.ground_truth()
        stamp = first_frame_stamp(log)
        assert truth is not None
        assert stamp is not None
        initial = pose_at(truth, stamp)
        needs = localizer.needs
        events = list(
            log.events(rgb=Need.RGB in needs, depth=Need.DEPTH in needs, imu=Need.IMU in needs)
        )
        best = {"alone": math.inf, "busy": math.inf, "thread": math.inf, "process": math.inf}
        streams = {
            "rgb": Need.RGB in needs,
            "depth": Need.DEPTH in needs,
            "imu": Need.IMU in needs,
        }
        for _ in range(repeat):
            best["busy"] = min(
                best["busy"], alone_beside_a_decoder(localizer, initial, events, path, streams)
            )
            localizer.reset(initial)
            t0 = time.perf_counter()
            for e in events:
                if isinstance(e, RGBDFrame):
                    localizer.update_frame(e)
                else:
                    localizer.update_imu(e)
            best["alone"] = min(best["alone"], time.perf_counter() - t0)
            for reader in ("thread", "process"):
                run = run_localizer(log, localizer, initial=initial, reader=reader)
                best[reader] = min(best[reader], run.wall_seconds)
        frames = sum(isinstance(e, RGBDFrame) for e in events)
        return {
            "log": path.name,
            "localizer": name,
            "frames": frames,
            "heavy": log.decoding_is_heavy(),  # run_localizer's auto on 2 cores
            **best,
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--mcap", type=Path, default=None, help="a 640x480 MCAP (default: generated)"
    )
    parser.add_argument("--tum", type=Path, default=TUM, help="a TUM RGB-D folder")
    parser.add_argument(
        "--no-write", action="store_true", help="do not update benchmarks/RESULTS.md"
    )
    args = parser.parse_args()
    from vico.replay.opencv_pool import sleep_when_idle

    # OpenCV's pool as `vico replay` runs it (sleeping between jobs, set before cv2 is
    # imported), in every column: the reader, thread or process, gets the pool's idle time
    sleep_when_idle()
    sys.path.insert(0, str(HERE))
    from replay_overhead import cached_log

    mcap = args.mcap or cached_log("handheld", 10.0, (640, 480))
    cases = [(mcap, n) for n in ("marker-ekf-imu", "marker", "p2plane")]
    if args.tum.is_dir():
        cases += [(args.tum, n) for n in ("orb-vo", "p2plane", "rgbd-odometry")]
    rows = []
    for path, name in cases:
        r = measure(path, name, args.repeat)
        rows.append(r)
        print(
            f"{r['log']:40s} {name:15s} alone {r['alone']:6.2f} s  beside a decoder "
            f"{r['busy']:6.2f} s (+{100 * (r['busy'] / r['alone'] - 1):5.1f} %)  thread {r['thread']:6.2f} s "
            f"(+{100 * (r['thread'] / r['alone'] - 1):5.1f} %)  process {r['process']:6.2f} s "
            f"(+{100 * (r['process'] / r['alone'] - 1):5.1f} %)  auto: "
            f"{'process' if r['heavy'] else 'thread'}",
            flush=True,
        )
    if args.no_write:
        return
    from results_md import update_section

    lines = [
        "## Reading in the localizer's thread or in a reader process (`benchmarks/reader_process.py`)",
        "",
        "Wall seconds of the localizer alone on events decoded beforehand, and of `run_localizer` "
        "reading the log in the localizer's thread or in a child process that hands frames over "
        f"through shared memory; best of {args.repeat} interleaved runs, 2 cores, OpenCV's pool sleeping when idle as in `vico replay` (all columns). `auto` takes the "
        'process where decoding is heavy (PNG / JPEG, depth registration, compressed MCAP chunks). "Beside a decoder": the '
        "localizer alone on its decoded events while another process decodes the same log flat "
        "out, handing nothing over: what sharing the two cores with decoding costs by itself.",
        "",
        "| log | localizer | frames | alone [s] | alone beside a decoder [s] | thread [s] | process [s] | beside a decoder | thread overhead | process overhead | auto |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    lines.extend(
        f"| {r['log']} | {r['localizer']} | {r['frames']} | {r['alone']:.2f} | {r['busy']:.2f} "
        f"| {r['thread']:.2f} | {r['process']:.2f} | +{100 * (r['busy'] / r['alone'] - 1):.1f} % "
        f"| +{100 * (r['thread'] / r['alone'] - 1):.1f} % "
        f"| +{100 * (r['process'] / r['alone'] - 1):.1f} % "
        f"| {'process' if r['heavy'] else 'thread'} |"
        for r in rows
    )
    given = f" --mcap {args.mcap}" if args.mcap else ""
    lines += [
        "",
        f"`.venv/bin/python benchmarks/reader_process.py --repeat {args.repeat}{given}` "
        "(the MCAP: `handheld`, 640x480, 10 s, zstd chunks, as `vico generate` writes it)",
    ]
    update_section("reader_process", "\n".join(lines))


if __name__ == "__main__":
    main()
