"""What the replay pipeline adds to a localizer's own time: per frame and fixed, end to end.

1. Per localizer, on two lengths of the same 640x480 zstd log (``handheld``, 5 s and 20 s):
   - **alone**: the log decoded into memory first, then the localizer's own calls timed
     (``update_imu``/``update_frame`` only), as ``benchmarks/localizer_speed.py`` does;
   - **replay**: the ``vico replay LOG --localizer NAME --law ta`` command in a fresh
     process, from process start to exit (reading, decoding, localizer, evaluation, the TA
     controller on the estimates and on the ground truth, every output file, the HTML report).
   The per-frame cost of each is the slope between the two lengths; the replay's **fixed cost**
   is its line's value at zero frames. Targets: per-frame overhead (replay slope over alone
   slope) <= 15 %; fixed cost <= 1.5 s; the ``timing.fps`` the replay records within 10 % of
   the localizer alone (frames over its time on the 20 s log).
2. ``vico --help`` and ``vico inspect LOG`` from process start to exit (target < 0.5 s).
3. ``--fixed-only``: the fixed cost measured directly, the replay of a 1 s log minus the
   localizer alone on its frames (its own section of RESULTS).
4. Grid (``--grid-only``: this alone, in its own section of RESULTS): the ``vico benchmark``
   command (a fresh process) on 2 logs x every localizer with
   ``--jobs 1`` and ``--jobs 2``. Target: at least 1.8x with 2 workers on 2 cores.

Each timed command runs ``--repeat`` times, the localizer alone and its replay back to back. The
table gives the best run of each command and, the figures to read on a shared host, every
repeat's figures from its own runs with their median ("paired").

    .venv/bin/python benchmarks/replay_overhead.py [--localizers marker-ekf,p2plane] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CACHE = HERE / "out"
VICO = Path(sys.executable).with_name("vico")
SECONDS = (5.0, 20.0)


def cached_log(scenario: str, seconds: float, size: tuple[int, int]) -> Path:
    from vico.datasets.sim.generate import GenerateOptions, generate_log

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
    """Wall seconds of the localizer's calls on events decoded beforehand, and the frame count."""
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


