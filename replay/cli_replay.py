"""``vico replay`` and ``vico benchmark``: what users run on their recordings."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from .cli_common import (
    CameraInfoTopic,
    ControlSet,
    DepthScale,
    DepthTimeOffset,
    DepthTopic,
    EnumChoice,
    FeedForward,
    Force,
    Gains,
    GroundTruthFile,
    GtFrames,
    GtTBodyCam,
    GtTopic,
    ImuTopic,
    Initial,
    Intrinsics,
    Latency,
    PairTolerance,
    Quiet,
    ReplayLaw,
    RgbTopic,
    RobotBase,
    TOffset,
    align_methods,
    estimates_T_body_cam,
    localizer_names,
    make_log_options,
    with_deprecated_spellings,
)

__all__ = ["check_localizer_config", "headline", "register"]

#: Old option spellings of ``vico replay`` and ``vico benchmark``, taken for one release.
DEPRECATED_SPELLINGS = {"--set": "--localizer-set", "--controller": "--law"}

Localizer = Annotated[
    str,
    typer.Option(
        "--localizer",
        "-l",
        help="Localizer (see vico localizers).",
        click_type=EnumChoice(localizer_names),
    ),
]
ConfigFile = Annotated[
    Path | None, typer.Option("--config", help="Localizer config file (.toml, .yaml).")
]
LocalizerSet = Annotated[
    list[str] | None,
    typer.Option(
        "--localizer-set",
        help="Localizer config fields as KEY=VALUE items, repeatable or comma-separated "
        "(see vico localizers); they win over --config.",
        metavar="KEY=VALUE",
    ),
]
Markers = Annotated[
    Path | None, typer.Option("--markers", help="Marker map YAML (overrides the log's).")
]
TCamImu = Annotated[
    Path | None,
    typer.Option("--T-cam-imu", help="Camera-IMU extrinsics YAML (overrides the log's)."),
]
ImuNoiseFile = Annotated[
    Path | None,
    typer.Option(
        "--imu-noise",
        help="IMU noise YAML (Kalibr's imu.yaml: noise densities and random walks) for "
        "marker-ekf-imu; overrides the log's.",
    ),
]
Align = Annotated[
    str | None,
    typer.Option(
        "--align",
        help="Alignment of the estimate for the metrics (default: se3 for odometry in its own "
        "frame, else none).",
        click_type=EnumChoice(align_methods),
        show_default=False,
    ),
]
Start = Annotated[
    float | None, typer.Option("--start", help="Start time, seconds after the log's first stamp.")
]
End = Annotated[
    float | None, typer.Option("--end", help="End time, seconds after the log's first stamp.")
]
NoMcap = Annotated[bool, typer.Option("--no-mcap", help="Do not write poses.mcap.")]


def _localizer_items(
    config: Path | None, set_items: list[str] | None
) -> list[tuple[str, dict[str, Any]]]:
    """The localizer config of ``--config`` and of ``--localizer-set``, each with its source."""
    from vico.datasets.config import load_config_file

    from .assignments import parse_assignments

    parts = []
    if config is not None:
        parts.append((str(config), load_config_file(config)))
    parts.append(("--localizer-set", parse_assignments("--localizer-set", set_items)))
    return parts


def check_localizer_config(name: str, parts: list[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """The merged config of localizer ``name`` from ``parts`` (later ones win), checked against
    its config class before any work: an unknown field, a wrong type or a value out of range
    is a :class:`ConfigError` naming its source (the file, or ``--localizer-set``)."""
    from vico.datasets.config import build_config
    from vico.datasets.errors import ConfigError
    from vico.localizers import localizer_class

    cls = localizer_class(name).Config
    merged: dict[str, Any] = {}
    for source, data in parts:
        build_config(cls, data, error=ConfigError, source=source)
        merged.update(data)
    build_config(cls, merged, error=ConfigError, source=f"{name} config")
    return merged


def _replay_options(
    localizer: str,
    localizer_config: dict[str, Any],
    markers: Path | None,
    T_cam_imu: Path | None,
    initial: str,
    law: str,
    gains: list[str] | None,
    control_set: list[str] | None,
    feed_forward: bool | None,
    align: str | None,
    start: float | None,
    end: float | None,
    no_mcap: bool,
    log_options: Any,
    estimate_T_body_cam: bool = False,
    latency: str = "0",
    robot_base: str = "auto",
    imu_noise: Path | None = None,
) -> Any:
    """:class:`ReplayOptions` from the options ``vico replay`` and ``vico benchmark`` share;
    the files they name and the controller's config are checked here, before any work."""
    from vico.control.config import control_config, gains_from, parse_latency
    from vico.control.placement import parse_robot_base
    from vico.datasets.calibration import load_imu_noise
    from vico.datasets.errors import LogError

    from .assignments import parse_assignments
    from .cli_common import feed_forward_setting
    from .run import ReplayOptions

    parse_robot_base(robot_base)  # a bad value fails here, before any work
    for path, what in ((markers, "marker map"), (T_cam_imu, "T_cam_imu file")):
        if path is not None and not path.is_file():
            msg = f"{path}: no such file ({what})"
            raise LogError(msg)
    if imu_noise is not None:
        load_imu_noise(imu_noise)  # a bad file fails here, before any work
    control = parse_assignments("--control-set", control_set)
    feed_forward_setting(feed_forward, control)
    gain_values = parse_assignments("--gains", gains)
    control_config(control, gains_from(gain_values), source="--control-set")  # checked early
    evaluation = {"align": align} if align else {}
    return ReplayOptions(
        localizer=str(localizer),  # a plain name: it goes into paths, messages and JSON
        localizer_config=localizer_config,
        markers=str(markers) if markers else None,
        T_cam_imu=str(T_cam_imu) if T_cam_imu else None,
        imu_noise=str(imu_noise) if imu_noise else None,
        initial=initial,
        controller=law,
        control=control,
        gains=gain_values,
        evaluation=evaluation,
        start_s=start,
        end_s=end,
        log_options=log_options,
        write_mcap=not no_mcap,
        estimate_T_body_cam=estimate_T_body_cam,
        latency=parse_latency(latency),
        robot_base=robot_base.strip(),
    )


