"""One replay: a localizer over a log, scored against ground truth, driving the controller, written out.

``replay(log, out, options)`` opens the log, builds the localizer from its config and what the
log carries, feeds it the events in time order, evaluates the estimates against the ground
truth (when the log has one), runs the controller on the estimated pose stream and on the
true one (so localization error and the controller's own error are told apart), and writes
the results directory of :mod:`vico.reports.resultsdir` atomically.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import platform
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vico.datasets.config import config_to_dict
from vico.datasets.errors import ConfigError, EvaluationError, LocalizerError, ReportError
from vico.datasets.fileio import atomic_directory
from vico.datasets.geometry import invert_pose, pose_to_pq
from vico.datasets.logs import Log, LogOptions, StreamKind, open_log
from vico.datasets.types import PoseEstimate, RGBDFrame, Status, Trajectory
from vico.localizers.base import LocalizerContext, ReportFrame
from vico.localizers.registry import build_localizer

from . import forked
from .choices import ControlLaw, InitialPose
from .pipeline import (
    LocalizerRun,
    estimate_span,
    first_frame_stamp,
    ground_truth_near,
    pose_at,
    run_localizer,
)

if TYPE_CHECKING:
    from vico.reports.handeye import HandEyeResult

    from .ahead import ControlAhead

__all__ = [
    "Controlled",
    "Opened",
    "ReplayOptions",
    "ReplayResult",
    "Scored",
    "control_stage",
    "evaluate_stage",
    "localize_stage",
    "log_name",
    "open_stage",
    "replay",
    "results_path",
    "run_config",
    "write_stage",
]

#: The localizer that gives the first fix for ``initial="first-marker"``.
FIRST_FIX_LOCALIZER = "marker"


@dataclass(frozen=True)
class ReplayOptions:
    """Everything one replay needs besides the log and the output folder (all with defaults)."""

    localizer: str = "marker-ekf"
    localizer_config: Mapping[str, Any] = field(default_factory=dict)
    markers: str | None = None  # marker map YAML overriding the log's
    T_cam_imu: str | None = None  # camera-IMU extrinsics YAML overriding the log's
    imu_noise: str | None = None  # IMU noise YAML (Kalibr's imu.yaml) overriding the log's
    #: start pose of odometry localizers (a member or its value; stored as the member)
    initial: InitialPose | str = InitialPose.GROUND_TRUTH
    #: the control law, ``none`` for no controller (a member or its value; stored as the member)
    controller: ControlLaw | str = ControlLaw.TA
    control: Mapping[str, Any] = field(default_factory=dict)  # ControlConfig fields
    gains: Mapping[str, Any] = field(default_factory=dict)  # Gains fields
    evaluation: Mapping[str, Any] = field(default_factory=dict)  # EvalOptions fields
    start_s: float | None = None  # from the log's first stamp [s]
    end_s: float | None = None
    log_options: LogOptions = field(default_factory=LogOptions)
    write_mcap: bool = True
    write_report: bool = True
    #: solve ``T_body_cam`` by hand-eye calibration from the estimates and the ground truth
    #: (``--gt-T-body-cam estimate``) and evaluate against ``T_world_body T_body_cam``
    estimate_T_body_cam: bool = False
    #: when a frame's estimate reaches the controller: its stamp plus this many seconds, or
    #: plus that frame's processing time (``"measured"``)
    latency: float | Literal["measured"] = 0.0
    #: where the robot stands: ``auto`` (the pose a vico synthetic log carries, else the base
    #: that makes the task feasible for most of the camera path), or ``x,y,z[,yaw_deg]``
    robot_base: str = "auto"

    def __post_init__(self) -> None:
        """Check the options; a bad one is a :class:`ConfigError` naming it (and its CLI option)."""
        for name, cls, option in (
            ("initial", InitialPose, "--initial"),
            ("controller", ControlLaw, "--law"),
        ):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, cls(value))
            except ValueError:
                valid = ", ".join(m.value for m in cls)
                msg = f"{name} ({option}) {value!r} is not one of {valid}"
                raise ConfigError(msg) from None
        for name, option in (("start_s", "--start"), ("end_s", "--end")):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                msg = f"{name} ({option}) must be a non-negative number of seconds, got {value}"
                raise ConfigError(msg)
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            msg = f"end_s (--end) {self.end_s} s is not after start_s (--start) {self.start_s} s"
            raise ConfigError(msg)
        if self.latency != "measured" and not (
            isinstance(self.latency, int | float)
            and math.isfinite(self.latency)
            and self.latency >= 0
        ):
            msg = f"latency (--latency) must be a number of seconds >= 0 or 'measured', got {self.latency!r}"
            raise ConfigError(msg)
        if self.estimate_T_body_cam and self.log_options.gt_T_body_cam is not None:
            msg = "T_body_cam is both given and to be estimated (--gt-T-body-cam); choose one"
            raise ConfigError(msg)


@dataclass(slots=True)
class ReplayResult:
    """Where the results went and the headline figures (``metrics`` as in ``metrics.json``)."""

    out_dir: Path
    metrics: dict[str, Any]
    run: LocalizerRun
    seconds: dict[str, float]


def log_name(path: str | Path) -> str:
    """The folder name of a log in a results tree: its file stem or folder name."""
    p = Path(path).resolve()
    return p.stem if p.is_file() else p.name


def results_path(out_root: str | Path, log: str | Path, localizer: str) -> Path:
    """``OUT/<log>/<localizer>``."""
    return Path(out_root) / log_name(log) / localizer


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in (
        "vico",
        "numpy",
        "opencv-python-headless",
        "open3d",
        "kiss-icp",
        "filterpy",
        "pin",
        "mcap",
    ):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def _time_range(log: Log, options: ReplayOptions) -> tuple[int | None, int | None]:
    first, _ = log.time_range_ns()
    start = None if options.start_s is None else first + round(options.start_s * 1e9)
    end = None if options.end_s is None else first + round(options.end_s * 1e9)
    return start, end


def _first_marker_fix(
    log: Log,
    context: LocalizerContext,
    options: ReplayOptions,
    start_ns: int | None,
    end_ns: int | None,
) -> PoseEstimate:
    """The first TRACKING pose of the plain marker localizer (for odometry start poses)."""
    marker = build_localizer(FIRST_FIX_LOCALIZER, {}, context)
    marker.reset(None)
    for event in log.events(start_ns, end_ns, depth=False, imu=False):
        if isinstance(event, RGBDFrame):
            estimate = marker.update_frame(event)
            if estimate.status is Status.TRACKING:
                return estimate
    msg = f"{log.path}: no marker fix in the replayed span, so there is no first-marker start pose"
    raise LocalizerError(msg)


def _initial_pose(
    log: Log,
    reports_in: ReportFrame,
    context: LocalizerContext,
    options: ReplayOptions,
    start_ns: int | None,
    end_ns: int | None,
) -> tuple[PoseEstimate | None, int | None, str, Trajectory | None]:
    """``(initial estimate, start stamp, description, ground truth read for it)``.

    The true first pose comes from a short read of the ground truth around the first frame;
    only when that does not bracket the frame (sparse ground truth) is all of it read here.
    Otherwise the whole ground truth is gathered later, in the localizer's pass.
    """
    if reports_in is ReportFrame.WORLD:
        return None, start_ns, "world (absolute)", None
    if options.initial == "identity":
        return None, start_ns, "odometry: its first frame", None
    if options.initial == "first-marker":
        fix = _first_marker_fix(log, context, options, start_ns, end_ns)
        return fix, fix.stamp_ns, f"world: first marker fix at {fix.stamp_ns} ns", None
    stamp = first_frame_stamp(log, start_ns, end_ns)
    if stamp is None:
        msg = f"{log.path}: no frames in the replayed span"
        raise LocalizerError(msg)
    described = "world: ground truth at the first frame"
    near = ground_truth_near(log, stamp)
    if near is not None and len(near) > 0:
        try:
            return pose_at(near, stamp), start_ns, described, None
        except EvaluationError:
            pass  # the short read does not bracket the frame: read all of it
    reference = log.ground_truth()
    if reference is None:
        msg = f"{log.path}: the log has no ground truth for the initial pose; use --initial first-marker or identity"
        raise LocalizerError(msg)
    try:
        return pose_at(reference, stamp), start_ns, described, reference
    except EvaluationError as exc:
        raise LocalizerError(f"{log.path}: initial pose: {exc}") from None


def _evaluation_options(
    options: ReplayOptions, reports_in: ReportFrame, initial: PoseEstimate | None
) -> Any:
    from vico.datasets.config import build_config
    from vico.reports import EvalOptions

    data = dict(options.evaluation)
    # world-frame estimates are scored as they are; odometry in its own frame needs an alignment
    data.setdefault(
        "align", "none" if reports_in is ReportFrame.WORLD or initial is not None else "se3"
    )
    return build_config(EvalOptions, data, error=ReportError, source="evaluation options")


def _availability_only(reference: Trajectory, estimates: list[PoseEstimate]) -> dict[str, Any]:
    from vico.reports import availability

    stamps = np.array([e.stamp_ns for e in estimates], dtype=np.int64)
    status = np.array([e.status.value for e in estimates])
    a = availability((int(reference.stamps_ns[0]), int(reference.stamps_ns[-1])), stamps, status)
    return {
        "n_matched": 0,
        "availability": {
            "tracking": a.tracking,
            "predicted": a.predicted,
            "lost": a.lost,
            "gaps": a.n_gaps,
            "max_gap_s": a.max_gap_s,
        },
    }


def _moved_estimate(estimate: PoseEstimate, D: np.ndarray) -> PoseEstimate:
    """``estimate`` of an odometry started at ``D T0`` instead of ``T0``: ``D T``, the position
    covariance and the velocity turned by ``D``'s rotation (the body rotation error stays)."""
    if estimate.status is Status.LOST:
        return estimate
    R = D[:3, :3]
    cov = estimate.covariance
    if cov is not None:
        A = np.eye(6)
        A[:3, :3] = R
        cov = A @ np.asarray(cov, dtype=np.float64) @ A.T
    velocity = estimate.velocity
    if velocity is not None:
        velocity = (R @ velocity[0], R @ velocity[1])
    return PoseEstimate(estimate.stamp_ns, D @ estimate.T_world_cam, cov, estimate.status, velocity)


