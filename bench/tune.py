"""Trials per hour of ``perp tune`` on this machine, and the SUMO judging time of its best
trial (issue #38, design §4.8).

Runs, in one process and one fresh store: (a) ``--trials`` trials of a tune file (its own
search space and scale, fewer trials) through ``perp_cli.tune.search``, as ``perp tune``
does, and prints trials per hour; (b) as the baseline, the first trial's PCP trained again
by itself in another fresh store (``train_pcp``, no tune around it), beside its training
time inside the tune (what the pruning hook costs a training), and the tune's wall time
against its trials' own training (what the twin score and the journal add); (c) the best
trial's PCP judged in SUMO as the README judges it (``--driver perfect --policy pcp
--baselines human,osl``) on ``--rollouts`` paired rollouts, its wall time and the time per
50 rollouts. Usage:

    python bench/tune.py [--tune experiments/tune/pcp-ridge.toml] [--trials 3] [--rollouts 10]
        [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, QUICK_CONFIG, Run
from perp_cli.store import ArtifactStore
from perp_cli.tune import search, space


def _run(store: Path, files, sets=()) -> Run:
    cfg = resolve_config(list(files), list(sets))
    return Run(cfg=cfg, store=ArtifactStore(store), command=["bench/tune.py"], build_missing=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tune", type=Path, default=EXPERIMENTS_DIR / "tune" / "pcp-ridge.toml")
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--rollouts", type=int, default=10, help="SUMO rollouts judging it")
    parser.add_argument("--quick", action="store_true", help="experiments/quick.toml's scale")
    args = parser.parse_args()

    from perp_cli.stages import evaluate, plan, train_pcp

    spec = dataclasses.replace(space.load(args.tune, quick=args.quick), trials=args.trials)
    if args.quick:  # the tiny scale wins, as in perp tune --quick
        spec = dataclasses.replace(spec, configs=(*spec.configs, QUICK_CONFIG))
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "tune"
        run = _run(store, spec.configs)

        def run_of(sets):
            return dataclasses.replace(run, cfg=resolve_config(list(spec.configs), list(sets)))

        start = time.perf_counter()
        artifact, _ = search.tune(run, spec, run_of)
        tune_s = time.perf_counter() - start
        m = artifact.manifest.metrics
        best = artifact.file(search.BEST_FILE)

        # (b) The first trial's PCP alone: its values as a layer, trained in a fresh store.
        import pandas as pd

        trials = pd.read_parquet(artifact.file(search.TRIALS_FILE)).sort_values("trial")
        # Each trial's own training time, from its PCP's manifest: the rest is the search's.
        walls = [
            run.store.open("pcp", pcp).manifest.metrics["wall_seconds"] for pcp in trials["pcp"]
        ]
        first = trials.iloc[0]
        sets = [f"{c.removeprefix('param ')}={first[c]}" for c in trials if c.startswith("param ")]
        alone = _run(Path(tmp) / "alone", spec.configs, sets)
        start = time.perf_counter()
        train_pcp.train_pcp(alone, spec.delta)
        alone_s = time.perf_counter() - start

        # (c) The best trial judged in SUMO, with the README's flags.
        judge_sets = ["eval.driver=perfect", f"eval.rollouts={args.rollouts}"]
        judge = _run(store, [*spec.configs, best], judge_sets)
        start = time.perf_counter()
        evaluate.evaluate_delta(judge, spec.delta, ["human", "osl", "pcp"], plan.need(judge))
        judge_s = time.perf_counter() - start

    per_trial = tune_s / args.trials
    print(f"tune file {args.tune.name}: {args.trials} trials, δ = {spec.delta}, "
          f"{spec.rollouts} held-out twin episodes a trial")  # fmt: skip
    print(f"(a) perp tune: {tune_s:.1f} s, {per_trial:.1f} s a trial = "
          f"{3600 / per_trial:.0f} trials per hour ({m['complete']} complete, "
          f"{m['pruned']} pruned)")  # fmt: skip
    print(f"    of which the trials' PCPs trained {sum(walls):.1f} s: (a) / that = "
          f"{tune_s / sum(walls):.2f} (the twin score and journal add the rest)")  # fmt: skip
    print(f"(b) the first trial's PCP trained alone: {alone_s:.1f} s, against "
          f"{walls[0]:.1f} s inside the tune: ratio {walls[0] / alone_s:.2f}")  # fmt: skip
    print(f"(c) the best trial judged in SUMO, {args.rollouts} paired rollouts x 3 policies "
          f"(PCP training included where the tune did not keep it): {judge_s:.1f} s; "
          f"{judge_s * 50 / args.rollouts:.0f} s per 50 rollouts")  # fmt: skip


if __name__ == "__main__":
    main()
