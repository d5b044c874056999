"""Several lanes in the pictures (#41): the time–space diagram draws a panel per policy and
lane, a replay's frame puts each car on its lane's circle. Stand-in trajectories (named as
such): what is tested is the drawing, not a simulation (the SUMO two-lane chain is
tests/cli/test_multilane_cli.py)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from perp_cli.report.figures import time_space
from perp_cli.viz.ring import RingFrame, car_pixel, draw_ring


def stand_in_trajectories(lanes: bool) -> pd.DataFrame:
    """Two policies, 4 cars, 10 samples; with ``lanes``, cars 0 and 2 in lane 0, 1 and 3 in 1."""
    rows = []
    for policy in ("human", "pcp"):
        for step in range(10):
            for vehicle in range(4):
                row = dict(policy=policy, delta=20, step=step * 10, vehicle=vehicle,
                           position=(vehicle * 160.0 + step * 8.0) % 640.0, speed=8.0,
                           is_ego=vehicle == 0)  # fmt: skip
                if lanes:
                    row["lane"] = vehicle % 2
                rows.append(row)
    return pd.DataFrame(rows)


def _titles(figure) -> list[str]:
    return [axes.get_title(loc="left") for axes in figure.axes if axes.get_title(loc="left")]


def test_the_time_space_diagram_has_a_panel_per_policy_and_lane(tmp_path):
    one = time_space(stand_in_trajectories(False), tmp_path / "one.png", 640.0, "stand-in")
    assert _titles(one) == ["No advice", "PCP"]
    two = time_space(stand_in_trajectories(True), tmp_path / "two.png", 640.0, "stand-in")
    assert _titles(two) == ["No advice, lane 0", "No advice, lane 1", "PCP, lane 0", "PCP, lane 1"]
    assert (tmp_path / "two.png").stat().st_size > 0


def test_a_replay_frame_draws_each_car_on_its_lanes_circle():
    positions = np.array([0.0, 160.0, 320.0, 480.0])
    common = dict(positions=positions, speeds=np.full(4, 8.0), ego_index=0,
                  circumference=640.0, speed_scale=10.0)  # fmt: skip
    one_lane = draw_ring(RingFrame(**common))
    two_lanes = draw_ring(RingFrame(**common, lanes=np.array([0, 1, 0, 1])))
    x, y = car_pixel(160.0, 640.0)  # car 1 on the outer circle: there on one lane only
    background = one_lane[5, 5]
    assert not (one_lane[y, x] == background).all()
    assert (two_lanes[y, x] != one_lane[y, x]).any()
    # car 2 stays in lane 0, on the outer circle, in both frames
    x2, y2 = car_pixel(320.0, 640.0)
    assert (two_lanes[y2, x2] == one_lane[y2, x2]).all()
