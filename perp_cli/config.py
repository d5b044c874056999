"""The one experiment config: pydantic models whose defaults are the paper's values.

Resolution order is defaults ← TOML file ← ``--set key=value``. Every model forbids
unknown keys so that a typo is an error, never a silently ignored setting. Each key says
how it enters an artifact id in its own type (``perp_cli.hashing``): ``Hashed[T]`` at every
value, ``NotHashed[T]`` never, unmarked only away from its default. A new key is added to
its section here with a description, and unmarked it changes no id already made. This
module must stay import-light (no torch, no libsumo).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from perp_cli.config_text import describe_error, merge, parse_value, read_toml, set_dotted
from perp_cli.errors import UserError
from perp_cli.hashing import Hashed, HashedUnlessDefault, HashedWith, NotHashed
from perp_cli.hashing import canonical_json as canonical_json  # re-exported: where callers
from perp_cli.hashing import sha256_of as sha256_of  # have always found them
from perp_cli.hashing import stage_config as stage_config
from perp_cli.names import DRIVER_MODELS

#: The five driver traits of the paper (§III-A): the mean offset from the advised speed.
TRAITS: tuple[float, ...] = (-5.0, -2.5, 0.0, 2.5, 5.0)
#: The paper's hold lengths δ (sim steps of 0.1 s an advice is held).
PAPER_DELTAS: tuple[int, ...] = (1, 10, 20, 50, 100)

#: An episode's two lengths (sim steps), declared once for every stage and for ``RingEnv``;
#: each stage's default is the paper's for it: PCP training 1000 / 2000 (§4.2), the DTI
#: dataset 600 / 1000 (§5.1), residual training, evaluation and the env 600 / 4000 below.
WarmupSteps = Hashed[
    Annotated[int, Field(ge=0, description="IDM warm-up W: sim steps of pure IDM before step 0")]
]
Horizon = Hashed[
    Annotated[int, Field(ge=1, description="H: sim steps of an episode after warm-up")]
]
EPISODE_WARMUP_STEPS = 600
EPISODE_HORIZON = 4000
#: Declared once for the PCP's and the residuals' training, each with the paper's default.
Iterations = Hashed[
    Annotated[int, Field(ge=1, description="TRPO iterations; one = one episode per env")]
]
#: How a frozen PCP advises while it is not trained (collecting, under a residual).
PCPAction = Hashed[
    Annotated[
        Literal["argmax", "sample"],
        Field(
            description="how the frozen PCP advises: its most likely speed or one drawn from "
            "its softmax (an imported authors' PCP always samples)"
        ),
    ]
]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


#: A driver model's name (``names.DRIVER_MODELS``; design §2.2): what the ``driver`` keys of
#: the PCP's and the residuals' training and of the eval take.
DriverName = Literal["trait", "perfect", "reaction", "correlated", "distracted", "drifting"]
assert DRIVER_MODELS == DriverName.__args__, "names.DRIVER_MODELS and DriverName must agree"


class ScenarioConfig(_Model):
    """The ring road and its vehicles (design §1): the reference code's network and vTypes."""

    circumference: Hashed[float] = Field(640.0, gt=50, description="ring length in metres")
    num_vehicles: Hashed[int] = Field(
        40, ge=2, description="vehicles on the ring, the ego included"
    )
    # Added after the shipped stores: unmarked, so in an id only away from its default (1).
    advised: int = Field(
        1,
        ge=1,
        description="advised cars, spread evenly around the ring from the ego, each with its "
        "own driver and trait; the others drive IDM",
    )
    vehicle_length: Hashed[float] = Field(5.0, gt=0, description="length of every vehicle (m)")
    lane_speed_limit: Hashed[float] = Field(
        17.88, gt=0, description="lane limit; IDM's desired speed"
    )
    step_length: Hashed[float] = Field(0.1, gt=0, description="SUMO step (s)")
    # The human vType (reference code). sigma has no effect on SUMO's IDM.
    accel: Hashed[float] = Field(1.0, gt=0, description="IDM maximum acceleration (m/s²)")
    decel: Hashed[float] = Field(1.5, gt=0, description="IDM comfortable deceleration (m/s²)")
    tau: Hashed[float] = Field(1.0, gt=0, description="IDM desired time headway T (s)")
    min_gap: Hashed[float] = Field(2.0, ge=0, description="IDM jam distance s0 (m)")
    idm_delta: Hashed[float] = Field(4.0, gt=0, description="IDM acceleration exponent δ")
    max_speed: Hashed[float] = Field(35.0, gt=0, description="vehicle maximum speed (m/s)")
    speed_dev: Hashed[float] = Field(0.1, ge=0, description="vType speedDev")
    sigma: Hashed[float] = Field(0.2, ge=0, le=1, description="vType sigma (ignored by IDM)")
    ego_min_gap: Hashed[float] = Field(
        0.1, ge=0, description="ego minGap after warm-up (0 makes SUMO report stops as crashes)"
    )
    # "reference" by default: under "sumo" no advice can cause a crash, so the paper-scale
    # PCPs learned to advise 18–23 m/s everywhere and let SUMO drive, the residuals had
    # nothing to correct and the driver's offset never showed (experiments/results/paper/
    # NOTES.md). Mode 31 is what the reference code ran and design §1.2's default.
    ego_safety: Hashed[Literal["sumo", "reference", "off"]] = Field(
        "reference",
        description=(
            "'sumo': speed mode 27, SUMO caps unsafe speeds and brakes as hard as it must; "
            "'reference': mode 31, the reference code's (the ego cannot brake harder than its "
            "decel, so it can rear-end its leader); 'off': mode 32, the exact speed"
        ),
    )
    collision_penalty: Hashed[float] = Field(0.0, description="reward of a decision that collides")
    # The authors' start by default (design §1.5): two standing packed platoons, as SUMO
    # 1.14.1 inserted the reference route file. Measured in perp's env, the authors' released
    # PCPs reproduce the paper's speeds on it with no collision, while seeded random gaps plus
    # a 5 s stop at step 100 (perp's earlier start, still available) gave 5.3–6.3 m/s and up
    # to 16 collisions in 20 rollouts. The waves then come from the warm-up of IDM out of the
    # platoons and SUMO's per-vehicle speed factors (speedDev).
    initial_state: Hashed[Literal["platoons", "random", "uniform"]] = Field(
        "platoons",
        description=(
            "'platoons': the authors' start, two standing packed platoons on opposite arcs, "
            "the ego the rearmost car of the first (deterministic); 'random': seeded random "
            "gaps of at least minGap, the ring rotated at random; 'uniform': equal gaps"
        ),
    )
    perturbation_step: Hashed[int | None] = Field(
        None,
        ge=0,
        description=(
            "warm-up step at which one random human brakes to a stop (None: never, as the "
            "reference code)"
        ),
    )
    # 5 s, not 3: with random gaps, a 3 s stop left 6 of 150 seeds with a fleet speed spread
    # below 1 m/s at step 600; braking to a stop over 5 s (≈1.6 m/s²) gives ≥ 2.2 m/s on all.
    perturbation_duration: Hashed[float] = Field(
        5.0, gt=0, description="with perturbation_step, that car slows to a stop over this (s)"
    )

    @model_validator(mode="after")
    def _advised_fit(self) -> ScenarioConfig:
        if self.advised > self.num_vehicles:
            raise ValueError(
                f"scenario.advised ({self.advised}) cannot exceed scenario.num_vehicles "
                f"({self.num_vehicles})"
            )
        return self


