"""Is the learned advice on the authors-code ego decorative? A check of the penetration store.

    python experiments/results/penetration_cap_check.py [--ego authors-code] [--jobs 2]

On the authors-code ego SUMO caps every advised car's command at its safe speed with a
0.1 m gap (speed mode 31), so any advice above that speed drives the car the same way. If
PeRP's gain over no advice comes from the cap and not from the advice, then advising every
advised car the top speed (35 m/s, every decision) gives the same rollouts. This runs that
constant top-speed advice in SUMO on the same 50 episodes (seeds, traits, warm-up, horizon)
as the shipped evals, at every k of the study, and prints, per k, its fleet speed beside
each training seed's PeRP and PCP and the largest per-rollout difference. Nothing is
written.
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd

from perp_cli.config import resolve_config
from perp_cli.pipeline.rollouts import PolicySpec, run_rollouts
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run, open_store
from perp_cli.runs import study
from perp_cli.stages.evaluate import ROLLOUTS_FILE, rollout_tasks

STUDY_FILE = EXPERIMENTS_DIR / "penetration.toml"


def top_speed_rollouts(run: Run, delta: int, jobs: int) -> pd.DataFrame:
    """The eval's episodes with every advised car told the scenario's top speed."""
    scenario = run.cfg.scenario
    spec = PolicySpec("top", "constant", {"scenario": scenario}, advice=scenario.max_speed)
    _, tasks = rollout_tasks(run, delta, [spec])
    return pd.DataFrame([row for row, _ in run_rollouts(tasks, jobs)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ego", default="authors-code")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    spec = study.load(STUDY_FILE)
    (ego,) = [e for e in spec.egos if e.name == args.ego]
    run = Run(cfg=resolve_config(), store=open_store(EXPERIMENTS_DIR / "results" / "penetration"))
    jobs = study.plan(run, spec)
    print(f"ego {ego.name}: fleet avg. speed (m/s) over rollouts without a collision; "
          "max |Δ| per rollout against top-speed advice")  # fmt: skip
    for delta in spec.deltas:
        for k in spec.advised:
            r = study.ego_run(run, spec, ego, k)
            top = top_speed_rollouts(r, delta, args.jobs).set_index("rollout")
            kept = ~top.collided
            line = [f"δ={delta} k={k}: top speed {top.avg_speed[kept].mean():.3f}"]
            for j in jobs:
                if j.kind != "eval" or not j.key.startswith(f"{study.prefix(ego, k)}/eval-"):
                    continue
                evaluation = run.store.open("eval", j.artifact_id)
                rollouts = pd.read_parquet(evaluation.file(ROLLOUTS_FILE))
                for policy in ("pcp", "perp"):
                    mine = rollouts.loc[rollouts.policy == policy].set_index("rollout")
                    both = kept & ~mine.collided
                    gap = np.abs(mine.avg_speed[both] - top.avg_speed[both]).max()
                    line.append(f"{policy} s{j.seed} {mine.avg_speed[both].mean():.3f} "
                                f"(max |Δ| {gap:.3g})")  # fmt: skip
            print("; ".join(line), flush=True)


if __name__ == "__main__":
    main()
