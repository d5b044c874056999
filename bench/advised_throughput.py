"""Throughput with several advised cars (design §1.9), against one advised car in the same run.

Prints, for each k of ``--advised`` (default 1,2,4,8):

1. **Twin training**: decisions per second of a real TRPO training on the twin (perp's
   fast update, ``--iterations`` iterations of ``--rings`` rings, δ = ``--delta``): every
   advised car's decision counts, so at k cars an iteration learns from k× the decisions.
   Its ratio to k = 1.
2. **Twin env alone**: decisions per second of ``TwinVecEnv.step`` with fixed PCP levels.
3. **SUMO eval**: sim steps per second of one eval rollout's loop (``record="all"``, every
   advised car held at the OSL speed): ``RingEnv`` at k = 1, ``RingParallelEnv`` beyond.

Then what the ``fleet`` reward costs a SUMO training env (``record="ego"``, so only the
reward reads the fleet): sim steps per second with each car's own speed as the reward and
with the fleet's mean speed, at the smallest and the largest k, and their ratio.

Usage:

    python bench/advised_throughput.py [--advised 1,2,4,8] [--iterations 5] [--rings 16]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from perp_cli.config import ScenarioConfig, resolve_config
from perp_cli.policies.osl import equilibrium_speed


def twin_training(k: int, args) -> float:
    from perp_cli.policies.budget import decisions_per_iteration
    from perp_cli.policies.trpo import make_training_env, train_trpo

    cfg = resolve_config(
        [],
        [
            "pcp.backend=twin",
            "pcp.update=fast",
            f"pcp.iterations={args.iterations}",
            f"pcp.twin_rings={args.rings}",
            f"pcp.n_envs={args.rings}",
        ],
    )
    scenario = cfg.scenario.model_copy(update={"advised": k})
    venv = make_training_env(
        cfg.pcp, 0, hold_length=args.delta, driver="perfect", action="pcp", record="ego",
        scenario=scenario, warmup_steps=cfg.pcp.warmup_steps, horizon=cfg.pcp.horizon,
    )  # fmt: skip
    started = time.perf_counter()
    train_trpo(venv, cfg.pcp, hold_length=args.delta, seed=0, tensorboard_dir=None)
    wall = time.perf_counter() - started
    decisions = args.iterations * decisions_per_iteration(cfg.pcp, args.delta, k)
    return decisions / wall


def twin_env(k: int, args) -> float:
    from perp_cli.twin import TwinVecEnv

    scenario = ScenarioConfig(advised=k)
    env = TwinVecEnv(args.rings, hold_length=args.delta, warmup_steps=600, horizon=2000,
                     action="pcp", scenario=scenario)  # fmt: skip
    env.seed(0)
    env.reset()
    actions = np.full(env.num_envs, 4)
    steps = 60
    started = time.perf_counter()
    for _ in range(steps):
        env.step(actions)
    return steps * env.num_envs / (time.perf_counter() - started)


def sumo_eval(k: int, args, record: str = "all", reward: str = "paper") -> float:
    from perp_cli.sim import RingEnv, RingParallelEnv

    scenario = ScenarioConfig(advised=k)
    speed = np.array([equilibrium_speed(scenario)], dtype=np.float32)
    kwargs = dict(hold_length=args.delta, warmup_steps=600, horizon=args.horizon,
                  action="speed", record=record, reward=reward, scenario=scenario)  # fmt: skip
    env = RingEnv(**kwargs) if k == 1 else RingParallelEnv(**kwargs)
    try:
        env.reset(seed=0)
        started = time.perf_counter()
        done = False
        while not done:
            if k == 1:
                *_, terminated, truncated, _ = env.step(speed)
                done = terminated or truncated
            else:
                env.step({a: speed for a in env.agents})
                done = not env.agents
        return args.horizon / (time.perf_counter() - started)
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--advised", default="1,2,4,8")
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--rings", type=int, default=16)
    parser.add_argument("--delta", type=int, default=20)
    parser.add_argument("--horizon", type=int, default=4000, help="SUMO eval sim steps")
    args = parser.parse_args()
    counts = [int(k) for k in args.advised.split(",")]
    # One training first, not measured: torch's and numba's one-time start-up would be
    # charged to the first count otherwise.
    twin_training(counts[0], args)
    rows = {k: (twin_training(k, args), twin_env(k, args), sumo_eval(k, args)) for k in counts}
    base = rows[counts[0]]
    print(f"δ = {args.delta}, {args.rings} twin rings, {args.iterations} TRPO iterations; "
          f"ratios against k = {counts[0]} in this run")  # fmt: skip
    print("  k   twin training dec/s (ratio)   twin env dec/s (ratio)   SUMO eval steps/s (ratio)")
    for k, (train, env, sumo) in rows.items():
        print(f"  {k:<3} {train:>14,.0f} ({train / base[0]:4.2f})   {env:>14,.0f} "
              f"({env / base[1]:4.2f})   {sumo:>16,.0f} ({sumo / base[2]:4.2f})")  # fmt: skip
    print("SUMO training env (record='ego'), sim steps/s: own-speed reward, fleet reward, ratio")
    for k in sorted({counts[0], counts[-1]}):
        own, fleet = (sumo_eval(k, args, "ego", reward) for reward in ("speed", "fleet"))
        print(f"  k = {k:<3} {own:>10,.0f}   {fleet:>10,.0f}   ({fleet / own:4.2f})")


if __name__ == "__main__":
    main()
