"""Are the covariances honest? ANEES of every localizer on every scenario, with its chi-square bounds.

For every scenario of the suite (the 320x240 logs of ``--seconds`` seconds, seed 0, that
``benchmarks/control_latency.py`` generates into ``benchmarks/out/logs/``) and every localizer
(default config; odometry localizers start at the true first pose), the estimates are scored
by ``vico.reports.evaluate`` without alignment. The table gives the pose ANEES (ideal 6; the
position and orientation ANEES, ideal 3, in the printed lines), its two-sided 95 % chi-square
bounds for the number of epochs, and the share of epochs inside the per-epoch 95 % band.
Targets (the uncertainty issue): ANEES in [3, 12] for marker, marker-ekf and marker-ekf-imu,
in [2, 18] for the odometry localizers on slow-static and fast-static.

    .venv/bin/python benchmarks/consistency.py [--localizers all|a,b] [--scenarios all|a,b]
        [--seconds 10] [--no-write]

The table goes into the ``consistency`` section of ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from control_latency import ensure_log, localize, suite_arguments  # the same cached logs

MARKERS = ("marker", "marker-ekf", "marker-ekf-imu")
ODOMETRY_SCENARIOS = ("slow-static", "fast-static")


def run_cell(path: Path, name: str) -> dict[str, Any]:
    """The ``nees`` section of the cell's metrics (``{}`` when nothing could be scored)."""
    from vico.datasets.errors import VicoError
    from vico.reports import EvalOptions, evaluate

    run, truth, _ = localize(path, name)
    try:
        metrics = evaluate(truth, run.estimates, EvalOptions(align="none")).to_metrics()
    except VicoError:
        return {}
    return dict(metrics.get("nees", {}))


def target(name: str, scenario: str) -> tuple[float, float] | None:
    if name in MARKERS:
        return (3.0, 12.0)
    if scenario in ODOMETRY_SCENARIOS:
        return (2.0, 18.0)
    return None


def _cell(nees: dict[str, Any], name: str, scenario: str) -> str:
    pose = nees.get("pose", {})
    anees = pose.get("anees")
    if anees is None or not math.isfinite(anees):
        return "-"
    text = f"{anees:.3g}"
    goal = target(name, scenario)
    if goal is not None:
        text = f"**{text}**" if goal[0] <= anees <= goal[1] else text
    return f"{text} [{pose['lower']:.2g}, {pose['upper']:.2g}] {100 * pose['inside']:.0f} %"


def markdown(rows: dict[str, dict[str, dict[str, Any]]], seconds: float) -> str:
    scenarios = list(rows)
    names = sorted({n for r in rows.values() for n in r})
    lines = [
        "## Consistency of the covariances: pose ANEES per localizer and scenario (`benchmarks/consistency.py`)",
        "",
        f"Every scenario at 320x240, {seconds:g} s, seed 0; no alignment. Each cell: the pose ANEES (ideal 6), its",
        "two-sided 95 % chi-square bounds for that many epochs, and the share of epochs inside the per-epoch 95 %",
        "band. **Bold**: inside the target ([3, 12] for the marker family everywhere; [2, 18] for the odometry",
        "localizers on slow-static and fast-static).",
        "",
        "| localizer | " + " | ".join(scenarios) + " |",
        "| --- |" + " ---: |" * len(scenarios),
    ]
    for name in names:
        cells = [_cell(rows[s].get(name, {}), name, s) for s in scenarios]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    args, names, scenarios = suite_arguments(__doc__.splitlines()[0])
    rows: dict[str, dict[str, dict[str, Any]]] = {}
    for scenario in scenarios:
        path = ensure_log(scenario, args.seconds)
        rows[scenario] = {}
        for name in names:
            t0 = time.perf_counter()
            nees = rows[scenario][name] = run_cell(path, name)
            parts = [
                f"{part} {nees[part]['anees']:.3g}"
                for part in ("pose", "position", "orientation")
                if part in nees and nees[part].get("anees") is not None
            ]
            print(
                f"{scenario:15s} {name:15s} ANEES {', '.join(parts) or '-'}"
                f"  ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    text = markdown(rows, args.seconds)
    print(text)
    if not args.no_write:
        from results_md import update_section

        update_section("consistency", text)


if __name__ == "__main__":
    main()