class DriverConfig(_Model):
    """The driver models' parameters (design §2.2), one section for every stage that drives:
    each model reads only its own keys, and an artifact's id holds a key only where its
    driver reads it and it is away from its default (``driver_parameters``)."""

    offset_std: float = Field(
        1.0,
        ge=0,
        description="std of the offset around the trait (m/s) for 'trait', 'reaction', "
        "'correlated', 'distracted' and 'drifting' (the paper's 1)",
    )
    reaction_time: float = Field(
        1.0, ge=0, description="'reaction': seconds before a new advice is acted on"
    )
    correlation_time: float = Field(
        2.0,
        ge=0,
        description="'correlated': the offset's Ornstein–Uhlenbeck correlation time (s); 0 is "
        "the paper's white noise",
    )
    distraction_rate: float = Field(
        2.0, ge=0, description="'distracted': distractions per minute (a Poisson rate)"
    )
    distraction_duration: float = Field(
        3.0, gt=0, description="'distracted': seconds a distraction lasts (IDM drives meanwhile)"
    )
    drift_within: float = Field(
        400.0,
        gt=0,
        description="'drifting': the trait switches once, at a time drawn uniformly from the "
        "first this many seconds of advice (400: an eval's horizon)",
    )


#: The ``[driver]`` keys each model reads (``perp_cli.sim.driver``'s classes say the same).
DRIVER_PARAMETERS: dict[str, tuple[str, ...]] = {
    "trait": ("offset_std",),
    "perfect": (),
    "reaction": ("offset_std", "reaction_time"),
    "correlated": ("offset_std", "correlation_time"),
    "distracted": ("offset_std", "distraction_rate", "distraction_duration"),
    "drifting": ("offset_std", "drift_within"),
}


