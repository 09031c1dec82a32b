"""Speed of the visual-coordination controller: one TA, PG and QP step, and the closed loop.

Prints the median time of one control step (kinematics, Jacobians, errors, law solve,
velocity scaling) at configurations along the paper's circle, and the simulation speed as a
multiple of real time for 60 s of the paper's circle at 200 Hz (Ts = 5 ms). Targets: TA and PG
steps at most 50 us, the simulation at least 100 times faster than real time.

    .venv/bin/python benchmarks/control_speed.py [--repeats N] [--runs N]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numpy as np

from vico.control.config import ControlConfig
from vico.control.laws import Controller
from vico.control.limits import Reference, TaskState
from vico.control.robot import KukaLWR4
from vico.control.simulate import simulate
from vico.datasets.paths import PaperCircle

STEP_TARGET_US = 50.0
REALTIME_TARGET = 100.0


def step_times(robot: KukaLWR4, law: str, repeats: int) -> list[float]:
    """Per-step wall times [s] of ``Controller.step`` replaying a recorded closed loop."""
    config = ControlConfig()
    record = simulate(PaperCircle(duration=5.0), law, config, robot=robot)
    controller = Controller(robot, law, config)
    refs = [
        Reference(record.x_d[k], record.z_d[k], np.zeros(3), np.zeros(3), TaskState.FEASIBLE)
        for k in range(len(record))
    ]
    qs = [record.q[k].copy() for k in range(len(record))]
    times: list[float] = []
    clock = time.perf_counter
    for _ in range(repeats):
        for q, ref in zip(qs, refs, strict=True):
            t0 = clock()
            controller.step(q, ref)
            times.append(clock() - t0)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--repeats", type=int, default=3, help="passes over the 1001 recorded steps"
    )
    parser.add_argument("--duration", type=float, default=60.0, help="simulated time [s]")
    parser.add_argument("--runs", type=int, default=3, help="closed-loop runs per law (best kept)")
    args = parser.parse_args()
    robot = KukaLWR4()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(f"machine load average (1 min): {load:.2f} on {os.cpu_count()} cores")
    print(f"control step (median of {args.repeats} x 1001 steps along the paper's circle)")
    medians = {}
    for law in ("ta", "pg", "qp"):
        times = step_times(robot, law, args.repeats)
        medians[law] = statistics.median(times) * 1e6
        p90 = float(np.percentile(times, 90)) * 1e6
        target = f"  (target <= {STEP_TARGET_US:.0f} us)" if law != "qp" else ""
        print(f"  {law}: median {medians[law]:6.1f} us, p90 {p90:6.1f} us{target}")
    path = PaperCircle(duration=args.duration, period_s=20.0)
    print(
        f"closed loop: {args.duration:.0f} s of the paper's circle at 200 Hz, "
        f"best of {args.runs} runs (wall time; CPU time of that run beside it)"
    )
    for law in ("ta", "pg", "qp"):
        best_wall, best_cpu, steps = math.inf, math.inf, 0
        for _ in range(args.runs):
            w0, c0 = time.perf_counter(), time.process_time()
            result = simulate(path, law, ControlConfig(), robot=robot)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            if wall < best_wall:
                best_wall, best_cpu, steps = wall, cpu, len(result)
        target = f"  (target >= {REALTIME_TARGET:.0f}x)" if law != "qp" else ""
        print(
            f"  {law}: {steps} steps in {best_wall:.3f} s (cpu {best_cpu:.3f} s) = "
            f"{args.duration / best_wall:6.1f}x real time, {best_wall / steps * 1e6:5.1f} us/step"
            f"{target}"
        )
    ok = medians["ta"] <= STEP_TARGET_US and medians["pg"] <= STEP_TARGET_US
    print("step targets met" if ok else "step targets NOT met")


if __name__ == "__main__":
    main()
