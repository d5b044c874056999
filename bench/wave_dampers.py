"""The wave dampers' advice over a grid of gaps, for one ego and leader speed (no SUMO).

    python bench/wave_dampers.py [--v-ego 8] [--v-leader 6] [--desired-speed U] [--dt 2]

A sanity figure, not a timing: FollowerStopper (stateless) and PISaturation on its first
call from a fresh start and after ``--settle`` identical calls (its history then holds only
v_ego, so U = v_ego). U defaults to the ring's OSL equilibrium speed, as in perp.
"""

from __future__ import annotations

import argparse

import numpy as np

from perp_cli.config import ScenarioConfig
from perp_cli.policies.wave_dampers import FollowerStopper, PISaturation

#: The default ring: its circumference and max_speed decode and cap the advice.
SCENARIO = ScenarioConfig()
RING = {"circumference": SCENARIO.circumference, "v_max": SCENARIO.max_speed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--v-ego", type=float, default=8.0, help="ego speed (m/s)")
    parser.add_argument("--v-leader", type=float, default=6.0, help="leader speed (m/s)")
    parser.add_argument(
        "--desired-speed", type=float, default=None, help="FollowerStopper's U (default: OSL)"
    )
    parser.add_argument("--dt", type=float, default=2.0, help="s between calls (δ · 0.1 s)")
    parser.add_argument("--settle", type=int, default=200, help="identical calls for 'settled'")
    args = parser.parse_args()

    if args.desired_speed is None:
        from perp_cli.policies.osl import equilibrium_speed

        args.desired_speed = equilibrium_speed()
    fs = FollowerStopper(args.desired_speed, **RING)
    print(
        f"v_ego {args.v_ego:g} m/s, v_leader {args.v_leader:g} m/s, "
        f"FollowerStopper U {args.desired_speed:.3f} m/s, PISaturation dt {args.dt:g} s"
    )
    dx1, dx2, dx3 = fs.boundaries(args.v_ego, args.v_leader)
    print(f"FollowerStopper boundaries Δx = {dx1:.3f}, {dx2:.3f}, {dx3:.3f} m\n")
    print(f"{'gap (m)':>8}  {'FollowerStopper':>15}  {'PI first call':>13}  {'PI settled':>10}")
    for gap in np.concatenate([np.arange(0.0, 14.0, 1.0), np.arange(15.0, 45.0, 5.0)]):
        pi = PISaturation(dt=args.dt, **RING)
        first = settled = pi.advise(args.v_ego, args.v_leader, gap)
        for _ in range(args.settle):
            settled = pi.advise(args.v_ego, args.v_leader, gap)
        fs_cmd = fs.advise(args.v_ego, args.v_leader, gap)
        print(f"{gap:8.1f}  {fs_cmd:15.3f}  {first:13.3f}  {settled:10.3f}")


if __name__ == "__main__":
    main()
