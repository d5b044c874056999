"""What a PCP could reach by advising one level all the time, as ``perp tune`` judges it
(issue #38, design §4.8): per level of the action set, the fleet's mean speed on the tune's
held-out twin episodes under its driver, beside no advice (a level above every car's reach
lets the ego drive as a human) and the ring's equilibrium speed.

A constant is a policy the PCP's network can say (its bias alone), so the best level is a
floor on what the search should find; where the trials all sit at the no-advice plateau,
this shows how narrow the ridge they missed is. Prints one table per speed range, the same
episodes for every level. Usage:

    python bench/constant_advice.py [--tune experiments/tune/pcp-recipe.toml]
        [--ranges "0,35" "4,12"] [--rollouts N]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from perp_cli.config import resolve_config
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run
from perp_cli.policies.osl import equilibrium_speed
from perp_cli.tune import search, space


@dataclasses.dataclass(frozen=True)
class Constant:
    """An advisor that picks one level whatever it observes."""

    level: int

    def action(self, observation) -> int:
        return self.level


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tune", type=Path, default=EXPERIMENTS_DIR / "tune" / "pcp-recipe.toml")
    parser.add_argument("--ranges", nargs="*", default=["0,35", "4,12"])
    parser.add_argument("--rollouts", type=int, help="twin episodes (default: the tune's)")
    args = parser.parse_args()
    spec = space.load(args.tune)
    if args.rollouts:
        spec = dataclasses.replace(spec, rollouts=args.rollouts)
    for text in args.ranges:
        low, high = (float(v) for v in text.split(","))
        cfg = resolve_config(list(spec.configs), [f"pcp.speed_range=[{low}, {high}]"])
        run = Run(cfg=cfg, store=None)  # the score reads the config alone
        levels = cfg.pcp.levels
        started = time.perf_counter()
        rows = [
            (low + a * (high - low) / (levels - 1), search.twin_score(run, spec, Constant(a)))
            for a in range(levels)
        ]
        plateau = rows[-1][1]  # the top level is above every car's reach: no advice
        best_speed, best = max(rows, key=lambda row: row[1])
        print(
            f"\nspeed range [{low:g}, {high:g}] m/s, {levels} levels; {spec.rollouts} twin "
            f"episodes under the '{spec.driver}' driver; equilibrium speed "
            f"{equilibrium_speed(cfg.scenario):.3f} m/s ({time.perf_counter() - started:.1f} s)"
        )
        print(f"{'advice (m/s)':>13} {'fleet (m/s)':>12} {'− top level':>12}")
        for speed, fleet in rows:
            print(f"{speed:>13.2f} {fleet:>12.3f} {fleet - plateau:>+12.3f}")
        print(f"best constant: {best_speed:.2f} m/s, fleet {best:.3f} ({best - plateau:+.3f} "
              "over the top level's plateau)")  # fmt: skip


if __name__ == "__main__":
    main()
