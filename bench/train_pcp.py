"""PCP training cost and quality: δ = 20 for 50 iterations, then OSL, the trained PCP and a
uniformly random PCP over the same 10 seeded rollouts with the five traits.

    python bench/train_pcp.py [--iterations 50] [--rollouts 10] [--n-envs 1]
                              [--setups sumo,twin,twin-fast] [--twin-rings 16]
                              [--skip-quality] [--full DELTA]

Prints the wall time of training, its sim steps/s, the mean speeds (record="all", the
eval protocol: warm-up 600, horizon 4000), and the projected wall time of the paper's 1000
iterations for each δ in {1, 10, 20, 50, 100} for each setup: "sumo" (SUMO, sb3-contrib's
update), "twin" (the twin, design §1.7) and "twin-fast" (the twin and perp's update,
design §4.6), from a short timing run of each measured here and now, and their ratios to
"sumo". A projection leaves out the warm-ups of the twin's rings, which all end their
episodes together every ⌈2000 / ⌈2000 / rings⌉⌉ iterations at δ = 1; ``--full DELTA``
times the whole 1000 iterations of "twin-fast" at that δ instead, warm-ups included.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import pyarrow.parquet as pq

from perp_cli.config import PAPER_DELTAS, TRAITS, resolve_config
from perp_cli.names import PCP_LEVELS
from perp_cli.pipeline.rollouts import PolicySpec, RolloutTask, run_rollouts
from perp_cli.pipeline.runtime import Run
from perp_cli.policies import pcp as pcp_policy
from perp_cli.policies.osl import equilibrium_speed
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
    parser.add_argument("--setups", default="sumo,twin,twin-fast", help="projected for each")
    parser.add_argument("--twin-rings", type=int, default=16, help="pcp.twin_rings on the twin")
    parser.add_argument("--full", type=int, help="time all 1000 iterations of twin-fast at δ")
    parser.add_argument("--skip-quality", action="store_true", help="only the projections")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as root:
        if not args.skip_quality:
            _quality(args, root)
        if args.full is not None:
            _full(args, root)
        else:
            _projection(args, root)


def _quality(args, root: str) -> None:
    cfg = resolve_config([], [f"pcp.iterations={args.iterations}", f"pcp.n_envs={args.n_envs}"])
    run = Run(cfg=cfg, store=ArtifactStore(root), command=["bench/train_pcp.py"])
    started = time.perf_counter()
    artifact = train_pcp.train_pcp(run, 20)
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


#: What each setup sets.
SETUPS = {
    "sumo": ["pcp.backend=sumo"],
    "twin": ["pcp.backend=twin"],
    "twin-fast": ["pcp.backend=twin", "pcp.update=fast"],
}


def _setup(name: str, args) -> list[str]:
    rings = [f"pcp.twin_rings={args.twin_rings}"] if name != "sumo" else []
    return [*SETUPS[name], *rings]


def _projection(args, root: str) -> None:
    print(
        f"projected wall time of 1000 iterations (from {args.timing_iterations} timed "
        f"iterations each after two; 1 env on SUMO, {args.twin_rings} rings on the "
        "twin, warm-up bursts left out):"
    )
    for delta in PAPER_DELTAS:
        per_iteration = {}
        for name in args.setups.split(","):
            timing = resolve_config(
                [], [f"pcp.iterations={args.timing_iterations + 2}", *_setup(name, args)]
            )
            timing_run = Run(
                cfg=timing, store=ArtifactStore(f"{root}/t{delta}-{name}"), command=["b"]
            )
            timed = train_pcp.train_pcp(timing_run, delta)
            wall = pq.read_table(timed.file(train_pcp.CURVE_FILE)).column("wall_seconds")
            wall = wall.to_pylist()
            # The first two iterations pay for start-up (SUMO's start, the first warm-ups,
            # numba compiling the twin and then, in the first update, the fast critic).
            per_iteration[name] = (wall[-1] - wall[1]) / args.timing_iterations
        line = "  ".join(
            f"{b}: {t:6.3f} s/it → {t * 1000 / 60:5.1f} min" for b, t in per_iteration.items()
        )
        if "sumo" in per_iteration:
            ratios = ", ".join(
                f"{b} {per_iteration['sumo'] / t:.1f}×"
                for b, t in per_iteration.items()
                if b != "sumo"
            )
            line += f"  (faster than sumo: {ratios})"
        print(f"  δ={delta:<3d} {line}")


def _full(args, root: str) -> None:
    cfg = resolve_config([], _setup("twin-fast", args))
    run = Run(cfg=cfg, store=ArtifactStore(f"{root}/full"), command=["b"])
    started = time.perf_counter()
    artifact = train_pcp.train_pcp(run, args.full)
    wall = time.perf_counter() - started
    curve = pq.read_table(artifact.file(train_pcp.CURVE_FILE)).column("wall_seconds")
    m = artifact.manifest.metrics
    print(
        f"twin-fast δ={args.full}, {cfg.pcp.iterations} iterations, {cfg.pcp.twin_rings} rings: "
        f"{wall / 60:.2f} min wall for the stage ({curve.to_pylist()[-1] / 60:.2f} min in "
        f"training, first iteration {curve.to_pylist()[0]:.1f} s), "
        f"{m['sim_steps']:,} sim steps, final mean ego speed {m['final_mean_ego_speed']:.3f} m/s"
    )


if __name__ == "__main__":
    main()