def _fmt(value: Any, unit: str = "", digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}{unit}"
    return f"{value}{unit}"


def headline(metrics: dict[str, Any]) -> list[tuple[str, str]]:
    """The figures ``vico replay`` prints: ATE/RPE, availability, jumps, ANEES, speed, control."""

    def get(*path: str) -> Any:
        value: Any = metrics
        for p in path:
            if not isinstance(value, dict) or p not in value:
                return None
            value = value[p]
        return value

    rows = [
        ("matched poses", _fmt(get("n_matched"))),
        (
            "ATE rmse / max",
            f"{_fmt(get('ape', 'trans_part', 'rmse'), ' m')} / {_fmt(get('ape', 'trans_part', 'max'), ' m')}",
        ),
        ("ATE rotation rmse", _fmt(get("ape", "angle_deg", "rmse"), " deg")),
        ("RPE rmse", _fmt(get("rpe", "trans_part", "rmse"), " m")),
        (
            "availability",
            f"tracking {_fmt(get('availability', 'tracking'), '', 3)}, predicted {_fmt(get('availability', 'predicted'), '', 3)}, lost {_fmt(get('availability', 'lost'), '', 3)}",
        ),
        (
            "largest jump",
            f"{_fmt(get('jumps', 'max_m'), ' m')}, {_fmt(get('jumps', 'max_deg'), ' deg')}",
        ),
        ("outliers", _fmt(get("outliers"))),
        ("ANEES (pose)", _fmt(get("nees", "pose", "anees"))),
        ("localizer speed", _fmt(get("timing", "fps"), " frames/s", 4)),
    ]
    for section, label in (
        ("control", "control max |e_P| / |e_rp|"),
        ("control_gt", "  on ground truth"),
    ):
        if get(section) is None:
            continue
        if get(section, "status") == "infeasible":
            rows.append((label, f"infeasible: {get(section, 'reason')}"))
        else:
            rows.append(
                (
                    label,
                    f"{_fmt(get(section, 'e_P_max'), ' m')} / {_fmt(get(section, 'e_rp_max'))}",
                )
            )
    return rows


