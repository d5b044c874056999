"""Wall time of a tiny sweep under the local executor and under Ray, and Ray's overhead.

Builds the same grid (1 δ × 2 training seeds, V-RP, OSL, at the tests' TINY scale, or
``--quick``) in two empty stores, once with ``--executor local --jobs 2`` and once with
``--executor ray --jobs 2`` (a local Ray of 2 CPUs), checks that both stores hold the same
ids and the same model and rollouts bytes, and prints both wall times, their ratio, and the
overhead per job ((ray − local) / jobs). Then the latency of a no-op Ray task and of a no-op
``perp`` subprocess, each the median of 20. Usage:

    python bench/sweep.py [--quick] [--seeds 0-1] [--delta 20]
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TINY = [
    "pcp.iterations=2", "pcp.warmup_steps=150", "pcp.horizon=200",
    "collect.rollouts=5", "collect.warmup_steps=150", "collect.horizon=60",
    "dti.epochs=2", "dti.deltas=[20]", "dti.batch_size=64",
    "residual.iterations=2", "residual.warmup_steps=150", "residual.horizon=200",
    "eval.rollouts=5", "eval.warmup_steps=150", "eval.horizon=200",
    "eval.bootstrap_resamples=200",
]  # fmt: skip


def files(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for kind in ("pcp", "residual", "eval")
        for p in sorted((root / kind).glob("*/*"))
        if p.name in ("model.zip", "rollouts.parquet")
    }


def sweep(root: Path, executor: str, args: argparse.Namespace) -> tuple[float, int]:
    argv = [sys.executable, "-m", "perp_cli", "sweep", "--delta", args.delta, "--seeds"]
    argv += [args.seeds, "--variants", "vrp", "--baselines", "osl", "--jobs", "2"]
    argv += ["--executor", executor, "--artifacts", str(root), "--no-shipped"]
    argv += ["--quick"] if args.quick else [a for s in TINY for a in ("--set", s)]
    began = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True)
    wall = time.perf_counter() - began
    if done.returncode != 0:
        sys.exit(f"{executor} sweep failed:\n{done.stderr[-2000:]}")
    jobs = len(list((root / "logs" / "sweep").glob("*.log")))
    return wall, jobs


def noop_latencies() -> tuple[float, float]:
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    noop = ray.remote(num_cpus=1)(lambda: 0)
    ray.get(noop.remote())  # start a worker
    ray_times = []
    for _ in range(20):
        began = time.perf_counter()
        ray.get(noop.remote())
        ray_times.append(time.perf_counter() - began)
    ray.shutdown()
    cli_times = []
    for _ in range(20):
        began = time.perf_counter()
        subprocess.run([sys.executable, "-m", "perp_cli", "--version"], capture_output=True)
        cli_times.append(time.perf_counter() - began)
    return statistics.median(ray_times), statistics.median(cli_times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="the --quick scale, not TINY")
    parser.add_argument("--seeds", default="0-1")
    parser.add_argument("--delta", default="20")
    args = parser.parse_args()
    try:
        import ray  # noqa: F401
    except ImportError:
        sys.exit("bench/sweep.py needs Ray: pip install -e '.[ray]'")
    with tempfile.TemporaryDirectory() as tmp:
        local_root, ray_root = Path(tmp) / "local", Path(tmp) / "ray"
        local_wall, jobs = sweep(local_root, "local", args)
        ray_wall, _ = sweep(ray_root, "ray", args)
        same = files(local_root) == files(ray_root) and bool(files(local_root))
    scale = "quick" if args.quick else "TINY"
    print(f"tiny sweep ({scale}, δ {args.delta}, seeds {args.seeds}, {jobs} jobs, 2 lanes):")
    print(f"  local --jobs 2: {local_wall:7.1f} s")
    print(f"  ray   --jobs 2: {ray_wall:7.1f} s   ray/local {ray_wall / local_wall:.2f}")
    print(f"  overhead per job under Ray: {(ray_wall - local_wall) / jobs:+.2f} s")
    print(f"  same ids, weights and rollouts in both stores: {same}")
    ray_noop, cli_noop = noop_latencies()
    print(f"no-op Ray task round trip (median of 20): {ray_noop * 1000:.1f} ms")
    print(f"no-op perp subprocess (`perp --version`, median of 20): {cli_noop * 1000:.0f} ms")


if __name__ == "__main__":
    main()
