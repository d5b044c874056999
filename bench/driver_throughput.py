"""What each driver model (design §2.2) costs an eval, against the paper's ``trait`` driver in
the same run.

Prints, per model of ``perp_cli.sim.driver.DRIVERS``: the sim steps per second of an eval
rollout's loop in SUMO (``RingEnv``, ``record="all"`` as an eval records, OSL's constant
advice, δ = ``--delta``, warm-up 600 and horizon ``--horizon``), its ratio to ``trait``, and
the same on the twin (``TwinVecEnv``, ``--rings`` rings). The models take turns within each
of ``--repeats`` rounds, so a machine busy with something else slows every model alike and
the ratios stay fair; each figure is the median over the rounds.

Usage:

    python bench/driver_throughput.py [--repeats 5] [--horizon 4000] [--delta 20]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from perp_cli.config import ScenarioConfig
from perp_cli.policies.osl import equilibrium_speed
from perp_cli.sim.driver import DRIVERS


def sumo_rate(driver: str, args, advice: float) -> float:
    from perp_cli.sim import RingEnv

    env = RingEnv(
        hold_length=args.delta, warmup_steps=600, horizon=args.horizon, driver=driver,
        action="speed", record="all",
    )  # fmt: skip
    action = np.array([advice], np.float32)
    try:
        env.reset(seed=3)
        started = time.perf_counter()
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        wall = time.perf_counter() - started
    finally:
        env.close()
    return args.horizon / wall


def twin_rate(driver: str, args, advice: float) -> float:
    from perp_cli.twin import TwinVecEnv

    twin = TwinVecEnv(
        args.rings, hold_length=args.delta, warmup_steps=600, horizon=args.horizon,
        driver=driver, action="speed",
    )  # fmt: skip
    twin.seed(3)
    twin.reset()
    actions = np.full((args.rings, 1), advice, np.float32)
    started = time.perf_counter()
    for _ in range(args.horizon // args.delta):
        twin.step(actions)
    return args.rings * args.horizon / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--horizon", type=int, default=4000)
    parser.add_argument("--delta", type=int, default=20)
    parser.add_argument("--rings", type=int, default=16)
    args = parser.parse_args()
    advice = equilibrium_speed(ScenarioConfig())
    twin_rate("trait", args, advice)  # numba compiles (or loads its cache) once, not in a round
    sumo = {name: [] for name in DRIVERS}
    twin = {name: [] for name in DRIVERS}
    for _ in range(args.repeats):
        for name in DRIVERS:
            sumo[name].append(sumo_rate(name, args, advice))
            twin[name].append(twin_rate(name, args, advice))
    base_sumo, base_twin = (statistics.median(r["trait"]) for r in (sumo, twin))
    print(f"eval loop, δ = {args.delta}, horizon {args.horizon}, OSL advice {advice:.3f} m/s; "
          f"median of {args.repeats} rounds")  # fmt: skip
    print("driver        SUMO steps/s   / trait    twin steps/s   / trait")
    for name in DRIVERS:
        s, t = statistics.median(sumo[name]), statistics.median(twin[name])
        print(f"{name:12s}  {s:12,.0f}   {s / base_sumo:7.3f}   {t:12,.0f}   {t / base_twin:7.3f}")


if __name__ == "__main__":
    main()