def driver_parameters(cfg: PerpConfig, driver: str) -> dict[str, float]:
    """What of ``[driver]`` an artifact driven by ``driver`` hashes: the keys that model reads,
    each only away from its default (so the paper's driver adds nothing to any id)."""
    defaults = DriverConfig()
    return {
        key: getattr(cfg.driver, key)
        for key in DRIVER_PARAMETERS[driver]
        if getattr(cfg.driver, key) != getattr(defaults, key)
    }


class TRPOConfig(_Model):
    """What one TRPO training run takes: shared by the PCP and the residuals, which differ
    in their defaults (the paper's per policy), not in their settings."""

    iterations: Iterations = 1000
    warmup_steps: WarmupSteps = 1000
    horizon: Horizon = 2000
    gamma: Hashed[float] = Field(0.99, gt=0, le=1, description="TRPO discount factor per decision")
    learning_rate: Hashed[float] = Field(1e-4, gt=0, description="critic learning rate")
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
    # How a training runs, not what it makes.
    checkpoint_every: NotHashed[int] = Field(
        50,
        ge=1,
        description=(
            "iterations between the resume checkpoints an interrupted training continues from "
            "(not part of the artifact id)"
        ),
    )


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
            "x86-64 host (perp_cli/portable.py); slower"
        ),
    )


class PerpConfig(_Model):
    """Everything an experiment sets. ``seed`` is the one root seed: every stage derives its
    own seeds from it (``perp_cli.seeding``), so one number reproduces a run."""

    seed: int = Field(
        0, ge=0, description="root seed; every stage derives its seeds from it (below 2**31)"
    )
    scenario: ScenarioConfig = ScenarioConfig()
    driver: DriverConfig = DriverConfig()
    pcp: PCPConfig = PCPConfig()
    collect: CollectConfig = CollectConfig()
    dti: DTIConfig = DTIConfig()
    residual: ResidualConfig = ResidualConfig()
    eval: EvalConfig = EvalConfig()
    fs: FollowerStopperConfig = FollowerStopperConfig()
    pi: PISaturationConfig = PISaturationConfig()
    runtime: RuntimeConfig = RuntimeConfig()

    @field_validator("seed")
    @classmethod
    def _seed_fits_sumo(cls, seed: int) -> int:
        if seed >= 2**31:
            raise ValueError("seed must be below 2**31 (SUMO's --seed is a signed int)")
        return seed


# --------------------------------------------------------------------------- resolution


def resolve_config(
    files: list[Path] | tuple[Path, ...] = (),
    overrides: list[str] | tuple[str, ...] = (),
    seed: int | None = None,
) -> PerpConfig:
    """Defaults ← each file in order ← ``--set`` overrides ← ``--seed``."""
    tree: dict[str, Any] = {}
    for path in files:
        layer = read_toml(path)
        merge(tree, layer)
        _validate(tree, str(path))
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise UserError(f"--set {item!r}: expected key=value, e.g. --set pcp.iterations=5.")
        set_dotted(tree, key.strip(), parse_value(raw.strip()), f"--set {key.strip()}")
        _validate(tree, f"--set {key.strip()}")
    if seed is not None:
        tree["seed"] = seed
    return _validate(tree, "--seed")


def _validate(tree: dict[str, Any], source: str) -> PerpConfig:
    try:
        return PerpConfig.model_validate(tree)
    except ValidationError as exc:
        raise UserError(describe_error(exc, source, PerpConfig)) from None