def _hand_eye(
    log_path: Path,
    window: Trajectory | None,
    estimates: list[PoseEstimate],
    initial: PoseEstimate | None,
    options: ReplayOptions,
    eval_options: Any,
) -> tuple[HandEyeResult, Trajectory, list[PoseEstimate], PoseEstimate | None]:
    """``T_body_cam`` solved from the estimates and the body ground truth ``window``; returns
    it, the ground truth on the camera (``T_world_body T_body_cam``), and the estimates and the
    initial pose of an odometry that was started at the body's true pose, now started at the
    camera's (``T_world_body(t0) T_body_cam``: what the run would have been given had
    ``T_body_cam`` been known; the relative motion, hence the calibration, is the same)."""
    from vico.reports.handeye import estimate_T_body_cam

    if not estimates:
        msg = f"{log_path}: cannot estimate T_body_cam: the localizer gave no estimates"
        raise EvaluationError(msg)
    if window is None or eval_options is None:
        msg = (
            f"{log_path}: cannot estimate T_body_cam: no ground truth over the estimates' time span"
        )
        raise EvaluationError(msg)
    result = estimate_T_body_cam(window, estimates, eval_options)
    X = result.T_body_cam
    moved = dataclasses.replace(
        Trajectory.from_poses(window.stamps_ns, window.poses() @ X),
        duplicate_stamps=window.duplicate_stamps,
    )
    if initial is not None and options.initial == "ground-truth":
        start = initial.T_world_cam @ X
        D = start @ invert_pose(initial.T_world_cam)
        estimates = [_moved_estimate(e, D) for e in estimates]
        initial = dataclasses.replace(initial, T_world_cam=start)
    return result, moved, estimates, initial


