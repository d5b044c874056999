"""``perp train-pcp``: the piecewise-constant policy of one hold length, trained with TRPO.

With ``pcp.trials = N`` it trains N seeds, scores each by the mean ego speed of a few seeded
rollouts with the five traits, and keeps the best (the paper kept its best PCP per δ);
every trial's seed and score goes into the manifest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from perp_cli import portable
from perp_cli.config import TRAITS, stage_config
from perp_cli.errors import UserError
from perp_cli.policies.trpo import decisions_per_iteration, training_code
from perp_cli.progress import progress_bar
from perp_cli.runtime import Run
from perp_cli.seeding import derive_seed, episode_seeds
from perp_cli.stages.common import build, checkpoints, existing, require
from perp_cli.store import Artifact, artifact_id

CURVE_FILE = "training_curve.parquet"


def pcp_config(run: Run, delta: int) -> dict:
    """What the PCP artifact depends on: its id is a hash of this (and the code versions).

    An imported PCP (``pcp.source = "authors"``) depends on nothing but its hold length:
    its weights come from outside, and ``perp import-pcp`` refuses to put other weights
    under an id that already holds some (unless --force, which makes what stands on it stale).
    """
    if run.cfg.pcp.source == "authors":
        return {"delta": delta, "source": "authors"}
    config = {"delta": delta, "seed": run.cfg.seed, **stage_config(run.cfg, "scenario", "pcp")}
    return config | training_code(run.cfg.pcp) | portable.tag(run.cfg)


def pcp_id(run: Run, delta: int) -> str:
    prefix = f"pcp-d{delta}-authors" if run.cfg.pcp.source == "authors" else f"pcp-d{delta}"
    return artifact_id("pcp", pcp_config(run, delta), [], prefix)


def make_command(run: Run, delta: int) -> str:
    """The command that makes this config's PCP for ``delta``."""
    if run.cfg.pcp.source == "authors":
        return f"perp import-pcp DIR --delta {delta}"
    return f"perp train-pcp --delta {delta}"


def find(run: Run, delta: int) -> Artifact | None:
    """The PCP for ``delta`` under the current config, if it has been made."""
    return existing(run, "pcp", pcp_id(run, delta))


def require_pcp(run: Run, delta: int) -> Artifact:
    """The PCP for ``delta``; trained under --build-missing (an imported one cannot be)."""
    return require(
        run,
        "pcp",
        pcp_id(run, delta),
        f"PCP for hold length {delta}",
        make_command(run, delta),
        lambda: run_stage(run, delta),
    )


def run(run: Run, delta: int) -> Artifact:
    if run.cfg.pcp.source == "authors":
        raise UserError(
            f"pcp.source is 'authors': that PCP is imported, not trained; run "
            f"`{make_command(run, delta)}` with the authors' release directory."
        )
    config = pcp_config(run, delta)
    aid = pcp_id(run, delta)
    artifact, cached = build(
        run, "pcp", aid, config, [], lambda directory: _train(run, delta, aid, directory)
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


run_stage = run


def _train(run: Run, delta: int, aid: str, directory: Path) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from perp_cli.policies.trpo import make_training_env, save_model, train_trpo

    cfg = run.cfg
    pcp = cfg.pcp
    trials, rows, best = [], [], None
    for trial in range(pcp.trials):
        seed = derive_seed(cfg.seed, "pcp", delta, "trial", trial)
        venv = make_training_env(
            pcp,
            seed,
            hold_length=delta,
            warmup_steps=pcp.warmup_steps,
            horizon=pcp.horizon,
            driver=pcp.driver,
            action="pcp",
            record="ego",
            scenario=cfg.scenario,
        )
        of_trials = f" trial {trial + 1}/{pcp.trials}" if pcp.trials > 1 else ""
        label = f"pcp δ={delta}{of_trials}"
        try:
            with progress_bar(
                run.progress, label, pcp.iterations, fields="ego {mean_ego_speed:.2f} m/s"
            ) as advance:
                trained = train_trpo(
                    venv,
                    pcp,
                    hold_length=delta,
                    seed=seed,
                    tensorboard_dir=directory / "tensorboard" / f"trial-{trial}",
                    on_iteration=lambda row: advance(mean_ego_speed=row["mean_ego_speed"]),
                    # The PCP's reward is v_ego/35 averaged over the hold: its mean ego speed.
                    speed_of_reward=lambda rewards: np.asarray(rewards) * cfg.scenario.max_speed,
                    checkpoints=checkpoints(
                        run,
                        "pcp",
                        aid,
                        f"trial-{trial}.ckpt",
                        f"pcp {aid}{of_trials}",
                        pcp.checkpoint_every,
                    ),
                )
        finally:
            venv.close()
        score = _score(run, delta, trained.model) if pcp.trials > 1 else None
        trials.append(
            {
                "trial": trial,
                "seed": seed,
                "score_mean_ego_speed": score,
                "final_mean_ego_speed": trained.final_mean_ego_speed,
                "wall_seconds": trained.wall_seconds,
            }
        )
        rows += [{"trial": trial, **row} for row in trained.curve]
        if best is None or (score is not None and score > trials[best[0]]["score_mean_ego_speed"]):
            best = (trial, trained)
        run.debug(f"trial {trial}: seed {seed}, score {score}")
    assert best is not None
    best_trial, trained = best
    save_model(trained.model, directory / "model.zip")
    pq.write_table(pa.Table.from_pylist(rows), directory / CURVE_FILE)
    wall = sum(t["wall_seconds"] for t in trials)
    sim_steps = trained.sim_steps * pcp.trials
    return {
        "final_mean_ego_speed": trained.final_mean_ego_speed,
        "iterations": pcp.iterations,
        "sim_steps": sim_steps,
        "wall_seconds": wall,
        "sim_steps_per_second": sim_steps / wall if wall > 0 else None,
        "decisions_per_iteration": decisions_per_iteration(pcp, delta),
        "backend": pcp.backend,
        "update": pcp.update,
        "best_trial": best_trial,
        "trials": trials,
    }


def _score(run: Run, delta: int, model) -> float:
    """Mean ego speed of ``pcp.trial_rollouts`` seeded rollouts with the five traits."""
    from perp_cli.policies.pcp import advisor_from_model
    from perp_cli.sim import RingEnv

    cfg = run.cfg
    advisor = advisor_from_model(model, cfg.scenario.max_speed)
    speeds = []
    env = RingEnv(
        hold_length=delta,
        warmup_steps=cfg.pcp.warmup_steps,
        horizon=cfg.pcp.horizon,
        driver="trait",
        action="pcp",
        record="ego",
        scenario=cfg.scenario,
    )
    try:
        for i, seed in enumerate(
            episode_seeds(cfg.seed, f"pcp-trial-score-{delta}", cfg.pcp.trial_rollouts)
        ):
            env.trait_mu = TRAITS[i % len(TRAITS)]
            obs, _ = env.reset(seed=seed)
            done, rewards = False, []
            while not done:
                obs, reward, terminated, truncated, _ = env.step(advisor.action(obs))
                rewards.append(reward)
                done = terminated or truncated
            speeds.append(float(np.mean(rewards)) * cfg.scenario.max_speed)
    finally:
        env.close()
    return float(np.mean(speeds))
