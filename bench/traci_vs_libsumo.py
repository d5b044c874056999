"""Sim steps per second of a ``RingEnv`` on libsumo against one on TraCI, side by side in one
process (the cost of a second env in a process, ``RingEnv``'s "Simulations in one process").

The first env to reset takes the process's libsumo; the second, reset while the first is
open, runs SUMO as a process of its own over TraCI. Both run the same seeded episode, so the
bench also checks that they give the same observations. Each round times both in turn; the
ratio printed is the median over rounds. Usage:

    python bench/traci_vs_libsumo.py [--steps 4000] [--hold-length 20] [--record ego|all]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from perp_cli.sim import RingEnv

ACTION = 4  # PCP level 4 = 8.24 m/s, near the equilibrium speed


def _episode(env: RingEnv, seed: int) -> tuple[float, np.ndarray, float]:
    started = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    warm = time.perf_counter()
    done = False
    while not done:
        obs, _, terminated, truncated, _ = env.step(ACTION)
        done = terminated or truncated
    return time.perf_counter() - warm, obs, warm - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=4000, help="sim steps after warm-up")
    parser.add_argument("--hold-length", type=int, default=20)
    parser.add_argument("--record", choices=("ego", "all"), default="ego")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    kwargs = {"hold_length": args.hold_length, "warmup_steps": 600, "horizon": args.steps,
              "record": args.record}  # fmt: skip
    first, second = RingEnv(**kwargs), RingEnv(**kwargs)
    try:
        ratios = []
        for round_ in range(args.rounds):
            t_lib, obs_lib, warm_lib = _episode(first, seed=round_)
            t_traci, obs_traci, warm_traci = _episode(second, seed=round_)
            assert (first.backend, second.backend) == ("libsumo", "traci")
            same = np.array_equal(obs_lib, obs_traci)
            print(
                f"round {round_}: libsumo {args.steps / t_lib:,.0f} sim steps/s "
                f"(warm-up {warm_lib:.2f} s), TraCI {args.steps / t_traci:,.0f} sim steps/s "
                f"(warm-up {warm_traci:.2f} s); same observations: {same}"
            )
            ratios.append(t_traci / t_lib)
        print(f"TraCI is {statistics.median(ratios):.1f}× slower per sim step "
              f"(record={args.record!r}, δ = {args.hold_length})")  # fmt: skip
    finally:
        first.close()
        second.close()


if __name__ == "__main__":
    main()
