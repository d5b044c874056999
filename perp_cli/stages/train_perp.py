"""``perp train-perp``: a residual policy on the frozen PCP of one hold length (design §4.3).

PeRP observes the DTI latent of the last T sim-step states (z = mu), TA-RP the true trait,
V-RP neither. Traits are drawn per episode from the five. The artifact's inputs are the PCP
(and for PeRP the DTI) with their manifest hashes, so a new PCP means a new residual id.
"""

from __future__ import annotations

from pathlib import Path

from perp_cli import portable
from perp_cli.config import stage_config
from perp_cli.errors import UserError
from perp_cli.names import VARIANTS
from perp_cli.policies.residual import OBSERVE
from perp_cli.policies.trpo import training_code
from perp_cli.progress import progress_bar
from perp_cli.runtime import Run
from perp_cli.seeding import derive_seed
from perp_cli.stages import train_dti, train_pcp
from perp_cli.stages.common import build, checkpoints, existing, require
from perp_cli.store import Artifact, artifact_id

CURVE_FILE = "training_curve.parquet"


def residual_config(run: Run, delta: int, variant: str) -> dict:
    return {
        "delta": delta,
        "variant": variant,
        "seed": run.cfg.seed,
        **stage_config(run.cfg, "scenario", "residual"),
    } | training_code(run.cfg.residual) | portable.tag(run.cfg)


def input_ids(run: Run, delta: int, variant: str) -> list[str]:
    """The ids of the PCP (and for PeRP the DTI) this residual stands on, under this config."""
    ids = [train_pcp.pcp_id(run, delta)]
    if variant == "perp":
        ids.append(train_dti.dti_id(run))
    return ids


def inputs_for(run: Run, delta: int, variant: str) -> list[Artifact]:
    """The PCP (and for PeRP the DTI) this residual stands on; built under --build-missing."""
    pcp = train_pcp.require_pcp(run, delta)
    return [pcp, train_dti.require_dti(run)] if variant == "perp" else [pcp]


def residual_id(run: Run, delta: int, variant: str) -> str:
    return artifact_id(
        "residual",
        residual_config(run, delta, variant),
        input_ids(run, delta, variant),
        f"{variant}-d{delta}",
    )


def find(run: Run, delta: int, variant: str) -> Artifact | None:
    """The residual of this config, its PCP and (for PeRP) its DTI, if it has been trained."""
    return existing(run, "residual", residual_id(run, delta, variant))


def require_residual(run: Run, delta: int, variant: str) -> Artifact:
    return require(
        run,
        "residual",
        residual_id(run, delta, variant),
        f"{variant} residual for hold length {delta}",
        f"perp train-perp --delta {delta} --variant {variant}",
        lambda: run_stage(run, delta, variant),
    )


def run(run: Run, delta: int, variant: str) -> Artifact:
    if variant not in VARIANTS:
        raise UserError(f"--variant {variant!r} is not one of: {', '.join(VARIANTS)}.")
    inputs = inputs_for(run, delta, variant)
    aid = residual_id(run, delta, variant)
    artifact, cached = build(
        run,
        "residual",
        aid,
        residual_config(run, delta, variant),
        inputs,
        lambda directory: _train(run, delta, variant, inputs, aid, directory),
    )
    if cached:
        run.log(f"cached: residual {aid}")
    else:
        m = artifact.manifest.metrics
        run.log(
            f"trained residual {aid}: mean ego speed {m['final_mean_ego_speed']:.3f} m/s in "
            f"{m['wall_seconds']:.1f} s ({m['sim_steps_per_second']:,.0f} sim steps/s)"
        )
    return artifact


run_stage = run


def env_kwargs(run: Run, delta: int, variant: str, inputs: list[Artifact]) -> dict:
    """The RingEnv a residual of this variant trains and is evaluated on (less the horizon)."""
    from perp_cli.dti import load as load_dti
    from perp_cli.policies import pcp as pcp_policy

    r = run.cfg.residual
    by_kind = {a.kind: a for a in inputs}
    kwargs = {
        "hold_length": delta,
        "driver": "trait",
        "action": "residual",
        "base_policy": pcp_policy.load(
            by_kind["pcp"],
            sample=r.pcp_action == "sample",
            seed=derive_seed(run.cfg.seed, "residual-pcp", delta, variant),
            scenario=run.cfg.scenario,
        ),
        "observe": OBSERVE[variant],
        "reward": r.reward,
        "residual_bound": r.residual_bound,
        "record": "ego",
        "scenario": run.cfg.scenario,
    }
    if variant == "perp":
        encoder = load_dti(by_kind["dti"])
        kwargs["trait_encoder"] = encoder
        kwargs["latent_dim"] = encoder.latent_dim
        kwargs["window_length"] = encoder.window
    return kwargs