def replay(
    log_path: str | Path,
    out_root: str | Path,
    options: ReplayOptions | None = None,
    *,
    force: bool = False,
    progress: Callable[[RGBDFrame], None] | None = None,
    stage: Callable[[str], None] | None = None,
) -> ReplayResult:
    """Run one replay and write ``OUT/<log>/<localizer>/``; returns where and the figures.

    An existing results folder is an error unless ``force`` (then it is replaced only once
    the new one is complete). Bad input raises a :class:`VicoError` subclass and writes nothing.
    ``stage(name)`` is told when each stage starts (for a status line). The stages are the
    functions :func:`open_stage`, :func:`localize_stage`, :func:`evaluate_stage`,
    :func:`control_stage` and :func:`write_stage`, in that order; ``seconds`` of the result
    has their wall times (``open``, ``localize``, ``evaluate``, ``control``, ``write``,
    ``total``).
    """
    from vico.control import control_config, gains_from

    opts = options or ReplayOptions()
    note = stage or (lambda _: None)
    log_path = Path(log_path)
    target = results_path(out_root, log_path, opts.localizer)
    if target.exists() and not force:
        msg = f"{target}: results already exist (--force replaces them)"
        raise ReportError(msg)
    seconds: dict[str, float] = {}
    clock = time.perf_counter
    t0 = clock()
    control_cfg = (
        control_config(dict(opts.control), gains_from(dict(opts.gains)))
        if opts.controller != "none"
        else None
    )
    ahead = None
    try:
        with open_log(log_path, opts.log_options) as log:
            opened = open_stage(log, opts, control_cfg is not None)
            seconds["open"] = clock() - t0
            ahead = _control_ahead(opts, control_cfg, opened)
            note("localizer")
            run, reference = localize_stage(
                log, opened, progress, feed=ahead.feed if ahead is not None else None
            )
            summary = log.summary()
        seconds["localize"] = run.wall_seconds
        t1 = clock()
        scored = evaluate_stage(log_path, opts, opened, run, reference, note)
        seconds["evaluate"] = clock() - t1
        t2 = clock()
        controlled = None
        if control_cfg is not None:
            note("controller")
            controlled = control_stage(
                opts.controller, control_cfg, opts.latency, opened, scored, run, ahead
            )
            scored.metrics["control"] = controlled.section
            if controlled.truth_section is not None:
                scored.metrics["control_gt"] = controlled.truth_section
        seconds["control"] = clock() - t2
    finally:
        if ahead is not None:
            ahead.close()
    config = run_config(log_path, opts, opened, scored, controlled, control_cfg)
    t3 = clock()
    note("writing")
    write_stage(target, opts, log_path, run, scored, controlled, config, summary, force=force)
    seconds["write"] = clock() - t3
    seconds["total"] = clock() - t0
    return ReplayResult(target, scored.metrics, run, seconds)


