"""FollowerStopper and PI-with-saturation (Stern et al. 2018): hand-worked commands."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from perp_cli.config import ScenarioConfig
from perp_cli.policies.wave_dampers import (
    FollowerStopper,
    FollowerStopperParams,
    PISaturation,
    PISaturationParams,
)

RING = 640.0
#: The default scenario's max_speed: the dampers take it from the caller, never a constant.
V_MAX = ScenarioConfig().max_speed


def follower_stopper(desired_speed: float = 8.0, **kwargs) -> FollowerStopper:
    return FollowerStopper(desired_speed, circumference=RING, **{"v_max": V_MAX, **kwargs})


# ----------------------------------------------------------------------------- FollowerStopper
# v = 5, v_lead = 3 throughout the branch tests: Δv = min(3 − 5, 0) = −2, Δv² = 4, so
#   Δx_1 = 4.5  + 4/(2·1.5) = 4.5 + 4/3 = 35/6 ≈ 5.8333
#   Δx_2 = 5.25 + 4/(2·1.0) = 7.25
#   Δx_3 = 6.0  + 4/(2·0.5) = 10.0
# and with U = 8, r = min(max(3, 0), 8) = 3.


def test_boundaries_grow_with_the_closing_speed():
    assert follower_stopper().boundaries(5.0, 3.0) == pytest.approx((35 / 6, 7.25, 10.0))


@pytest.mark.parametrize("gap", [0.0, 5.0, 35 / 6])
def test_at_or_inside_the_first_boundary_the_command_is_a_stop(gap):
    # gap ≤ Δx_1 = 5.8333 → 0 (with Δv = 0 instead, 5.0 would be past Δx_1 = 4.5).
    assert follower_stopper().advise(5.0, 3.0, gap) == 0.0


def test_between_the_first_two_boundaries_the_command_ramps_up_to_the_leaders_speed():
    # gap 6.5: r (6.5 − 35/6)/(7.25 − 35/6) = 3 · (2/3)/(17/12) = 3 · 8/17 = 24/17 ≈ 1.4118
    assert follower_stopper().advise(5.0, 3.0, 6.5) == pytest.approx(24 / 17, rel=1e-12)
    # at Δx_2 itself the ramp reaches r = 3
    assert follower_stopper().advise(5.0, 3.0, 7.25) == pytest.approx(3.0, rel=1e-12)


def test_between_the_second_and_third_boundaries_the_command_blends_r_into_u():
    # gap 8.5: r + (U − r)(8.5 − 7.25)/(10 − 7.25) = 3 + 5 · 1.25/2.75 = 3 + 25/11 ≈ 5.2727.
    # (Flow master's ego-speed version would give 3 + (8 − 5) · 1.25/2.75 = 3 + 15/11.)
    assert follower_stopper().advise(5.0, 3.0, 8.5) == pytest.approx(3 + 25 / 11, rel=1e-12)
    # at Δx_3 itself: 3 + 5 · 1 = 8 = U, continuous with the next region
    assert follower_stopper().advise(5.0, 3.0, 10.0) == pytest.approx(8.0, rel=1e-12)


def test_beyond_the_third_boundary_the_command_is_the_desired_speed():
    assert follower_stopper().advise(5.0, 3.0, 10.5) == 8.0
    assert follower_stopper(desired_speed=6.25).advise(5.0, 3.0, 300.0) == 6.25


def test_equal_speeds_leave_the_boundaries_at_their_base_values():
    # v = v_lead = 6: Δv = 0 → Δx = (4.5, 5.25, 6.0); r = min(6, 8) = 6.
    fs = follower_stopper()
    assert fs.boundaries(6.0, 6.0) == (4.5, 5.25, 6.0)
    assert fs.advise(6.0, 6.0, 4.5) == 0.0
    # gap 5.0: 6 · (5.0 − 4.5)/(5.25 − 4.5) = 6 · 0.5/0.75 = 4
    assert fs.advise(6.0, 6.0, 5.0) == pytest.approx(4.0, rel=1e-12)
    # gap 5.7: 6 + (8 − 6)(5.7 − 5.25)/(6 − 5.25) = 6 + 2 · 0.6 = 7.2
    assert fs.advise(6.0, 6.0, 5.7) == pytest.approx(7.2, rel=1e-12)


def test_a_leader_pulling_away_counts_as_no_closing_speed():
    # v = 4, v_lead = 6: Δv = min(2, 0) = 0, so the same as equal speeds: gap 5.0 → 4.
    # (An unclipped Δv = 2 would move Δx_1 to 4.5 + 4/3 and give a stop.)
    fs = follower_stopper()
    assert fs.boundaries(4.0, 6.0) == (4.5, 5.25, 6.0)
    assert fs.advise(4.0, 6.0, 5.0) == pytest.approx(4.0, rel=1e-12)


def test_a_leader_faster_than_u_is_capped_at_u():
    # v = v_lead = 12, U = 8: Δv = 0, r = min(12, 8) = 8.
    fs = follower_stopper()
    # gap 5.0: 8 · 0.5/0.75 = 16/3 ≈ 5.3333 (uncapped r = 12 would give 8)
    assert fs.advise(12.0, 12.0, 5.0) == pytest.approx(16 / 3, rel=1e-12)
    # gap 5.7: 8 + (8 − 8) · 0.6 = 8 (uncapped: 12 + (8 − 12) · 0.6 = 9.6)
    assert fs.advise(12.0, 12.0, 5.7) == pytest.approx(8.0, rel=1e-12)
    assert fs.advise(12.0, 12.0, 50.0) == 8.0


def test_a_leader_reported_backwards_gives_r_zero():
    # v = 0, v_lead = −1 (a bad reading): Δv = −1 → Δx = (4.5 + 1/3, 5.25 + 1/2, 6 + 1);
    # r = max(−1, 0) = 0, so gap 6.5 → 0 + 8 · (6.5 − 5.75)/(7 − 5.75) = 8 · 0.6 = 4.8.
    assert follower_stopper().advise(0.0, -1.0, 6.5) == pytest.approx(4.8, rel=1e-12)


def test_follower_stopper_advice_is_clipped_to_v_max():
    assert follower_stopper(desired_speed=40.0).advise(30.0, 30.0, 100.0) == 35.0
    assert follower_stopper(desired_speed=40.0, v_max=20.0).advise(0.0, 0.0, 100.0) == 20.0


def test_follower_stopper_reads_perps_normalised_state():
    fs = follower_stopper()
    s = np.array([5.0 / 35, 3.0 / 35, 8.5 / RING])
    assert fs(s) == pytest.approx(3 + 25 / 11, rel=1e-12)
    # float32 states, and extra entries (e.g. a base speed) after the three, are fine
    s32 = np.array([5.0 / 35, 3.0 / 35, 8.5 / RING, 0.9], dtype=np.float32)
    assert fs(s32) == pytest.approx(3 + 25 / 11, rel=1e-4)
    with pytest.raises(ValueError, match="v_ego, v_leader, headway"):
        fs(np.array([0.1, 0.1]))


def test_follower_stopper_params_are_frozen_and_checked():
    params = FollowerStopperParams()
    assert params.base_gaps == (4.5, 5.25, 6.0)
    assert params.decelerations == (1.5, 1.0, 0.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.base_gaps = (1.0, 2.0, 3.0)  # type: ignore[misc]
    with pytest.raises(ValueError, match="base_gaps"):
        FollowerStopperParams(base_gaps=(5.0, 5.0, 6.0))
    with pytest.raises(ValueError, match="decelerations"):
        FollowerStopperParams(decelerations=(0.5, 1.0, 1.5))
    with pytest.raises(ValueError, match="desired_speed"):
        follower_stopper(desired_speed=-1.0)
    with pytest.raises(ValueError, match="circumference"):
        FollowerStopper(8.0, circumference=0.0, v_max=V_MAX)


def test_custom_follower_stopper_params_are_used():
    # base gaps (1, 2, 3), d = (1, 1, 1), v = v_lead = 4 → Δv = 0, r = 4; gap 1.5 → 4 · 0.5 = 2
    params = FollowerStopperParams(base_gaps=(1.0, 2.0, 3.0), decelerations=(1.0, 1.0, 1.0))
    assert follower_stopper(params=params).advise(4.0, 4.0, 1.5) == pytest.approx(2.0)


# -------------------------------------------------------------------------------- PISaturation
# γ = 2, g_l = 7, g_u = 30, v_catch = 1, Δx_s = max(2 Δv, 4), v_cmd starts at 0.
# A window of 0.3 s at dt = 0.1 s keeps the last 3 calls.

SEQUENCE = [
    # (v_ego, v_leader, gap, expected advice), worked out below
    (10.0, 10.0, 60.0, 5.5),
    (8.0, 6.0, 18.5, 7.5),
    (6.0, 9.0, 7.0, 8.25),
    (7.0, 5.0, 5.0, 6.5625),
]
# call 1: Δv = 0 → Δx_s = 4; history [10] → U = 10; (60 − 7)/23 = 2.3 → clipped to 1, so
#         v_target = 11; α = clip((60 − 4)/2) = 1, β = 0.5; v_cmd = 0.5 · 11 + 0.5 · 0 = 5.5
# call 2: Δv = −2 → Δx_s = max(−4, 4) = 4; history [10, 8] → U = 9; v_target = 9 + 11.5/23
#         = 9.5; α = 1, β = 0.5; v_cmd = 0.5 · 9.5 + 0.5 · 5.5 = 7.5
# call 3: Δv = 3 → Δx_s = max(6, 4) = 6; history [10, 8, 6] → U = 8; v_target = 8 + 0 = 8;
#         α = (7 − 6)/2 = 0.5, β = 0.75; v_cmd = 0.75 (0.5 · 8 + 0.5 · 9) + 0.25 · 7.5
#         = 6.375 + 1.875 = 8.25
# call 4: Δv = −2 → Δx_s = 4; the window drops the 10: history [8, 6, 7] → U = 7 (with the
#         10 kept it would be 7.75 and the advice 6.84375); gap 5 < g_l → v_target = 7;
#         α = (5 − 4)/2 = 0.5, β = 0.75; v_cmd = 0.75 (3.5 + 2.5) + 0.25 · 8.25 = 6.5625


def pi_saturation(**kwargs) -> PISaturation:
    kwargs.setdefault("dt", 0.1)
    kwargs.setdefault("params", PISaturationParams(window_s=0.3))
    return PISaturation(circumference=RING, **{"v_max": V_MAX, **kwargs})


def test_pi_saturation_follows_the_hand_worked_sequence():
    pi = pi_saturation()
    assert pi.window_calls == 3
    for v_ego, v_leader, gap, expected in SEQUENCE:
        assert pi.advise(v_ego, v_leader, gap) == pytest.approx(expected, rel=1e-12)
    assert pi.history == (8.0, 6.0, 7.0)
    assert pi.command == pytest.approx(6.5625)


def test_pi_saturation_with_no_room_just_matches_the_leader():
    # gap 3 < Δx_s = 4 → α = 0, β = 1: v_cmd = v_leader, whatever the history or the filter.
    pi = pi_saturation()
    pi.advise(10.0, 10.0, 60.0)
    assert pi.advise(7.0, 5.0, 3.0) == pytest.approx(5.0, rel=1e-12)


def test_reset_clears_the_history_and_the_previous_command():
    pi = pi_saturation()
    for v_ego, v_leader, gap, _ in SEQUENCE:
        pi.advise(v_ego, v_leader, gap)
    pi.reset()
    assert pi.history == ()
    assert pi.command == 0.0
    # The sequence starts over. Without the reset call 1 would see history [6, 7, 10] → U =
    # 23/3, v_target = 26/3, and v_cmd_prev = 6.5625: 0.5 · 26/3 + 0.5 · 6.5625 ≈ 7.61, not 5.5.
    for v_ego, v_leader, gap, expected in SEQUENCE:
        assert pi.advise(v_ego, v_leader, gap) == pytest.approx(expected, rel=1e-12)


def test_the_window_is_counted_in_calls_from_dt():
    # 38 s of history: 380 calls at δ = 1 (dt 0.1 s), 19 at dt 2 s, round(3.8) = 4 at δ = 100
    assert PISaturation(dt=0.1, circumference=RING, v_max=V_MAX).window_calls == 380
    assert PISaturation(dt=2.0, circumference=RING, v_max=V_MAX).window_calls == 19
    assert PISaturation(dt=10.0, circumference=RING, v_max=V_MAX).window_calls == 4
    # never fewer than one (the current speed)
    assert pi_saturation(dt=1.0, params=PISaturationParams(window_s=0.2)).window_calls == 1
    # dt = 10 s, window 4 calls: after 5 calls only the last 4 speeds are averaged
    pi = PISaturation(dt=10.0, circumference=RING, v_max=V_MAX)
    for v in (100.0, 1.0, 2.0, 3.0, 4.0):
        pi.advise(v, v, 60.0)
    assert pi.history == (1.0, 2.0, 3.0, 4.0)


def test_pi_saturation_advice_is_clipped_to_zero_and_v_max():
    # The filter starts at 41: α = 1, β = 0.5, v_target = 40 + 1 → 0.5 · 41 + 0.5 · 41 = 41
    pi = pi_saturation(params=PISaturationParams(initial_command=41.0))
    assert pi.advise(40.0, 40.0, 60.0) == 35.0
    assert pi.command == pytest.approx(41.0)  # the filter keeps the unclipped command
    # A leader read as −2 m/s with no room: α = 0 → v_cmd = −2 → advice 0
    assert pi_saturation().advise(0.0, -2.0, 0.0) == 0.0
    assert pi_saturation(v_max=5.0).advise(10.0, 10.0, 60.0) == 5.0  # 5.5 capped at 5


def test_pi_saturation_reads_perps_normalised_state():
    pi = pi_saturation()
    for v_ego, v_leader, gap, expected in SEQUENCE:
        s = np.array([v_ego / 35, v_leader / 35, gap / RING])
        assert pi(s) == pytest.approx(expected, rel=1e-12)


def test_pi_saturation_params_are_flows_and_checked():
    params = PISaturationParams()
    assert (params.window_s, params.blend_width, params.gap_lower, params.gap_upper) == (
        38.0,
        2.0,
        7.0,
        30.0,
    )
    assert (params.catch_up_speed, params.safe_gap_min, params.safe_gap_time) == (1.0, 4.0, 2.0)
    assert params.initial_command == 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.window_s = 10.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="gap_upper"):
        PISaturationParams(gap_lower=30.0, gap_upper=7.0)
    with pytest.raises(ValueError, match="window_s"):
        PISaturationParams(window_s=0.0)
    with pytest.raises(ValueError, match="dt"):
        PISaturation(dt=0.0, circumference=RING, v_max=V_MAX)


def test_the_observation_is_decoded_with_the_scenario_v_max_passed_in():
    # A ring with max_speed 20: s = (0.5, 0.5, …) is v_ego = v_leader = 10, not 17.5; at a
    # gap of 5.5 m (between Δx_2 and Δx_3) the advice follows the leader's speed into U.
    fs = FollowerStopper(20.0, circumference=RING, v_max=20.0)
    s = np.array([0.5, 0.5, 5.5 / RING])
    assert fs(s) == fs.advise(10.0, 10.0, 5.5) == pytest.approx(10 + 10 / 3)
    assert follower_stopper(desired_speed=20.0)(s) == pytest.approx(17.5 + 2.5 / 3)
    with pytest.raises(TypeError, match="v_max"):
        PISaturation(dt=1.0, circumference=RING)  # type: ignore[call-arg]