def replay_command(
    log: Annotated[
        Path,
        typer.Argument(
            help="An .mcap file, a ROS 1 .bag, a ROS 2 bag folder or a TUM RGB-D folder."
        ),
    ],
    localizer: Localizer = "marker-ekf",
    out: Annotated[
        Path, typer.Option("--out", help="Results root: writes OUT/<log>/<localizer>/.")
    ] = Path("results"),
    force: Force = False,
    quiet: Quiet = False,
    config: ConfigFile = None,
    localizer_set: LocalizerSet = None,
    markers: Markers = None,
    T_cam_imu: TCamImu = None,
    imu_noise: ImuNoiseFile = None,
    initial: Initial = "ground-truth",
    law: ReplayLaw = "ta",
    gains: Gains = None,
    control_set: ControlSet = None,
    feed_forward: FeedForward = None,
    align: Align = None,
    start: Start = None,
    end: End = None,
    no_mcap: NoMcap = False,
    rgb_topic: RgbTopic = None,
    depth_topic: DepthTopic = None,
    camera_info_topic: CameraInfoTopic = None,
    imu_topic: ImuTopic = None,
    gt_topic: GtTopic = None,
    gt_frames: GtFrames = None,
    ground_truth: GroundTruthFile = None,
    pair_tolerance: PairTolerance = 0.02,
    depth_scale: DepthScale = None,
    depth_time_offset: DepthTimeOffset = None,
    intrinsics: Intrinsics = None,
    gt_T_body_cam: GtTBodyCam = None,
    t_offset: TOffset = 0.0,
    latency: Latency = "0",
    robot_base: RobotBase = "auto",
) -> int:
    """Replay LOG through a localizer, score it, drive the controller, write the results and report."""
    from .opencv_pool import sleep_when_idle

    sleep_when_idle()  # before cv2 is imported: the reader's worker needs the pool's idle time
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )
    from rich.table import Table
    from rich.text import Text

    from vico.datasets.logs import open_log
    from vico.reports.handeye import describe_T_body_cam

    from .cli import err_console, out_console
    from .run import replay

    log_options = make_log_options(
        rgb_topic,
        depth_topic,
        camera_info_topic,
        imu_topic,
        gt_topic,
        gt_frames,
        ground_truth,
        pair_tolerance,
        depth_scale,
        intrinsics,
        gt_T_body_cam,
        t_offset,
        depth_time_offset=depth_time_offset,
    )
    localizer_config = check_localizer_config(localizer, _localizer_items(config, localizer_set))
    options = _replay_options(
        localizer,
        localizer_config,
        markers,
        T_cam_imu,
        initial,
        law,
        gains,
        control_set,
        feed_forward,
        align,
        start,
        end,
        no_mcap,
        log_options,
        estimates_T_body_cam(gt_T_body_cam),
        latency,
        robot_base,
        imu_noise,
    )
    total = None
    with open_log(log, log_options) as opened:
        if log_options.intrinsics is not None:
            opened.intrinsics()  # given intrinsics that do not fit the log fail before any work
        streams = opened.sensor_streams()
        counts = {t.name: t.count for t in opened.topics()}
        for kind in ("rgb", "depth"):
            topic = next((v for k, v in streams.items() if k.value == kind and v is not None), None)
            if topic is not None and topic in counts:
                total = counts[topic]
                break
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[fps]} frames/s"),
        TimeRemainingColumn(),
        console=err_console,
        disable=quiet,
        transient=True,
    )
    with progress:
        task = progress.add_task(f"{localizer}", total=total, fps="-")
        done = [0]

        def on_frame(_: Any) -> None:
            done[0] += 1
            if done[0] % 10 == 0:
                speed = progress.tasks[0].speed
                progress.update(task, completed=done[0], fps=f"{speed:.0f}" if speed else "-")

        def on_stage(name: str) -> None:
            progress.update(task, description=f"{localizer}: {name}")

        result = replay(log, out, options, force=force, progress=on_frame, stage=on_stage)
    table = Table(show_header=False, show_edge=False, box=None, padding=(0, 2))
    table.add_column(style="bold")
    table.add_column()
    for name, value in headline(result.metrics):
        table.add_row(name, Text(value))
    out_console.print(Text(f"{result.metrics['log']} / {localizer}", style="bold"))
    if options.estimate_T_body_cam:
        line = describe_T_body_cam(result.metrics.get("reference") or {})
        if line is not None:
            out_console.print(Text(line))
    out_console.print(table)
    out_console.print(Text(f"report: {result.out_dir / 'report.html'}"))
    return 0


