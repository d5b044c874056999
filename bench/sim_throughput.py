"""Sim steps per second of the ring env against bare libsumo (the throughput goals
set when the env was built, design §1.6).

Prints, measured in one run on the same scenario after the same 600-step warm-up:
(a) bare ``libsumo.simulationStep()`` in a Python loop, (b) ``RingEnv`` with
``record="ego"``, (c) ``record="all"``, (d) two processes through ``make_vec_env``
(total sim steps/s of both), (e) ``record="all"`` on a ring of two lanes (the eval mode of
``scenario.lanes = 2``: the humans change lanes, the leader is read in the ego's own lane,
lane indices are recorded), and the ratios b/a, c/a, d/b (goals 0.9, 0.6, 1.7) and e/c (two
lanes against one, no goal).
Each round measures all four in turn; a ratio is the median over rounds of that round's
ratio, so background load on a shared machine drifting between rounds cancels. Usage:

    python bench/sim_throughput.py [--steps 10000] [--hold-length 20] [--rounds 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from perp_cli.config import ScenarioConfig
from perp_cli.sim import RingEnv, make_vec_env, network
from perp_cli.sim.ring_env import libsumo

WARMUP = 600
#: The ratios printed: (name, numerator, denominator).
PAIRS = (("b/a", "b", "a"), ("c/a", "c", "a"), ("d/b", "d", "b"), ("e/c", "e", "c"))
#: PCP action 4 = 8.24 m/s, near the equilibrium speed: a typical advice.
ACTION = 4


def bare(steps: int, seed: int) -> float:
    scenario = ScenarioConfig()
    files = network.build_ring(scenario)
    positions = network.initial_positions(scenario, np.random.default_rng(seed))
    libsumo.start(network.sumo_command(files, scenario, seed))
    try:
        network.populate(
            libsumo, files, scenario, positions, network.route_laps(scenario, WARMUP + steps)
        )
        libsumo.simulationStep(WARMUP * scenario.step_length)
        sim_step = libsumo.simulationStep
        start = time.perf_counter()
        for _ in range(steps):
            sim_step()
        return steps / (time.perf_counter() - start)
    finally:
        libsumo.close()


def env(steps: int, hold_length: int, record: str, seed: int, lanes: int = 1) -> float:
    ring = RingEnv(hold_length=hold_length, warmup_steps=WARMUP, horizon=steps, record=record,
                   scenario=ScenarioConfig(lanes=lanes))  # fmt: skip
    try:
        ring.reset(seed=seed)
        done, n = False, 0
        start = time.perf_counter()
        while not done:
            _, _, terminated, truncated, info = ring.step(ACTION)
            done = terminated or truncated
        elapsed = time.perf_counter() - start
        n = info["sim_step"]
    finally:
        ring.close()
    return n / elapsed


def vec(processes: int, steps: int, hold_length: int, seed: int) -> float:
    # The horizon outlasts the timed decisions, so no auto-reset falls inside the timing.
    venv = make_vec_env(
        processes, seed=seed, hold_length=hold_length, warmup_steps=WARMUP,
        horizon=steps + hold_length, record="ego",
    )  # fmt: skip
    try:
        venv.reset()
        actions = np.full(processes, ACTION)
        decisions = steps // hold_length
        start = time.perf_counter()
        for _ in range(decisions):
            venv.step(actions)
        elapsed = time.perf_counter() - start
    finally:
        venv.close()
    return processes * decisions * hold_length / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000, help="sim steps per measurement")
    parser.add_argument("--hold-length", type=int, default=20, help="δ of the env figures")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    figures: dict[str, list[float]] = {key: [] for key in "abcde"}
    for r in range(args.rounds):
        figures["a"].append(bare(args.steps, seed=r))
        figures["b"].append(env(args.steps, args.hold_length, "ego", seed=r))
        figures["c"].append(env(args.steps, args.hold_length, "all", seed=r))
        figures["d"].append(vec(2, args.steps, args.hold_length, seed=r))
        figures["e"].append(env(args.steps, args.hold_length, "all", seed=r, lanes=2))
    med = {key: statistics.median(values) for key, values in figures.items()}
    # Ratios within each round, then their median: background load drifts between rounds.
    ratios = {
        name: statistics.median(x / y for x, y in zip(figures[top], figures[bottom], strict=True))
        for name, top, bottom in PAIRS
    }

    print(
        f"ring: 640 m, 40 vehicles, warm-up {WARMUP}, δ = {args.hold_length}, "
        f"{args.steps:,} sim steps per figure, {args.rounds} rounds; "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    labels = {
        "a": "(a) bare libsumo.simulationStep()",
        "b": "(b) RingEnv record='ego'",
        "c": "(c) RingEnv record='all'",
        "d": "(d) make_vec_env(2), both processes",
        "e": "(e) RingEnv record='all', two lanes",
    }
    for key, label in labels.items():
        spread = ", ".join(f"{v:,.0f}" for v in figures[key])
        print(f"{label:38s} median {med[key]:>7,.0f} sim steps/s  (rounds: {spread})")
    goals = {"b/a": "goal ≥ 0.9", "c/a": "goal ≥ 0.6", "d/b": "goal ≥ 1.7", "e/c": "no goal"}
    for name, value in ratios.items():
        print(f"{name} = {value:.3f}  (median of per-round ratios; {goals[name]})")


if __name__ == "__main__":
    main()