def command(args: list[str], *, check: bool = True) -> tuple[float, float, str]:
    """Wall and CPU seconds (the process and its children) of one command, start to exit, and
    what it printed; a failure stops the benchmark, or with ``check=False`` is printed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(args, capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        msg = f"{' '.join(args)} failed: {done.stderr.strip()}"
        if check:
            raise SystemExit(msg)
        print(f"  {msg}", file=sys.stderr)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return elapsed, cpu, done.stdout + done.stderr


def replay_command(
    log_path: Path, name: str, law: str = "ta"
) -> tuple[float, float, float | None, float]:
    """Wall time of ``vico replay`` (fresh process), its CPU seconds, ``timing.fps``, and the
    wall seconds of its localize loop (``timing.wall_seconds``: reading and the localizer,
    without the controller, the evaluation and the writing after it)."""
    with tempfile.TemporaryDirectory() as tmp:
        args = [str(VICO), "replay", str(log_path), "--localizer", name]
        args += ["--law", law, "--out", tmp, "--quiet"]
        wall, cpu, _ = command(args)
        metrics = json.loads(next(Path(tmp).glob("*/*/metrics.json")).read_text())
        timing = metrics.get("timing", {})
        return wall, cpu, timing.get("fps"), float(timing.get("wall_seconds", float("nan")))


#: Third-party packages a replay may import, the heavy ones (vico itself is not counted).
LIBRARIES = (
    "numpy", "cv2", "open3d", "kiss_icp", "pinocchio", "pyarrow", "jinja2", "zstandard",
    "lz4", "mcap", "rich", "typer", "yaml", "scipy", "pandas", "plotly",
)  # fmt: skip


def replay_libraries(log_path: Path, name: str) -> list[str]:
    """The packages of :data:`LIBRARIES` that ``vico replay LOG --localizer NAME`` imports (run
    in a fresh process through the CLI's entry point, on a short log)."""
    code = (
        "import sys, tempfile\n"
        "from vico.replay.cli import main\n"
        "with tempfile.TemporaryDirectory() as tmp:\n"
        "    sys.argv = ['vico', 'replay', sys.argv[1], '--localizer', sys.argv[2],"
        " '--law', 'ta', '--out', tmp, '--quiet']\n"
        "    try:\n"
        "        main()\n"
        "    except SystemExit as exc:\n"
        "        assert not exc.code, exc.code\n"
        f"print(' '.join(m for m in {LIBRARIES!r} if m in sys.modules), file=sys.stderr)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, str(log_path), name],
        capture_output=True,
        text=True,
        check=True,
    )
    return done.stderr.strip().splitlines()[-1].split()


def import_floor(libraries: list[str], repeat: int = 3) -> float:
    """Best wall time of a fresh interpreter that only imports ``libraries`` (Open3D the way
    vico imports it, without its viewer): what no replay that needs them can go below."""
    code = "from vico.datasets import open3d_import; open3d_import.install()\n"
    code += "".join(f"import {m}\n" for m in libraries)
    return best_command([sys.executable, "-c", code], repeat)


def best_command(args: list[str], repeat: int) -> float:
    return min(command(args)[0] for _ in range(repeat))


def grid(logs: list[Path], names: list[str], jobs: int) -> tuple[float, float, str]:
    """Wall and CPU seconds (the command and its workers) of ``vico benchmark LOGS --localizers
    NAMES --jobs JOBS`` in a fresh process, and the line it printed about its workers."""
    with tempfile.TemporaryDirectory() as tmp:
        args = [str(VICO), "benchmark", *map(str, logs), "--localizers", ",".join(names)]
        args += ["--jobs", str(jobs), "--out", str(Path(tmp) / "b")]
        elapsed, cpu, output = command(args, check=False)
        workers = next((line.strip() for line in output.splitlines() if "worker" in line), "")
        return elapsed, cpu, workers


def paired_figures(
    timed: list[list[tuple[float, int]]],
    replays: list[list[tuple[float, float, float | None, float]]],
    k: int,
) -> dict[str, float]:
    """Repeat ``k``'s per-frame overhead and fixed cost (the excess model: replay minus the
    localizer alone at each length) and its ``timing.fps`` against the localizer alone, from
    that repeat's runs only."""
    (a0, n0), (a1, n1) = timed[0][k], timed[1][k]
    r0, r1 = replays[0][k][0], replays[1][k][0]
    per_frame = ((r1 - a1) - (r0 - a0)) / (n1 - n0)
    fps = replays[1][k][2]
    return {
        "overhead": per_frame / (a1 / n1),
        "fixed": (r0 - a0) - per_frame * n0,
        "fps": (fps / (n1 / a1) - 1.0) if fps else float("nan"),
    }


def fixed_on_a_short_log(
    tiny: Path, names: list[str], repeat: int, cores: int, write: bool
) -> None:
    """The fixed cost measured directly: ``vico replay`` of a 1 s log minus the localizer alone
    on its frames, each repeat back to back (the 31 frames' own overhead is in it, a few ms)."""
    import statistics

    rows = []
    for name in names:
        excess = []
        frames = 0
        for _ in range(repeat):
            alone, frames = localizer_alone(tiny, name)
            excess.append(replay_command(tiny, name)[0] - alone)
        median = statistics.median(excess)
        rows.append((name, frames, median, min(excess), max(excess)))
        print(
            f"{name:15s} fixed cost on the 1 s log ({frames} frames): median {median:.2f} s"
            f" ({min(excess):.2f} .. {max(excess):.2f})",
            flush=True,
        )
    if write:
        from results_md import update_section

        lines = [
            "## Fixed cost of `vico replay`, measured on a 1 s log (`benchmarks/replay_overhead.py --fixed-only`)",
            "",
            f"`vico replay LOG --localizer NAME --law ta` (a fresh process, start to exit) on the {tiny.name} log, minus",
            f"the localizer alone on the same frames decoded beforehand; each repeat back to back, median (range) of {repeat},",
            f"{cores} cores. The frames' own overhead is in it (a few ms at 31 frames); 2 % of noise on the frames' part",
            "(at most 2 s here) moves it by 0.04 s, against about 0.8 s for the intercept of the 5 s / 20 s line of",
            "rgbd-odometry; the ranges show the rest of the host's noise. Target <= 1.5 s.",
            "",
            "| localizer | frames | fixed cost [s], median | range [s] |",
            "| --- | ---: | ---: | --- |",
        ]
        lines += [f"| {n} | {f} | {m:.2f} | {lo:.2f} .. {hi:.2f} |" for n, f, m, lo, hi in rows]
        lines += ["", f"`.venv/bin/python benchmarks/replay_overhead.py {' '.join(sys.argv[1:])}`"]
        update_section("replay_fixed_cost", "\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--localizers",
        default="marker,marker-ekf,marker-ekf-imu,p2plane,kiss-icp,rgbd-odometry,orb-vo",
        help="localizers for the overhead",
    )
    parser.add_argument("--repeat", type=int, default=2, help="runs of each command (best)")
    parser.add_argument(
        "--grid-seconds", type=float, default=20.0, help="length of each grid log [s]"
    )
    parser.add_argument("--no-grid", action="store_true", help="skip the benchmark grid")
    parser.add_argument(
        "--law-none",
        action="store_true",
        help="also time each replay with --law none (no controller) and print its overhead",
    )
    parser.add_argument(
        "--grid-only", action="store_true", help="only the benchmark grid (its own section)"
    )
    parser.add_argument(
        "--fixed-only",
        action="store_true",
        help="only the fixed cost measured on a 1 s log (its own section)",
    )
    parser.add_argument(
        "--no-write", action="store_true", help="do not update benchmarks/RESULTS.md"
    )
    args = parser.parse_args()
    from vico.datasets.shm_events import available_cores

    cores = available_cores()
    short, long = (cached_log("handheld", s, (640, 480)) for s in SECONDS)
    tiny = cached_log("handheld", 1.0, (640, 480))  # for the list of imported packages
    help_s = best_command([str(VICO), "--help"], 5)
    inspect_s = best_command([str(VICO), "inspect", str(long)], 5)
    print(f"vico --help {help_s:.2f} s, vico inspect {inspect_s:.2f} s", flush=True)
    rows = []
    chosen = [n.strip() for n in args.localizers.split(",") if n.strip()]
    if args.fixed_only:
        fixed_on_a_short_log(tiny, chosen, args.repeat, cores, not args.no_write)
        return
    names = [] if args.grid_only else chosen
    for name in names:
        # the localizer alone and the replay back to back at each length, in every repeat, so a
        # host that slows down over minutes (a shared machine) slows both alike
        timed: list[list[tuple[float, int]]] = [[], []]
        replays: list[list[tuple[float, float, float | None, float]]] = [[], []]
        bare: list[list[float]] = [[], []]  # --law none
        for _ in range(args.repeat):
            for k, path in enumerate((short, long)):
                timed[k].append(localizer_alone(path, name))
                replays[k].append(replay_command(path, name))
                if args.law_none:
                    bare[k].append(replay_command(path, name, "none")[0])
        libraries = replay_libraries(tiny, name)
        floor_imports = import_floor(libraries)
        alone = [min(t)[0] for t in timed]
        frames = [min(t)[1] for t in timed]
        runs = [min(r) for r in replays]
        dn = frames[1] - frames[0]
        slope_alone = (alone[1] - alone[0]) / dn
        slope_replay = (runs[1][0] - runs[0][0]) / dn
        fixed = runs[0][0] - slope_replay * frames[0]
        overhead = slope_replay / slope_alone - 1.0
        # the localize loop alone (reading and the localizer): the part that decoding in
        # another process is for; the rest per frame is the controller's two runs and writing
        loop = [min(r[3] for r in replays[k]) for k in (0, 1)]
        slope_loop = (loop[1] - loop[0]) / dn
        overhead_loop = slope_loop / slope_alone - 1.0
        fps_alone = frames[1] / alone[1]
        fps_replay = runs[1][2]
        # no schedule of the replay's CPU work on `cores` cores ends sooner than CPU / cores
        slope_cpu = (runs[1][1] - runs[0][1]) / dn
        floor = max(0.0, slope_cpu / cores / slope_alone - 1.0)
        # the same from the replay's excess over the localizer alone at each length: it holds
        # where the localizer's own cost per frame grows with the log (kiss-icp's voxel map
        # filling up), which bends the straight line through the replay's two times
        excess = [runs[k][0] - alone[k] for k in (0, 1)]
        excess_per_frame = (excess[1] - excess[0]) / dn
        overhead_excess = excess_per_frame / (alone[1] / frames[1])
        fixed_excess = excess[0] - excess_per_frame * frames[0]
        # each repeat on its own (its alone and replay runs back to back), then the median:
        # robust where the host's speed drifts between repeats (best-of mixes repeats)
        paired = [paired_figures(timed, replays, k) for k in range(args.repeat)]
        med = {key: statistics.median(p[key] for p in paired) for key in paired[0]}
        span = {
            key: (min(p[key] for p in paired), max(p[key] for p in paired)) for key in paired[0]
        }
        row = {
            "name": name,
            "frames": frames,
            "alone": alone,
            "replay": [r[0] for r in runs],
            "cpu": [r[1] for r in runs],
            "slope_alone_ms": 1e3 * slope_alone,
            "slope_replay_ms": 1e3 * slope_replay,
            "overhead": overhead,
            "slope_loop_ms": 1e3 * slope_loop,
            "overhead_loop": overhead_loop,
            "fixed": fixed,
            "fps_alone": fps_alone,
            "fps_replay": fps_replay,
            "slope_cpu_ms": 1e3 * slope_cpu,
            "floor": floor,
            "overhead_excess": overhead_excess,
            "fixed_excess": fixed_excess,
            "libraries": libraries,
            "import_floor": floor_imports,
            "paired": med,
            "paired_span": span,
        }
        rows.append(row)
        if args.law_none:
            # paired like the main figure: each repeat's own runs, then the median
            each = [
                ((bare[1][k] - timed[1][k][0]) - (bare[0][k] - timed[0][k][0]))
                / dn
                / (timed[1][k][0] / timed[1][k][1])
                for k in range(args.repeat)
            ]
            print(
                f"{name:15s} --law none: per frame, paired median {statistics.median(each) * 100:+.1f} %"
                f" ({', '.join(f'{e * 100:+.1f}' for e in each)})",
                flush=True,
            )
        print(
            f"{name:15s} frames {frames[0]}/{frames[1]}  alone {alone[0]:.2f}/{alone[1]:.2f} s"
            f"  replay {runs[0][0]:.2f}/{runs[1][0]:.2f} s  per frame {1e3 * slope_alone:.2f} ->"
            f" {1e3 * slope_replay:.2f} ms ({overhead * 100:+.1f} %; the localize loop"
            f" {1e3 * slope_loop:.2f} ms, {overhead_loop * 100:+.1f} %; CPU {1e3 * slope_cpu:.2f} ms, so at"
            f" least {floor * 100:+.1f} % on {cores} cores)  fixed {fixed:.2f} s"
            f"  fps alone {fps_alone:.0f}, in the replay {fps_replay or float('nan'):.0f}"
            f"  | from the excess over alone: {overhead_excess * 100:+.1f} % per frame,"
            f" fixed {fixed_excess:.2f} s | paired repeats, median: {med['overhead'] * 100:+.1f} %"
            f" per frame ({span['overhead'][0] * 100:+.1f} .. {span['overhead'][1] * 100:+.1f}),"
            f" fixed {med['fixed']:.2f} s, timing.fps {med['fps'] * 100:+.1f} % of alone"
            f" | importing {' '.join(libraries)} alone: {floor_imports:.2f} s",
            flush=True,
        )
    grid_text: list[str] = []
    if not args.no_grid:
        grid_logs = [
            cached_log(s, args.grid_seconds, (640, 480)) for s in ("handheld", "marker-dropout")
        ]
        from vico.localizers import available

        grid_names = sorted(available())
        one, one_cpu, one_workers = grid(grid_logs, grid_names, 1)
        two, two_cpu, two_workers = grid(grid_logs, grid_names, 2)
        print(
            f"grid 2 logs x {len(grid_names)} localizers: --jobs 1 {one:.1f} s (CPU {one_cpu:.1f} s,"
            f" {one_cpu / one:.2f} cores), --jobs 2 {two:.1f} s (CPU {two_cpu:.1f} s), speed-up"
            f" {one / two:.2f}x  [{one_workers} | {two_workers}]",
            flush=True,
        )
        grid_text = [
            "## `vico benchmark --jobs 1` against `--jobs 2` (`benchmarks/replay_overhead.py --grid-only`)",
            "",
            f"`vico benchmark` (the command, a fresh process each) on 2 logs ({args.grid_seconds:g} s, 640x480:"
            f" handheld, marker-dropout) x {', '.join(grid_names)}:",
            f"`--jobs 1` {one:.1f} s (CPU {one_cpu:.1f} s: {one_cpu / one:.2f} cores busy on average),"
            f" `--jobs 2` {two:.1f} s (CPU {two_cpu:.1f} s), speed-up **{one / two:.2f}x** (target >= 1.8x).",
            f"What the command said: `{one_workers}`; `{two_workers}`.",
        ]
    if not args.no_write and grid_text:
        from results_md import update_section

        update_section(
            "benchmark_grid",
            "\n".join(
                [*grid_text, "", "`.venv/bin/python benchmarks/replay_overhead.py --grid-only`"]
            ),
        )
    if not args.no_write and rows:
        from results_md import update_section

        lines = [
            "## Replay overhead and fixed cost (`benchmarks/replay_overhead.py`)",
            "",
            "`vico replay LOG --localizer NAME --law ta` from process start to exit (reading, decoding, localizer,",
            "evaluation, the TA controller on the estimates and on the ground truth, every output file, the HTML report)",
            f"on `handheld` 640x480 zstd logs of {SECONDS[0]:g} s and {SECONDS[1]:g} s, against the localizer alone on the",
            "same frames decoded beforehand. Per frame: the slope between the two lengths; fixed cost: the replay's line",
            f"at zero frames. Best of {args.repeat} runs each, {cores} cores. Targets: per-frame overhead <= +15 %, fixed cost",
            "<= 1.5 s, the replay's `timing.fps` within 10 % of the localizer alone. CPU seconds count every thread and",
            f"child; no schedule of the replay's work on {cores} cores ends before its CPU / {cores}, which bounds the overhead",
            'from below (the column before the fixed cost). "The localize loop": the slope of the replay\'s',
            "`timing.wall_seconds` (reading and the localizer, from the first event to the last), without the",
            "controller's two 200 Hz runs, the evaluation and the writing that follow it.",
            "",
            f"`vico --help` {help_s:.2f} s, `vico inspect` (the 20 s log) {inspect_s:.2f} s (target < 0.5 s, best of 5).",
            "",
            '"Paired": every repeat\'s figures from its own runs (the localizer alone and the replay back to back),',
            "then the median over repeats; on a shared host whose speed drifts from minute to minute this is the",
            "figure to read, and the range shows the drift.",
            "",
            'The two "(excess)" columns model the replay as the localizer alone plus a fixed cost plus a cost per frame',
            "(from the replay's excess over the localizer at each length); where the localizer's own time per frame",
            "grows with the log (kiss-icp's voxel map filling up) the straight line through the replay's two times",
            'bends, and only these columns mean what they say. "Its imports alone": a fresh interpreter that imports',
            "only the third-party packages that replay loads (listed below; Open3D without its viewer, as vico imports it),",
            "a floor under the fixed cost that no replay needing them can go below.",
            "",
            "| localizer | frames | alone [s] | replay [s] | replay CPU [s] | per frame alone [ms] | per frame replay [ms] | overhead | the localize loop per frame [ms] | its overhead | replay CPU per frame [ms] | least overhead that CPU allows | fixed cost [s] | fps alone | `timing.fps` | overhead (excess) | fixed cost (excess) [s] | paired: overhead, median (range) | paired: fixed cost [s] | paired: `timing.fps` vs alone | its imports alone [s] |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        for r in rows:
            fps_replay = r["fps_replay"]
            lines.append(
                f"| {r['name']} | {r['frames'][0]} / {r['frames'][1]} | {r['alone'][0]:.2f} / {r['alone'][1]:.2f}"
                f" | {r['replay'][0]:.2f} / {r['replay'][1]:.2f} | {r['cpu'][0]:.2f} / {r['cpu'][1]:.2f}"
                f" | {r['slope_alone_ms']:.2f} | {r['slope_replay_ms']:.2f} | {r['overhead'] * 100:+.1f} %"
                f" | {r['slope_loop_ms']:.2f} | {r['overhead_loop'] * 100:+.1f} %"
                f" | {r['slope_cpu_ms']:.2f} | {r['floor'] * 100:+.1f} %"
                f" | {r['fixed']:.2f} | {r['fps_alone']:.0f} | {fps_replay or float('nan'):.0f}"
                f" | {r['overhead_excess'] * 100:+.1f} % | {r['fixed_excess']:.2f}"
                f" | {r['paired']['overhead'] * 100:+.1f} % ({r['paired_span']['overhead'][0] * 100:+.1f}"
                f" .. {r['paired_span']['overhead'][1] * 100:+.1f})"
                f" | {r['paired']['fixed']:.2f} | {r['paired']['fps'] * 100:+.1f} %"
                f" | {r['import_floor']:.2f} |"
            )
        lines += (
            [
                "",
                "Packages each replay imports: "
                + "; ".join(f"{r['name']}: {' '.join(r['libraries'])}" for r in rows)
                + ".",
            ]
            if rows
            else []
        )
        lines += [
            "",
            f"`.venv/bin/python benchmarks/replay_overhead.py {' '.join(sys.argv[1:])}`".replace(
                " `", "`"
            ),
        ]
        update_section("replay_overhead", "\n".join(lines))
    shutil.rmtree(CACHE / "tmp", ignore_errors=True)


if __name__ == "__main__":
    main()
