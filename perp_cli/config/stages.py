"""The config's sections of the stages: TRPO and the PCP, the DTI's dataset and VAE, the
residuals, the evaluation, the wave dampers and the runtime (design §4–§6, §8). Part of
``perp_cli.config``, which re-exports every name; import from there.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from perp_cli.config.hashing import Hashed, HashedUnlessDefault, HashedWith, NotHashed
from perp_cli.config.scenario import (
    EPISODE_HORIZON,
    EPISODE_WARMUP_STEPS,
    PAPER_DELTAS,
    DriverName,
    Horizon,
    Iterations,
    PCPAction,
    ScenarioConfig,
    WarmupSteps,
    _Model,
)


class TRPOConfig(_Model):
    """What one TRPO training run takes: shared by the PCP and the residuals, which differ
    in their defaults (the paper's per policy), not in their settings."""

    iterations: Iterations = 1000
    warmup_steps: WarmupSteps = 1000
    horizon: Horizon = 2000
    gamma: Hashed[float] = Field(0.99, gt=0, le=1, description="TRPO discount factor per decision")
    learning_rate: Hashed[float] = Field(
        1e-4, gt=0, description="critic learning rate (TRPO); with PPO, actor and critic alike"
    )
    net_arch: Hashed[tuple[int, ...]] = Field(
        (64, 64), description="hidden layers of actor and critic"
    )
    activation: Hashed[Literal["tanh", "relu"]] = Field(
        "tanh", description="activation of the hidden layers of actor and critic"
    )
    n_envs: Hashed[int] = Field(1, ge=1, description="parallel SUMO processes")
    # The twin (design §1.6) trains on B numpy rings at once; SUMO stays the judge (eval).
    backend: HashedUnlessDefault[Literal["sumo", "twin"]] = Field(
        "sumo",
        description=(
            "'sumo': train on SUMO through libsumo; 'twin': on perp's numpy copy of this "
            "scenario's SUMO physics (perp_cli/twin), many rings per process"
        ),
    )
    twin_rings: Annotated[int, HashedWith("backend", "twin")] = Field(
        16,
        ge=1,
        description=(
            "with backend 'twin': rings stepped together; an iteration still collects "
            "n_envs episodes' worth of decisions, spread over the rings"
        ),
    )
    target_kl: Hashed[float] = Field(0.01, gt=0, description="TRPO trust-region size")
    update: HashedUnlessDefault[Literal["sb3-contrib", "fast"]] = Field(
        "sb3-contrib",
        description=(
            "'sb3-contrib': its TRPO update; 'fast': perp's computation of the same update "
            "(perp_cli/fast_trpo/: the KL's Hessian as the exact Fisher-vector product, "
            "the critic's loop compiled), about 5× faster per update, equal to sb3-contrib's "
            "up to float32 rounding on one batch but not bit for bit"
        ),
    )
    algorithm: HashedUnlessDefault[Literal["trpo", "ppo"]] = Field(
        "trpo",
        description=(
            "'trpo': the paper's (sb3-contrib's, or perp's fast update); 'ppo': Stable-"
            "Baselines3's PPO, its clipped objective optimised by Adam at learning_rate for "
            "actor and critic alike, on either backend"
        ),
    )
    clip_range: Annotated[float, HashedWith("algorithm", "ppo")] = Field(
        0.2, gt=0, description="with algorithm 'ppo': the clipped objective's range"
    )
    n_epochs: Annotated[int, HashedWith("algorithm", "ppo")] = Field(
        10, ge=1, description="with algorithm 'ppo': passes over each iteration's decisions"
    )
    ent_coef: Annotated[float, HashedWith("algorithm", "ppo")] = Field(
        0.0, ge=0, description="with algorithm 'ppo': weight of the entropy bonus"
    )
    # How a training runs, not what it makes.
    checkpoint_every: NotHashed[int] = Field(
        50,
        ge=1,
        description=(
            "iterations between the resume checkpoints an interrupted training continues from "
            "(not part of the artifact id)"
        ),
    )

    @model_validator(mode="after")
    def _update_of_its_algorithm(self) -> TRPOConfig:
        # The fast update computes TRPO's natural-gradient step: PPO has no such step.
        if self.algorithm == "ppo" and self.update == "fast":
            raise ValueError(
                "update 'fast' is perp's computation of TRPO's update, and algorithm 'ppo' has "
                "none: set update = 'sb3-contrib' (the default) to train PPO"
            )
        return self


class PCPConfig(TRPOConfig):
    """Piecewise-constant policy training (design §4.2): 1000 iterations, W = 1000, H = 2000."""

    driver: Hashed[DriverName] = Field(
        "perfect",
        description="the driver model trained with: 'perfect' is the PC assumption, 'trait' the "
        "paper's five traits, the others design §2.2's (parameters in [driver])",
    )
    trials: Hashed[int] = Field(
        1, ge=1, description="seeds trained; the best by mean ego speed is kept"
    )
    trial_rollouts: Hashed[int] = Field(
        5, ge=1, description="rollouts (five traits) to score a trial"
    )
    source: Hashed[Literal["trained", "authors"]] = Field(
        "trained",
        description=(
            "'trained': perp's own TRPO PCP; 'authors': the authors' released PCP, brought in "
            "with `perp import-pcp` (the other pcp settings then do not apply)"
        ),
    )
    # Unmarked: hashed only away from "speed", so every PCP id made before it stays.
    reward: Literal["speed", "fleet"] = Field(
        "speed",
        description=(
            "'speed': each advised car's own speed over the hold (the paper's); 'fleet': the "
            "mean speed of every vehicle on the ring, the same for every advised car (trials "
            "are then scored by it too)"
        ),
    )
    # The action set (unmarked: the paper's 18 levels over [0, 35] keep every PCP id). The
    # 18 levels are 2.06 m/s apart, so none says the ring's equilibrium speed (8.69 m/s).
    levels: int = Field(18, ge=2, description="the PCP's discrete advice levels")
    speed_range: tuple[float, float] | None = Field(
        None,
        description="[low, high] (m/s) the levels span evenly (None: [0, scenario.max_speed])",
    )

    @field_validator("speed_range")
    @classmethod
    def _ordered_range(cls, value):
        if value is not None and not 0 <= value[0] < value[1]:
            raise ValueError("speed_range must be [low, high] with 0 <= low < high")
        return value


class CollectConfig(_Model):
    """The DTI dataset (design §5.1): windows of ego states under PCP advice."""

    rollouts: Hashed[int] = Field(50, ge=1, description="rollouts per PCP, traits balanced")
    warmup_steps: WarmupSteps = EPISODE_WARMUP_STEPS
    horizon: Horizon = 1000
    window: Hashed[int] = Field(20, ge=2, description="window length T (sim steps)")
    # The paper reports 36,750 windows for its five PCPs: 147 per rollout of 1000 steps, so
    # its windows overlapped little. A stride of 7 gives 141 per rollout (35,250 in all).
    window_stride: Hashed[int] = Field(7, ge=1, description="sim steps between window starts")
    val_fraction: Hashed[float] = Field(
        0.2, gt=0, lt=1, description="rollouts held out for validation"
    )
    pcp_action: PCPAction = "argmax"


class DTIConfig(_Model):
    """The LSTM variational autoencoder (design §5.2)."""

    # One DTI for all hold lengths, as in the paper: trained on the datasets of these δ (each
    # collected under this config's PCP, collect settings and seed), never on whatever
    # datasets happen to be in the store.
    deltas: Hashed[tuple[int, ...]] = Field(
        PAPER_DELTAS,
        min_length=1,
        description="hold lengths whose datasets the DTI is trained on (one dataset each)",
    )
    latent_dim: Hashed[int] = Field(
        2, ge=1, description="size l of the trait latent z that PeRP observes"
    )
    hidden_size: Hashed[int] = Field(32, ge=1, description="hidden and cell size of both LSTMs")
    beta_recon: Hashed[float] = Field(
        1.0, ge=0, description="weight of the reconstruction MSE in the loss"
    )
    beta_kl: Hashed[float] = Field(1e-4, ge=0, description="weight of the KL term in the loss")
    learning_rate: Hashed[float] = Field(1e-4, gt=0, description="Adam learning rate")
    batch_size: Hashed[int] = Field(16, ge=1, description="windows per training batch")
    epochs: Hashed[int] = Field(
        100, ge=1, description="most training epochs (fewer if patience stops it)"
    )
    patience: Hashed[int] = Field(
        10, ge=1, description="epochs without val improvement before stopping"
    )
    knn_k: Hashed[int] = Field(15, ge=1, description="k of the k-NN separability score")
    drives: tuple[str, ...] = Field(
        (), description="drives (perp drive) whose trait it infers beside the five: not trained on"
    )


class ResidualConfig(TRPOConfig):
    """Residual policies PeRP, V-RP, TA-RP (design §4.3): 200 iterations, W = 600, H = 4000."""

    trials: HashedUnlessDefault[int] = Field(
        1, ge=1, description="seeds trained; the best by SUMO fleet speed on the traits is kept"
    )
    trial_rollouts: HashedUnlessDefault[int] = Field(
        5, ge=1, description="SUMO rollouts (five traits) to score a trial"
    )

    iterations: Iterations = 200
    warmup_steps: WarmupSteps = EPISODE_WARMUP_STEPS
    horizon: Horizon = EPISODE_HORIZON
    residual_bound: Hashed[float] = Field(6.0, gt=0, description="residual action in [-b, b] m/s")
    reward: Hashed[Literal["paper", "speed", "fleet"]] = Field(
        "paper",
        description=(
            "'paper': a_driver-|a_driver-a_PCP|; 'speed': the car's own speed, the reference "
            "code's; 'fleet': the mean speed of every vehicle on the ring, the same for every "
            "advised car"
        ),
    )
    pcp_action: PCPAction = "argmax"
    # Unmarked: hashed only away from the paper's five traits.
    driver: DriverName = Field(
        "trait", description="the driver model trained with (design §2.2; [driver] parameters)"
    )


class EvalConfig(_Model):
    """Paired evaluation protocol (design §6). The keys that only say how it runs or how the
    report bootstraps are ``NotHashed``: they change no rollout."""

    rollouts: Hashed[int] = Field(
        100, ge=1, description="rollouts per (policy, δ); traits cycled evenly"
    )
    deltas: NotHashed[tuple[int, ...] | None] = Field(
        None, description="hold lengths evaluated (None: every δ with a PCP in the store)"
    )
    warmup_steps: WarmupSteps = EPISODE_WARMUP_STEPS
    horizon: Horizon = EPISODE_HORIZON
    jobs: NotHashed[int] = Field(1, ge=1, description="processes running rollouts")
    # None, not 2000: an eval's tables must be the same whoever prints them (`perp eval`,
    # `perp report` under another config), so an unset count is decided by the evals.
    bootstrap_resamples: NotHashed[int | None] = Field(
        None,
        ge=100,
        description=(
            "resamples of each bootstrap confidence interval in the report (None: 2000, or 200 "
            "where the evals are at a quick scale)"
        ),
    )
    confidence: NotHashed[float] = Field(
        0.95, gt=0, lt=1, description="confidence level of the report's bootstrap intervals"
    )
    # A study pairs every training seed's policies with one eval of the baselines, which
    # depend on no training seed: the episodes must then come from a seed of their own.
    seed: HashedUnlessDefault[int | None] = Field(
        None,
        ge=0,
        lt=2**31,
        description=(
            "root of the episode seeds (None: the root seed); set, evals of every training "
            "seed run the same episodes, so they pair with one eval of the baselines"
        ),
    )
    trajectory_rollout: Hashed[int] = Field(
        0, ge=0, description="rollout whose trajectories are kept"
    )
    trajectory_stride: Hashed[int] = Field(
        10, ge=1, description="sim steps between kept trajectory samples (10 = every 1 s)"
    )
    # Unmarked: every eval made before it judged with the paper's driver and keeps its id.
    driver: DriverName = Field(
        "trait",
        description="the driver model every policy is judged under (design §2.2; its "
        "parameters in [driver]); 'perfect' follows the advice exactly",
    )
    # Unmarked too: in an id only when set. The policies are still the ones trained on
    # [scenario] (their ids read it); the eval judges them on this ring (design §6.1).
    scenario: dict[str, Any] = Field(
        default_factory=dict,
        description="[scenario] keys the eval judges on instead, the policies staying those "
        "trained on [scenario] (e.g. lanes = 2, num_vehicles = 50): a robustness matrix "
        "without retraining",
    )

    @field_validator("scenario")
    @classmethod
    def _judged_on_a_ring(cls, value: dict[str, Any]) -> dict[str, Any]:
        unknown = sorted(set(value) - set(ScenarioConfig.model_fields))
        if unknown:
            raise ValueError(
                f"eval.scenario has no key {unknown[0]!r}: it takes [scenario]'s keys "
                f"({', '.join(ScenarioConfig.model_fields)})"
            )
        ScenarioConfig.model_validate(value)  # each value as [scenario] would check it
        return value


class FollowerStopperConfig(_Model):
    """The FollowerStopper baseline (``fs``): Stern et al. 2018's wave damper as advice."""

    desired_speed: Hashed[float | None] = Field(
        None, gt=0, description="U (m/s), the speed it drives at when free (None: the OSL speed)"
    )
    base_gaps: Hashed[tuple[float, float, float]] = Field(
        (4.5, 5.25, 6.0), description="Δx_k^0 (m): the three gap bands' edges when not closing in"
    )
    decelerations: Hashed[tuple[float, float, float]] = Field(
        (1.5, 1.0, 0.5), description="d_k (m/s²): how far each band moves out while closing in"
    )


class PISaturationConfig(_Model):
    """The PI-with-saturation baseline (``pi``): Stern et al. 2018's second wave damper."""

    window_s: Hashed[float] = Field(38.0, gt=0, description="seconds of own speeds averaged into U")
    blend_width: Hashed[float] = Field(2.0, gt=0, description="γ (m): gap over which α ramps 0 → 1")
    gap_lower: Hashed[float] = Field(
        7.0, ge=0, description="g_l (m): no catch-up speed below this gap"
    )
    gap_upper: Hashed[float] = Field(
        30.0, gt=0, description="g_u (m): full catch-up speed from here"
    )
    catch_up_speed: Hashed[float] = Field(
        1.0, ge=0, description="v_catch (m/s) added at large gaps"
    )
    safe_gap_min: Hashed[float] = Field(4.0, ge=0, description="floor of the safe gap Δx_s (m)")
    safe_gap_time: Hashed[float] = Field(2.0, ge=0, description="Δx_s = max(this · Δv, floor) (s)")
    initial_command: Hashed[float] = Field(
        0.0, ge=0, description="the filter's command before call 1"
    )


class RuntimeConfig(_Model):
    """How a stage's process computes (design §8.1); in an artifact's id only when set
    (``portable.tag`` adds it)."""

    portable: HashedUnlessDefault[bool] = Field(
        False,
        description=(
            "pin every float kernel (torch, MKL, numpy, OpenBLAS, numba, libm) to x86-64-v2 "
            "and one thread, in a child process, so an id names the same bytes on any "
            "x86-64 host (perp_cli/config/portable.py); slower"
        ),
    )