def benchmark_command(
    logs: Annotated[list[Path], typer.Argument(help="Logs to run every localizer on.")],
    localizers: Annotated[
        str, typer.Option("--localizers", help="Comma-separated names, or all.")
    ] = "all",
    out: Annotated[Path, typer.Option("--out", help="Benchmark folder.")] = Path("benchmark"),
    jobs: Annotated[
        int | None, typer.Option("--jobs", help="Local worker processes (default: the cores).")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786."),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Keep finished cells of an earlier run.")
    ] = False,
    force: Force = False,
    quiet: Quiet = False,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="Localizer config file (.toml, .yaml): NAME.FIELD or [NAME] tables for one "
            "localizer, plain FIELD for every localizer that has it.",
        ),
    ] = None,
    localizer_set: Annotated[
        list[str] | None,
        typer.Option(
            "--localizer-set",
            help="Localizer config fields as NAME.FIELD=VALUE (one localizer) or FIELD=VALUE "
            "(every localizer with that field) items, repeatable or comma-separated; they win "
            "over --config.",
            metavar="KEY=VALUE",
        ),
    ] = None,
    markers: Markers = None,
    T_cam_imu: TCamImu = None,
    imu_noise: ImuNoiseFile = None,
    initial: Initial = "ground-truth",
    law: ReplayLaw = "ta",
    gains: Gains = None,
    control_set: ControlSet = None,
    feed_forward: FeedForward = None,
    align: Align = None,
    start: Start = None,
    end: End = None,
    no_mcap: NoMcap = False,
    rgb_topic: RgbTopic = None,
    depth_topic: DepthTopic = None,
    camera_info_topic: CameraInfoTopic = None,
    imu_topic: ImuTopic = None,
    gt_topic: GtTopic = None,
    gt_frames: GtFrames = None,
    ground_truth: GroundTruthFile = None,
    pair_tolerance: PairTolerance = 0.02,
    depth_scale: DepthScale = None,
    depth_time_offset: DepthTimeOffset = None,
    intrinsics: Intrinsics = None,
    gt_T_body_cam: GtTBodyCam = None,
    t_offset: TOffset = 0.0,
    latency: Latency = "0",
    robot_base: RobotBase = "auto",
) -> int:
    """Run every localizer on every log; write benchmark.csv, benchmark.json and index.html.

    Takes what ``vico replay`` takes (topics, ground truth, intrinsics, controller), every log
    opened with the same options.
    """
    from .opencv_pool import sleep_when_idle

    sleep_when_idle()  # before cv2 is imported, in the workers too (they inherit it)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.text import Text

    from vico.datasets.errors import ConfigError
    from vico.localizers import available

    from .benchmark import localizer_configs, plan_workers, run_benchmark
    from .cli import EXIT_FAILED, err_console, out_console

    known = available()
    names = (
        list(known)
        if localizers.strip() == "all"
        else [n for n in (p.strip() for p in localizers.split(",")) if n]
    )
    if not names:
        msg = f"--localizers {localizers!r} names no localizer"
        raise ConfigError(msg)
    unknown = [n for n in names if n not in known]
    if unknown:
        msg = f"--localizers: unknown localizer {unknown[0]!r} (valid: {', '.join(known)}, or all)"
        raise ConfigError(msg)
    if jobs is not None and jobs < 1:
        msg = f"--jobs must be at least 1, got {jobs}"
        raise ConfigError(msg)
    # the config file and --localizer-set items are sorted out per localizer, each checked
    parts = _localizer_items(config, localizer_set)
    merged = {k: v for _, data in parts for k, v in data.items()}
    configs = {
        name: check_localizer_config(name, [(f"{name} config", data)])
        for name, data in localizer_configs(names, merged).items()
    }
    options = _replay_options(
        names[0],
        {},
        markers,
        T_cam_imu,
        initial,
        law,
        gains,
        control_set,
        feed_forward,
        align,
        start,
        end,
        no_mcap,
        make_log_options(
            rgb_topic,
            depth_topic,
            camera_info_topic,
            imu_topic,
            gt_topic,
            gt_frames,
            ground_truth,
            pair_tolerance,
            depth_scale,
            intrinsics,
            gt_T_body_cam,
            t_offset,
            depth_time_offset=depth_time_offset,
        ),
        estimates_T_body_cam(gt_T_body_cam),
        latency,
        robot_base,
        imu_noise,
    )
    where = (
        f"on the Dask scheduler {scheduler}"
        if scheduler is not None
        else plan_workers(jobs, len(logs) * len(names)).describe()
    )
    progress = Progress(
        TextColumn(f"[bold]benchmark[/] ({where})"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[last]}"),
        TimeElapsedColumn(),
        console=err_console,
        disable=quiet,
        transient=True,
    )
    if not quiet:
        err_console.print(f"benchmark: {len(logs) * len(names)} cells, {where}", markup=False)
    with progress:
        task = progress.add_task("cells", total=len(logs) * len(names), last="")

        def on_cell(row: dict[str, Any], cached: bool) -> None:
            state = "cached" if cached else row["status"]
            progress.update(task, advance=1, last=f"{row['log']}/{row['localizer']}: {state}")

        result = run_benchmark(
            logs,
            names,
            out,
            options,
            jobs=jobs,
            scheduler=scheduler,
            resume=resume,
            force=force,
            progress=on_cell,
            configs=configs,
        )
    out_console.print(
        Text(
            f"{len(result.rows)} cells: {result.computed} computed, {result.cached} cached, {result.failed} failed"
        )
    )
    for row in result.rows:
        if row["status"] != "ok":
            out_console.print(Text(f"  failed {row['log']}/{row['localizer']}: {row['error']}"))
        elif options.estimate_T_body_cam and row.get("T_body_cam"):
            out_console.print(Text(f"  {row['log']}/{row['localizer']}: {row['T_body_cam']}"))
    out_console.print(Text(f"index: {result.out / 'index.html'}"))
    return EXIT_FAILED if result.failed else 0


