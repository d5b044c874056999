"""What a PCP advises: the speeds it picks over rollouts, and how often the advice is out of
the ego's reach (the driver's command above the ego's speed when the hold ends).

A PCP that advises one speed far above what the traffic allows leaves the ego to SUMO's
safe speed (speed mode 31 caps the commanded speed there): the advice then carries no
information, and a residual of ±6 m/s on it changes nothing. Prints, per PCP artifact, the
advised speeds with their share of decisions and the out-of-reach share, over one rollout
per driver trait at the eval's scale. Usage:

    python bench/pcp_advice.py [--store experiments/results/paper] [--rollouts-per-trait 1]
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

from perp_cli.config import TRAITS
from perp_cli.policies import pcp
from perp_cli.sim import RingEnv
from perp_cli.store import ArtifactStore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--store", default="experiments/results/paper")
    parser.add_argument("--rollouts-per-trait", type=int, default=1)
    parser.add_argument("--warmup-steps", type=int, default=600)
    parser.add_argument("--horizon", type=int, default=4000)
    args = parser.parse_args()
    store = ArtifactStore(args.store)
    artifacts = sorted(store.find("pcp"), key=lambda a: a.config["delta"])
    print(f"{'PCP':<24} {'δ':>4}  advised speeds (share of decisions)   out of reach")
    for artifact in artifacts:
        delta = int(artifact.config["delta"])
        advisor = pcp.load(artifact)
        env = RingEnv(
            hold_length=delta,
            warmup_steps=args.warmup_steps,
            horizon=args.horizon,
            action="speed",
            scenario=advisor_scenario(artifact),
        )
        counts: collections.Counter[float] = collections.Counter()
        out_of_reach = decisions = 0
        try:
            for i, trait in enumerate(np.repeat(TRAITS, args.rollouts_per_trait)):
                obs, _ = env.reset(seed=1000 + i, options={"trait_mu": float(trait)})
                done = False
                while not done:
                    advice = advisor(obs[:3])
                    counts[round(advice, 2)] += 1
                    obs, _, terminated, truncated, info = env.step(np.array([advice], np.float32))
                    decisions += 1
                    out_of_reach += info["driver_speed"] > obs[0] * env.v_max + 0.5
                    done = terminated or truncated
        finally:
            env.close()
        shares = ", ".join(
            f"{speed:.1f} ({n / decisions:.0%})" for speed, n in counts.most_common(4)
        )
        print(f"{artifact.id:<24} {delta:>4}  {shares:<38} {out_of_reach / decisions:.0%}")


def advisor_scenario(artifact):
    """The ring the PCP was trained on; an imported authors' PCP records none: the default."""
    from perp_cli.config import ScenarioConfig

    trained_on = artifact.config.get("scenario")
    return ScenarioConfig.model_validate(trained_on) if trained_on else ScenarioConfig()


if __name__ == "__main__":
    main()
