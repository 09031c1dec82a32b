"""Are the covariances honest? ANEES of every localizer on every scenario, with its chi-square bounds.

For every scenario of the suite (the 320x240 logs of ``--seconds`` seconds, seed 0, that
``benchmarks/control_latency.py`` generates into ``benchmarks/out/logs/``) and every localizer
(default config; odometry localizers start at the true first pose), the estimates are scored
by ``vico.reports.evaluate`` without alignment. The table gives the pose ANEES (ideal 6; the
position and orientation ANEES, ideal 3, in the printed lines), its two-sided 95 % chi-square
bounds for the number of epochs, and the share of epochs inside the per-epoch 95 % band. Then the
Monte-Carlo check of the two filters on simulated fixes (``vico.localizers.monte_carlo``), and
the odometry localizers on the real TUM RGB-D subsets in ``../shared/data/tum`` when present
(``--real-only``: print those two parts alone).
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


def markdown(
    rows: dict[str, dict[str, dict[str, Any]]], seconds: float, keep: dict[str, str] | None = None
) -> str:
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
    measured = {name: [_cell(rows[s].get(name, {}), name, s) for s in scenarios] for name in names}
    kept = {}
    if keep is not None:  # rows of the last full run for the localizers not run this time
        # (the section's other tables have rows too: only localizers' suite rows are kept)
        kept = {k: v for k, v in keep.items() if k not in measured and k in _all_localizers()}
    for name in sorted(set(measured) | set(kept)):
        if name in measured:
            lines.append(f"| {name} | " + " | ".join(measured[name]) + " |")
        else:
            lines.append(kept[name])
    if kept:
        lines += [
            "",
            f"Rows of {', '.join(sorted(kept))}: from the last full run (not rerun this time; their code"
            " did not change).",
        ]
    return "\n".join(lines)


#: The real Kinect v1 subsets (TUM RGB-D, CC BY 4.0) beside the repository, read in place.
TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum"
ODOMETRY = ("kiss-icp", "orb-vo", "p2plane", "rgbd-odometry")


def real_tum(names: list[str]) -> str:
    """Pose ANEES of the odometry localizers on the real TUM subsets (from the true first pose,
    no alignment); an empty string when the data is not there."""
    folders = sorted(p for p in TUM.glob("*") if (p / "rgb.txt").is_file()) if TUM.is_dir() else []
    odometry = [n for n in names if n in ODOMETRY]
    if not folders or not odometry:
        return ""
    lines = [
        "",
        "### Real recordings: the TUM RGB-D fr1 subsets (Kinect v1)",
        "",
        "Every frame of each subset, the odometry localizers from the true first pose, scored"
        " against the motion-capture ground truth without alignment. Cells as above.",
        "",
        "| localizer | " + " | ".join(f.name for f in folders) + " |",
        "| --- |" + " ---: |" * len(folders),
    ]
    for name in odometry:
        cells = []
        for folder in folders:
            t0 = time.perf_counter()
            nees = run_cell(folder, name)
            cells.append(_cell(nees, name, ""))
            print(
                f"{folder.name:40s} {name:15s} {cells[-1]}  ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _all_localizers() -> list[str]:
    from vico.localizers import available

    return list(available())


def _all_scenarios() -> list[str]:
    from vico.datasets.sim.scenarios import SCENARIOS

    return list(SCENARIOS)


def monte_carlo() -> str:
    """The filters on simulated fixes whose stated covariance is true (one epoch per trial)."""
    from vico.localizers.monte_carlo import cv_filter_check, imu_filter_check

    checks = [cv_filter_check(), imu_filter_check(), imu_filter_check(gap_s=1.0)]
    lines = [
        "",
        "### Monte-Carlo check of the filters on simulated fixes (`vico.localizers.monte_carlo`)",
        "",
        "Independent trials in which the filter's models are true (the constant-velocity motion with",
        "its process noise; a hand-held path with its IMU synthesized from the filter's noise model),",
        "each fix the true pose plus a draw from the covariance it states; the last epoch of each",
        "trial is scored. Consistent: the ANEES inside its 95 % chi-square bounds.",
        "",
        "| check | trials | pose ANEES | 95 % bounds | consistent |",
        "| --- | ---: | ---: | --- | --- |",
    ]
    for c in checks:
        lines.append(
            f"| {c.name} | {c.runs} | {c.anees:.2f} | [{c.lower:.2f}, {c.upper:.2f}] |"
            f" {'yes' if c.consistent else '**no**'} |"
        )
        print(lines[-1], flush=True)
    return "\n".join(lines)


def main() -> None:
    real_only = "--real-only" in sys.argv  # only the real subsets (and the Monte-Carlo check)
    if real_only:
        sys.argv.remove("--real-only")
    args, names, scenarios = suite_arguments(__doc__.splitlines()[0])
    if real_only:
        from results_md import section_body, update_section

        extra = real_tum(names) + "\n" + monte_carlo()
        print(extra)
        if not args.no_write:  # the suite's table of the last run stays, the rest is new
            suite = section_body("consistency").split("\n### ")[0].rstrip()
            update_section("consistency", suite + "\n" + extra)
        return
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
    from results_md import section_rows

    partial = set(names) != set(_all_localizers()) and set(scenarios) == set(_all_scenarios())
    keep = section_rows("consistency") if partial else None
    # a partial run redoes every odometry row of the real table (the subsets are short), so
    # the table never loses the rows of the localizers not named this time
    real = real_tum(sorted(ODOMETRY) if partial and set(names) & set(ODOMETRY) else names)
    if partial and not real:  # no odometry localizer this time: the last real table stays
        from results_md import section_body

        last = section_body("consistency")
        if "### Real recordings" in last:
            real = (
                "\n### Real recordings"
                + last.split("### Real recordings", 1)[1].split("\n### Monte-Carlo")[0].rstrip()
            )
    text = markdown(rows, args.seconds, keep) + "\n" + real + "\n" + monte_carlo()
    print(text)
    if not args.no_write:
        from results_md import update_section

        update_section("consistency", text)


if __name__ == "__main__":
    main()