@dataclass(frozen=True)
class Opened:
    """What :func:`open_stage` found in the log: the localizer built for it, the replayed
    span, the start pose, and where a given robot base stands."""

    context: LocalizerContext
    localizer: Any  # a vico.localizers.base.Localizer, reset by the localize stage
    reports_in: ReportFrame
    start_ns: int | None  # the localizer's first stamp (None: the log's start)
    end_ns: int | None
    initial: PoseEstimate | None  # the odometry's start pose (None: its own first frame)
    frame_note: str  # how the estimates' frame was chosen (config.json: reports_in)
    #: the ground truth, when the start pose needed all of it (else the localize stage
    #: gathers it in the same pass as the frames)
    reference: Trajectory | None
    given_base: Any = None  # the checked T_world_base of ``--robot-base x,y,z[,yaw]``
    base_of_log: Any = None  # the base a vico synthetic log carries (``auto``)


def open_stage(log: Log, opts: ReplayOptions, with_control: bool) -> Opened:
    """The localizer built from its config and what ``log`` carries, the replayed span, the
    start pose, and (``with_control``) a given robot base checked against the log's scene
    before any work; ``auto`` placement is resolved later, from the ground truth."""
    if opts.estimate_T_body_cam and log.streams().get(StreamKind.GROUND_TRUTH) is None:
        msg = f"{log.path}: cannot estimate T_body_cam: the log has no ground truth"
        raise EvaluationError(msg)
    context = LocalizerContext.from_log(
        log, marker_map=opts.markers, T_cam_imu=opts.T_cam_imu, imu_noise=opts.imu_noise
    )
    localizer = build_localizer(opts.localizer, dict(opts.localizer_config), context)
    reports_in = ReportFrame(localizer.reports_in)
    start_ns, end_ns = _time_range(log, opts)
    base_of_log = given_base = None
    if with_control:
        from vico.control.placement import (
            check_robot_base,
            parse_robot_base,
            robot_base_from_log,
            scene_from_log,
        )

        parsed = parse_robot_base(opts.robot_base)
        if isinstance(parsed, str):  # auto
            base_of_log = robot_base_from_log(log)
        else:
            check_robot_base(parsed, scene_from_log(log))
            given_base = parsed
    initial, run_start, frame_note, reference = _initial_pose(
        log, reports_in, context, opts, start_ns, end_ns
    )
    return Opened(
        context,
        localizer,
        reports_in,
        run_start,
        end_ns,
        initial,
        frame_note,
        reference,
        given_base,
        base_of_log,
    )


