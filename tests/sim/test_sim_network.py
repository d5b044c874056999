"""The ring network, its cache and the vehicles at t = 0 (design §1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perp_cli.config import ScenarioConfig
from perp_cli.errors import SimulationError, UserError
from perp_cli.sim import RingEnv, network
from perp_cli.sim.ring_env import libsumo


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PERP_CACHE", str(tmp_path / "cache"))


def _lane_lengths(net_file):
    import sumolib

    net = sumolib.net.readNet(str(net_file))
    return [lane.getLength() for edge in net.getEdges() for lane in edge.getLanes()]


def test_lanes_sum_to_the_circumference_on_one_lane_per_arc(tmp_path):
    for circumference in (640.0, 523.7):
        files = network.build_ring(ScenarioConfig(circumference=circumference))
        lengths = _lane_lengths(files.net_file)
        assert len(lengths) == network.NUM_ARCS
        assert sum(lengths) == pytest.approx(circumference, abs=0.5)
    assert files.net_file.parent == tmp_path / "cache" / "networks"


def test_network_is_cached_by_the_fields_that_change_it():
    first = network.build_ring(ScenarioConfig())

    def no_netconvert():
        raise AssertionError("netconvert ran again for a cached network")

    again = network.build_ring(ScenarioConfig(num_vehicles=30, accel=2.0), netconvert=no_netconvert)
    assert again.net_file == first.net_file
    assert again.vtype_file != first.vtype_file  # accel is a vType field
    other = network.build_ring(ScenarioConfig(circumference=700))
    assert other.net_file != first.net_file
    faster = network.build_ring(ScenarioConfig(lane_speed_limit=20.0))
    assert faster.net_file not in (first.net_file, other.net_file)
    # Atomic writes leave no temporary files behind.
    assert sorted(p.name for p in first.net_file.parent.iterdir() if p.name.startswith(".")) == []


def test_missing_netconvert_is_one_sentence_naming_it(monkeypatch):
    import sumolib

    monkeypatch.setattr(sumolib, "checkBinary", lambda name: "/nonexistent/bin/netconvert")
    with pytest.raises(SimulationError) as caught:
        network.build_ring(ScenarioConfig(circumference=611.0))
    message = str(caught.value)
    assert "netconvert" in message and "eclipse-sumo" in message
    assert "\n" not in message and message.endswith(".")


def test_failing_netconvert_is_a_simulation_error():
    with pytest.raises(SimulationError, match="netconvert failed"):
        network.build_ring(ScenarioConfig(circumference=612.0), netconvert=lambda: "false")


def test_a_corrupted_cached_network_is_one_sentence_naming_the_file():
    files = network.build_ring(ScenarioConfig())
    files.net_file.write_text("<net> this is not a network")
    with pytest.raises(SimulationError) as caught:
        RingEnv(warmup_steps=10, horizon=5)
    message = str(caught.value)
    assert str(files.net_file) in message and "delete it" in message
    assert "\n" not in message


@pytest.mark.sumo
def test_a_sumo_start_failure_names_the_cause_and_sumo_recovers():
    files = network.build_ring(ScenarioConfig())
    good = files.vtype_file.read_bytes()
    files.vtype_file.write_text('<additional><vType id="human" accel="fast"/></additional>')
    env = RingEnv(warmup_steps=10, horizon=5)
    try:
        with pytest.raises(SimulationError) as caught:
            env.reset(seed=0)
    finally:
        env.close()
    message = str(caught.value)
    assert message.startswith("SUMO could not start") and "accel" in message
    assert str(files.net_file.parent) in message and "\n" not in message
    # The next simulation in this process starts normally.
    files.vtype_file.write_bytes(good)
    env = RingEnv(warmup_steps=10, horizon=5)
    try:
        env.reset(seed=0)
        assert libsumo.vehicle.getIDCount() == 40
    finally:
        env.close()


def _bumper_gaps(fronts, sc):
    """The bumper-to-bumper gap in front of each car, around the ring (i+1 leads i)."""
    return np.mod(np.roll(fronts, -1) - fronts, sc.circumference) - sc.vehicle_length


def test_the_default_start_is_the_authors_two_standing_platoons():
    sc = ScenarioConfig()
    assert sc.initial_state == "platoons" and sc.perturbation_step is None
    fronts = network.initial_positions(sc, np.random.default_rng(0))
    # As SUMO 1.14.1 inserted the reference route file (20 + 20, departPos="free"): the
    # ego's front at arc 0's start, each next front 5 + 2 + 0.1 m ahead; the second platoon
    # the same from the opposite arc's start.
    spacing = 7.1
    np.testing.assert_allclose(fronts[:20], spacing * np.arange(20), atol=1e-9)
    np.testing.assert_allclose(fronts[20:], 320.0 + spacing * np.arange(20), atol=1e-9)
    gaps = _bumper_gaps(fronts, sc)
    np.testing.assert_allclose(np.delete(gaps, [19, 39]), 2.1, atol=1e-9)
    # The lead car of each platoon faces the other platoon's rear: 320 − 134.9 − 5 m.
    np.testing.assert_allclose(gaps[[19, 39]], 180.1, atol=1e-9)
    # Deterministic: the generator is neither used nor needed.
    rng = np.random.default_rng(7)
    np.testing.assert_array_equal(network.initial_positions(sc, rng), fronts)
    assert rng.random() == np.random.default_rng(7).random()


def test_an_odd_fleet_puts_the_extra_car_in_the_egos_platoon():
    sc = ScenarioConfig(num_vehicles=7, circumference=200.0)
    fronts = network.initial_positions(sc, np.random.default_rng(0))
    np.testing.assert_allclose(fronts, [0.0, 7.1, 14.2, 21.3, 100.0, 107.1, 114.2], atol=1e-9)


def test_a_platoon_longer_than_half_the_ring_is_one_sentence():
    # 20 cars need 5 + 19 · 7.1 + 2 = 141.9 m of the 270 / 2 m.
    with pytest.raises(UserError) as caught:
        network.initial_positions(ScenarioConfig(circumference=270), np.random.default_rng(0))
    message = str(caught.value)
    assert "platoon of 20 vehicles" in message and "scenario.initial_state" in message
    assert "\n" not in message and message.endswith(".")
    # The env refuses it before any SUMO starts.
    from perp_cli.sim.ring_env import check_env_kwargs

    with pytest.raises(UserError, match="platoon of 20"):
        check_env_kwargs(scenario=ScenarioConfig(circumference=270))
    # 283.8 m is the shortest ring that holds them.
    network.initial_positions(ScenarioConfig(circumference=283.8), np.random.default_rng(0))


def test_random_gaps_are_todays_positions():
    # Computed by perp before the platoon start became the default (initial_gaps="random").
    fronts = network.initial_positions(
        ScenarioConfig(initial_state="random"), np.random.default_rng(0)
    )
    np.testing.assert_allclose(
        fronts[:4],
        [380.3520193278059, 392.63720965062856, 407.562657335007, 414.71661684305775],
        rtol=0,
        atol=1e-9,
    )


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 60))
def test_random_gaps_never_overlap_and_keep_the_mean_gap(seed, n):
    sc = ScenarioConfig(num_vehicles=n, circumference=max(640.0, n * 8.0), initial_state="random")
    fronts = network.initial_positions(sc, np.random.default_rng(seed))
    assert fronts.shape == (n,) and np.all((fronts >= 0) & (fronts < sc.circumference))
    gaps = _bumper_gaps(fronts, sc)
    assert gaps.min() >= sc.min_gap - 1e-9
    assert gaps.mean() == pytest.approx(sc.circumference / n - sc.vehicle_length)


def test_uniform_gaps_are_equal_and_seeds_change_random_gaps():
    sc = ScenarioConfig(initial_state="uniform")
    fronts = network.initial_positions(sc, np.random.default_rng(0))
    np.testing.assert_allclose(_bumper_gaps(fronts, sc), 11.0)
    random = ScenarioConfig(initial_state="random")
    a, b = (network.initial_positions(random, np.random.default_rng(s)) for s in (1, 2))
    assert not np.allclose(a, b)


def test_a_ring_too_short_for_its_vehicles_is_a_user_error():
    with pytest.raises(UserError, match="cannot hold 40 vehicles"):
        network.initial_positions(
            ScenarioConfig(circumference=270, initial_state="random"), np.random.default_rng(0)
        )


@pytest.mark.sumo
def test_forty_cars_of_five_metres_stay_on_the_ring_for_20000_steps():
    env = RingEnv(warmup_steps=20_000, horizon=20, hold_length=20)
    try:
        env.reset(seed=5)
        assert libsumo.simulation.getDeltaT() == pytest.approx(0.1)
        assert libsumo.simulation.getTime() == pytest.approx(2000.0)
        ids = libsumo.vehicle.getIDList()
        assert len(ids) == 40 and sorted(ids) == sorted(env.vehicle_ids)
        assert {libsumo.vehicle.getLength(v) for v in ids} == {5.0}
        assert sum(libsumo.lane.getLength(lane) for lane in libsumo.lane.getIDList()) == (
            pytest.approx(640.0, abs=0.5)
        )
        env.step(4)
        assert libsumo.vehicle.getIDCount() == 40
    finally:
        env.close()
