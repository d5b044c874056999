"""``perp collect``: the DTI dataset — windows of ego states under a PCP's advice (design §5.1).

Rollouts cycle the five traits so that they stay balanced; every sim step's ego state after
warm-up is recorded and cut into windows of T steps; rollouts (never windows) are split
80/20 into train and val.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from perp_cli import pipeline
from perp_cli.config import TRAITS
from perp_cli.pipeline import Need, dataset_config
from perp_cli.pipeline.runtime import Run
from perp_cli.progress import progress_bar
from perp_cli.seeding import derive_seed, episode_seeds
from perp_cli.stages.common import build
from perp_cli.store import Artifact

DATASET_FILE = "windows.parquet"


def dataset_id(run: Run, delta: int) -> str:
    """The id of this config's dataset for ``delta``: a hash over its config and the PCP's id."""
    return pipeline.artifact_id(run, pipeline.dataset(delta))


def collect_dataset(run: Run, delta: int, need: Need) -> Artifact:
    """Collect (or reuse) this config's dataset for ``delta``; its PCP from ``need``."""
    pcp = need(pipeline.pcp(delta))
    aid = dataset_id(run, delta)
    artifact, cached = build(
        run,
        "dataset",
        aid,
        dataset_config(run, delta),
        [pcp],
        lambda directory: _collect(run, delta, pcp, aid, directory),
    )
    m = artifact.manifest.metrics
    run.log(f"{'cached' if cached else 'collected'}: dataset {aid} ({m['windows']:,} windows)")
    return artifact


def rollout_states(
    run: Run, delta: int, advisor, trait_mu: float, seed: int, warmup_steps: int, horizon: int
) -> np.ndarray:
    """Every sim step's ego state after warm-up, (horizon, 3), of one rollout. With several
    advised cars every one runs the PCP, and the ego's states are the dataset's."""
    from perp_cli.sim import RingEnv

    kwargs = dict(
        hold_length=delta,
        warmup_steps=warmup_steps,
        horizon=horizon,
        driver="trait",
        trait_mu=trait_mu,
        action="pcp",
        record="ego",
        record_states=True,
        scenario=run.cfg.scenario,
        **getattr(advisor, "env_kwargs", {}),  # the PCP's levels (an authors' PCP: the 18)
    )
    if run.cfg.scenario.advised > 1:
        return _ego_states_among_several(kwargs, advisor, seed)
    env = RingEnv(**kwargs)
    try:
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(advisor.action(obs))
            done = terminated or truncated
        return np.asarray(info["states"], dtype=np.float32)
    finally:
        env.close()


def _ego_states_among_several(kwargs: dict, advisor, seed: int) -> np.ndarray:
    from perp_cli.sim.parallel_env import RingParallelEnv

    env = RingParallelEnv(**kwargs)
    try:
        obs, _ = env.reset(seed=seed)
        while env.agents:
            obs, _, _, _, infos = env.step({a: advisor.action(o) for a, o in obs.items()})
        return np.asarray(infos[env.possible_agents[0]]["states"], dtype=np.float32)
    finally:
        env.close()


def _collect(run: Run, delta: int, pcp: Artifact, aid: str, directory: Path) -> dict:
    from perp_cli.dti.windows import RolloutStates, windows_table, write_dataset
    from perp_cli.policies import pcp as pcp_policy

    c = run.cfg.collect
    advisor = pcp_policy.load(
        pcp,
        sample=c.pcp_action == "sample",
        seed=derive_seed(run.cfg.seed, "collect-pcp"),
        scenario=run.cfg.scenario,
    )
    seeds = episode_seeds(run.cfg.seed, f"collect-d{delta}", c.rollouts)
    rollouts = []
    started = time.perf_counter()
    with progress_bar(run.progress, f"collect δ={delta}", c.rollouts) as advance:
        for i, seed in enumerate(seeds):
            trait_index = i % len(TRAITS)
            states = rollout_states(
                run, delta, advisor, TRAITS[trait_index], seed, c.warmup_steps, c.horizon
            )
            rollouts.append(RolloutStates(i, TRAITS[trait_index], trait_index, delta, seed, states))
            advance()
    wall = time.perf_counter() - started
    table = windows_table(
        rollouts,
        c.window,
        c.window_stride,
        c.val_fraction,
        derive_seed(run.cfg.seed, "collect-split", delta),
        aid,
    )
    write_dataset(table, directory / DATASET_FILE)
    traits = np.asarray(table.column("trait_mu").to_numpy())
    splits = np.asarray(table.column("split").to_pylist())
    return {
        "windows": int(table.num_rows),
        "rollouts": c.rollouts,
        "windows_per_trait": {f"{t:+.1f}": int(np.sum(traits == t)) for t in TRAITS},
        "windows_per_split": {s: int(np.sum(splits == s)) for s in ("train", "val")},
        "short_rollouts": sum(len(r.states) < c.horizon for r in rollouts),
        "wall_seconds": wall,
    }