def localize_stage(
    log: Log,
    opened: Opened,
    progress: Callable[[RGBDFrame], None] | None = None,
    feed: Callable[[LocalizerRun, Callable[[], Trajectory | None]], None] | None = None,
) -> tuple[LocalizerRun, Trajectory | None]:
    """The localizer's pass over the log and the ground truth (read for the start pose, or
    gathered in the same pass; ``None`` when the log has none). ``feed``: as
    :func:`run_localizer` takes it (:meth:`vico.replay.ahead.ControlAhead.feed`)."""
    run = run_localizer(
        log,
        opened.localizer,
        start_ns=opened.start_ns,
        end_ns=opened.end_ns,
        initial=opened.initial,
        progress=progress,
        ground_truth=opened.reference is None,
        feed=feed,
    )
    return run, opened.reference if opened.reference is not None else run.ground_truth


@dataclass
class Scored:
    """What :func:`evaluate_stage` made of a localizer's run: the estimates (moved onto the
    camera when ``T_body_cam`` was estimated), the ground truth over their span, the
    evaluation and ``metrics.json`` so far."""

    estimates: list[PoseEstimate]
    initial: PoseEstimate | None
    window: Trajectory | None  # the ground truth over the estimates' span, 50 ms each side
    result: Any  # vico.reports.EvalResult, None without ground truth or usable estimates
    eval_options: Any  # vico.reports.EvalOptions, None without ground truth
    handeye: HandEyeResult | None
    frame_note: str
    metrics: dict[str, Any]


#: The ground truth kept around the estimates' span (``reference.tum``) [ns].
WINDOW_MARGIN_NS = 50_000_000


def evaluate_stage(
    log_path: Path,
    opts: ReplayOptions,
    opened: Opened,
    run: LocalizerRun,
    reference: Trajectory | None,
    note: Callable[[str], None] = lambda _: None,
) -> Scored:
    """The estimates scored against ``reference`` (hand-eye calibration first when asked):
    the window of ground truth over their span, the evaluation, and ``metrics.json``'s
    localization sections. No overlap in time between the two is the input's error."""
    from vico.reports import evaluate

    estimates = run.estimates
    initial = opened.initial
    frame_note = opened.frame_note
    eval_options = (
        _evaluation_options(opts, opened.reports_in, initial) if reference is not None else None
    )
    span = estimate_span(estimates)
    window: Trajectory | None = None
    metrics: dict[str, Any] = {"log": log_name(log_path), "localizer": opts.localizer}
    if reference is not None and span is not None:
        window = reference.between(span[0] - WINDOW_MARGIN_NS, span[1] + WINDOW_MARGIN_NS)
        if len(window) == 0:
            ref_s = reference.stamps_ns[[0, -1]] * 1e-9
            msg = (
                f"{log_path}: the ground truth ({ref_s[0]:.3f} to {ref_s[1]:.3f} s) and the"
                f" estimates ({span[0] * 1e-9:.3f} to {span[1] * 1e-9:.3f} s) do not overlap in"
                " time, so nothing can be scored (check --t-offset and the ground-truth source)"
            )
            raise EvaluationError(msg)
    handeye: HandEyeResult | None = None
    if opts.estimate_T_body_cam:
        note("hand-eye calibration")
        anchored = initial is not None and opts.initial == "ground-truth"
        handeye, window, estimates, initial = _hand_eye(
            log_path, window, estimates, initial, opts, eval_options
        )
        run.estimates = estimates
        if anchored:
            frame_note += ", moved onto the camera by the estimated T_body_cam"
    result = None
    if window is not None and eval_options is not None:
        note("evaluation")
        usable = [e for e in estimates if e.status is not Status.LOST]
        # an evaluation error (no stamps in common, too few poses to align, ...) is the
        # input's problem: it reaches the CLI, which says so and exits 2, writing nothing
        result = evaluate(window, estimates, eval_options) if usable else None
        metrics.update(
            result.to_metrics() if result is not None else _availability_only(window, estimates)
        )
        if reference is not None:  # the window is a slice: the count of the whole file
            metrics["reference"] = {"duplicate_stamps": int(reference.duplicate_stamps)}
            if handeye is not None:
                metrics["reference"].update(handeye.to_metrics())
            elif opts.log_options.gt_T_body_cam is not None:
                from vico.reports.handeye import given_T_body_cam_metrics

                metrics["reference"].update(
                    given_T_body_cam_metrics(opts.log_options.gt_T_body_cam)
                )
    metrics["timing"] = {
        "frames": run.frames,
        "seconds": run.localizer_seconds,
        "fps": run.frames / run.localizer_seconds if run.localizer_seconds > 0 else None,
        "wall_seconds": run.wall_seconds,
    }
    metrics["events"] = run.stats.to_dict()
    return Scored(estimates, initial, window, result, eval_options, handeye, frame_note, metrics)


