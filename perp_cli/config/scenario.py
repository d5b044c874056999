"""The config's shared types and the sections of the ring itself: the scenario (road,
vehicles, SUMO) and the driver models' parameters (design §1, §2). Part of
``perp_cli.config``, which re-exports every name; import from there.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from perp_cli.config.hashing import Hashed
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
    # Added after the shipped stores, as advised: in an id only away from one lane and
    # SUMO's lane-change defaults (design §1.10). On one lane nothing below changes a byte.
    lanes: int = Field(
        1, ge=1, le=4, description="lanes of the ring (SUMO only: the twin is one lane)"
    )
    advised_lane_change: Literal["free", "kept"] = Field(
        "free",
        description="with several lanes: 'free', the advised cars change lanes as SUMO's "
        "LC2013 model decides (its default mode 1621); 'kept', never (mode 0)",
    )
    # LC2013's eagerness parameters (SUMO's defaults): every car's vType, with several lanes.
    lc_strategic: float = Field(
        1.0, ge=0, description="LC2013 lcStrategic: eagerness to change for the route"
    )
    lc_cooperative: float = Field(
        1.0, ge=0, le=1, description="LC2013 lcCooperative: willingness to make room"
    )
    lc_speed_gain: float = Field(
        1.0, ge=0, description="LC2013 lcSpeedGain: eagerness to change for speed"
    )
    lc_keep_right: float = Field(
        1.0, ge=0, description="LC2013 lcKeepRight: eagerness to return to the right lane"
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


def judged_scenario(scenario: ScenarioConfig, overrides: dict) -> ScenarioConfig:
    """The ring an eval judges on: ``scenario`` (the one its policies were trained on) with
    ``eval.scenario``'s keys over it, validated as a whole (``overrides`` empty: itself)."""
    if not overrides:
        return scenario
    return ScenarioConfig.model_validate(scenario.model_dump() | dict(overrides))
