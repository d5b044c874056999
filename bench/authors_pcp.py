"""The authors' released PCPs in perp's env: mean speed, ego speed std and collisions per δ.

Checks perp's ring against the policies the paper's numbers came from (design §1.5):
each of the authors' PCPs (δ = 1, 10, 20, 50, 100, actions sampled from their softmax as the
authors ran them) and OSL, over rollouts of W = 600 and H = 4000 with the five traits cycled
(rollout i: trait TRAITS[i % 5], ``reset(seed=100 + i)``), for each initial state asked for,
then the paper's numbers on a labelled row. Prints figures; asserts nothing. The release is
not part of perp (no licence): it is read from ``--release`` (default
``../shared/reference/pcp`` beside the repository); without it this prints "skipped" and
exits 0. Two processes by default (libsumo runs one simulation per process).

    python bench/authors_pcp.py [--rollouts 20] [--deltas 1,10,20,50,100]
                                [--initial-state platoons,random] [--processes 2]
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

DEFAULT_RELEASE = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "pcp"
WARMUP, HORIZON = 600, 4000
#: OSL's advice is constant, so its hold length only sets how often Python is called.
OSL_HOLD = 100

_env = None
_env_key = None
_weights: dict[int, dict] = {}
_release: dict[int, Path] = {}


def _init_worker(release: dict[int, Path]) -> None:
    _release.update(release)


def _scenario(initial_state: str):
    """``platoons``, ``random``, ``uniform``, or ``random+stop``: random gaps with the 5 s
    stop at warm-up step 100 (perp's start before the authors' platoons)."""
    from perp_cli.config import ScenarioConfig

    if initial_state == "random+stop":
        return ScenarioConfig(initial_state="random", perturbation_step=100)
    return ScenarioConfig(initial_state=initial_state)


def _make_env(key: tuple[str, int, str]):
    """One env per worker process, rebuilt only when the policy, δ or start changes."""
    global _env, _env_key
    if key != _env_key:
        import gymnasium

        from perp_cli.sim import ENV_ID

        if _env is not None:
            _env.close()
        policy, delta, initial_state = key
        _env = gymnasium.make(
            ENV_ID,
            hold_length=delta,
            warmup_steps=WARMUP,
            horizon=HORIZON,
            driver="trait",
            action="pcp" if policy == "pcp" else "speed",
            record="all",
            scenario=_scenario(initial_state),
        )
        _env_key = key
    return _env


def rollout(task: tuple[str, int, str, int]) -> dict:
    """One rollout: ``task = (policy, δ, initial_state, i)``."""
    import numpy as np

    from perp_cli.config import TRAITS
    from perp_cli.policies import authors
    from perp_cli.policies.osl import equilibrium_speed

    policy, delta, initial_state, i = task
    started = time.perf_counter()
    env = _make_env((policy, delta, initial_state))
    scenario = _scenario(initial_state)
    if policy == "pcp":
        if delta not in _weights:
            _weights[delta] = authors.read_checkpoint(_release[delta])
        advisor = authors.AuthorsPCPAdvisor.for_scenario(
            _weights[delta], scenario, sample=True, seed=100 + i
        )

        def act(obs):
            return advisor.action(obs)
    else:
        advice = np.array([equilibrium_speed(scenario)], np.float32)

        def act(obs):
            return advice

    obs, _ = env.reset(seed=100 + i, options={"trait_mu": TRAITS[i % len(TRAITS)]})
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(act(obs))
        done = terminated or truncated
    metrics = info["metrics"]
    return {
        "key": (policy, delta, initial_state),
        "avg_speed": metrics["avg_speed"],
        "speed_std": metrics["speed_std"],
        "collided": bool(metrics["collided"]),
        "seconds": time.perf_counter() - started,
    }


def _ints(text: str) -> list[int]:
    return [int(part) for part in text.split(",") if part.strip()]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--release", type=Path, default=DEFAULT_RELEASE)
    parser.add_argument("--rollouts", type=int, default=20)
    parser.add_argument("--deltas", type=_ints, default=[1, 10, 20, 50, 100])
    parser.add_argument("--initial-state", default="platoons",
                        help="comma-separated: platoons, random, uniform, random+stop")  # fmt: skip
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--no-osl", action="store_true", help="leave out the OSL column")
    args = parser.parse_args(argv)

    from perp_cli.errors import UserError
    from perp_cli.policies import authors

    if not args.release.is_dir():
        print(f"skipped: the authors' release {args.release} was not found")
        return 0
    try:
        release = authors.find_release(args.release)
    except UserError as exc:
        print(f"skipped: {exc}")
        return 0
    missing = [d for d in args.deltas if d not in release]
    if missing:
        print(f"the release has no hc_{', hc_'.join(map(str, missing))}: it holds "
              f"δ = {', '.join(map(str, release))}")  # fmt: skip
        return 2
    states = [s.strip() for s in args.initial_state.split(",") if s.strip()]
    columns = [("pcp", d) for d in args.deltas] + ([] if args.no_osl else [("osl", OSL_HOLD)])
    tasks = [(policy, delta, state, i) for state in states for policy, delta in columns
             for i in range(args.rollouts)]  # fmt: skip

    started = time.perf_counter()
    results: dict[tuple, list[dict]] = defaultdict(list)
    context = multiprocessing.get_context("forkserver")
    with context.Pool(args.processes, initializer=_init_worker, initargs=(release,)) as pool:
        for done, result in enumerate(pool.imap_unordered(rollout, tasks), 1):
            results[result["key"]].append(result)
            if sys.stderr.isatty():
                print(f"\r{done}/{len(tasks)} rollouts", end="", file=sys.stderr, flush=True)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    wall = time.perf_counter() - started

    _print_table(args, states, columns, results)
    cpu = sum(r["seconds"] for rows in results.values() for r in rows)
    print(f"\n{len(tasks)} rollouts (W = {WARMUP}, H = {HORIZON}) in {wall:.0f} s on "
          f"{args.processes} processes ({cpu / len(tasks):.1f} s each); {_versions()}")  # fmt: skip
    return 0


def _print_table(args, states, columns, results) -> None:
    from perp_cli.report import paper

    def label(policy, delta):
        return "OSL" if policy == "osl" else f"PCP δ={delta}"

    print(f"Authors' PCPs (sampled) and OSL in perp's env: mean avg_speed (m/s) / mean ego "
          f"speed std over {args.rollouts} rollouts, traits cycled, seeds 100+i; collisions "
          "below (a collided rollout's metrics end at its collision).\n")  # fmt: skip
    print("| start | " + " | ".join(label(*c) for c in columns) + " |")
    print("|---" * (len(columns) + 1) + "|")
    for state in states:
        speeds, collisions = [], []
        for column in columns:
            rows = results.get((*column, state), [])
            if not rows:
                speeds.append("–")
                collisions.append("–")
                continue
            mean = statistics.fmean(r["avg_speed"] for r in rows)
            std = statistics.fmean(r["speed_std"] for r in rows)
            speeds.append(f"{mean:.3f} / {std:.3f}")
            collisions.append(f"{sum(r['collided'] for r in rows)}/{len(rows)}")
        print(f"| {state}: speed / std | " + " | ".join(speeds) + " |")
        print(f"| {state}: collisions | " + " | ".join(collisions) + " |")
    cells = []
    for policy, delta in columns:
        ref = paper.OSL_RESULT if policy == "osl" else paper.SPEED.get(("pcp", delta))
        cells.append(f"{ref.avg_speed:.3f} / {ref.avg_std:.3f}" if ref else "–")
    print("| paper (Table I; δ = 1 appendix) | " + " | ".join(cells) + " |")


def _versions() -> str:
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo
    return f"libsumo {libsumo.getVersion()[1]}"


if __name__ == "__main__":
    sys.exit(main())