@dataclass(frozen=True)
class Controlled:
    """The controller's two runs (on the estimates, on the ground truth; ``None`` where it
    could not run), their ``metrics.json`` sections and where the robot stood."""

    control: Any  # vico.control.TrackingResult
    control_gt: Any
    section: dict[str, Any]
    truth_section: dict[str, Any] | None  # None without ground truth
    robot_base: _RobotBase


def control_stage(
    law: str,
    config: Any,
    latency: float | Literal["measured"],
    opened: Opened,
    scored: Scored,
    run: LocalizerRun,
    ahead: ControlAhead | None = None,
) -> Controlled:
    """The robot base resolved (given, the log's, or placed for the ground truth), then the
    controller ``law`` with ``config`` on the estimates and on the ground truth: taken from
    ``ahead`` (which ran them during the pass) when it has them, else run now."""
    robot_base = _RobotBase.resolve(
        opened.given_base, opened.base_of_log, scored.window, scored.estimates, config
    )
    outcomes = ahead.results(run, scored.window) if ahead is not None else None
    if outcomes is not None:
        control, section = _outcome(outcomes[0], "the localizer gave no usable pose")
        control_gt, truth_section = _outcome(outcomes[1], None)
        return Controlled(control, control_gt, section or {}, truth_section, robot_base)
    lag: Any = (
        np.asarray(run.processing_s, dtype=np.float64) if latency == "measured" else float(latency)
    )
    control, control_gt, section, truth_section = _control_runs(
        scored.estimates, scored.window, law, config, lag, robot_base.T_world_base
    )
    return Controlled(control, control_gt, section, truth_section, robot_base)


def _control_ahead(opts: ReplayOptions, config: Any, opened: Opened) -> ControlAhead | None:
    """The controller's child for the pass (:mod:`vico.replay.ahead`), where it can run: a
    controller, the robot base known before the pass, the estimates kept as they come, and a
    second core."""
    base = opened.given_base if opened.given_base is not None else opened.base_of_log
    if config is None or base is None or opts.estimate_T_body_cam or not forked.available():
        return None
    from . import ahead

    if not ahead.ENABLED:
        return None
    return ahead.ControlAhead(
        opts.controller,
        config,
        np.asarray(base, dtype=np.float64),
        opts.latency,
        opened.reference,
        WINDOW_MARGIN_NS,
    )


def _outcome(outcome: Any, missing: str | None) -> tuple[Any, dict[str, Any] | None]:
    """A run and its ``metrics.json`` section from ``(ok, value or exception)``: a run that
    cannot control (a :class:`ControlError`) is ``status: infeasible`` and why; ``missing``
    is the section of a run not made."""
    from vico.datasets.errors import ControlError
    from vico.reports.results import control_section

    if outcome is None:
        return None, None if missing is None else {"status": "infeasible", "reason": missing}
    ok, value = outcome
    if ok:
        return value, control_section(value)
    if isinstance(value, ControlError):
        return None, {"status": "infeasible", "reason": str(value)}
    raise value


