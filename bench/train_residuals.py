"""Each residual variant trained for 20 iterations on one PCP at δ = 20, then evaluated beside
that PCP over the same 10 seeded rollouts with the five traits.

    python bench/train_residuals.py [--pcp-iterations 50] [--iterations 20] [--rollouts 10]

Trains the PCP (δ = 20) first, or reuses it from --store; the DTI (25 rollouts) for 20
epochs. Prints each variant's training
wall time and sim steps/s, and every policy's mean speed over the same rollouts (paired).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from perp_cli import pipeline
from perp_cli.config import TRAITS, resolve_config
from perp_cli.pipeline.rollouts import RolloutTask, run_rollouts
from perp_cli.pipeline.runtime import Run
from perp_cli.seeding import episode_seeds
from perp_cli.stages import evaluate, plan
from perp_cli.store import ArtifactStore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pcp-iterations", type=int, default=50)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--rollouts", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--store", default=None, help="reuse artifacts from this store")
    args = parser.parse_args()

    root = args.store or tempfile.mkdtemp(prefix="perp-bench-")
    cfg = resolve_config(
        [],
        [
            f"pcp.iterations={args.pcp_iterations}",
            f"residual.iterations={args.iterations}",
            "collect.rollouts=25",
            "dti.epochs=20",
        ],
    )
    run = Run(cfg=cfg, store=ArtifactStore(root), build_missing=True, command=["bench"])
    for variant in ("vrp", "tarp", "perp"):
        started = time.perf_counter()
        artifact = plan.build(run, pipeline.residual(20, variant))
        m = artifact.manifest.metrics
        print(
            f"train {variant:4s} δ=20, {args.iterations} iterations: "
            f"{time.perf_counter() - started:.1f} s wall (incl. inputs), "
            f"{m['sim_steps_per_second']:,.0f} sim steps/s"
        )

    specs, _ = evaluate.policy_specs(run, 20, ["osl", "pcp", "vrp", "tarp", "perp"])
    seeds = episode_seeds(0, "bench-train-residuals", args.rollouts)
    for spec in specs:
        tasks = [
            RolloutTask(spec, 20, i, s, TRAITS[i % 5], 600, 4000, trajectory=False)
            for i, s in enumerate(seeds)
        ]
        started = time.perf_counter()
        rows = [row for row, _ in run_rollouts(tasks, args.jobs)]
        kept = [r["avg_speed"] for r in rows if not r["collided"]]
        print(
            f"  {spec.name:5s} mean speed {np.mean(kept):6.3f} m/s over {len(kept)} rollouts, "
            f"collisions {sum(r['collided'] for r in rows)}, "
            f"{time.perf_counter() - started:.1f} s"
        )
    print(f"store: {root}")


if __name__ == "__main__":
    main()
