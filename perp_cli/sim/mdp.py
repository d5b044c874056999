"""The ring env's decision problem: what an action means, what is observed, what is rewarded.

Each choice of ``EnvOptions`` (``action``, ``observe``, ``reward``) is a small object that
carries its own space, so ``RingEnv`` is only the reset/step loop around SUMO. They run once
per decision, never per sim step. Nothing here touches SUMO.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.error import InvalidAction

from perp_cli.names import PCP_LEVELS, pcp_speed
from perp_cli.sim.options import EnvOptions

#: The trait extra is trait_mu / TRAIT_SCALE (the largest trait of the paper).
TRAIT_SCALE = 5.0

State = tuple[float, float, float]  # (v_ego, v_leader, headway), m/s and m


class BadAction(InvalidAction, ValueError):
    """An action outside the action space (gymnasium's ``InvalidAction``, and a ValueError)."""


# --------------------------------------------------------------------------- actions


class Advice:
    """What an action means: ``speed(action, base)`` is the advised speed (m/s)."""

    space: spaces.Space
    #: False only for no advice, where the ego is left to IDM.
    applies = True

    def speed(self, action: Any, base: float | None) -> float:
        raise NotImplementedError


class PCPLevelAdvice(Advice):
    """``Discrete(18)``: level i advises ``i · v_max / 17`` (the PCP's action)."""

    def __init__(self, v_max: float) -> None:
        self.v_max = v_max
        self.space = spaces.Discrete(PCP_LEVELS)

    def speed(self, action: Any, base: float | None) -> float:
        index = int(np.asarray(action).reshape(()))
        if not 0 <= index < PCP_LEVELS:
            raise BadAction(f"pcp action must be in 0..{PCP_LEVELS - 1}, got {index}")
        return pcp_speed(index, self.v_max)


class SpeedAdvice(Advice):
    """``Box(0, v_max, (1,))``: the advice itself, clipped to [0, v_max]."""

    def __init__(self, v_max: float) -> None:
        self.v_max = v_max
        self.space = spaces.Box(0.0, v_max, (1,), dtype=np.float32)

    def speed(self, action: Any, base: float | None) -> float:
        return min(max(scalar(action, "a speed action"), 0.0), self.v_max)


class ResidualAdvice(Advice):
    """``Box(-b, b, (1,))``: ``clip(base + residual, 0, v_max)``, b = ``residual_bound``."""

    def __init__(self, v_max: float, bound: float) -> None:
        self.v_max = v_max
        self.space = spaces.Box(-bound, bound, (1,), dtype=np.float32)

    def speed(self, action: Any, base: float | None) -> float:
        return min(max(base + scalar(action, "a residual action"), 0.0), self.v_max)


class NoAdvice(Advice):
    """``Discrete(1)``: no advice; the ego keeps driving IDM (the ``human`` baseline)."""

    applies = False

    def __init__(self) -> None:
        self.space = spaces.Discrete(1)

    def speed(self, action: Any, base: float | None) -> float:
        return math.nan


def advice_for(options: EnvOptions) -> Advice:
    if options.action == "pcp":
        return PCPLevelAdvice(options.v_max)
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

    def normalise(self, state: State) -> np.ndarray:
        v_ego, v_leader, headway = state
        s = np.array(
            [v_ego / self.v_max, v_leader / self.v_max, headway / self.circumference],
            dtype=np.float32,
        )
        return np.clip(s, 0.0, 1.0, out=s)

    def normalise_rows(self, raw: Any) -> np.ndarray:
        """States (T, 3) in m/s and m → float32 rows in [0, 1]."""
        scale = np.array([self.v_max, self.v_max, self.circumference])
        rows = np.asarray(raw, dtype=np.float64).reshape(-1, 3)
        return np.clip(rows / scale, 0.0, 1.0).astype(np.float32)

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
        state: State,
        base: float | None,
        trait_mu: float,
        window: Callable[[], np.ndarray],
    ) -> np.ndarray:
        s = self.normalise(state)
        if not self.extras:
            return s
        parts = [s]
        if "base_speed" in self.extras:
            parts.append(np.array([base / self.v_max], dtype=np.float32))
        if "trait" in self.extras:
            trait = min(max(trait_mu / TRAIT_SCALE, -self.trait_bound), self.trait_bound)
            parts.append(np.array([trait], dtype=np.float32))
        if "latent" in self.extras:
            z = np.asarray(self.trait_encoder(window()), dtype=np.float32)
            if z.size != self.latent_dim:
                raise ValueError(
                    f"trait_encoder returned {z.size} values, expected latent_dim={self.latent_dim}"
                )
            parts.append(z.reshape(self.latent_dim))
        return np.concatenate(parts)


def base_advice(options: EnvOptions, observation: Observation, state: State) -> float | None:
    """``options.base_policy`` on the normalised state, clipped to [0, v_max] (None without)."""
    if options.base_policy is None:
        return None
    value = scalar(options.base_policy(observation.normalise(state)), "base_policy(s)")
    return min(max(value, 0.0), options.v_max)


# --------------------------------------------------------------------------- rewards


class Reward:
    """A decision's reward: the mean over its sim steps of a per-step reward ÷ v_max."""

    #: Whether the env must read the ego's speed after every sim step for it.
    reads_ego_speed: bool

    def __init__(self, v_max: float) -> None:
        self.v_max = v_max


class SpeedReward(Reward):
    """``v_ego``: the PCP's reward, and the residual's with ``reward="speed"``."""

    reads_ego_speed = True

    def __call__(self, ego_speeds: list[float], applied: np.ndarray, base: float | None) -> float:
        return float(np.mean(ego_speeds)) / self.v_max


class PaperReward(Reward):
    """``a_driver − |a_driver − a_base|``: the paper's residual reward (design §4)."""

    reads_ego_speed = False

    def __call__(self, ego_speeds: list[float], applied: np.ndarray, base: float | None) -> float:
        return float(np.mean(applied - np.abs(applied - base))) / self.v_max


def reward_for(options: EnvOptions) -> Reward:
    if options.action == "residual" and options.reward == "paper":
        return PaperReward(options.v_max)
    return SpeedReward(options.v_max)


def scalar(value: Any, what: str) -> float:
    """One finite number from an action or a policy's output, else ``BadAction``."""
    array = np.asarray(value, dtype=np.float64)
    if array.size != 1:
        raise BadAction(f"{what} must be one number, got shape {array.shape}")
    number = float(array.reshape(()))
    if not math.isfinite(number):
        raise BadAction(f"{what} must be finite, got {number}")
    return number
