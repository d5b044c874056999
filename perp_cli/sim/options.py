"""``EnvOptions``: every choice a ``RingEnv`` is built from, validated once, before any SUMO.

The env's keyword arguments are this model's fields (``RingEnv(**kwargs)`` builds one, and
``make_vec_env`` builds one in the parent so that a mistake is one sentence there rather than
a crashed worker). Like ``perp_cli.config``, it is a frozen pydantic model that refuses
unknown keys; a bad value is a ``UserError`` naming the argument.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from perp_cli.config import (
    EPISODE_HORIZON,
    EPISODE_WARMUP_STEPS,
    TRAITS,
    DriverConfig,
    Horizon,
    ScenarioConfig,
    WarmupSteps,
)
from perp_cli.errors import UserError
from perp_cli.sim import network
from perp_cli.sim.driver import DRIVERS

#: libsumo speed modes of the ego after warm-up. "sumo" is mode 31 without bit 2 ("regard
#: maximum deceleration"): in SUMO 1.28 that bit stops the ego from braking harder than its
#: decel (1.5 m/s²) even when the safe speed demands it, and mode 31 then rear-ends the
#: leader in 10 of 10 runs at 35 m/s advice and in 35 of 100 OSL rollouts (δ = 20, the five
#: traits); mode 27 in none of either. With 27, SUMO caps an unsafe speed and may brake as
#: hard as it must. "reference" is mode 31 as the reference code ran it: there the policy
#: itself must keep the ego from rear-ending (the paper: "the policy is required to learn to
#: avoid collisions"). "off" (32) applies the commanded speed exactly.
SPEED_MODES: dict[str, int] = {"sumo": 27, "reference": 31, "off": 32}
#: The residual action's default bound (m/s); ``residual_bound`` sets it per env.
RESIDUAL_BOUND = 6.0
#: Observation extras, in the order they are appended whatever order ``observe`` lists.
EXTRAS: tuple[str, ...] = ("base_speed", "trait", "latent")


class EnvOptions(BaseModel):
    """The arguments of ``RingEnv`` (design §1–4, §6); see its docstring for what they do."""

    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)

    hold_length: int = Field(1, ge=1, description="sim steps an advice is held (δ)")
    warmup_steps: WarmupSteps = EPISODE_WARMUP_STEPS
    horizon: Horizon = EPISODE_HORIZON
    driver: str = Field(
        "trait",
        description="a model of perp_cli.sim.driver.DRIVERS: 'trait' (advice + N(trait_mu, 1)), "
        "'perfect' (the advice exactly), 'reaction', 'correlated', 'distracted', 'drifting'",
    )
    driver_params: DriverConfig = Field(
        default_factory=DriverConfig, description="the driver models' parameters ([driver])"
    )
    trait_mu: float | None = Field(
        None, allow_inf_nan=False, description="every episode's trait; None draws from traits"
    )
    traits: tuple[float, ...] = Field(TRAITS, min_length=1, description="traits to draw from")
    ego_safety: Literal["sumo", "reference", "off"] | None = Field(
        None, description="the ego's speed mode (SPEED_MODES); None takes the scenario's"
    )
    action: Literal["pcp", "speed", "residual", "none"] = Field(
        "pcp", description="what an action is: a PCP level, a speed, a residual, or no advice"
    )
    pcp_levels: int = Field(18, ge=2, description="the PCP's advice levels (action 'pcp')")
    pcp_speed_range: tuple[float, float] | None = Field(
        None, description="[low, high] m/s the PCP's levels span (None: [0, max_speed])"
    )
    base_policy: Callable[[np.ndarray], float] | None = Field(
        None, description="s ↦ base advice (m/s), for action='residual' and observe base_speed"
    )
    observe: tuple[str, ...] = Field((), description=f"observation extras among {EXTRAS}")
    trait_encoder: Callable[[np.ndarray], np.ndarray] | None = Field(
        None, description="window (T, 3) ↦ latent z, for observe 'latent'"
    )
    latent_dim: int = Field(2, ge=1, description="size of trait_encoder's z")
    window_length: int = Field(20, ge=1, description="sim-step states in a window")
    reward: Literal["speed", "paper", "fleet"] = Field(
        "paper",
        description=(
            "'fleet': the mean speed of every vehicle, whatever the action; else the residual's "
            "reward: the car's own speed ('speed') or the paper's a − |a − a_base| ('paper'); "
            "a PCP level or a speed is rewarded with the car's own speed"
        ),
    )
    residual_bound: float = Field(RESIDUAL_BOUND, gt=0, description="residual action bound (m/s)")
    record: Literal["ego", "all"] = Field(
        "ego", description="'all' records every vehicle for the episode's metrics"
    )
    return_window: bool = Field(False, description="put the state window in every info")
    trajectory: bool = Field(False, description="put the fleet's time-space trace in the last info")
    scenario: ScenarioConfig = Field(default_factory=ScenarioConfig, description="the ring")
    record_states: bool = Field(False, description="put every sim step's state in the last info")

    @classmethod
    def of(cls, owner: str = "RingEnv", /, **kwargs: Any) -> EnvOptions:
        """Options from the keyword arguments of ``owner`` (the env they are for, which the
        errors name); ``UserError`` for any that cannot work."""
        unknown = sorted(set(kwargs) - set(cls.model_fields))
        if unknown:
            raise UserError(
                f"{owner} got unknown keyword(s) {', '.join(unknown)}: known are "
                f"{', '.join(sorted(cls.model_fields))}."
            )
        try:
            return cls(**kwargs)
        except ValidationError as exc:
            first = exc.errors()[0]
            name = ".".join(str(p) for p in first["loc"])
            message = first["msg"].removeprefix("Value error, ")
            raise UserError(f"{owner}: {name}: {message} (got {first.get('input')!r}).") from None

    @classmethod
    def with_scenario_keys(cls, owner: str, /, **kwargs: Any) -> EnvOptions:
        """``of``, where a key of ``ScenarioConfig`` that is no env option (``advised=4``,
        ``num_vehicles=50``) sets that key of the scenario (``scenario``'s, given, or the
        defaults): PettingZoo's envs take their settings as plain keywords."""
        keys = {
            key: kwargs.pop(key)
            for key in list(kwargs)
            if key in ScenarioConfig.model_fields and key not in cls.model_fields
        }
        unknown = sorted(set(kwargs) - set(cls.model_fields))
        if unknown:
            raise UserError(
                f"{owner} got unknown keyword(s) {', '.join(unknown)}: known are the env's "
                f"{', '.join(sorted(cls.model_fields))}, and the scenario's "
                f"{', '.join(sorted(ScenarioConfig.model_fields))}."
            )
        if keys:
            given = kwargs.get("scenario")
            base = given.model_dump() if isinstance(given, BaseModel) else dict(given or {})
            kwargs["scenario"] = base | keys
        return cls.of(owner, **kwargs)

    @field_validator("scenario", mode="before")
    @classmethod
    def _default_scenario(cls, value: Any) -> Any:
        return ScenarioConfig() if value is None else value

    @field_validator("driver_params", mode="before")
    @classmethod
    def _default_driver_params(cls, value: Any) -> Any:
        return DriverConfig() if value is None else value

    @field_validator("driver")
    @classmethod
    def _known_driver(cls, value: str) -> str:
        if value not in DRIVERS:
            raise ValueError(f"driver must be one of {', '.join(map(repr, DRIVERS))}")
        return value

    @field_validator("observe", mode="before")
    @classmethod
    def _observe_names(cls, value: Any) -> Any:
        names = (value,) if isinstance(value, str) else tuple(value)
        bad = [name for name in names if name not in EXTRAS]
        if bad:
            listed = ", ".join(map(str, bad))
            raise ValueError(f"observe may hold {', '.join(EXTRAS)}, not {listed}")
        if len(set(names)) != len(names):
            raise ValueError("observe lists an extra twice")
        return tuple(name for name in EXTRAS if name in names)

    @model_validator(mode="after")
    def _consistent(self) -> EnvOptions:
        def need(condition: bool, message: str) -> None:
            if not condition:
                raise UserError(f"RingEnv: {message}.")

        need(
            DRIVERS[self.driver].uses_trait or self.trait_mu is None,
            f"trait_mu is for a driver with a trait (driver={self.driver!r} has none)",
        )
        need(
            self.base_policy is not None
            or (self.action != "residual" and "base_speed" not in self.observe),
            "action='residual' and observe 'base_speed' need a base_policy",
        )
        need(
            "latent" not in self.observe or self.trait_encoder is not None,
            "observe 'latent' needs a trait_encoder(window) -> z",
        )
        need(not self.trajectory or self.record == "all", "trajectory=True needs record='all'")
        need(all(math.isfinite(t) for t in self.traits), "traits must be finite")
        # A start that does not fit the ring is one sentence here, not a failed reset in a
        # worker process (the geometry raises UserError; the rng is only used by "random").
        network.initial_positions(self.scenario, np.random.default_rng(0))
        return self

    @property
    def safety(self) -> str:
        """The ego's speed-mode name: ``ego_safety``, else the scenario's."""
        return self.ego_safety or self.scenario.ego_safety

    @property
    def v_max(self) -> float:
        """The speed every observation and action is scaled by (``scenario.max_speed``)."""
        return float(self.scenario.max_speed)


def check_env_kwargs(**kwargs: Any) -> EnvOptions:
    """``EnvOptions.of(**kwargs)``: validate ``RingEnv`` keyword arguments before any SUMO."""
    return EnvOptions.of(**kwargs)
