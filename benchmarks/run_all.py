"""``make bench``: run every benchmark script here and rewrite RESULTS.md with their figures.

Scripts run one after another (they measure speed, so they must not share the cores), each
in its own process. A script that writes its own section of RESULTS.md (through
``results_md.update_section``) is left to do so; the printed output of any other script
becomes its section, as a code block. A failing script is reported at the end, and the exit
status is then 1.

    .venv/bin/python benchmarks/run_all.py [--only NAME ...]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
NOT_BENCHMARKS = {"run_all.py", "results_md.py", "peers.py"}
#: Arguments a script needs to write its own section.
ARGS = {"real_logs.py": ["--write-results"]}


def scripts() -> list[Path]:
    return sorted(
        p for p in HERE.glob("*.py") if p.name not in NOT_BENCHMARKS and not p.name.startswith("_")
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None, help="script names (without .py) to run")
    args = parser.parse_args()
    chosen = [p for p in scripts() if args.only is None or p.stem in args.only]
    failed = []
    sys.path.insert(0, str(HERE))
    from results_md import update_section

    for script in chosen:
        print(f"== {script.name}", flush=True)
        t0 = time.perf_counter()
        writes_own = "update_section" in script.read_text(encoding="utf-8")
        run = subprocess.run(
            [sys.executable, str(script), *ARGS.get(script.name, [])],
            cwd=HERE.parent,
            stdout=subprocess.PIPE,
            text=True,
            check=False,
        )
        sys.stdout.write(run.stdout)
        seconds = time.perf_counter() - t0
        print(f"== {script.name}: exit {run.returncode} after {seconds:.0f} s", flush=True)
        if run.returncode != 0:
            failed.append(script.name)
        elif not writes_own:
            title = (
                script.read_text(encoding="utf-8").split('"""')[1].strip().splitlines()
                or [script.stem]
            )[0]
            body = f"## {title} (`benchmarks/{script.name}`)\n\n```\n{run.stdout.rstrip()}\n```"
            update_section(script.stem, body)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    print(f"results: {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