def run_config(
    log_path: Path,
    opts: ReplayOptions,
    opened: Opened,
    scored: Scored,
    controlled: Controlled | None,
    control_cfg: Any,
) -> dict[str, Any]:
    """``config.json``: everything that decided the numbers (log, localizer and its config,
    start pose, options, controller, latency model, robot base, evaluation, versions)."""
    initial = scored.initial
    localizer = opened.localizer
    config: dict[str, Any] = {
        "log": str(log_path.resolve()),
        "localizer": opts.localizer,
        "localizer_config": config_to_dict(localizer.config)
        if hasattr(localizer, "config")
        else dict(opts.localizer_config),
        "reports_in": scored.frame_note,
        "initial": opts.initial,
        "initial_pose": None
        if initial is None
        else {
            "stamp_ns": initial.stamp_ns,
            "position": pose_to_pq(initial.T_world_cam)[0].tolist(),
            "quaternion_xyzw": pose_to_pq(initial.T_world_cam)[1].tolist(),
        },
        "markers": opts.markers,
        "T_cam_imu": opts.T_cam_imu,
        "imu_noise": {"file": opts.imu_noise, "source": opened.context.imu_noise_source},
        # the log's readouts (orb-vo's and rgbd-odometry's readout_ms < 0 take them)
        "colour_readout": {
            "seconds": opened.context.colour_readout_s,
            "source": opened.context.colour_readout_source,
        },
        "depth_readout": {
            "seconds": opened.context.depth_readout_s,
            "source": opened.context.depth_readout_source,
        },
        "start_s": opts.start_s,
        "end_s": opts.end_s,
        "log_options": {
            k: v for k, v in dataclasses.asdict(opts.log_options).items() if k != "intrinsics"
        },
        "controller": opts.controller,
        "control_config": config_to_dict(control_cfg) if control_cfg is not None else None,
        "latency": {
            "model": "measured" if opts.latency == "measured" else "constant",
            "seconds": None if opts.latency == "measured" else float(opts.latency),
            "note": "an estimate reaches the controller at its frame's stamp plus "
            + (
                "that frame's processing time (estimates.parquet: processing_s)"
                if opts.latency == "measured"
                else f"{float(opts.latency):g} s"
            )
            + ", held between arrivals at the control rate",
        },
        "robot_base": controlled.robot_base.to_dict() if controlled is not None else None,
        "evaluation": config_to_dict(scored.eval_options)
        if scored.eval_options is not None
        else None,
        "versions": _versions(),
    }
    if scored.handeye is not None:
        config["T_body_cam"] = scored.handeye.to_metrics()
    return config


def write_stage(
    target: Path,
    opts: ReplayOptions,
    log_path: Path,
    run: LocalizerRun,
    scored: Scored,
    controlled: Controlled | None,
    config: dict[str, Any],
    summary: dict[str, Any],
    *,
    force: bool = False,
) -> None:
    """The results folder ``target``, written atomically: complete, or (on any failure)
    nothing and an existing folder untouched; ``force`` replaces an existing one."""
    from vico.reports import resultsdir as rd

    control = controlled.control if controlled is not None else None
    control_gt = controlled.control_gt if controlled is not None else None
    try:
        with atomic_directory(target, replace=force) as tmp:
            # poses.mcap in a forked child while the other files are written
            poses = (
                forked.start(
                    _write_poses,
                    tmp / rd.POSES_MCAP,
                    scored.estimates,
                    scored.window,
                    control,
                    {"log": str(log_path), "localizer": opts.localizer},
                )
                if opts.write_mcap
                else None
            )
            try:
                _write_tables(
                    tmp,
                    scored.estimates,
                    run.processing_s,
                    scored.window,
                    scored.result,
                    (control, control_gt),
                    scored.metrics,
                    config,
                )
                rd.write_json(tmp / rd.LOG_SUMMARY, summary)
                if poses is not None:
                    poses.result()
            finally:
                if poses is not None:
                    poses.cancel()
            if opts.write_report:
                from vico.reports.html import render_report

                render_report(tmp)
    except OSError as exc:
        msg = f"{target}: cannot write the results ({exc.strerror or exc})"
        raise ReportError(msg) from None


