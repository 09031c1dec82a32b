"""``vico evaluate`` against ``evo_ape`` + ``evo_rpe``, as commands, from process start to exit.

A reference random walk at 100 Hz and an estimate in another frame (noise, stamp jitter) are
written as TUM files of N poses. Timed, each as a fresh process on one core:

* vico: ``vico evaluate REF EST --align se3 --json`` (APE and RPE with delta 1 frame, and the
  rest of what vico reports: alignment, availability, jumps);
* evo: ``evo_ape tum REF EST -a`` then ``evo_rpe tum REF EST -a --delta 1 --delta_unit f``
  (two processes: evo computes one metric per command).

The APE and RPE RMSE of both must agree to the six decimals evo prints. Prints both wall times (best of
``--repeat``) and their ratio. Targets: >= 10x at 200k poses, >= 5x at 20k.

    .venv/bin/python benchmarks/evaluate_cli_vs_evo.py [N ...] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate_vs_evo import make_pair

from vico.datasets.types import Trajectory

BIN = Path(sys.executable).parent
TARGETS = {20_000: 5.0, 200_000: 10.0}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    for key in (
        "OMP_NUM_THREADS",
        "OPENBLAS_NUM_THREADS",
        "MKL_NUM_THREADS",
        "NUMEXPR_NUM_THREADS",
    ):
        env[key] = "1"
    env["MPLBACKEND"] = "Agg"
    return env


def _run(cmd: list[str]) -> tuple[float, str]:
    start = time.perf_counter()
    done = subprocess.run(
        ["taskset", "-c", "0", *cmd], capture_output=True, text=True, env=_env(), check=False
    )
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        msg = f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()[-500:]}"
        raise SystemExit(msg)
    return elapsed, done.stdout


def _evo_rmse(text: str) -> float:
    found = re.search(r"^\s*rmse\s+([0-9.eE+-]+)", text, re.MULTILINE)
    if found is None:
        raise SystemExit(f"no rmse in evo's output:\n{text}")
    return float(found.group(1))


def write_pair(n: int, folder: Path) -> tuple[Path, Path]:
    (rs, rp, rq), (es, ep, eq) = make_pair(n)
    ref, est = folder / f"ref_{n}.txt", folder / f"est_{n}.txt"
    Trajectory(rs, rp, rq).write_tum(ref)
    Trajectory(es, ep, eq).write_tum(est)
    return ref, est


def measure(n: int, folder: Path, repeat: int) -> dict[str, float]:
    ref, est = write_pair(n, folder)
    vico_cmd = [str(BIN / "vico"), "evaluate", str(ref), str(est), "--align", "se3", "--json"]
    ape_cmd = [str(BIN / "evo_ape"), "tum", str(ref), str(est), "-a"]
    rpe_cmd = [str(BIN / "evo_rpe"), "tum", str(ref), str(est), "-a", "--delta", "1"]
    rpe_cmd += ["--delta_unit", "f"]
    vico_best = evo_best = float("inf")
    for _ in range(repeat):
        t_vico, out = _run(vico_cmd)
        t_ape, ape_out = _run(ape_cmd)
        t_rpe, rpe_out = _run(rpe_cmd)
        vico_best = min(vico_best, t_vico)
        evo_best = min(evo_best, t_ape + t_rpe)
    metrics = json.loads(out)
    vico_ape = float(metrics["ape"]["trans_part"]["rmse"])
    vico_rpe = float(metrics["rpe"]["trans_part"]["rmse"])
    evo_ape, evo_rpe = _evo_rmse(ape_out), _evo_rmse(rpe_out)
    for name, a, b in (("APE", vico_ape, evo_ape), ("RPE", vico_rpe, evo_rpe)):
        if abs(a - b) > 5.1e-7:  # evo prints six decimals
            raise SystemExit(f"{n} poses: {name} RMSE differs: vico {a!r}, evo {b!r}")
    return {
        "n": n,
        "vico_s": vico_best,
        "evo_s": evo_best,
        "ratio": evo_best / vico_best,
        "ape": vico_ape,
        "rpe": vico_rpe,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sizes", nargs="*", type=int, default=[20_000, 200_000])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--no-write", action="store_true", help="do not update benchmarks/RESULTS.md"
    )
    args = parser.parse_args()
    print(
        f"{'poses':>8} {'evo_ape+evo_rpe [s]':>20} {'vico evaluate [s]':>18} {'ratio':>7}  target"
    )
    table = [
        "| poses | evo_ape + evo_rpe [s] | vico evaluate [s] | ratio | target |",
        "| ---: | ---: | ---: | ---: | --- |",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            r = measure(n, Path(tmp), args.repeat)
            target = TARGETS.get(n)
            verdict = "" if target is None else (
                f">= {target:.0f}x {'met' if r['ratio'] >= target else 'NOT met'}"
            )  # fmt: skip
            print(f"{n:>8} {r['evo_s']:>20.3f} {r['vico_s']:>18.3f} {r['ratio']:>7.1f}  {verdict}")
            table.append(
                f"| {n} | {r['evo_s']:.3f} | {r['vico_s']:.3f} | {r['ratio']:.1f} | {verdict} |"
            )
    print("APE and RPE RMSE agree with evo's to the six decimals it prints, at every size.")
    if not args.no_write:
        from results_md import update_section

        body = [
            "## `vico evaluate` against `evo_ape` + `evo_rpe`, as commands "
            "(`benchmarks/evaluate_cli_vs_evo.py`)",
            "",
            "TUM files of N poses (a 100 Hz random walk and an estimate in another frame with noise "
            "and stamp jitter); each command a fresh process on one core (`taskset -c 0`), best of "
            f"{args.repeat}: `vico evaluate REF EST --align se3 --json` against `evo_ape tum REF EST "
            "-a` plus `evo_rpe tum REF EST -a --delta 1 --delta_unit f`. APE and RPE RMSE agree to "
            "the six decimals evo prints. Targets: >= 5x at 20k poses, >= 10x at 200k.",
            "",
            *table,
            "",
            f"`.venv/bin/python benchmarks/evaluate_cli_vs_evo.py "
            f"{' '.join(map(str, args.sizes))} --repeat {args.repeat}`",
        ]
        update_section("evaluate_cli_vs_evo", "\n".join(body))


if __name__ == "__main__":
    main()
