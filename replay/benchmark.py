"""``vico benchmark``: every localizer on every log, in local processes or on a Dask cluster, resumable.

Each cell (log, localizer) is one :func:`vico.replay.run.replay` into ``OUT/<log>/<localizer>/``,
keyed by a hash of the log's bytes, the localizer and the whole replay configuration; the key
and the cell's table row are stored in the cell's ``cell.json``, written with the rest of the
folder (atomically), so an interrupted benchmark resumes by skipping the cells whose folder
holds a matching key. A failed cell is a row with ``status = failed`` and its one-line error;
it does not stop the others and is retried on the next resume.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from vico.datasets.errors import ConfigError, ReportError, VicoError
from vico.datasets.shm_events import available_cores
from vico.reports.resultsdir import BENCHMARK_CSV, BENCHMARK_JSON, CELL_FILE, table_values

from .run import ReplayOptions, log_name, replay

__all__ = [
    "CELL_FILE",
    "COLUMNS",
    "BenchmarkResult",
    "Cell",
    "WorkerPlan",
    "available_cores",
    "localizer_configs",
    "plan_cells",
    "plan_workers",
    "run_benchmark",
    "run_cell",
]


#: The columns of ``benchmark.csv`` (the README), then where the cell's report is and why it failed.
COLUMNS = (
    "log",
    "localizer",
    "status",
    "ape_trans_rmse",
    "ape_trans_max",
    "rpe_trans_rmse",
    "availability_tracking",
    "availability_predicted",
    "availability_lost",
    "jump_max_m",
    "outliers",
    "anees_pose",
    "fps",
    "e_P_max",
    "e_rp_max",
    "e_P_true_max",
    "e_P_true_rms",
    "e_rp_true_max",
    "control_status",
    "report",
    "error",
)


@dataclass(frozen=True, slots=True)
class Cell:
    """One (log, localizer) pair of a benchmark with its cache key."""

    log: str  # absolute path as given (symlinks kept)
    name: str  # the log's folder name in OUT
    localizer: str
    options: ReplayOptions
    key: str

    @property
    def folder(self) -> str:
        return f"{self.name}/{self.localizer}"


@dataclass(slots=True)
class BenchmarkResult:
    rows: list[dict[str, Any]]
    computed: int
    cached: int
    failed: int
    out: Path


def _file_digest(path: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    if path.is_dir():
        for child in sorted(p for p in path.rglob("*") if p.is_file()):
            h.update(str(child.relative_to(path)).encode())
            h.update(_file_digest(child).encode())
        return h.hexdigest()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def _options_json(options: ReplayOptions) -> str:
    data = {f.name: getattr(options, f.name) for f in dataclasses.fields(options)}
    data["log_options"] = {
        k: v for k, v in dataclasses.asdict(options.log_options).items() if k != "intrinsics"
    }
    intr = options.log_options.intrinsics
    data["intrinsics"] = intr.to_dict() if intr is not None else None
    if data["imu_noise"] is None:  # the keys of benchmarks from before the option stay
        del data["imu_noise"]
    for name in ("markers", "T_cam_imu", "imu_noise"):
        if data.get(name) is not None:
            data[name] = _file_digest(Path(data[name]))
    if not data["estimate_T_body_cam"]:  # the keys of benchmarks from before the option stay
        del data["estimate_T_body_cam"]
    return json.dumps(data, sort_keys=True, default=str)


def localizer_configs(
    localizers: Sequence[str], config: Mapping[str, Any]
) -> dict[str, dict[str, Any]]:
    """One config per localizer from the mapping a benchmark was given (config file, then
    ``--set`` items): ``NAME.FIELD`` (or a ``NAME`` table of fields) sets a field of that
    localizer, a plain ``FIELD`` sets it on every localizer of the benchmark whose config has
    it. A key that reaches no localizer of the benchmark is a :class:`ConfigError` naming it."""
    from vico.datasets.config import config_fields
    from vico.localizers import localizer_class

    fields = {
        name: {f.name for f in config_fields(localizer_class(name).Config)} for name in localizers
    }
    out: dict[str, dict[str, Any]] = {name: {} for name in localizers}
    items: list[tuple[str, Any]] = []
    for key, value in config.items():
        if key in fields and isinstance(value, Mapping):
            items.extend((f"{key}.{k}", v) for k, v in value.items())
        else:
            items.append((key, value))
    for key, value in items:
        name, dot, field = key.partition(".")
        if dot and name in fields:
            targets = [name]
        elif dot:
            msg = f"localizer config {key!r}: {name!r} is not a localizer of this benchmark ({', '.join(localizers)})"
            raise ConfigError(msg)
        else:
            field = key
            targets = [n for n in localizers if field in fields[n]]
            if not targets:
                msg = f"localizer config {key!r}: no localizer of this benchmark has that field"
                raise ConfigError(msg)
        for target in targets:
            out[target][field] = value
    return out


def plan_cells(
    logs: Sequence[str | Path],
    localizers: Sequence[str],
    options: ReplayOptions,
    configs: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[Cell]:
    """The cells of a benchmark in log-major order; logs that share a name get their parent's too.

    A cell opens its log by the absolute path as given, symlinks kept (as ``vico replay`` and
    ``vico inspect`` do, so the TUM reader sees the same folder name); results are named after
    the resolved path. ``configs`` adds each localizer's own config fields (see
    :func:`localizer_configs`).
    """
    given = [Path(p).absolute() for p in logs]
    paths = [p.resolve() for p in given]
    for p in paths:
        if not p.exists():
            msg = f"{p}: no such file or folder"
            raise ReportError(msg)
    names = [log_name(p) for p in paths]
    if len(set(names)) != len(names):
        names = [
            f"{p.parent.name}-{n}" if names.count(n) > 1 else n
            for p, n in zip(paths, names, strict=True)
        ]
    if len(set(names)) != len(names):
        msg = f"logs with the same name: {', '.join(sorted({n for n in names if names.count(n) > 1}))}"
        raise ReportError(msg)
    cells = []
    for opened, path, name in zip(given, paths, names, strict=True):
        digest = _file_digest(path)
        if opened.name != path.name:  # a symlink's own name can choose a TUM folder's preset
            digest += f"|{opened.name}"
        for localizer in localizers:
            own = (configs or {}).get(localizer, {})
            cell_options = dataclasses.replace(
                options,
                localizer=localizer,
                localizer_config={**options.localizer_config, **own},
            )
            key = hashlib.blake2b(
                f"{digest}|{localizer}|{_options_json(cell_options)}".encode(), digest_size=16
            ).hexdigest()
            cells.append(Cell(str(opened), name, localizer, cell_options, key))
    return cells


def _row(cell: Cell, metrics: dict[str, Any] | None, error: str | None) -> dict[str, Any]:
    row: dict[str, Any] = {"log": cell.name, "localizer": cell.localizer}
    row["status"] = "ok" if error is None else "failed"
    row.update(table_values(metrics or {}))
    row["report"] = f"{cell.folder}/report.html" if error is None else None
    row["error"] = error
    if cell.options.estimate_T_body_cam and metrics is not None:
        # each run's estimates give their own T_body_cam: the line vico benchmark prints for
        # it (not a column of benchmark.csv; kept in cell.json for resumed benchmarks)
        from vico.reports.handeye import describe_T_body_cam

        reference = metrics.get("reference")
        row["T_body_cam"] = describe_T_body_cam(reference) if isinstance(reference, dict) else None
    return row


def run_cell(cell: Cell, out_root: str) -> dict[str, Any]:
    """Replay one cell into ``out_root`` and return its table row (failures become a row)."""
    staging = Path(out_root) / ".cells" / cell.key
    try:
        # the replay writes OUT/.cells/<key>/<name>/<localizer>, then it is moved into place
        result = replay(cell.log, staging, cell.options, force=True)
        metrics = result.metrics
        row = _row(cell, metrics, None)
        record = {"key": cell.key, "log": cell.log, "localizer": cell.localizer, "row": row}
        (result.out_dir / CELL_FILE).write_text(json.dumps(record, sort_keys=True, default=str))
        target = Path(out_root) / cell.name / cell.localizer
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.exists():
            shutil.rmtree(target)
        os.replace(result.out_dir, target)
        return row
    except VicoError as exc:
        return _row(cell, None, " ".join(str(exc).split()))
    except Exception as exc:  # a bug or a library failure in one cell must not stop the others
        return _row(cell, None, f"{type(exc).__name__}: {' '.join(str(exc).split())}")
    finally:
        shutil.rmtree(staging, ignore_errors=True)


@dataclass(frozen=True)
class WorkerPlan:
    """How a local benchmark uses the machine: worker processes and threads per worker."""

    workers: int
    threads: int  # OpenCV's pool in each worker; also whether a replay forks its stages
    cores: int

    def describe(self) -> str:
        """The plan in words, for the progress line (``2 workers x 1 thread on 2 cores``)."""
        w = f"{self.workers} worker{'s' if self.workers != 1 else ''}"
        t = f"{self.threads} thread{'s' if self.threads != 1 else ''}"
        return f"{w} x {t} on {self.cores} core{'s' if self.cores != 1 else ''}"


def plan_workers(jobs: int | None, cells: int, cores: int | None = None) -> WorkerPlan:
    """``jobs`` workers (default: one per core), never more than the cells to run, each with
    ``cores / workers`` threads (at least one): the workers and their thread pools together
    fill the cores without oversubscribing them. One worker runs in this process."""
    n = cores or available_cores()
    workers = max(1, min(jobs or n, max(cells, 1)))
    return WorkerPlan(workers, max(1, n // workers), n)


#: Time per frame of each built-in localizer relative to ``marker``, on its own at 640x480 with
#: the default configs (handheld, 151 frames: marker 11.9 ms, marker-ekf-imu 8.3, orb-vo 40,
#: p2plane 79, rgbd-odometry 119, kiss-icp 169; ``benchmarks/replay_overhead.py``'s "alone"
#: column). Only the order of the cells depends on it.
RELATIVE_COST = {
    "marker": 1.0,
    "marker-ekf": 1.0,
    "marker-ekf-imu": 0.7,
    "orb-vo": 3.4,
    "p2plane": 6.7,
    "rgbd-odometry": 10.0,
    "kiss-icp": 14.3,
}


def _cost(cell: Cell) -> float:
    """A rough relative cost of a cell, to start the long ones first: the log's size on disk
    (a stand-in for its frames) times the localizer's :data:`RELATIVE_COST`; a localizer not in
    the table (a plug-in) counts 4 if it registers depth, else 1."""
    from vico.localizers import localizer_class
    from vico.localizers.base import Need

    path = Path(cell.log)
    try:
        size = (
            sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
            if path.is_dir()
            else path.stat().st_size
        )
    except OSError:
        size = 0
    relative = RELATIVE_COST.get(cell.localizer)
    if relative is None:
        relative = 4.0 if Need.DEPTH in localizer_class(cell.localizer).needs else 1.0
    return float(size) * relative


def _share_cores(threads: int) -> None:
    """A worker process's share of the cores: OpenCV's thread pool sized to ``cores / workers``.

    OpenCV parallelizes ArUco detection over every core by default; with one such pool in each
    of N worker processes the cells oversubscribe the machine and the grid gains little from
    its workers (measured 1.08x with 2 workers on 2 cores). Open3D and KISS-ICP run on the
    threads their configs give (1 by default). A worker with one core runs a replay's stages
    one after the other (no forked children, :mod:`vico.replay.forked`) and reads its logs in
    its own thread (no reader process, :mod:`vico.datasets.shm_events`).
    """
    import cv2

    from vico.datasets import shm_events

    from . import forked

    cv2.setNumThreads(threads)
    forked.ENABLED = threads > 1  # a replay's side-by-side stages need a core of their own
    shm_events.ENABLED = threads > 1  # and so does a reader process


def _cached_row(cell: Cell, out_root: Path) -> dict[str, Any] | None:
    record_path = out_root / cell.name / cell.localizer / CELL_FILE
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (
        not isinstance(record, dict)
        or record.get("key") != cell.key
        or not isinstance(record.get("row"), dict)
    ):
        return None
    return record["row"]


def _connect(address: str) -> Any:
    try:
        from distributed import Client
    except ImportError:
        msg = "--scheduler needs dask[distributed], which is not installed"
        raise ReportError(msg) from None
    try:
        return Client(address, timeout="5s")  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        msg = f"cannot reach the Dask scheduler at {address} within 5 s ({type(exc).__name__})"
        raise ReportError(msg) from None


def run_benchmark(
    logs: Sequence[str | Path],
    localizers: Sequence[str],
    out_root: str | Path,
    options: ReplayOptions | None = None,
    *,
    jobs: int | None = None,
    scheduler: str | Any | None = None,
    resume: bool = False,
    force: bool = False,
    progress: Callable[[dict[str, Any], bool], None] | None = None,
    configs: Mapping[str, Mapping[str, Any]] | None = None,
) -> BenchmarkResult:
    """Run (or resume) a benchmark; writes ``benchmark.csv``, ``benchmark.json`` and ``index.html``.

    ``jobs`` local worker processes (default: the number of cores), or ``scheduler``: a Dask
    scheduler address (``tcp://host:8786``) or a ``distributed.Client``, one task per cell.
    An existing benchmark folder needs ``resume`` (reuse finished cells) or ``force`` (redo all).
    ``progress(row, cached)`` is called as each cell finishes; ``configs`` holds each
    localizer's own config fields (:func:`localizer_configs`).
    """
    out = Path(out_root)
    opts = options or ReplayOptions()
    if out.exists() and any(out.iterdir()) and not (resume or force):
        msg = f"{out}: a benchmark folder already exists (--resume continues it, --force redoes it)"
        raise ReportError(msg)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        msg = f"{out}: cannot write the benchmark folder ({exc.strerror or exc})"
        raise ReportError(msg) from None
    from vico.localizers import localizer_class

    for name in localizers:
        localizer_class(name)  # unknown names fail before any work
    cells = plan_cells(logs, localizers, opts, configs)
    shutil.rmtree(out / ".cells", ignore_errors=True)  # staging of an interrupted run
    rows: dict[int, dict[str, Any]] = {}
    todo: list[int] = []
    for i, cell in enumerate(cells):
        cached = None if force else _cached_row(cell, out)
        if cached is not None:
            rows[i] = cached
            if progress is not None:
                progress(cached, True)
        else:
            todo.append(i)
    client = None
    if scheduler is not None:
        client = _connect(scheduler) if isinstance(scheduler, str) else scheduler
    try:
        if client is not None:
            from distributed import as_completed as dask_completed

            futures = {client.submit(run_cell, cells[i], str(out), pure=False): i for i in todo}
            for future in dask_completed(futures):  # type: ignore[no-untyped-call]
                i = futures[future]
                rows[i] = future.result()
                if progress is not None:
                    progress(rows[i], False)
        elif todo:
            plan = plan_workers(jobs, len(todo))
            workers = plan.workers
            # longest first, so no long cell is left to run alone at the end (results keep
            # the grid's order)
            costs = {i: _cost(cells[i]) for i in todo}
            todo.sort(key=lambda i: (-costs[i], i))
            if workers == 1:
                for i in todo:
                    rows[i] = run_cell(cells[i], str(out))
                    if progress is not None:
                        progress(rows[i], False)
            else:
                with ProcessPoolExecutor(
                    max_workers=workers,
                    mp_context=get_context("spawn"),
                    initializer=_share_cores,
                    initargs=(plan.threads,),
                ) as pool:
                    pending = {pool.submit(run_cell, cells[i], str(out)): i for i in todo}
                    for future in as_completed(pending):
                        i = pending[future]
                        rows[i] = future.result()
                        if progress is not None:
                            progress(rows[i], False)
    finally:
        if client is not None and isinstance(scheduler, str):
            client.close()
        shutil.rmtree(out / ".cells", ignore_errors=True)
    ordered = [rows[i] for i in range(len(cells))]
    _write_tables(out, ordered)
    from vico.reports.html import render_index

    render_index(out)
    failed = sum(1 for r in ordered if r["status"] != "ok")
    return BenchmarkResult(ordered, len(todo), len(cells) - len(todo), failed, out)


def _write_tables(out: Path, rows: list[dict[str, Any]]) -> None:
    import pandas as pd

    from vico.datasets.fileio import atomic_write_text

    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    atomic_write_text(out / BENCHMARK_CSV, frame.to_csv(index=False))
    atomic_write_text(
        out / BENCHMARK_JSON, frame.to_json(orient="records", indent=2, double_precision=15) + "\n"
    )
