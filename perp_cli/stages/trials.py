"""The trainers' one trial loop: train ``trials`` seeds with TRPO, score each on seeded SUMO
rollouts with the five traits, keep the best (design §4.2, §4.3).

``perp train-pcp`` and ``perp train-perp`` differ only in what ``Trials`` holds (the env,
the seed stream, the score), so a change to how trials are run, scored or kept is made once
and re-ids both kinds (this module is in the code versions of both, ``perp_cli.store.versions``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from perp_cli.config import TRAITS
from perp_cli.pipeline.runtime import Run
from perp_cli.progress import progress_bar
from perp_cli.seeding import derive_seed, episode_seeds

#: What both trainers write beside the model: the training curve a report draws.
CURVE_FILE = "training_curve.parquet"


@dataclass(frozen=True)
class Trials:
    """What one stage's trials are: the training env and how a trained model is scored."""

    name: str  # the progress bar's label, e.g. "pcp δ=20"
    settings: Any  # the stage's TRPO settings (``pcp`` or ``residual``): trials, iterations…
    seed_labels: tuple  # ``derive_seed``'s labels of the training seeds, e.g. ("pcp", 20)
    env_kwargs: dict[str, Any]  # the training env's arguments, less warm-up and horizon
    #: Resume checkpoints of one trial: (file name, " trial 2/3" or "") → ``Checkpoints``.
    checkpoints: Callable[[str, str], Any]
    score: Callable[[Any], float]  # a trained model → its validation score
    score_key: str  # the score's name in each trial's record
    speed_of_reward: Callable[[np.ndarray], np.ndarray] | None = None
    #: The residuals had one training before they had trials: their trial 0 keeps that
    #: training's seed, directories and checkpoint name, and a single training's curve has
    #: no trial column (so ``trials = 1`` is that training, byte for byte).
    first_is_the_training: bool = False


@dataclass(frozen=True)
class Best:
    trial: int
    seed: int
    trained: Any  # ``policies.trpo.TrainingRun``: the kept model and its curve
    trials: list[dict]  # every trial's seed, score, final speed and wall time
    sim_steps: int  # over every trial
    wall_seconds: float  # over every trial


def train_best(run: Run, trials: Trials, directory: Path) -> Best:
    """Train every trial into ``directory``; save the best model and every trial's curve."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from perp_cli.policies.trpo import make_training_env, save_model, train_trpo

    s = trials.settings
    records: list[dict] = []
    rows: list[dict] = []
    best: tuple[int, Any, int] | None = None
    for trial in range(s.trials):
        single = trials.first_is_the_training and trial == 0
        name = "" if single else f"trial-{trial}"
        seed = derive_seed(run.cfg.seed, *trials.seed_labels, *(() if single else ("trial", trial)))
        of_trials = f" trial {trial + 1}/{s.trials}" if s.trials > 1 else ""
        venv = make_training_env(
            s, seed, warmup_steps=s.warmup_steps, horizon=s.horizon, **trials.env_kwargs
        )
        try:
            with progress_bar(
                run.progress,
                f"{trials.name}{of_trials}",
                s.iterations,
                fields="ego {mean_ego_speed:.2f} m/s",
            ) as advance:
                trained = train_trpo(
                    venv,
                    s,
                    hold_length=trials.env_kwargs["hold_length"],
                    seed=seed,
                    tensorboard_dir=directory / "tensorboard" / name,
                    on_iteration=lambda row: advance(mean_ego_speed=row["mean_ego_speed"]),
                    observe=run.observe_training,
                    speed_of_reward=trials.speed_of_reward,
                    checkpoints=trials.checkpoints(f"{name or 'train'}.ckpt", of_trials),
                )
        finally:
            venv.close()
        score = trials.score(trained.model) if s.trials > 1 else None
        records.append(
            {
                "trial": trial,
                "seed": seed,
                trials.score_key: score,
                "final_mean_ego_speed": trained.final_mean_ego_speed,
                "wall_seconds": trained.wall_seconds,
            }
        )
        tagged = s.trials > 1 or not trials.first_is_the_training
        rows += [{"trial": trial, **row} if tagged else row for row in trained.curve]
        if best is None or (score is not None and score > records[best[0]][trials.score_key]):
            best = (trial, trained, seed)
        run.debug(f"trial {trial}: seed {seed}, score {score}")
    assert best is not None
    best_trial, trained, seed = best
    save_model(trained.model, directory / "model.zip")
    pq.write_table(pa.Table.from_pylist(rows), directory / CURVE_FILE)
    return Best(
        trial=best_trial,
        seed=seed,
        trained=trained,
        trials=records,
        sim_steps=trained.sim_steps * s.trials,
        wall_seconds=sum(t["wall_seconds"] for t in records),
    )


def score_rollouts(
    settings: Any,
    env_kwargs: dict[str, Any],
    seeds: tuple[int, str],
    act: Callable[[Any], Any],
    measure: Callable[[list[float], dict], float],
) -> float:
    """A trial's validation score: the mean of ``measure(rewards, last info)`` over
    ``settings.trial_rollouts`` SUMO rollouts of ``RingEnv(**env_kwargs)`` (whatever backend
    it trained on), episode seeds from ``seeds`` (root, stream), the traits cycled. With
    several advised cars every car runs the trial and the ego's rewards are measured."""
    from perp_cli.sim import RingEnv

    kwargs = {**env_kwargs, "warmup_steps": settings.warmup_steps, "horizon": settings.horizon}
    if kwargs["scenario"].advised > 1:
        return _score_among_several(settings, kwargs, seeds, act, measure)
    env = RingEnv(**kwargs)
    scores = []
    try:
        for i, seed in enumerate(episode_seeds(*seeds, settings.trial_rollouts)):
            env.trait_mu = TRAITS[i % len(TRAITS)]
            obs, _ = env.reset(seed=seed)
            done, rewards = False, []
            while not done:
                obs, reward, terminated, truncated, info = env.step(act(obs))
                rewards.append(reward)
                done = terminated or truncated
            scores.append(measure(rewards, info))
    finally:
        env.close()
    return float(np.mean(scores))


def _score_among_several(settings, kwargs, seeds, act, measure) -> float:
    from perp_cli.sim.parallel_env import RingParallelEnv

    env = RingParallelEnv(**kwargs)
    ego, scores = env.possible_agents[0], []
    try:
        for i, seed in enumerate(episode_seeds(*seeds, settings.trial_rollouts)):
            chosen = [TRAITS[i % len(TRAITS)]] + [None] * (len(env.possible_agents) - 1)
            obs, _ = env.reset(seed=seed, options={"trait_mu": chosen})
            rewards = []
            while env.agents:
                obs, reward, _, _, infos = env.step({a: act(o) for a, o in obs.items()})
                rewards.append(reward[ego])
            scores.append(measure(rewards, infos[ego]))
    finally:
        env.close()
    return float(np.mean(scores))
