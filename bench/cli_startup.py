"""Median wall time of `perp --help` (the CLI must answer at once: heavy imports are lazy).

    python bench/cli_startup.py [--runs 15]

Prints the median and spread, and beside it the bare interpreter start-up measured in the
same run, so the figure reads as "what perp adds".
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import time


def _time(argv: list[str], runs: int) -> list[float]:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=15)
    args = parser.parse_args()
    perp = shutil.which("perp")
    command = [perp, "--help"] if perp else [sys.executable, "-m", "perp_cli", "--help"]
    bare = _time([sys.executable, "-c", "pass"], args.runs)
    helped = _time(command, args.runs)
    median, base = statistics.median(helped), statistics.median(bare)
    print(
        f"perp --help     median {median * 1000:7.1f} ms  "
        f"(min {min(helped) * 1000:.1f}, max {max(helped) * 1000:.1f}, runs {args.runs})"
    )
    print(f"python -c pass  median {base * 1000:7.1f} ms")
    print(f"ratio perp/python {median / base:.2f}; goal: perp --help under 1000 ms")


if __name__ == "__main__":
    main()
