"""What portable floats cost: the same chain of stages in native and in portable mode.

Runs, one after the other on this machine, ``perp eval --delta 20 --policy pcp --baselines
osl`` with ``--build-missing`` from an empty store (a twin PCP with the fast update, then a
SUMO eval), and ``perp train-dti`` with its dataset (a SUMO collect), once natively and once
with ``--set runtime.portable=true``; then prints each artifact's own wall time (from its
manifest, so process start-up is not counted) and the portable / native ratio per stage.

    python bench/portable_cost.py [--pcp-iterations 60] [--rollouts 10]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from perp_cli.store import ArtifactStore

KINDS = ("pcp", "dataset", "dti", "eval")


def chain(root: Path, args, portable: bool) -> float:
    sets = [
        "--set", "pcp.backend=twin", "--set", "pcp.update=fast",
        "--set", f"pcp.iterations={args.pcp_iterations}",
        "--set", f"eval.rollouts={args.rollouts}", "--set", "dti.deltas=[20]",
        *(["--set", "runtime.portable=true"] if portable else []),
    ]  # fmt: skip
    common = ["--quick", "--no-shipped", "--no-progress", "--artifacts", str(root), *sets]
    started = time.perf_counter()
    for argv in (
        ["eval", "--delta", "20", "--policy", "pcp", "--baselines", "osl", "--build-missing"],
        ["train-dti", "--build-missing"],
    ):
        subprocess.run([sys.executable, "-m", "perp_cli", *argv, *common], check=True,
                       capture_output=True)  # fmt: skip
    return time.perf_counter() - started


def walls(root: Path) -> dict[str, float]:
    store = ArtifactStore(root)
    out: dict[str, float] = {}
    for manifest in store.manifests():
        if manifest.kind in KINDS:
            out[manifest.kind] = out.get(manifest.kind, 0.0) + manifest.metrics["wall_seconds"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pcp-iterations", type=int, default=60)
    parser.add_argument("--rollouts", type=int, default=10)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        native, portable = Path(scratch) / "native", Path(scratch) / "portable"
        total_native = chain(native, args, portable=False)
        total_portable = chain(portable, args, portable=True)
        a, b = walls(native), walls(portable)
    print(f"{'stage':<10} {'native s':>9} {'portable s':>11} {'portable/native':>16}")
    for kind in KINDS:
        if kind in a and kind in b:
            print(f"{kind:<10} {a[kind]:9.1f} {b[kind]:11.1f} {b[kind] / a[kind]:16.2f}")
    print(f"{'all (wall)':<10} {total_native:9.1f} {total_portable:11.1f} "
          f"{total_portable / total_native:16.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
