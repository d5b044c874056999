"""PCP training cost and quality: δ = 20 for 50 iterations, then OSL, the trained PCP and a
uniformly random PCP over the same 10 seeded rollouts with the five traits.

    python bench/train_pcp.py [--iterations 50] [--rollouts 10] [--n-envs 1]

Prints the wall time of training, its sim steps/s, the mean speeds (record="all", the
eval protocol: warm-up 600, horizon 4000), and the projected wall time of the paper's 1000
iterations for each δ in {1, 10, 20, 50, 100}, from a short timing run of each δ measured
here and now.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from perp_cli.config import PAPER_DELTAS, TRAITS, resolve_config
from perp_cli.evaluation import PolicySpec, RolloutTask, run_rollouts
from perp_cli.names import PCP_LEVELS
from perp_cli.policies import pcp as pcp_policy
from perp_cli.policies.osl import equilibrium_speed
from perp_cli.runtime import Run
from perp_cli.seeding import episode_seeds
from perp_cli.stages import train_pcp
from perp_cli.store import ArtifactStore


class RandomPCP:
    """A uniformly random choice among the 18 speeds: the floor a trained PCP must clear."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def action(self, state) -> int:
        return int(self.rng.integers(PCP_LEVELS))


def _mean_speed(spec: PolicySpec, seeds: list[int], jobs: int) -> tuple[float, int]:
    tasks = [
        RolloutTask(spec, 20, i, s, TRAITS[i % 5], 600, 4000, trajectory=False)
        for i, s in enumerate(seeds)
    ]
    rows = [row for row, _ in run_rollouts(tasks, jobs)]
    kept = [r["avg_speed"] for r in rows if not r["collided"]]
    return (float(np.mean(kept)) if kept else float("nan")), sum(r["collided"] for r in rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iterations", type=int, default=50)
    parser.add_argument("--rollouts", type=int, default=10)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--timing-iterations", type=int, default=3)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as root:
        cfg = resolve_config([], [f"pcp.iterations={args.iterations}", f"pcp.n_envs={args.n_envs}"])
        run = Run(cfg=cfg, store=ArtifactStore(root), command=["bench/train_pcp.py"])
        started = time.perf_counter()
        artifact = train_pcp.run(run, 20)
        wall = time.perf_counter() - started
        m = artifact.manifest.metrics
        print(
            f"train δ=20, {args.iterations} iterations, {args.n_envs} env(s): {wall:.1f} s "
            f"wall, {m['sim_steps']:,} sim steps, {m['sim_steps_per_second']:,.0f} steps/s, "
            f"final mean ego speed {m['final_mean_ego_speed']:.3f} m/s"
        )

        seeds = episode_seeds(0, "bench-train-pcp", args.rollouts)
        scenario = {"scenario": cfg.scenario}
        specs = {
            "OSL": PolicySpec("osl", "constant", scenario, advice=equilibrium_speed()),
            "PCP (trained)": PolicySpec("pcp", "pcp", scenario, advisor=pcp_policy.load(artifact)),
            "PCP (uniform random)": PolicySpec("pcp", "pcp", scenario, advisor=RandomPCP(0)),
        }
        for name, spec in specs.items():
            start = time.perf_counter()
            speed, collisions = _mean_speed(spec, seeds, jobs=1)
            print(
                f"  {name:22s} mean speed {speed:6.3f} m/s, collisions {collisions}, "
                f"{time.perf_counter() - start:.1f} s for {args.rollouts} rollouts"
            )

        print(
            f"projected wall time of 1000 iterations "
            f"(from {args.timing_iterations} timed iterations each, 1 env):"
        )
        for delta in PAPER_DELTAS:
            timing = resolve_config([], [f"pcp.iterations={args.timing_iterations}"])
            timing_run = Run(cfg=timing, store=ArtifactStore(f"{root}/t{delta}"), command=["bench"])
            tm = train_pcp.run(timing_run, delta).manifest.metrics
            per_iteration = tm["wall_seconds"] / args.timing_iterations
            print(
                f"  δ={delta:<3d} {per_iteration:6.2f} s/iteration → "
                f"{per_iteration * 1000 / 3600:5.2f} h for 1000"
            )


if __name__ == "__main__":
    main()