@dataclass(frozen=True)
class _RobotBase:
    """Where the simulated robot stands in the world, and how that was decided."""

    T_world_base: Any  # 4x4
    source: str  # "given", "log" or "auto"
    placement: Any = None  # control.placement.Placement for auto

    @classmethod
    def resolve(
        cls,
        given: Any,
        of_log: Any,
        window: Trajectory | None,
        estimates: list[PoseEstimate],
        config: Any,
    ) -> _RobotBase:
        if given is not None:
            return cls(np.asarray(given, dtype=np.float64), "given")
        if of_log is not None:
            return cls(np.asarray(of_log, dtype=np.float64), "log")
        from vico.control.placement import choose_robot_base
        from vico.datasets.errors import ControlError

        if window is not None and len(window) > 1:
            poses = window.poses()
        else:
            usable = [e.T_world_cam for e in estimates if e.status is not Status.LOST]
            poses = np.stack(usable) if usable else np.zeros((0, 4, 4))
        try:
            placement = choose_robot_base(poses, config)
        except ControlError:  # nothing to place against: the controller will say infeasible
            return cls(np.eye(4), "auto")
        return cls(np.asarray(placement.T_world_base, dtype=np.float64), "auto", placement)

    def to_dict(self) -> dict[str, Any]:
        from vico.datasets.geometry import pose_to_pq

        position, quat = pose_to_pq(self.T_world_base)
        out: dict[str, Any] = {
            "source": self.source,
            "position": position.tolist(),
            "quaternion_xyzw": quat.tolist(),
            "T_world_base": self.T_world_base.tolist(),
        }
        if self.placement is not None:
            out["auto"] = self.placement.to_dict()
        return out


def _control_runs(
    estimates: list[PoseEstimate],
    window: Trajectory | None,
    law: str,
    config: Any,
    latency: Any = 0.0,
    T_world_base: Any = None,
) -> tuple[Any, Any, dict[str, Any], dict[str, Any] | None]:
    """The controller on the estimates and (in a forked child, beside it) on the ground truth:
    both runs and their ``metrics.json`` sections. A run that cannot control (no usable pose,
    no feasible task) is not a failure of the replay: its section says ``status: infeasible``
    and why, and the localization results stand."""
    from vico.datasets.errors import ControlError

    on_truth = (
        forked.start(_simulate, window, law, config, window, 0.0, T_world_base)
        if window is not None and len(window) > 1
        else None
    )
    mine = theirs = None
    try:
        if any(e.status is not Status.LOST for e in estimates):
            try:
                mine = (True, _simulate(estimates, law, config, window, latency, T_world_base))
            except ControlError as exc:
                mine = (False, exc)
        if on_truth is not None:
            try:
                theirs = (True, on_truth.result())
            except ControlError as exc:
                theirs = (False, exc)
    finally:
        if on_truth is not None:
            on_truth.cancel()
    control, section = _outcome(mine, "the localizer gave no usable pose")
    control_gt, truth_section = _outcome(theirs, None)
    return control, control_gt, section or {}, truth_section


def _simulate(
    source: Any,
    law: str,
    config: Any,
    truth: Trajectory | None = None,
    latency: Any = 0.0,
    T_world_base: Any = None,
) -> Any:
    """One closed-loop run on ``source``, scored also against the task of ``truth``."""
    from vico.control import simulate

    return simulate(
        source,
        law,
        config,
        strict_start=False,
        truth=truth if truth is not None and len(truth) > 1 else None,
        latency=latency,
        T_world_base=T_world_base,
    )


def _write_poses(
    path: Path,
    estimates: list[PoseEstimate],
    window: Trajectory | None,
    control: Any,
    info: dict[str, str],
) -> None:
    from .outputs import write_poses_mcap

    write_poses_mcap(path, estimates, window, control, info)


def _write_tables(
    tmp: Path,
    estimates: list[PoseEstimate],
    processing_s: list[float],
    window: Trajectory | None,
    result: Any,
    runs: tuple[Any, Any],
    metrics: dict[str, Any],
    config: dict[str, Any],
) -> None:
    """Every file of the results folder but ``poses.mcap``, ``log.json`` and the report."""
    from vico.reports import resultsdir as rd
    from vico.reports import write_estimates_parquet, write_metrics_json
    from vico.reports.tables import write_parquet

    Trajectory.from_estimates(estimates).write_tum(tmp / rd.ESTIMATE_TUM)
    write_estimates_parquet(tmp / rd.ESTIMATES, estimates, processing_s)
    if window is not None:
        window.write_tum(tmp / rd.REFERENCE_TUM)
    if result is not None:
        write_parquet(tmp / rd.ERRORS, result.epoch_columns)
    for path, run in zip((rd.CONTROL, rd.CONTROL_GT), runs, strict=True):
        if run is not None:
            categories = {"state": list(run.STATE_CATEGORIES)}
            write_parquet(tmp / path, run.columns(), categorical=categories)
    write_metrics_json(tmp / rd.METRICS, metrics)
    rd.write_json(tmp / rd.CONFIG, config)
