"""How many decisions and sim steps a TRPO training takes: pure arithmetic on its config.

One iteration is one episode per env (``n_envs``), as in the paper, on any backend: on SUMO
each env's ``n_steps`` is one episode's decisions; the twin spreads the same decisions over
its rings. With ``scenario.advised = k`` cars a ring, an episode is k cars' decisions, each
car a row of the VecEnv (parameter sharing): ``advised`` below. This module must not
import torch, SB3 or the simulators: the stages read it to describe a training before (or
without) running one.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from perp_cli.config import TRPOConfig


def decisions_per_episode(horizon: int, hold_length: int) -> int:
    return math.ceil(horizon / hold_length)


def _episodes_decisions(settings: TRPOConfig, hold_length: int, advised: int = 1) -> int:
    """An iteration's decisions on any backend: one episode per env (``n_envs``) of each of
    its ``advised`` cars."""
    return settings.n_envs * advised * decisions_per_episode(settings.horizon, hold_length)


def twin_rings(settings: TRPOConfig, hold_length: int) -> int:
    """Rings the twin steps: ``twin_rings``, but no more than an iteration's decisions."""
    return min(settings.twin_rings, _episodes_decisions(settings, hold_length))


def decisions_per_iteration(settings: TRPOConfig, hold_length: int, advised: int = 1) -> int:
    """The decisions one TRPO update learns from (every env's ``n_steps``)."""
    rings = twin_rings(settings, hold_length) if settings.backend == "twin" else settings.n_envs
    return rollout_steps(settings, hold_length, rings * advised, advised) * rings * advised


def rollout_steps(settings: TRPOConfig, hold_length: int, num_envs: int, advised: int = 1) -> int:
    """TRPO's ``n_steps`` per env (a row: one car of a ring): one episode per env on SUMO;
    on the twin, the same ``n_envs`` episodes' worth of decisions per iteration, spread over
    its rings."""
    return math.ceil(_episodes_decisions(settings, hold_length, advised) / num_envs)


def sim_steps(settings: TRPOConfig, hold_length: int, num_envs: int, advised: int = 1) -> int:
    """The sim steps of a whole training on ``num_envs`` envs (``advised`` of them a ring).
    Every episode simulates its warm-up too: that is real cost, so it is counted."""
    per_env = rollout_steps(settings, hold_length, num_envs, advised)
    decisions = settings.iterations * num_envs * per_env // advised  # a ring's, not a car's
    episodes = decisions // decisions_per_episode(settings.horizon, hold_length)
    return episodes * settings.warmup_steps + decisions * hold_length
