"""A ring of several lanes (``scenario.lanes``, design §1.10) on the real SUMO: the humans
change lanes with LC2013, the advised car observes the leader in its own lane, the metrics
count lane changes, an episode replays from its seed, and one lane keeps every byte."""

from __future__ import annotations

import numpy as np
import pytest

from perp_cli.config import ScenarioConfig
from perp_cli.errors import UserError
from perp_cli.sim import network
from perp_cli.twin.ring import check_scenario

pytestmark = pytest.mark.sumo

TWO_LANES = ScenarioConfig(lanes=2)


@pytest.fixture(scope="module", autouse=True)
def _private_cache(private_sumo_cache):
    yield


def _episode(ring, seed, scenario=TWO_LANES, advice=8.0, holds=40):
    """One advised episode under a perfect follower: every observation, and the last info."""
    env = ring(action="speed", driver="perfect", warmup_steps=300, horizon=holds * 20,
               hold_length=20, record="all", trajectory=True, scenario=scenario)  # fmt: skip
    obs, _ = env.reset(seed=seed)
    observations, done = [obs], False
    while not done:
        obs, _, terminated, truncated, info = env.step(np.array([advice], np.float32))
        observations.append(obs)
        done = terminated or truncated
    return env, np.array(observations), info


def test_two_lanes_have_lane_changes_and_a_lane_per_sample(ring):
    changes = []
    for seed in range(3):
        _, _, info = _episode(ring, seed)
        metrics, trajectory = info["metrics"], info["trajectory"]
        assert metrics["lane_changes"] >= 0
        changes.append(metrics["lane_changes"])
        lanes = trajectory["lane"]
        assert lanes.shape == trajectory["position"].shape
        assert set(np.unique(lanes)) <= {0, 1}
        # the cars started on both lanes in turn: each lane carries some of them
        assert 0 < (lanes[0] == 1).sum() < lanes.shape[1]
    assert max(changes) > 0, "no lane change in three two-lane rollouts"


def test_the_advised_car_observes_the_leader_in_its_own_lane(ring):
    env, _, _ = _episode(ring, 0, holds=5)
    sumo_ring = env._ring  # the SUMO side, read here against libsumo's own answer
    api = sumo_ring.api
    speed, leader_speed, headway = sumo_ring.raw_state()
    assert speed == pytest.approx(api.vehicle.getSpeed(network.EGO_ID))
    leader, gap = api.vehicle.getLeader(network.EGO_ID, 640.0)
    assert api.vehicle.getLaneIndex(leader) == api.vehicle.getLaneIndex(network.EGO_ID)
    assert leader_speed == pytest.approx(api.vehicle.getSpeed(leader))
    assert headway == pytest.approx(gap + api.vehicle.getMinGap(network.EGO_ID))
    # the ring-order leader of one lane is another car here: the lanes interleave the cars
    assert leader != sumo_ring.vehicle_ids[1]


def test_a_two_lane_episode_replays_from_its_seed(ring):
    _, first, info = _episode(ring, 4, holds=20)
    _, again, info_again = _episode(ring, 4, holds=20)
    np.testing.assert_array_equal(first, again)
    assert info["metrics"] == info_again["metrics"]
    np.testing.assert_array_equal(info["trajectory"]["lane"], info_again["trajectory"]["lane"])


def test_kept_advised_cars_never_leave_their_lane(ring):
    kept = ScenarioConfig(lanes=2, advised_lane_change="kept", lc_speed_gain=10.0)
    _, _, info = _episode(ring, 1, scenario=kept)
    ego_lanes = info["trajectory"]["lane"][:, 0]
    assert (ego_lanes == ego_lanes[0]).all()


def test_one_lane_writes_the_network_and_vtypes_it_always_did():
    one = ScenarioConfig()
    assert one.lanes == 1
    assert 'numLanes="1"' in network._edges_xml(one)
    assert "laneChangeModel" not in network._vtype_xml(one)
    assert network.network_key(one) != network.network_key(TWO_LANES)
    assert 'laneChangeModel="LC2013"' in network._vtype_xml(TWO_LANES)
    assert 'lcSpeedGain="1.0"' in network._vtype_xml(TWO_LANES)


def test_the_twin_refuses_several_lanes_naming_sumo():
    with pytest.raises(UserError, match=r"one-lane ring.*SUMO"):
        check_scenario(TWO_LANES)
    check_scenario(ScenarioConfig())  # one lane: no refusal
