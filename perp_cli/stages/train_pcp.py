"""``perp train-pcp``: the piecewise-constant policy of one hold length, trained with TRPO.

With ``pcp.trials = N`` it trains N seeds, scores each by the mean ego speed of a few seeded
rollouts with the five traits, and keeps the best (the paper kept its best PCP per δ);
every trial's seed and score goes into the manifest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from perp_cli import pipeline
from perp_cli.errors import UserError
from perp_cli.pipeline import pcp_config
from perp_cli.pipeline.runtime import Run
from perp_cli.policies.trpo import decisions_per_iteration
from perp_cli.stages import trials
from perp_cli.stages.common import build, checkpoints, existing, refuse_unrunnable
from perp_cli.stages.trials import CURVE_FILE as CURVE_FILE
from perp_cli.store import Artifact


def pcp_id(run: Run, delta: int) -> str:
    return pipeline.artifact_id(run, pipeline.pcp(delta))


def find(run: Run, delta: int) -> Artifact | None:
    """The PCP for ``delta`` under the current config, if it has been made."""
    return existing(run, "pcp", pcp_id(run, delta))


def train_pcp(run: Run, delta: int) -> Artifact:
    """Train (or reuse) this config's PCP for ``delta``; an imported one cannot be trained."""
    if run.cfg.pcp.source == "authors":
        raise UserError(
            f"pcp.source is 'authors': that PCP is imported, not trained; run "
            f"`{pipeline.command(run, pipeline.pcp(delta))}` with the authors' release directory."
        )
    refuse_unrunnable(run, {"pcp"})
    aid = pcp_id(run, delta)
    artifact, cached = build(
        run,
        "pcp",
        aid,
        pcp_config(run, delta),
        [],
        lambda directory: _train(run, delta, aid, directory),
    )
    if cached:
        run.log(f"cached: pcp {aid}")
    else:
        m = artifact.manifest.metrics
        run.log(
            f"trained pcp {aid}: mean ego speed {m['final_mean_ego_speed']:.3f} m/s, "
            f"{m['sim_steps']:,} sim steps in {m['wall_seconds']:.1f} s "
            f"({m['sim_steps_per_second']:,.0f} steps/s)"
        )
    return artifact


def _train(run: Run, delta: int, aid: str, directory: Path) -> dict:
    pcp = run.cfg.pcp
    env_kwargs = {
        "hold_length": delta,
        "driver": pcp.driver,
        "driver_params": run.cfg.driver,
        "action": "pcp",
        "pcp_levels": pcp.levels,
        "pcp_speed_range": pcp.speed_range,
        "record": "ego",
        "scenario": run.cfg.scenario,
        "reward": pcp.reward,
    }
    # The reward is v/35 averaged over the hold, v the car's own speed or the fleet's: a
    # decision's or rollout's mean reward is that mean speed.
    own_speed = pcp.reward == "speed"
    best = trials.train_best(
        run,
        trials.Trials(
            name=f"pcp δ={delta}",
            settings=pcp,
            seed_labels=("pcp", delta),
            env_kwargs=env_kwargs,
            checkpoints=lambda file, of_trials: checkpoints(
                run, "pcp", aid, file, f"pcp {aid}{of_trials}", pcp.checkpoint_every
            ),
            score=lambda model: _score(run, delta, env_kwargs, model),
            score_key="score_mean_ego_speed" if own_speed else "score_mean_fleet_speed",
            # The curve's ego speed: from the reward where it is the ego's, else from the
            # observation (the ego's speed at the end of each hold).
            speed_of_reward=(lambda r: np.asarray(r) * run.cfg.scenario.max_speed)
            if own_speed
            else None,
        ),
        directory,
    )
    wall = best.wall_seconds
    return {
        "final_mean_ego_speed": best.trained.final_mean_ego_speed,
        "iterations": pcp.iterations,
        "sim_steps": best.sim_steps,
        "wall_seconds": wall,
        "sim_steps_per_second": best.sim_steps / wall if wall > 0 else None,
        "decisions_per_iteration": decisions_per_iteration(pcp, delta, run.cfg.scenario.advised),
        "backend": pcp.backend,
        "update": pcp.update,
        "best_trial": best.trial,
        "trials": best.trials,
    }


def _score(run: Run, delta: int, env_kwargs: dict, model) -> float:
    """Mean speed of ``pcp.trial_rollouts`` seeded rollouts with the five traits: the ego's,
    or the fleet's with ``pcp.reward = "fleet"`` (the speed the reward is)."""
    from perp_cli.policies.pcp import advisor_from_model

    v_max = run.cfg.scenario.max_speed
    advisor = advisor_from_model(model, v_max)
    return trials.score_rollouts(
        run.cfg.pcp,
        {**env_kwargs, "driver": "trait"},
        (run.cfg.seed, f"pcp-trial-score-{delta}"),
        act=advisor.action,
        measure=lambda rewards, info: float(np.mean(rewards)) * v_max,
    )
