"""``perp train-perp``: a residual policy on the frozen PCP of one hold length (design §4.3).

PeRP observes the DTI latent of the last T sim-step states (z = mu), TA-RP the true trait,
V-RP neither. Traits are drawn per episode from the five. The artifact's inputs are the PCP
(and for PeRP the DTI) with their manifest hashes, so a new PCP means a new residual id.
"""

from __future__ import annotations

from pathlib import Path

from perp_cli import pipeline
from perp_cli.errors import UserError
from perp_cli.names import VARIANTS
from perp_cli.pipeline import Need, residual_config
from perp_cli.pipeline.runtime import Run
from perp_cli.policies.residual import OBSERVE
from perp_cli.seeding import derive_seed
from perp_cli.stages import trials
from perp_cli.stages.common import build, checkpoints, existing, refuse_unrunnable
from perp_cli.store import Artifact


def residual_id(run: Run, delta: int, variant: str) -> str:
    return pipeline.artifact_id(run, pipeline.residual(delta, variant))


def find(run: Run, delta: int, variant: str) -> Artifact | None:
    """The residual of this config, its PCP and (for PeRP) its DTI, if it has been trained."""
    return existing(run, "residual", residual_id(run, delta, variant))


def train_residual(run: Run, delta: int, variant: str, need: Need) -> Artifact:
    """Train (or reuse) this config's residual; its PCP (and for PeRP its DTI) from ``need``."""
    if variant not in VARIANTS:
        raise UserError(f"--variant {variant!r} is not one of: {', '.join(VARIANTS)}.")
    refuse_unrunnable(run, {"residual"})  # before any input is built
    node = pipeline.residual(delta, variant)
    inputs = [need(i) for i in pipeline.inputs(run, node)]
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


def env_kwargs(run: Run, delta: int, variant: str, inputs: list[Artifact], scenario=None) -> dict:
    """The RingEnv a residual of this variant trains and is evaluated on (less the horizon),
    on ``scenario``'s ring (default: [scenario], the one it trains on)."""
    scenario = scenario or run.cfg.scenario
    from perp_cli.dti import load as load_dti
    from perp_cli.policies import pcp as pcp_policy

    r = run.cfg.residual
    by_kind = {a.kind: a for a in inputs}
    kwargs = {
        "hold_length": delta,
        "driver": r.driver,
        "driver_params": run.cfg.driver,
        "action": "residual",
        "base_policy": pcp_policy.load(
            by_kind["pcp"],
            sample=r.pcp_action == "sample",
            seed=derive_seed(run.cfg.seed, "residual-pcp", delta, variant),
            scenario=scenario,
        ),
        "observe": OBSERVE[variant],
        "reward": r.reward,
        "residual_bound": r.residual_bound,
        "record": "ego",
        "scenario": scenario,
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
    r = run.cfg.residual
    kwargs = env_kwargs(run, delta, variant, inputs)
    sampling = kwargs["base_policy"].sample
    best = trials.train_best(
        run,
        trials.Trials(
            name=f"{variant} δ={delta}",
            settings=r,
            seed_labels=("residual", delta, variant),
            env_kwargs=kwargs,
            checkpoints=lambda file, of_trials: _checkpoints(run, aid, sampling, file, of_trials),
            score=lambda model: _score(run, delta, kwargs, model),
            score_key="score_fleet_speed",
            first_is_the_training=True,
        ),
        directory,
    )
    metrics = {
        "final_mean_ego_speed": best.trained.final_mean_ego_speed,
        "final_mean_episode_reward": best.trained.curve[-1]["mean_episode_reward"],
        "iterations": r.iterations,
        "sim_steps": best.sim_steps,
        "wall_seconds": best.wall_seconds,
        "sim_steps_per_second": best.sim_steps / best.wall_seconds,
        "seed": best.seed,
        "backend": r.backend,
        "update": r.update,
    }
    if r.trials > 1:
        metrics |= {"best_trial": best.trial, "trials": best.trials}
    return metrics


def _score(run: Run, delta: int, kwargs: dict, model) -> float:
    """The fleet's average speed over ``residual.trial_rollouts`` seeded rollouts."""
    return trials.score_rollouts(
        run.cfg.residual,
        {**kwargs, "record": "all"},
        (run.cfg.seed, f"residual-trial-score-{delta}"),
        act=lambda obs: model.predict(obs, deterministic=True)[0],
        measure=lambda rewards, info: info["metrics"]["avg_speed"],
    )


def _checkpoints(run: Run, aid: str, sampling: bool, file: str, of_trials: str):
    """Resume checkpoints, unless the frozen PCP samples (``residual.pcp_action = "sample"``,
    or an imported authors' PCP, which always does): its sampling stream moves with every
    decision and is not part of what a checkpoint rebuilds."""
    if sampling:
        run.log(
            f"residual {aid}: no resume checkpoints while the frozen PCP samples its advice: "
            "if this training is interrupted, it starts again from scratch."
        )
        return None
    return checkpoints(
        run, "residual", aid, file, f"residual {aid}{of_trials}", run.cfg.residual.checkpoint_every
    )
