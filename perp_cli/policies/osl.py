"""OSL: the constant advice of the uniform-flow IDM equilibrium speed on the ring (design §4.4).

``v_eq`` solves ``L/N − length = (s0 + v·T) / sqrt(1 − (v/v0)^δ)`` with the desired speed
``v0`` the lane limit; it is computed from the scenario, never hard-coded. Import-light
(scipy only): the CLI may import this for ``--help``-time work.
"""

from __future__ import annotations

import math

import numpy as np

from perp_cli.config import ScenarioConfig


def equilibrium_speed(scenario: ScenarioConfig | None = None) -> float:
    """The speed (m/s) at which evenly spaced IDM vehicles circle the ring for ever.

    On several lanes (``scenario.lanes``) the cars share the lanes evenly, each lane a ring
    of N / L cars. 0 when the mean gap is no larger than the jam distance s0 (the ring is
    jammed).
    """
    from scipy.optimize import brentq

    scenario = scenario or ScenarioConfig()
    per_lane = scenario.num_vehicles / scenario.lanes
    gap = scenario.circumference / per_lane - scenario.vehicle_length
    s0, headway_time = scenario.min_gap, scenario.tau
    v0, delta = scenario.lane_speed_limit, scenario.idm_delta
    if gap <= s0:
        return 0.0

    # Multiplied through by the square root, so there is no pole at v = v0:
    # negative at v = 0 (s0 < gap), positive at v = v0.
    def balance(v: float) -> float:
        return s0 + v * headway_time - gap * math.sqrt(max(0.0, 1.0 - (v / v0) ** delta))

    return float(brentq(balance, 0.0, v0, xtol=1e-12, rtol=1e-12))


class OSLPolicy:
    """``policy(obs) -> v_eq``: the same advice whatever the state (picklable)."""

    def __init__(self, scenario: ScenarioConfig | None = None) -> None:
        self.speed = equilibrium_speed(scenario)

    def __call__(self, obs: np.ndarray) -> float:
        return self.speed

    def __repr__(self) -> str:
        return f"OSLPolicy(speed={self.speed:.4f})"


def osl_advice(scenario: ScenarioConfig | None = None) -> OSLPolicy:
    """The OSL advisor of a scenario (None → the default scenario)."""
    return OSLPolicy(scenario)
