"""The twin (``perp_cli.twin``) against SUMO: how close, and how much faster (design §1.7).

Prints, measured in one run:

1. **Deterministic.** No driver noise, the authors' start, two fixed advice sequences
   from step ``--warmup`` on (seeded PCP levels held ``--hold`` steps; the OSL speed
   throughout), with speedDev 0 and with speedDev 0.1 with the twin given SUMO's own speed
   factors: the largest per-vehicle speed error over the first 600 steps, the first
   collision in each (an episode ends there, so the rest is compared up to it), the step
   at which any vehicle first differs by more than 1e-6 and 1e-3 m/s, and the fleet's mean
   speed in both.
2. **With noise.** ``--rollouts`` rollouts (traits cycled) of OSL and of a frozen PCP
   (``--pcp DIR``, an artifact directory; the shipped δ = 20 one by default) in both,
   seeded alike (the speed factors are each simulator's own draws): the fleet's average
   speed per trait and collisions.
3. **Throughput.** Sim steps per second: RingEnv's training path, and the twin's kernel at
   batch 1, 16 and 64 (ring steps/s), with the ratios to SUMO.

With ``--driver NAME`` (a model of ``perp_cli.sim.driver.DRIVERS``), part 1 feeds both
simulators the commands that model gives for the advice (trait 0, one seeded stream, hold by
hold: a distracted driver's IDM steps included) and part 2 drives every rollout with it.

Parts 1 and 2 run once per ``--ego`` (a config file of ``experiments/egos/``: its scenario,
speed mode and ego minGap; the default is perp's own defaults, the authors-code ego) and
per ``--advised`` count of advised cars (every one taking the same advice in part 1, each
running the policy on its own observation in part 2), and the summary line of each says
whether the deterministic parity (no vehicle off by more than 1e-6 m/s over the warm-up)
and the noisy fleet speed (within 1%) hold.

    python bench/twin_fidelity.py [--rollouts 100] [--horizon 4000] [--pcp DIR]
    python bench/twin_fidelity.py --ego experiments/egos/human-gap.toml --ego ...
    python bench/twin_fidelity.py --advised 1,2,4,8 --rollouts 20 --horizon 2000
    python bench/twin_fidelity.py --driver distracted --rollouts 20 --skip-throughput
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from perp_cli.config import TRAITS, ScenarioConfig, resolve_config
from perp_cli.names import pcp_speed
from perp_cli.policies.osl import equilibrium_speed
from perp_cli.sim import RingEnv, RingParallelEnv, network
from perp_cli.sim.driver import driver_for
from perp_cli.sim.options import SPEED_MODES
from perp_cli.sim.sumo import libsumo
from perp_cli.twin import TwinRing, TwinVecEnv
from perp_cli.twin.fidelity import sumo_trace, twin_trace

ROOT = Path(__file__).resolve().parent.parent
SHIPPED_PCP = ROOT / "experiments" / "results" / "paper" / "pcp"


def deterministic(
    args, base: ScenarioConfig, speed_dev: float, label: str, constant: float | None = None
) -> float:
    """The run's largest speed error up to its first collision (m/s)."""
    scenario = base.model_copy(update={"speed_dev": speed_dev})
    mode = SPEED_MODES[scenario.ego_safety]
    steps = args.warmup + args.horizon
    rng = np.random.default_rng(args.seed)
    levels = np.repeat(rng.integers(0, 18, steps // args.hold + 1), args.hold)[: steps + 1]
    commands = np.array([pcp_speed(int(level), scenario.max_speed) for level in levels])
    if constant is not None:
        commands = np.full(steps + 1, constant)
    advise_at = args.warmup + 1
    if args.driver is not None:
        commands = driven(args, commands, advise_at, scenario.max_speed)
    sumo, factors, positions, sumo_hits = sumo_trace(
        scenario, steps, args.seed, commands, advise_at, mode
    )
    twin, twin_hits = twin_trace(scenario, positions, factors, steps, commands, advise_at, mode)
    sumo_hit, twin_hit = (hits[0] if hits else None for hits in (sumo_hits, twin_hits))
    # An episode ends at its first collision (RingEnv terminates): compare up to it. After
    # it SUMO (collision.action warn) lets the two cars overlap, which nothing here copies.
    end = min(h for h in (sumo_hit, twin_hit, steps) if h is not None)
    error = np.abs(twin - sumo).max(axis=1)[: end + 1]

    def first_over(threshold: float) -> str:
        over = np.flatnonzero(error > threshold)
        return str(int(over[0])) if over.size else f"none in {end}"

    relative = twin[1 : end + 1].mean() / sumo[1 : end + 1].mean() - 1
    print(f"  {label}")
    print(f"    max |v_twin - v_sumo| over the first 600 steps: {error[:601].max():.2e} m/s")
    print(f"    first collision: SUMO step {sumo_hit}, twin step {twin_hit}; compared up to "
          f"step {end}")  # fmt: skip
    print(f"    first step any vehicle differs > 1e-6 m/s: {first_over(1e-6)}; > 1e-3: "
          f"{first_over(1e-3)}")  # fmt: skip
    print(f"    fleet mean speed over {end} steps: SUMO {sumo[1 : end + 1].mean():.4f}, twin "
          f"{twin[1 : end + 1].mean():.4f} m/s ({relative:+.2e})")  # fmt: skip
    # Parity window: the warm-up and 600 steps of advice (or up to the first collision).
    return float(error[: min(end, advise_at + 600) + 1].max())


def driven(args, advice: np.ndarray, advise_at: int, v_max: float) -> np.ndarray:
    """What ``--driver`` (trait 0, a seeded stream) commands for ``advice`` from
    ``advise_at`` on, asked hold by hold as the envs ask it; the same array goes to both
    simulators."""
    driver = driver_for(args.driver, 0.0, np.random.default_rng(args.seed + 1), v_max)
    commands = advice.copy()
    for start in range(advise_at, len(advice), args.hold):
        n = min(args.hold, len(advice) - start)
        commands[start : start + n] = driver.speeds(
            float(advice[start]), n, (advice[start - 1], 0.0, 0.0)
        )
    return commands


def _osl_action(obs, speed):
    return np.full((len(obs), 1), speed, dtype=np.float32)


def noisy(args, scenario, name, action_kind, policy) -> float:
    """Per-trait fleet speed and collisions of ``policy`` in SUMO and in the twin; the
    fleet speed's relative difference, twin/SUMO − 1."""
    kwargs = dict(
        hold_length=args.delta, warmup_steps=args.warmup, horizon=args.horizon,
        action=action_kind, scenario=scenario, driver=args.driver or "trait",
    )  # fmt: skip
    traits = [TRAITS[i % len(TRAITS)] for i in range(args.rollouts)]
    seeds = [10_000 + i for i in range(args.rollouts)]
    sumo_speed, sumo_hits = np.zeros(args.rollouts), 0
    k = scenario.advised
    env = RingEnv(**kwargs) if k == 1 else RingParallelEnv(**kwargs)
    started = time.perf_counter()
    try:
        for i, (trait, seed) in enumerate(zip(traits, seeds, strict=True)):
            sumo_speed[i], hit = _sumo_rollout(env, policy, trait, seed, scenario)
            sumo_hits += hit
    finally:
        env.close()
    sumo_wall = time.perf_counter() - started
    started = time.perf_counter()
    twin = TwinVecEnv(args.rollouts, **kwargs)  # k envs (rows) a ring
    for i, trait in enumerate(traits):
        twin.trait_mu[i * k] = trait  # the ego's trait; the other cars draw theirs
        twin._seeds[i * k] = seed = seeds[i]  # each rollout its own seed, as in SUMO
    obs = twin.reset()
    twin_speed = np.full(args.rollouts, np.nan)
    twin_hits = 0
    while np.isnan(twin_speed).any():
        obs, _, dones, infos = twin.step(policy(obs))
        for r in np.flatnonzero(dones)[::k]:
            i = r // k
            if np.isnan(twin_speed[i]):
                twin_speed[i] = infos[r]["fleet_mean_speed"]
                twin_hits += bool(infos[r]["collided"])
    twin_wall = time.perf_counter() - started
    print(f"  {name} (δ = {args.delta}, {k} advised, {args.rollouts} rollouts; SUMO "
          f"{sumo_wall:.0f} s, twin {twin_wall:.1f} s)")  # fmt: skip
    print("    trait   SUMO m/s   twin m/s   twin/SUMO - 1")
    for trait in TRAITS:
        mask = np.array(traits) == trait
        s, w = sumo_speed[mask].mean(), twin_speed[mask].mean()
        print(f"    {trait:+5.0f}   {s:8.4f}   {w:8.4f}   {w / s - 1:+.4f}")
    s, w = sumo_speed.mean(), twin_speed.mean()
    print(f"    all     {s:8.4f}   {w:8.4f}   {w / s - 1:+.4f}")
    print(f"    collisions per 100: SUMO {100 * sumo_hits / args.rollouts:.1f}, twin "
          f"{100 * twin_hits / args.rollouts:.1f}")  # fmt: skip
    return float(w / s - 1)


def _sumo_rollout(env, policy, trait, seed, scenario) -> tuple[float, bool]:
    """One SUMO rollout (RingEnv, or RingParallelEnv with several advised cars): the
    fleet's mean speed since warm-up and whether it collided."""
    several = isinstance(env, RingParallelEnv)
    if several:
        others = [None] * (len(env.possible_agents) - 1)  # drawn per car
        obs, _ = env.reset(seed=seed, options={"trait_mu": [trait, *others]})
        ids = env._ring.vehicle_ids
    else:
        env.trait_mu = trait
        obs, _ = env.reset(seed=seed)
        ids = env.vehicle_ids
    before = np.array([libsumo.vehicle.getDistance(v) for v in ids])
    done = False
    while not done:
        if several:
            actions = dict(zip(obs, policy(np.stack(list(obs.values()))), strict=True))
            obs, _, _, _, infos = env.step(actions)
            info, done = infos[env.possible_agents[0]], not env.agents
        else:
            obs, _, terminated, truncated, info = env.step(policy(obs[None])[0])
            done = terminated or truncated
    after = np.array([libsumo.vehicle.getDistance(v) for v in ids])
    return (after - before).mean() / (info["sim_step"] * scenario.step_length), info["collided"]


def throughput(args) -> None:
    scenario = ScenarioConfig()
    steps = args.throughput_steps
    env = RingEnv(hold_length=args.delta, warmup_steps=args.warmup, horizon=steps)
    try:
        env.reset(seed=1)
        started = time.perf_counter()
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(4)
            done = terminated or truncated
        sumo_rate = steps / (time.perf_counter() - started)
    finally:
        env.close()
    print(f"  RingEnv, record='ego', δ = {args.delta}: {sumo_rate:,.0f} sim steps/s")
    positions = network.initial_positions(scenario, np.random.default_rng(0))
    for batch in (1, 16, 64):
        ring = TwinRing(scenario, batch)
        ring.start(np.arange(batch), np.tile(positions, (batch, 1)), np.ones((batch, 40)))
        ring.step(None)  # compiled (numba caches it on disk after the first run)
        n = max(steps // batch, 200)
        started = time.perf_counter()
        for _ in range(n):
            ring.step(None)
        rate = n * batch / (time.perf_counter() - started)
        print(f"  twin kernel, batch {batch:2d}: {rate:,.0f} ring steps/s "
              f"({rate / sumo_rate:.1f}× RingEnv)")  # fmt: skip
    twin = TwinVecEnv(16, hold_length=args.delta, warmup_steps=args.warmup, horizon=steps)
    twin.seed(1)
    twin.reset()
    action = np.full(16, 4)
    started = time.perf_counter()
    for _ in range(steps // args.delta):
        twin.step(action)
    rate = 16 * steps / (time.perf_counter() - started)
    print(f"  TwinVecEnv, 16 rings, δ = {args.delta}: {rate:,.0f} sim steps/s "
          f"({rate / sumo_rate:.1f}× RingEnv)")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rollouts", type=int, default=100)
    parser.add_argument("--warmup", type=int, default=600)
    parser.add_argument("--horizon", type=int, default=4000)
    parser.add_argument("--delta", type=int, default=20)
    parser.add_argument("--hold", type=int, default=20, help="advice hold, deterministic part")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--pcp", type=Path, help="a pcp artifact directory (the shipped δ=20)")
    parser.add_argument("--throughput-steps", type=int, default=6000)
    parser.add_argument("--skip-noisy", action="store_true")
    parser.add_argument("--ego", type=Path, action="append", help="an ego config file (repeatable)")
    parser.add_argument("--skip-throughput", action="store_true")
    parser.add_argument("--advised", default="1", help="advised cars a ring, e.g. 1,2,4,8")
    parser.add_argument("--driver", help="a driver model for parts 1 and 2 (default: none, trait)")
    args = parser.parse_args()

    for ego, advised in itertools.product(args.ego or [None], map(int, args.advised.split(","))):
        scenario = resolve_config([ego] if ego else []).scenario
        scenario = scenario.model_copy(update={"advised": advised})
        name = (ego.stem if ego else "perp's defaults (authors-code)") + f", {advised} advised"
        mode = SPEED_MODES[scenario.ego_safety]
        print(f"== ego: {name} (ego_safety {scenario.ego_safety}, mode {mode}, "
              f"ego minGap {scenario.ego_min_gap} m), driver {args.driver or 'trait'}")  # fmt: skip
        errors, speeds = [], []
        print("1. deterministic (authors' start, advice from step", args.warmup, "on):")
        osl = equilibrium_speed(scenario)
        for constant, advice in ((None, f"PCP levels held {args.hold}"), (osl, f"OSL {osl:.3f}")):
            errors.append(deterministic(args, scenario, 0.0, f"{advice}, speedDev 0", constant))
            errors.append(
                deterministic(args, scenario, 0.1, f"{advice}, speedDev 0.1, SUMO's factors",
                              constant)
            )  # fmt: skip
        if not args.skip_noisy:
            print("2. with noise (trait drivers; each simulator draws its own speed factors):")
            speeds.append(
                noisy(args, scenario, f"OSL {osl:.3f} m/s", "speed",
                      lambda obs, osl=osl: _osl_action(obs, osl))
            )  # fmt: skip
            directory = args.pcp or next(
                (p for p in sorted(SHIPPED_PCP.glob(f"pcp-d{args.delta}-*"))), None
            )
            if directory is None:
                print(f"  (no PCP for δ = {args.delta}: pass --pcp DIR)")
            else:
                from perp_cli.policies import pcp as pcp_policy
                from perp_cli.store import ArtifactStore

                # Through the store: hashes verified, the model built from the manifest's
                # config and the zip's weights (TRPO.load would unpickle its data member).
                artifact = ArtifactStore(directory.parent.parent).open("pcp", directory.name)
                model = pcp_policy.load_model(artifact)

                def pcp(obs, model=model):
                    return model.predict(np.asarray(obs), deterministic=True)[0]

                speeds.append(noisy(args, scenario, f"PCP {directory.name}", "pcp", pcp))
        parity = max(errors) <= 1e-6
        worst = max((abs(x) for x in speeds), default=float("nan"))
        close = "not run" if not speeds else "holds" if worst <= 0.01 else "FAILS"
        print(f"  summary {name}: deterministic parity (warm-up + 600 advised steps, ≤ 1e-6 "
              f"m/s) {'holds' if parity else 'FAILS'} (max {max(errors):.1e} m/s); noisy fleet "
              f"speed within 1%: {close} (worst {worst:+.2%})")  # fmt: skip
    if not args.skip_throughput:
        print("3. throughput:")
        throughput(args)


if __name__ == "__main__":
    main()