def _train(
    run: Run, delta: int, variant: str, inputs: list[Artifact], aid: str, directory: Path
) -> dict:
    """One training, or with ``residual.trials = N`` N seeds scored in SUMO, the best kept
    (trial 0 has the seed a single training has, so trials = 1 is that training)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from perp_cli.policies.trpo import make_training_env, save_model, train_trpo

    r = run.cfg.residual
    kwargs = env_kwargs(run, delta, variant, inputs)
    trials, rows, best = [], [], None
    for trial in range(r.trials):
        labels = ("trial", trial) if trial else ()  # trial 0: the single training's seed
        seed = derive_seed(run.cfg.seed, "residual", delta, variant, *labels)
        of_trials = f" trial {trial + 1}/{r.trials}" if r.trials > 1 else ""
        venv = make_training_env(r, seed, warmup_steps=r.warmup_steps, horizon=r.horizon, **kwargs)
        try:
            with progress_bar(
                run.progress,
                f"{variant} δ={delta}{of_trials}",
                r.iterations,
                fields="ego {mean_ego_speed:.2f} m/s",
            ) as advance:
                trained = train_trpo(
                    venv,
                    r,
                    hold_length=delta,
                    seed=seed,
                    tensorboard_dir=directory / "tensorboard" / (f"trial-{trial}" if trial else ""),
                    on_iteration=lambda row: advance(mean_ego_speed=row["mean_ego_speed"]),
                    checkpoints=_checkpoints(
                        run, aid, kwargs["base_policy"].sample, trial, of_trials
                    ),
                )
        finally:
            venv.close()
        score = _score(run, delta, kwargs, trained.model) if r.trials > 1 else None
        trials.append({"trial": trial, "seed": seed, "score_fleet_speed": score,
                       "final_mean_ego_speed": trained.final_mean_ego_speed,
                       "wall_seconds": trained.wall_seconds})  # fmt: skip
        rows += [{"trial": trial, **row} if r.trials > 1 else row for row in trained.curve]
        if best is None or (score is not None and score > trials[best[0]]["score_fleet_speed"]):
            best = (trial, trained, seed)
    assert best is not None
    best_trial, trained, seed = best
    save_model(trained.model, directory / "model.zip")
    pq.write_table(pa.Table.from_pylist(rows), directory / CURVE_FILE)
    wall = sum(t["wall_seconds"] for t in trials)
    metrics = {
        "final_mean_ego_speed": trained.final_mean_ego_speed,
        "final_mean_episode_reward": trained.curve[-1]["mean_episode_reward"],
        "iterations": r.iterations,
        "sim_steps": trained.sim_steps * r.trials,
        "wall_seconds": wall,
        "sim_steps_per_second": trained.sim_steps * r.trials / wall,
        "seed": seed,
        "backend": r.backend,
        "update": r.update,
    }
    if r.trials > 1:
        metrics |= {"best_trial": best_trial, "trials": trials}
    return metrics


def _score(run: Run, delta: int, kwargs: dict, model) -> float:
    """A trial's validation score: the fleet's average speed over ``residual.trial_rollouts``
    seeded SUMO rollouts with the five traits (whatever backend it trained on)."""
    import numpy as np

    from perp_cli.config import TRAITS
    from perp_cli.seeding import episode_seeds
    from perp_cli.sim import RingEnv

    r = run.cfg.residual
    env = RingEnv(**{**kwargs, "record": "all"}, warmup_steps=r.warmup_steps, horizon=r.horizon)
    speeds = []
    try:
        seeds = episode_seeds(run.cfg.seed, f"residual-trial-score-{delta}", r.trial_rollouts)
        for i, seed in enumerate(seeds):
            env.trait_mu = TRAITS[i % len(TRAITS)]
            obs, _ = env.reset(seed=seed)
            done = False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            speeds.append(info["metrics"]["avg_speed"])
    finally:
        env.close()
    return float(np.mean(speeds))


def _checkpoints(run: Run, aid: str, sampling: bool, trial: int = 0, of_trials: str = ""):
    """Resume checkpoints, unless the frozen PCP samples (``residual.pcp_action = "sample"``,
    or an imported authors' PCP, which always does): its sampling stream moves with every
    decision and is not part of what a checkpoint rebuilds."""
    if sampling:
        run.log(
            f"residual {aid}: no resume checkpoints while the frozen PCP samples its advice: "
            "if this training is interrupted, it starts again from scratch."
        )
        return None
    name = f"trial-{trial}.ckpt" if trial else "train.ckpt"
    return checkpoints(
        run,
        "residual",
        aid,
        name,
        f"residual {aid}{of_trials}",
        run.cfg.residual.checkpoint_every,
    )
