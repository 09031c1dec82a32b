"""Options and helpers shared by the ``vico`` commands: log stream selection, the controller's
options, choice types, deprecated spellings.

An option that means the same on several commands is defined here once (name, type, help), and
``tests/replay/test_cli_grammar.py`` checks that options of the same name agree. Choice options
take :class:`EnumChoice` types: their help lists the values and shell completion offers them,
but the values are loaded only when a command's help is shown or its line parsed, so
``vico --help`` imports no NumPy.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from typer._click import Context, Parameter  # typer 0.28 vendors click: its classes are here
from typer._types import TyperChoice
from typer.core import TyperCommand

from .choices import ControlLaw, InitialPose

if TYPE_CHECKING:
    from vico.datasets.logs import LogOptions

__all__ = [
    "ESTIMATE",
    "AsJson",
    "CameraInfoTopic",
    "ControlSet",
    "DepthScale",
    "DepthTopic",
    "EnumChoice",
    "FeedForward",
    "Force",
    "Gains",
    "GroundTruthFile",
    "GtFrames",
    "GtTBodyCam",
    "GtTopic",
    "ImuTopic",
    "Initial",
    "Intrinsics",
    "Latency",
    "Law",
    "PairTolerance",
    "Quiet",
    "ReplayLaw",
    "RgbTopic",
    "RobotBase",
    "TOffset",
    "align_methods",
    "association_rules",
    "delta_units",
    "estimates_T_body_cam",
    "feed_forward_setting",
    "localizer_names",
    "make_log_options",
    "names_enum",
    "with_deprecated_spellings",
]


class EnumChoice(TyperChoice[str]):
    """Typer's choice type over the values of a string enum that ``load`` returns when used.

    The help shows ``<a|b|c>``, shell completion offers the values, a bad value is a usage
    error listing them, and the command gets the enum member (a ``str``). ``load`` runs when a
    command's help is shown or its line parsed, never at import, and each time (a registry
    can change); ``exclude`` leaves values out.
    """

    def __init__(
        self, load: Callable[[], type[enum.StrEnum]], exclude: Collection[str] = ()
    ) -> None:
        self._load = load
        self._exclude = frozenset(exclude)
        self.case_sensitive = True

    @property
    def enum(self) -> type[enum.StrEnum]:
        """The enum of the values."""
        return self._load()

    @property
    def choices(self) -> Sequence[str]:  # type: ignore[override]
        """The values offered (the enum's, in its order, less ``exclude``)."""
        return tuple(m.value for m in self.enum if m.value not in self._exclude)

    def convert(self, value: Any, param: Parameter | None, ctx: Context | None) -> Any:
        cls = self.enum
        if isinstance(value, cls) and value.value not in self._exclude:
            return value
        return cls(super().convert(value, param, ctx))


def align_methods() -> type[enum.StrEnum]:
    """:class:`vico.reports.alignment.AlignMethod` (``--align``)."""
    from vico.reports.alignment import AlignMethod

    return AlignMethod


def association_rules() -> type[enum.StrEnum]:
    """:class:`vico.reports.association.AssociationRule` (``--association``)."""
    from vico.reports.association import AssociationRule

    return AssociationRule


def delta_units() -> type[enum.StrEnum]:
    """:class:`vico.reports.metrics.DeltaUnit` (``--delta-unit``)."""
    from vico.reports.metrics import DeltaUnit

    return DeltaUnit


def localizer_names() -> type[enum.StrEnum]:
    """A string enum of the registered localizers, built-ins and entry points (``--localizer``)."""
    from vico.localizers import available

    return names_enum("LocalizerName", available())


def names_enum(name: str, names: Collection[str]) -> type[enum.StrEnum]:
    """A string enum called ``name`` whose members are ``names``, each its own value."""
    return enum.StrEnum(name, [(n, n) for n in names])  # type: ignore[return-value]


def with_deprecated_spellings(spellings: Mapping[str, str]) -> type[TyperCommand]:
    """A command class that takes each old spelling of ``spellings`` (old -> new) as the new
    option: hidden from the help, with a one-line note on stderr. Giving both spellings of an
    option that takes one value is a :class:`ConfigError`; of a repeatable one, the values add
    up. Arguments after ``--`` are left alone."""
    table = dict(spellings)

    class DeprecatedSpellings(TyperCommand):
        #: old spelling -> new, for the help tests
        deprecated_spellings = table

        def parse_args(self, ctx: Context, args: list[str]) -> list[str]:
            return super().parse_args(ctx, self._renamed(ctx, args))

        def _renamed(self, ctx: Context, args: list[str]) -> list[str]:
            out: list[str] = []
            used: dict[str, str] = {}  # new -> old
            for i, arg in enumerate(args):
                if arg == "--":
                    out.extend(args[i:])
                    break
                name, eq, value = arg.partition("=")
                if name in table:
                    used.setdefault(table[name], name)
                    arg = f"{table[name]}{eq}{value}"
                out.append(arg)
            if ctx.resilient_parsing:  # shell completion: no notes, no errors
                return out
            options = args[: args.index("--")] if "--" in args else args
            given = {a.partition("=")[0] for a in options}
            from vico.datasets.errors import ConfigError

            from .cli import err_console

            for new, old in used.items():
                param = next((p for p in self.params if new in p.opts), None)
                if new in given and param is not None and not getattr(param, "multiple", False):
                    msg = f"{new} and {old} (its old spelling) are both given; give {new} once"
                    raise ConfigError(msg)
                err_console.print(
                    f"vico: note: {old} is deprecated and will be removed; use {new}",
                    markup=False,
                )
            return out

    return DeprecatedSpellings


RgbTopic = Annotated[
    str | None, typer.Option("--rgb-topic", help="Colour image topic (auto-detected when omitted).")
]
DepthTopic = Annotated[
    str | None, typer.Option("--depth-topic", help="Depth image topic, registered to colour.")
]
CameraInfoTopic = Annotated[
    str | None, typer.Option("--camera-info-topic", help="camera_info topic of the colour camera.")
]
ImuTopic = Annotated[str | None, typer.Option("--imu-topic", help="IMU topic.")]
GtTopic = Annotated[
    str | None,
    typer.Option("--gt-topic", help="Ground-truth pose topic (PoseStamped, Odometry, tf, ...)."),
]
GtFrames = Annotated[
    tuple[str, str] | None,
    typer.Option(
        "--gt-frames", help="Ground truth as the tf transform PARENT CHILD.", metavar="PARENT CHILD"
    ),
]
GroundTruthFile = Annotated[
    Path | None, typer.Option("--ground-truth", help="Ground truth from a TUM trajectory file.")
]
PairTolerance = Annotated[
    float, typer.Option("--pair-tolerance", help="Colour/depth pairing tolerance [s].")
]
DepthScale = Annotated[
    float | None,
    typer.Option(
        "--depth-scale", help="Metres per unit of integer depth images (0.001 ROS, 0.0002 TUM)."
    ),
]

#: The value of ``--depth-time-offset`` that measures the offset from the images.
AUTO = "auto"

DepthTimeOffset = Annotated[
    str | None,
    typer.Option(
        "--depth-time-offset",
        help="How long before its stamp each depth image was exposed [s], on the colour stamps' "
        "clock (ROS openni_camera's depth_time_offset, negated): depth stamps are moved back by "
        "it before colour and depth are paired. 'auto' (the default) measures it from the "
        "images, where depth edges fall on colour edges; 0 pairs by the stamps as recorded.",
        metavar="SECONDS|auto",
    ),
]

#: The value of ``--gt-T-body-cam`` that asks for hand-eye calibration instead of a file.
ESTIMATE = "estimate"

GtTBodyCam = Annotated[
    str | None,
    typer.Option(
        "--gt-T-body-cam",
        help="YAML with T_body_cam (4x4, or translation + quaternion_xyzw): the camera in the "
        "motion-capture body frame; the ground truth becomes T_world_body T_body_cam. The "
        "literal 'estimate' solves T_body_cam from the estimates and the (time-shifted) ground "
        "truth by hand-eye calibration (AX = XB over pose pairs 1 s apart; the motion must turn "
        "about two non-parallel axes), prints it and evaluates with it.",
        metavar="FILE.yaml|estimate",
    ),
]
TOffset = Annotated[
    float,
    typer.Option(
        "--t-offset",
        help="Seconds added to the estimate stamps to put them on the ground truth's clock "
        "(evo's --t_offset) before they are matched.",
    ),
]
Intrinsics = Annotated[
    str | None,
    typer.Option(
        "--intrinsics",
        help=(
            "Camera intrinsics, overriding the log's (camera_info, calibration.txt, the folder-name "
            "preset): freiburg1, freiburg2 or freiburg3 (the TUM RGB-D calibrations for 640x480, "
            "scaled to the log's image size), or a YAML file (a ROS camera_info YAML as "
            "camera_calibration writes it, or width, height, fx, fy, cx, cy[, distortion_model, "
            "distortion]) for the log's image size."
        ),
        metavar="freiburg1|freiburg2|freiburg3|FILE.yaml",
    ),
]


Quiet = Annotated[bool, typer.Option("--quiet", help="No progress display on stderr.")]
Force = Annotated[
    bool, typer.Option("--force", help="Replace existing outputs instead of refusing to.")
]
AsJson = Annotated[bool, typer.Option("--json", help="Print the result as JSON, not as tables.")]

_LAW_HELP = "Control law: ta (task augmentation), pg (projected gradient) or qp (quadratic program)"
#: ``--law`` of ``vico replay`` and ``vico benchmark``: a law, or ``none`` for no controller.
ReplayLaw = Annotated[
    str,
    typer.Option(
        "--law",
        help=f"{_LAW_HELP}; none runs no controller.",
        click_type=EnumChoice(lambda: ControlLaw),
    ),
]
#: ``--law`` of ``vico control``, which always runs one.
Law = Annotated[
    str,
    typer.Option(
        "--law", help=f"{_LAW_HELP}.", click_type=EnumChoice(lambda: ControlLaw, exclude={"none"})
    ),
]
Initial = Annotated[
    str,
    typer.Option(
        "--initial",
        help="Start pose of odometry localizers: the true pose at the first frame, the first "
        "marker fix, or their own frame (identity).",
        click_type=EnumChoice(lambda: InitialPose),
    ),
]
Gains = Annotated[
    list[str] | None,
    typer.Option(
        "--gains",
        help="Controller gains as KEY=VALUE items, repeatable or comma-separated: "
        "K_P=[20,30,30] (or one number), k_rp, k_g, k_limits, k_joint, k_cone.",
        metavar="KEY=VALUE",
    ),
]
ControlSet = Annotated[
    list[str] | None,
    typer.Option(
        "--control-set",
        help="Controller config fields as KEY=VALUE items, repeatable or comma-separated: h, d, "
        "alpha_d_deg, alpha_max_deg, epsilon, lambda_max, reference=hold|interpolate, "
        "predict=true, feed_forward=true, ...",
        metavar="KEY=VALUE",
    ),
]
FeedForward = Annotated[
    bool | None,
    typer.Option(
        "--feed-forward/--no-feed-forward",
        help="Use the pose stream's velocity (a scenario's exact one) as feed-forward "
        "(default: --control-set feed_forward, else off).",
        show_default=False,
    ),
]
Latency = Annotated[
    str,
    typer.Option(
        "--latency",
        help="When a pose reaches the controller: its stamp plus SECONDS, or (vico replay and "
        "benchmark) plus its frame's processing time (measured). Held between arrivals; "
        "--control-set predict=true extrapolates it to the current instant.",
        metavar="SECONDS|measured",
    ),
]
RobotBase = Annotated[
    str,
    typer.Option(
        "--robot-base",
        help="Where the robot stands: auto (the base a paper scenario or a vico log carries, "
        "else the base that makes the task feasible for most of the true camera path) or "
        "x,y,z[,yaw_deg] in the poses' world frame.",
        metavar="auto|x,y,z[,yaw_deg]",
    ),
]


def feed_forward_setting(flag: bool | None, settings: dict[str, Any]) -> None:
    """Put ``--feed-forward``/``--no-feed-forward`` into the controller ``settings`` (the
    ``--control-set`` items); a disagreeing ``feed_forward`` item is a :class:`ConfigError`."""
    from vico.datasets.errors import ConfigError

    if flag is None:
        return
    if "feed_forward" in settings and settings["feed_forward"] != flag:
        option = "--feed-forward" if flag else "--no-feed-forward"
        msg = f"{option} and --control-set feed_forward={str(settings['feed_forward']).lower()} disagree; give one of them"
        raise ConfigError(msg)
    settings["feed_forward"] = flag


def _depth_time_offset(text: str | None) -> float | None:
    """``--depth-time-offset``: seconds, or ``None`` for ``auto`` (raises ``LogError``)."""
    from vico.datasets.errors import LogError

    if text is None or text.strip().lower() == AUTO:
        return None
    try:
        return float(text)
    except ValueError:
        msg = f"--depth-time-offset: expected seconds or {AUTO!r}, got {text!r}"
        raise LogError(msg) from None


def estimates_T_body_cam(gt_T_body_cam: str | Path | None) -> bool:
    """Whether ``--gt-T-body-cam`` asks for hand-eye calibration (the literal ``estimate``)."""
    return gt_T_body_cam is not None and str(gt_T_body_cam) == ESTIMATE


def make_log_options(
    rgb_topic: str | None = None,
    depth_topic: str | None = None,
    camera_info_topic: str | None = None,
    imu_topic: str | None = None,
    gt_topic: str | None = None,
    gt_frames: tuple[str, str] | None = None,
    ground_truth: Path | None = None,
    pair_tolerance: float = 0.02,
    depth_scale: float | None = None,
    intrinsics: str | None = None,
    gt_T_body_cam: str | Path | None = None,
    t_offset: float = 0.0,
    depth_time_offset: str | None = None,
) -> LogOptions:
    """:class:`LogOptions` from the shared command-line options (bad values raise ``LogError``;
    ``intrinsics`` and ``gt_T_body_cam`` are read here, so a bad preset or file fails before
    any work). ``gt_T_body_cam`` = ``estimate`` leaves the ground truth on the body (see
    :func:`estimates_T_body_cam`): the command solves ``T_body_cam`` after localization."""
    from vico.datasets.errors import DataError, LogError
    from vico.datasets.logs import LogOptions

    kwargs: dict[str, Any] = {
        "rgb_topic": rgb_topic,
        "depth_topic": depth_topic,
        "camera_info_topic": camera_info_topic,
        "imu_topic": imu_topic,
        "gt_topic": gt_topic,
        "gt_frames": tuple(gt_frames) if gt_frames else None,
        "ground_truth_file": str(ground_truth) if ground_truth is not None else None,
        "pair_tolerance_s": pair_tolerance,
        "depth_scale_m": depth_scale,
        "gt_time_offset_s": t_offset,
        "depth_time_offset_s": _depth_time_offset(depth_time_offset),
    }
    if gt_T_body_cam is not None and not estimates_T_body_cam(gt_T_body_cam):
        from vico.datasets.calibration import load_transform

        kwargs["gt_T_body_cam"] = tuple(map(tuple, load_transform(gt_T_body_cam, "T_body_cam")))
    try:
        options = LogOptions(**kwargs)
    except DataError as exc:
        raise LogError(str(exc)) from None
    return options.with_intrinsics(intrinsics)
