"""The ring's decision problem, written once for a batch: what an action means, what is
observed, what is rewarded, and how an episode's randomness is drawn.

Each choice of ``EnvOptions`` (``action``, ``observe``, ``reward``; the driver is
``perp_cli.sim.driver``) is a small object that carries its own space and works on arrays
whose first axis is the batch: ``RingEnv`` calls it with a batch of one (its ego),
``TwinVecEnv`` with a row per twin ring. So a new advice, observation extra or reward is
written here once and both simulations take it. They run once per decision, never per sim
step. Nothing here touches SUMO.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Literal, NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.error import InvalidAction

from perp_cli.names import pcp_speed
from perp_cli.sim import network
from perp_cli.sim.driver import DriverModel, driver_for, episode_trait
from perp_cli.sim.options import EnvOptions

#: The trait extra is trait_mu / TRAIT_SCALE (the largest trait of the paper).
TRAIT_SCALE = 5.0

State = tuple[float, float, float]  # (v_ego, v_leader, headway), m/s and m


class BadAction(InvalidAction, ValueError):
    """An action outside the action space (gymnasium's ``InvalidAction``, and a ValueError)."""


# --------------------------------------------------------------------------- actions


class Advice:
    """What an action means: ``speeds(actions, bases)`` are the advised speeds (m/s), (B,),
    from a batch of actions and each row's base advice (NaN where there is none)."""

    space: spaces.Space
    #: False only for no advice, where the ego is left to IDM.
    applies = True

    def speeds(self, actions: Any, bases: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def check(self, action: Any) -> np.ndarray:
        """One env's action as a batch of one, or ``BadAction``."""
        raise NotImplementedError

    def speed(self, action: Any, base: float | None) -> float:
        """One env's advised speed: the batch of one."""
        bases = np.array([math.nan if base is None else base])
        return float(self.speeds(self.check(action), bases)[0])


class PCPLevelAdvice(Advice):
    """``Discrete(levels)``: level i advises ``low + i · (high − low) / (levels − 1)`` (the
    PCP's action; the paper's 18 levels over [0, v_max] by default)."""

    def __init__(
        self, v_max: float, levels: int = 18, speed_range: tuple[float, float] | None = None
    ) -> None:
        self.v_max = v_max
        self.levels = levels
        self.low, self.high = speed_range if speed_range is not None else (0.0, v_max)
        self.space = spaces.Discrete(levels)

    def check(self, action: Any) -> np.ndarray:
        return np.array([int(np.asarray(action).reshape(()))])

    def speeds(self, actions: Any, bases: np.ndarray) -> np.ndarray:
        levels = np.asarray(actions).reshape(len(bases)).astype(np.int64)
        if levels.min() < 0 or levels.max() >= self.levels:
            shown = levels[0] if len(levels) == 1 else levels
            raise BadAction(f"pcp action must be in 0..{self.levels - 1}, got {shown}")
        speeds = pcp_speed(levels, self.v_max, self.levels, self.low, self.high)
        return np.minimum(speeds, self.v_max)


class SpeedAdvice(Advice):
    """``Box(0, v_max, (1,))``: the advice itself, clipped to [0, v_max]."""

    def __init__(self, v_max: float) -> None:
        self.v_max = v_max
        self.space = spaces.Box(0.0, v_max, (1,), dtype=np.float32)

    def check(self, action: Any) -> np.ndarray:
        return np.array([scalar(action, "a speed action")])

    def speeds(self, actions: Any, bases: np.ndarray) -> np.ndarray:
        return np.clip(finite_rows(actions, len(bases), "a speed action"), 0.0, self.v_max)


class ResidualAdvice(Advice):
    """``Box(-b, b, (1,))``: ``clip(base + residual, 0, v_max)``, b = ``residual_bound``."""

    def __init__(self, v_max: float, bound: float) -> None:
        self.v_max = v_max
        self.space = spaces.Box(-bound, bound, (1,), dtype=np.float32)

    def check(self, action: Any) -> np.ndarray:
        return np.array([scalar(action, "a residual action")])

    def speeds(self, actions: Any, bases: np.ndarray) -> np.ndarray:
        residuals = finite_rows(actions, len(bases), "a residual action")
        return np.clip(bases + residuals, 0.0, self.v_max)


class NoAdvice(Advice):
    """``Discrete(1)``: no advice; the ego keeps driving IDM (the ``human`` baseline)."""

    applies = False

    def __init__(self) -> None:
        self.space = spaces.Discrete(1)

    def check(self, action: Any) -> np.ndarray:
        return np.zeros(1)

    def speeds(self, actions: Any, bases: np.ndarray) -> np.ndarray:
        return np.full(len(bases), math.nan)


def advice_for(options: EnvOptions) -> Advice:
    if options.action == "pcp":
        return PCPLevelAdvice(options.v_max, options.pcp_levels, options.pcp_speed_range)
    if options.action == "speed":
        return SpeedAdvice(options.v_max)
    if options.action == "residual":
        return ResidualAdvice(options.v_max, options.residual_bound)
    return NoAdvice()


# --------------------------------------------------------------------------- observations


class Observation:
    """``s = (v_ego/v_max, v_leader/v_max, headway/L)`` clipped to [0, 1], then the extras.

    Extras in the order ``base_speed`` (base advice / v_max), ``trait`` (trait_mu / 5,
    clipped to the largest trait the env can see), ``latent`` (``trait_encoder(window)``).
    """

    def __init__(self, options: EnvOptions) -> None:
        self.v_max = options.v_max
        self.circumference = float(options.scenario.circumference)
        self.extras = options.observe
        self.trait_encoder = options.trait_encoder
        self.latent_dim = options.latent_dim
        self.window_length = options.window_length
        low, high = [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]
        self.trait_bound = 1.0
        if "base_speed" in self.extras:
            low.append(0.0)
            high.append(1.0)
        if "trait" in self.extras:
            known = [abs(t) for t in options.traits] + [abs(options.trait_mu or 0.0)]
            self.trait_bound = max(1.0, max(known) / TRAIT_SCALE)
            low.append(-self.trait_bound)
            high.append(self.trait_bound)
        if "latent" in self.extras:
            low += [-np.inf] * self.latent_dim
            high += [np.inf] * self.latent_dim
        self.space = spaces.Box(
            np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32
        )

    def normalise_rows(self, raw: Any) -> np.ndarray:
        """States (B, 3) in m/s and m → float32 rows in [0, 1]."""
        scale = np.array([self.v_max, self.v_max, self.circumference])
        rows = np.asarray(raw, dtype=np.float64).reshape(-1, 3)
        return np.clip((rows / scale).astype(np.float32), 0.0, 1.0)

    def window(self, states: Sequence[State]) -> np.ndarray:
        """The last ``window_length`` states, normalised, (T, 3)."""
        raw = np.asarray(states, dtype=np.float64)
        if len(raw) < self.window_length:
            # A warm-up shorter than the window: repeat its first state in front.
            pad = np.repeat(raw[:1], self.window_length - len(raw), axis=0)
            raw = np.concatenate([pad, raw])
        return self.normalise_rows(raw)

    def __call__(
        self,
        states: np.ndarray,
        bases: np.ndarray,
        traits: np.ndarray,
        window: Callable[[int], np.ndarray] | None,
    ) -> np.ndarray:
        """The observations (B, n) of states (B, 3), base advice (B,) and traits (B,);
        ``window(i)`` is row i's normalised window, called only for the latent."""
        parts = [self.normalise_rows(states)]
        if "base_speed" in self.extras:
            parts.append((np.asarray(bases) / self.v_max).astype(np.float32)[:, None])
        if "trait" in self.extras:
            scaled = np.asarray(traits, dtype=np.float64) / TRAIT_SCALE
            bound = self.trait_bound
            parts.append(np.clip(scaled, -bound, bound).astype(np.float32)[:, None])
        if "latent" in self.extras:
            parts.append(np.stack([self._latent(window(i)) for i in range(len(parts[0]))]))
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)

    def _latent(self, window: np.ndarray) -> np.ndarray:
        z = np.asarray(self.trait_encoder(window), dtype=np.float32)
        if z.size != self.latent_dim:
            raise ValueError(
                f"trait_encoder returned {z.size} values, expected latent_dim={self.latent_dim}"
            )
        return z.reshape(self.latent_dim)


def base_advice(options: EnvOptions, observation: Observation, states: np.ndarray) -> np.ndarray:
    """``options.base_policy`` on each row's normalised state, clipped to [0, v_max], (B,);
    NaN without a base policy. The policy sees one state at a time, as it was trained."""
    rows = np.asarray(states, dtype=np.float64).reshape(-1, 3)
    if options.base_policy is None:
        return np.full(len(rows), math.nan)
    normalised = observation.normalise_rows(rows)
    values = [scalar(options.base_policy(s), "base_policy(s)") for s in normalised]
    return np.array([min(max(value, 0.0), options.v_max) for value in values])


# --------------------------------------------------------------------------- rewards


class Reward:
    """A decision's reward: the mean over its sim steps of a per-step reward ÷ v_max."""

    #: The speeds the env must read after every sim step for it: each advised car's own
    #: ("car"), the mean over every vehicle of the ring ("fleet"), or none.
    reads: Literal["car", "fleet"] | None

    def __init__(self, v_max: float) -> None:
        self.v_max = v_max

    def per_step(self, speeds: Any, commands: np.ndarray, bases: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __call__(
        self, speeds: Any, commands: np.ndarray, steps: np.ndarray, bases: np.ndarray
    ) -> np.ndarray:
        """Each row's reward, (B,): ``speeds`` (what ``reads`` names) and ``commands`` are
        (B, H), of which row i's first ``steps[i]`` were driven; ``bases`` the decision's
        base advice (B,)."""
        taken = np.arange(commands.shape[1]) < steps[:, None]
        per_step = self.per_step(speeds, commands, np.asarray(bases)[:, None])
        return np.where(taken, per_step, 0.0).sum(axis=1) / steps / self.v_max


class SpeedReward(Reward):
    """``v_car``, the advised car's own speed: the PCP's reward, and the residual's with
    ``reward="speed"``."""

    reads = "car"

    def per_step(self, speeds, commands, bases):
        return speeds


class FleetReward(SpeedReward):
    """The mean speed of every vehicle of the ring (``reward="fleet"``): each advised car is
    rewarded for the whole ring, not for itself."""

    reads = "fleet"


class PaperReward(Reward):
    """``a_driver − |a_driver − a_base|``: the paper's residual reward (design §4)."""

    reads = None

    def per_step(self, speeds, commands, bases):
        # A step IDM drove (a distracted driver's FOLLOW_IDM) counts as tracking the base:
        # the driver did not act on the advice, so the step neither rewards nor blames it.
        drove = np.where(commands < 0, bases, commands)
        return drove - np.abs(drove - bases)


def reward_for(options: EnvOptions) -> Reward:
    if options.reward == "fleet":
        return FleetReward(options.v_max)
    if options.action == "residual" and options.reward == "paper":
        return PaperReward(options.v_max)
    return SpeedReward(options.v_max)


# --------------------------------------------------------------------------- episodes


class EpisodeDraw(NamedTuple):
    """One episode's randomness, from one seed (``draw_episode``)."""

    #: One driver per advised car (``scenario.advised``), the ego's first.
    drivers: list[DriverModel]
    #: Every front bumper's place along the ring at the start (m), ego first.
    positions: np.ndarray
    #: The car a perturbation brakes (``scenario.perturbation_step``), 1 … N − 1.
    perturbed: int
    #: SUMO's ``--seed``, from which SUMO draws the vehicles' speed factors.
    sumo_seed: int
    #: The stream the twin draws the speed factors from (the twin cannot read SUMO's).
    speed_factor_seed: np.random.SeedSequence

    @property
    def driver(self) -> DriverModel:
        """The ego's driver."""
        return self.drivers[0]


def draw_episode(
    options: EnvOptions, entropy: int, chosen_trait: float | Sequence[float | None] | None
) -> EpisodeDraw:
    """An episode's driver, start and SUMO seed from ``entropy``: the one definition of how
    a seed is expanded (SUMO's, the start's, the driver's and the trait's streams, in this
    order), which RingEnv and the twin both read, so that their episodes pair. Advised cars
    after the ego draw their driver and trait from further streams spawned after those, so
    one advised car's episode is the same whatever ``scenario.advised`` is. ``chosen_trait``
    is every car's trait, or one per car; None draws it."""
    parent = np.random.SeedSequence(entropy)
    sumo_seq, gaps_seq, driver_seq, trait_seq = parent.spawn(4)
    streams = [(driver_seq, trait_seq)]
    extra = parent.spawn(2 * (options.scenario.advised - 1))
    streams += list(zip(extra[::2], extra[1::2], strict=True))
    if chosen_trait is None or isinstance(chosen_trait, (int, float)):
        chosen_trait = [chosen_trait] * len(streams)
    drivers = []
    for (car_driver_seq, car_trait_seq), chosen in zip(streams, chosen_trait, strict=True):
        trait_mu = episode_trait(
            options.driver, options.traits, np.random.default_rng(car_trait_seq), chosen
        )
        rng = np.random.default_rng(car_driver_seq)
        drivers.append(
            driver_for(
                options.driver,
                trait_mu,
                rng,
                options.v_max,
                options.driver_params,
                options.scenario.step_length,
                options.traits,
            )
        )
    gaps_rng = np.random.default_rng(gaps_seq)
    positions = network.initial_positions(options.scenario, gaps_rng)
    perturbed = int(gaps_rng.integers(1, options.scenario.num_vehicles))
    sumo_seed = int(sumo_seq.generate_state(1)[0] >> 1)
    return EpisodeDraw(drivers, positions, perturbed, sumo_seed, sumo_seq)


def finite_rows(actions: Any, rows: int, what: str) -> np.ndarray:
    """A batch of one-number actions as (rows,) float64, else ``BadAction``."""
    array = np.asarray(actions, dtype=np.float64)
    if array.size != rows:
        raise BadAction(f"{what} must be one number per env, got shape {array.shape}")
    array = array.reshape(rows)
    if not np.isfinite(array).all():
        raise BadAction(f"{what} must be finite, got {array}")
    return array


def scalar(value: Any, what: str) -> float:
    """One finite number from an action or a policy's output, else ``BadAction``."""
    array = np.asarray(value, dtype=np.float64)
    if array.size != 1:
        raise BadAction(f"{what} must be one number, got shape {array.shape}")
    number = float(array.reshape(()))
    if not math.isfinite(number):
        raise BadAction(f"{what} must be finite, got {number}")
    return number