def demo(
    out: Annotated[
        Path, typer.Option("--out", help="Folder for the demo's logs and results.")
    ] = Path("vico-demo"),
    quiet: Quiet = False,
) -> int:
    """Generate the handheld and stop-no-marker scenarios, benchmark every localizer on them,
    replay the best with the TA controller, and print where the reports are."""
    from .opencv_pool import sleep_when_idle

    sleep_when_idle()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table
    from rich.text import Text

    from .cli import err_console, out_console
    from .demo import DemoProgress, run_demo

    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=err_console, disable=quiet, transient=True) as progress:
        tasks: dict[str, Any] = {}

        def generating(scenario: str, done: int, total: int) -> None:
            if scenario not in tasks:
                tasks[scenario] = progress.add_task(f"generate {scenario}", total=None)
            progress.update(tasks[scenario], completed=done, total=total or None)

        def generated(scenario: str) -> None:
            if scenario in tasks:
                progress.remove_task(tasks.pop(scenario))

        def benchmark_started(cells: int) -> None:
            tasks["benchmark"] = progress.add_task("benchmark", total=cells)

        def cell_done(row: dict[str, Any], cached: bool) -> None:
            progress.update(tasks["benchmark"], advance=1)

        done = run_demo(out, DemoProgress(generating, generated, benchmark_started, cell_done))
    table = Table(show_edge=False, header_style="bold")
    for column in ("log", "localizer", "ATE rmse [m]", "available", "max |e_P| [m]", "frames/s"):
        table.add_column(column, justify="left" if column in ("log", "localizer") else "right")
    for r in done.benchmark.rows:
        if r["status"] != "ok":
            table.add_row(r["log"], r["localizer"], Text(f"failed: {r['error']}"), "", "", "")
            continue
        table.add_row(
            r["log"],
            r["localizer"],
            _fmt(r["ape_trans_rmse"], digits=3),
            _fmt(r["availability_tracking"], digits=3),
            _fmt(r["e_P_max"], digits=3),
            _fmt(r["fps"], digits=3),
        )
    out_console.print(table)
    out_console.print(
        Text(f"best on handheld: {done.best['localizer']}, replayed with the TA controller")
    )
    for name, value in headline(done.replayed.metrics):
        out_console.print(Text(f"  {name}: {value}"))
    out_console.print(Text(f"benchmark index: {done.benchmark.out / 'index.html'}"))
    out_console.print(Text(f"report: {done.replayed.out_dir / 'report.html'}"))
    return 0


def register(app: typer.Typer) -> None:
    aliases = with_deprecated_spellings(DEPRECATED_SPELLINGS)
    app.command("replay", cls=aliases)(replay_command)
    app.command("benchmark", cls=aliases)(benchmark_command)
    app.command("demo")(demo)
