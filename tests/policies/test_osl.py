"""OSL's equilibrium speed (design §4.4): solved from the scenario, never hard-coded."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from perp_cli.config import ScenarioConfig
from perp_cli.policies.osl import OSLPolicy, equilibrium_speed, osl_advice


def test_default_ring_gives_the_papers_optimal_speed():
    assert equilibrium_speed() == pytest.approx(8.65, abs=0.05)
    assert equilibrium_speed(None) == equilibrium_speed(ScenarioConfig())


def test_the_speed_solves_the_uniform_flow_balance():
    sc = ScenarioConfig()
    v = equilibrium_speed(sc)
    gap = sc.circumference / sc.num_vehicles - sc.vehicle_length
    desired = (sc.min_gap + v * sc.tau) / math.sqrt(1 - (v / sc.lane_speed_limit) ** sc.idm_delta)
    assert desired == pytest.approx(gap, rel=1e-9)


def test_longer_ring_is_faster_shorter_ring_slower():
    base = equilibrium_speed()
    assert equilibrium_speed(ScenarioConfig(circumference=700)) > base
    assert equilibrium_speed(ScenarioConfig(circumference=600)) < base


def test_jammed_ring_has_zero_equilibrium_speed():
    # 40 cars of 5 m on 250 m: gap 1.25 m is below the jam distance s0 = 2 m.
    assert equilibrium_speed(ScenarioConfig(circumference=250)) == 0.0


def test_osl_policy_returns_v_eq_whatever_the_state_and_pickles():
    policy = osl_advice()
    assert isinstance(policy, OSLPolicy)
    for obs in (np.zeros(3, np.float32), np.ones(3, np.float32)):
        assert policy(obs) == equilibrium_speed()
    clone = pickle.loads(pickle.dumps(policy))
    assert clone(np.zeros(3)) == policy(np.zeros(3))
    assert OSLPolicy(ScenarioConfig(circumference=700))(np.zeros(3)) > policy(np.zeros(3))
