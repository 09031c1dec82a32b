"""Real recording layouts: localizer accuracy on a synthetic log rewritten as realsense-ros, Azure Kinect and librealsense bags.

A ``handheld`` log (320x240, 6 s by default) is generated into a temporary folder and rewritten
by ``tests/layout_fixtures.py`` in each layout and container below (realsense-ros at its
default settings: depth in its own optical frame at 256x192 with a wider field of view,
rendered anew and registered by vico with the ``/tf_static`` extrinsic, accelerometer and
gyroscope as two topics at 250 and 400 Hz, Vicon ground truth at 100 Hz; the Azure Kinect
driver: bgra8 colour, depth registered by the driver, one IMU topic; the librealsense recorder:
the realsense-ros streams in its own topics, float32 calibration, ground truth in a TUM file
beside the bag). Every log, the original and each fixture, goes through the real ``vico
replay`` command (a subprocess, end to end, the fixtures with ``--markers``: a real bag carries
no marker map, and ``--ground-truth`` where the bag holds none) for each localizer; the table
gives the ATE (translation RMSE after the default alignment, from metrics.json) of the original
and the fixture, their ratio, and the localizer's frames/s on both.

    .venv/bin/python benchmarks/layout_fixtures.py [--size 320x240] [--duration 6]
        [--localizers p2plane,marker-ekf-imu] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
TESTS = HERE.parent / "tests"

#: (layout, container) of every fixture
CASES = [
    ("realsense-ros", "bag1"),
    ("realsense-ros", "bag2-sqlite3"),
    ("azure-kinect", "bag2-mcap"),
    ("librealsense", "bag1"),
]


def vico_command() -> list[str]:
    script = Path(sys.executable).with_name("vico")
    if script.exists():
        return [str(script)]
    found = shutil.which("vico")
    if found is None:
        msg = "the vico command is not installed (make .venv/.installed)"
        raise SystemExit(msg)
    return [found]


def replay(path: Path, localizer: str, out: Path, args: list[str]) -> dict[str, Any]:
    """``vico replay`` in a subprocess; the run's metrics.json and its wall time."""
    cmd = [*vico_command(), "replay", str(path), "--localizer", localizer]
    cmd += ["--out", str(out), "--quiet", "--no-mcap", *args]
    started = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        msg = f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}"
        raise SystemExit(msg)
    (metrics,) = out.glob(f"*/{localizer}/metrics.json")
    result: dict[str, Any] = json.loads(metrics.read_text())
    result["wall_s"] = wall
    return result


def ate_cm(metrics: dict[str, Any]) -> float:
    return 100.0 * float(metrics["ape"]["trans_part"]["rmse"])


def fps(metrics: dict[str, Any]) -> float:
    return float(metrics["timing"]["fps"])


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--size", default="320x240", help="colour size WxH")
    parser.add_argument("--duration", type=float, default=6.0, help="log length [s]")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--localizers", default="p2plane,marker-ekf-imu")
    parser.add_argument("--keep", type=Path, default=None, help="keep the logs in this folder")
    parser.add_argument(
        "--no-write", action="store_true", help="do not update benchmarks/RESULTS.md"
    )
    args = parser.parse_args()
    sys.path.insert(0, str(TESTS))
    sys.path.append(str(Path(__file__).resolve().parent))  # results_md, after the tests' modules
    from layout_fixtures import read_original, small_log, write_layout

    width, height = (int(v) for v in args.size.lower().split("x"))
    localizers = [n for n in args.localizers.split(",") if n]
    with tempfile.TemporaryDirectory(prefix="vico-layouts-") as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        path = small_log(
            folder / "original.mcap",
            seed=args.seed,
            duration_s=args.duration,
            width=width,
            height=height,
        )
        original = read_original(path)
        print(
            f"original: {path.name}, {len(original.stamps_ns)} frames ({time.perf_counter() - t0:.1f} s)"
        )
        fixtures = []
        for layout, container in CASES:
            t0 = time.perf_counter()
            fx = write_layout(layout, original, folder / "fixtures", container)
            fixtures.append(fx)
            print(f"fixture: {fx.path.name} ({time.perf_counter() - t0:.1f} s)")
        rows = []
        for localizer in localizers:
            ref = replay(path, localizer, folder / "results" / "original", [])
            print(f"replayed original / {localizer} ({ref['wall_s']:.1f} s)")
            for fx in fixtures:
                out = folder / "results" / f"{fx.layout}-{fx.container}"
                m = replay(fx.path, localizer, out, fx.replay_args())
                print(f"replayed {fx.path.name} / {localizer} ({m['wall_s']:.1f} s)")
                rows.append((fx.layout, fx.container, localizer, ref, m))
        print()
        print(
            f"{width}x{height}, {args.duration:g} s handheld (seed {args.seed}), "
            f"{len(original.stamps_ns)} frames; ATE = translation RMSE after the default "
            "alignment (metrics.json)"
        )
        print()
        header = (
            "| layout | container | localizer | ATE original [cm] | ATE fixture [cm] | ratio "
            "| frames/s original | frames/s fixture |"
        )
        table = [header, "|---|---|---|---:|---:|---:|---:|---:|"]
        for layout, container, localizer, ref, m in rows:
            a, b = ate_cm(ref), ate_cm(m)
            table.append(
                f"| {layout} | {container} | {localizer} | {a:.3f} | {b:.3f} | {b / a:.2f} "
                f"| {fps(ref):.1f} | {fps(m):.1f} |"
            )
        print("\n".join(table))
        if not args.no_write:
            from results_md import update_section

            body = [
                "## Recording layouts rewritten from a synthetic log (`benchmarks/layout_fixtures.py`)",
                "",
                f"A {width}x{height}, {args.duration:g} s `handheld` log (seed {args.seed}, "
                f"{len(original.stamps_ns)} frames) rewritten with rosbags' writers as a realsense-ros "
                "recording at its default settings (depth rendered anew from its own optical frame at "
                "another size and field of view, accel and gyro as two topics at 250 / 400 Hz, extrinsics "
                "only on /tf_static, Vicon TransformStamped ground truth), the Azure Kinect ROS driver "
                "layout and a librealsense recorder bag; each replayed with no flags by `vico replay` "
                "(a fresh process). Target: fixture ATE within 1.5x (+5 mm) of the original's.",
                "",
                *table,
                "",
                f"`.venv/bin/python benchmarks/layout_fixtures.py --size {width}x{height} "
                f"--duration {args.duration:g}`",
            ]
            update_section("layout_fixtures", "\n".join(body))


if __name__ == "__main__":
    main()
