"""``vico inspect``: what a log holds, as tables or JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from .cli_common import (
    AsJson,
    CameraInfoTopic,
    DepthScale,
    DepthTimeOffset,
    DepthTopic,
    GroundTruthFile,
    GtFrames,
    GtTopic,
    ImuTopic,
    Intrinsics,
    PairTolerance,
    RgbTopic,
    make_log_options,
)

__all__ = ["print_summary", "register"]


def _rate(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def print_summary(summary: dict[str, Any]) -> None:
    """Print a log summary (as :meth:`Log.summary` gives it) as tables; log text is never markup."""
    from rich.table import Table
    from rich.text import Text

    from .cli import out_console

    out_console.print(
        Text(
            f"{summary['path']}  ({summary['format']}, {summary['duration_s']:.2f} s)", style="bold"
        )
    )
    table = Table(show_edge=False, header_style="bold")
    for column in ("topic", "type", "messages", "rate [Hz]", "used as"):
        table.add_column(
            column,
            justify="right" if column in ("messages", "rate [Hz]") else "left",
            overflow="fold",
        )
    for t in summary["topics"]:
        table.add_row(
            Text(t["name"]), Text(t["type"]), str(t["count"]), _rate(t["rate_hz"]), t["kind"] or ""
        )
    out_console.print(table)
    detected = Table(show_edge=False, show_header=False)
    detected.add_column(style="bold", overflow="fold")
    detected.add_column(overflow="fold")
    for kind, value in summary["detected"].items():
        detected.add_row(kind, Text(str(value) if value is not None else "none"))
    for kind, details in summary["images"].items():
        text = ", ".join(f"{k} {v}" for k, v in details.items())
        detected.add_row(f"{kind} image", Text(text))
    k = summary["intrinsics"]
    source = summary.get("intrinsics_source")
    if k and "error" not in k:
        detected.add_row(
            "intrinsics",
            Text(
                f"{k['width']}x{k['height']} fx {k['fx']:.2f} fy {k['fy']:.2f} cx {k['cx']:.2f} cy {k['cy']:.2f}"
                + (f", from {source}" if source else "")
            ),
        )
    elif k:
        detected.add_row("intrinsics", Text(k["error"]))
    for key, stream, row in (
        ("colour_readout", "rgb", "colour shutter"),
        ("depth_readout", "depth", "depth shutter"),
    ):
        readout = summary.get(key)
        if readout is None or not summary["detected"].get(stream):
            continue
        seconds, why = readout["seconds"], readout["source"]
        if seconds is None:
            setting = "readout_ms" if stream == "rgb" else "depth_readout_ms"
            shutter = (
                f"{why}: vico assumes a global shutter (--localizer-set {setting}=MS sets one)"
            )
        elif seconds == 0:
            shutter = f"global ({why})"
        else:
            shutter = f"rolling, readout {seconds * 1e3:g} ms ({why})"
        detected.add_row(row, Text(shutter))
    timing = summary.get("depth_timing")
    if timing is not None:
        if "error" in timing:
            depth_row = timing["error"]
        elif timing["offset_s"] == 0:
            depth_row = f"paired by the stamps as recorded ({timing['source']})"
        else:
            depth_row = (
                f"exposed {timing['offset_s'] * 1e3:.1f} ms before its stamp ({timing['source']})"
            )
        detected.add_row("depth timing", Text(depth_row))
    mm = summary["marker_map"]
    detected.add_row(
        "marker map", "none" if mm is None else f"{mm['markers']} markers, ids {mm['ids']}"
    )
    detected.add_row(
        "T_cam_imu",
        "none"
        if summary["T_cam_imu"] is None
        else f"from {summary.get('T_cam_imu_source') or 'the log'}",
    )
    if "depth_registration" in summary:
        detected.add_row("depth", Text(summary["depth_registration"]))
    if "ground_truth_duplicate_stamps" in summary:
        n = summary["ground_truth_duplicate_stamps"]
        detected.add_row(
            "ground-truth duplicates",
            f"{n} poses at a stamp already taken (dropped, the first kept)" if n else "none",
        )
    if "ground_truth_error" in summary:
        detected.add_row("ground-truth error", Text(summary["ground_truth_error"]))
    for name, record in summary["metadata"].items():
        detected.add_row(Text(f"metadata {name}"), Text(", ".join(sorted(record))))
    out_console.print(detected)


def inspect(
    log: Annotated[
        Path,
        typer.Argument(
            help="An .mcap file, a ROS 1 .bag, a ROS 2 bag folder or a TUM RGB-D folder."
        ),
    ],
    as_json: AsJson = False,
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
) -> int:
    """Streams, message counts, rates, duration, resolution, encodings, what was detected
    (and where the intrinsics came from), metadata."""
    from vico.datasets.logs import open_log

    from .cli import out_console

    options = make_log_options(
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
        depth_time_offset=depth_time_offset,
    )
    with open_log(log, options) as opened:
        if options.intrinsics is not None:
            opened.intrinsics()  # given intrinsics that do not fit the log are bad input
        summary = opened.summary()
    if as_json:
        out_console.print_json(json.dumps(summary), highlight=False)
    else:
        print_summary(summary)
    return 0


def register(app: typer.Typer) -> None:
    app.command("inspect")(inspect)
